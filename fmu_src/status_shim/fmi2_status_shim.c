/* FMI 2.0 status shim: the FMU's binary, in front of pythonfmu's library.
 *
 * This library is the FMU's binary (binaries/linux64/<modelIdentifier>.so); it forwards every
 * fmi2 function to pythonfmu's library, renamed to <modelIdentifier>_pythonfmu.so beside it,
 * after checking what pythonfmu 0.7 does not check, and makes its statuses the ones FMI 2.0
 * asks for.  Each piece was measured to crash or mislead a host without it (issues 14, 20).
 *
 * Statuses.  pythonfmu turns every Python exception into fmi2Fatal: its C++ layer reads no
 * status from setters or lifecycle calls.  FMI 2.0 wants fmi2Error for a refused value (the
 * instance stays usable: fmi2Reset, fmi2SetFMUstate) and reserves fmi2Fatal for an instance
 * beyond repair.  Where the Python slave marks the exception it raises as a refused input
 * (it calls fmi2_status_shim_refuse() just before raising), the call's fmi2Fatal -- and the
 * fmi2Fatal status of the messages logged during it -- become fmi2Error.  The mark is kept
 * per thread: two threads each calling into their own instance never see each other's
 * (a process-wide flag turned 0.2-0.5 % of one thread's refusals into fmi2Fatal while
 * another thread stepped).  Any other exception stays fmi2Fatal.
 *
 * Messages.  pythonfmu forwards no message at all when loggingOn is fmi2False, not even the
 * one that explains an fmi2Error.  FMI 2.0 (section 2.1.3) wants the logger called for
 * fmi2Warning, fmi2Error and fmi2Fatal; loggingOn switches debug logging.  So pythonfmu always
 * gets loggingOn = fmi2True, and the shim's logger passes a message with status fmi2Warning or
 * worse always, others only while the host's loggingOn (or fmi2SetDebugLogging) says so.
 *
 * Arguments.  fmi2Instantiate's arguments are checked (instantiate_args.c: instanceName,
 * fmuType, GUID, the resource URI decoded per RFC 3986), instances and FMU states are
 * recorded (instances.c) so that a NULL, freed or foreign pointer never reaches pythonfmu,
 * NULL arrays and strings that are not UTF-8 are refused; each refusal is fmi2Error (NULL
 * from fmi2Instantiate) with a logged message.  fmi2Instantiate is serialised: pythonfmu
 * imports the slave file and edits sys.modules and sys.path while it instantiates, and two
 * threads doing that at once failed 6-15 % of the time ("findClass"); and pythonfmu's own
 * instantiation is serialised across every extraction in the process (instantiate_lock.c:
 * two extractions' libraries have two instantiate_locks, and 1.5-47 % failed).
 *
 * FMU states, as FMI 2.0 says: fmi2FreeFMUstate sets *FMUstate to NULL; fmi2GetFMUstate
 * with *FMUstate pointing to a live state overwrites it (that state is freed, the new one
 * returned in its place); fmi2SerializeFMUstate with a buffer too small is fmi2Error
 * (pythonfmu copied a truncated state), and only the state's bytes are copied into one too
 * large (pythonfmu read past the end of its own buffer); fmi2FreeInstance frees the states
 * the instance still holds.
 *
 * The fast path.  While the Python slave says the instance may step, fmi2DoStep, fmi2GetReal
 * of scalar outputs and fmi2SetReal of the coupling inputs are answered here by the slave's
 * compiled communication step, without the interpreter; everything else is forwarded, and the
 * slave takes over first (fast_path.c).
 *
 * Python.  The shim starts the Python the FMU runs in where the host process has none (a C or
 * C++ host: fmusim, OMSimulator, ecos's command line, harness/hosts/c_host/fmi2_host.c):
 * pythonfmu's library does not link libpython, so on its own it does not even load there
 * ("undefined symbol: _Py_NoneStruct").  fmi2Instantiate first calls start_python()
 * (start_python.c: the order of decisions is described there): the host's own Python if one
 * runs in the process, else the interpreter recorded at build time in
 * resources/python_env.json, or the one BISTABLE_ABSORBER_PYTHON names; only then is
 * pythonfmu's library loaded.  Where that Python cannot be started, fmi2Instantiate returns
 * NULL with a logged message naming what was tried and the variable.  fmi2GetVersion and
 * fmi2GetTypesPlatform are answered here, without loading anything.
 *
 * build_fmu.py compiles it on Linux (gcc -shared -fPIC -pthread fmi2_status_shim.c -ldl
 * -DREAL_LIBRARY='"<modelIdentifier>_pythonfmu.so"'); the other .c files of this folder are
 * included below.  Other platforms keep pythonfmu's own library (with its fmi2Fatal, and a
 * host that must provide Python).
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <errno.h>
#include <limits.h>
#include <math.h>
#include <pthread.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <strings.h>

#ifndef REAL_LIBRARY
#error "define REAL_LIBRARY, the file name of pythonfmu's library"
#endif

#define EXPORT __attribute__((visibility("default")))

typedef void *fmi2Component;
typedef void *fmi2ComponentEnvironment;
typedef void *fmi2FMUstate;
typedef unsigned int fmi2ValueReference;
typedef double fmi2Real;
typedef int fmi2Integer;
typedef int fmi2Boolean;
typedef char fmi2Char;
typedef const fmi2Char *fmi2String;
typedef char fmi2Byte;
#define fmi2True 1
#define fmi2False 0
typedef enum { fmi2OK, fmi2Warning, fmi2Discard, fmi2Error, fmi2Fatal, fmi2Pending } fmi2Status;
typedef enum { fmi2ModelExchange, fmi2CoSimulation } fmi2Type;
typedef enum { fmi2DoStepStatus, fmi2PendingStatus, fmi2LastSuccessfulTime, fmi2Terminated } fmi2StatusKind;

typedef void (*fmi2CallbackLogger)(fmi2ComponentEnvironment, fmi2String, fmi2Status, fmi2String,
                                   fmi2String, ...);
typedef struct {
    fmi2CallbackLogger logger;
    void *(*allocateMemory)(size_t, size_t);
    void (*freeMemory)(void *);
    void (*stepFinished)(fmi2ComponentEnvironment, fmi2Status);
    fmi2ComponentEnvironment componentEnvironment;
} fmi2CallbackFunctions;

/* The refusal mark of the call running in this thread (fmi2_status_shim_refuse), and whether
 * the call logged a warning (a slave method can only return or raise: pythonfmu says fmi2OK
 * for a call that warned; FMI 2.0 section 2.1.3 asks fmi2Warning). */
static __thread int refused, warned;

/* Called by the Python slave (ctypes) just before it raises for a refused input. */
EXPORT void fmi2_status_shim_refuse(void)
{
    refused = 1;
}

/* Why the bytes fmi2DeSerializeFMUstate is decoding in this thread are no state of this FMU:
 * set by the Python slave class (ctypes), which cannot raise there (fmu_base.py). */
static __thread char invalid_state[512];

EXPORT void fmi2_status_shim_invalid_state(const char *why)
{
    snprintf(invalid_state, sizeof invalid_state, "%s", why ? why : "invalid state");
}

#include "start_python.c"     /* start_python(): the Python pythonfmu's library needs */
#include "instantiate_lock.c"  /* one lock for every instantiation in the process */
#include "instantiate_args.c" /* check_instantiate_args(): what pythonfmu would crash on */
#include "fast_path.c"        /* the every-step calls answered in C */
#include "instances.c"        /* the live instances and FMU states */
#define FAST_ARM_NAME fmi2_status_shim_fast_arm
#include "forwarding.c"       /* a call handed to the slave; the slave arming the fast path */

static void *real_library;
static pthread_mutex_t real_lock = PTHREAD_MUTEX_INITIALIZER;
static pthread_mutex_t instantiate_lock = PTHREAD_MUTEX_INITIALIZER;

/* Log through the host's logger (stderr where it gave none). */
static void report(const fmi2CallbackFunctions *cb, fmi2String name, fmi2Status status,
                   const char *category, const char *message)
{
    if (cb && cb->logger)
        cb->logger(cb->componentEnvironment, name ? name : "", status, category, "%s", message);
    else
        fprintf(stderr, "fmi2_status_shim: %s\n", message);
}

/* A call refused by the shim itself: fmi2Error, with the message logged for instance w
 * (stderr where the host gave no logger). */
static fmi2Status refuse(const Instance *w, const char *format, ...)
{
    char message[1024];
    va_list ap;
    va_start(ap, format);
    vsnprintf(message, sizeof message, format, ap);
    va_end(ap);
    if (w && w->logger)
        w->logger(w->environment, w->name, fmi2Error, "logStatusError", "%s", message);
    else
        fprintf(stderr, "fmi2_status_shim: %s\n", message);
    return fmi2Error;
}

/* The record of c for the call ``function``; NULL (the caller returns fmi2Error) where c is
 * not a live instance: a freed or foreign pointer would crash pythonfmu. */
static Instance *instance_of(fmi2Component c, const char *function)
{
    Instance *w = find_instance(c);
    if (!w)
        refuse(NULL, "%s: component %p is not a live instance of this FMU (NULL, freed with "
               "fmi2FreeInstance, or another FMU's): refused", function, c);
    return w;
}

/* pythonfmu's library, beside this one; loaded by the first fmi2Instantiate once Python is
 * there (its symbols resolve against libpython).  NULL, with a message, if it does not load. */
static void *load_real(const fmi2CallbackFunctions *cb, fmi2String name)
{
    pthread_mutex_lock(&real_lock);
    if (!real_library) {
        Dl_info info;
        char path[PATH_MAX], message[PATH_MAX + 1024];
        own_directory(path, sizeof path);
        if (strlen(path) + strlen(REAL_LIBRARY) + 1 > sizeof path) {
            pthread_mutex_unlock(&real_lock);
            return NULL;
        }
        strcat(path, REAL_LIBRARY);
        real_library = dlopen(path, RTLD_NOW | RTLD_LOCAL);
        if (!real_library) {
            snprintf(message, sizeof message, "fmi2_status_shim: cannot load %s: %s", path,
                     dlerror());
            report(cb, name, fmi2Error, "logStatusError", message);
        } else if (dladdr((void *)&load_real, &info) && info.dli_fname) {
            /* The exit handlers the Python slave registers point into this library (via
             * finalizePythonInterpreter below): it must stay mapped until the process ends. */
            dlopen(info.dli_fname, RTLD_NOW | RTLD_NOLOAD | RTLD_NODELETE);
        }
    }
    pthread_mutex_unlock(&real_lock);
    return real_library;
}

/* A function of pythonfmu's library (NULL before a successful fmi2Instantiate). */
static void *real(const char *name)
{
    return real_library ? dlsym(real_library, name) : NULL;
}

static fmi2Status settle(fmi2Status status)
{
    if (status == fmi2Fatal && refused)
        status = fmi2Error;
    if (status == fmi2OK && warned)
        status = fmi2Warning;
    refused = warned = 0;
    return status;
}

/* -- the logger: the host's filter, and refusals logged as fmi2Error ---------------------- */
static void shim_logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status,
                        fmi2String category, fmi2String message, ...)
{
    Instance *w = (Instance *)env;
    if (status == fmi2Warning)
        warned = 1;
    if (status < fmi2Warning && !w->host_logging)
        return; /* a debug message the host did not ask for */
    char small[1024], *text = small;
    va_list ap, again;
    va_start(ap, message);
    va_copy(again, ap);
    int n = vsnprintf(small, sizeof small, message ? message : "", ap);
    if (n >= (int)sizeof small && (text = malloc((size_t)n + 1)) != NULL)
        vsnprintf(text, (size_t)n + 1, message, again);
    else if (n >= (int)sizeof small)
        text = small; /* out of memory: the message is cut */
    va_end(again);
    va_end(ap);
    const char *shown = text;
    if (status == fmi2Fatal && refused) {
        static const char fatal_prefix[] = "Fatal py exception encountered: ";
        status = fmi2Error;
        category = "logStatusError";
        if (!strncmp(shown, fatal_prefix, sizeof fatal_prefix - 1))
            shown += sizeof fatal_prefix - 1; /* pythonfmu's words; it is not fatal here */
    }
    if (w->logger)
        w->logger(w->environment, name, status, category, "%s", shown);
    if (text != small)
        free(text);
}

typedef fmi2Component (*Instantiate)(fmi2String, fmi2Type, fmi2String, fmi2String,
                                     const fmi2CallbackFunctions *, fmi2Boolean, fmi2Boolean);

static fmi2Component instantiate(fmi2String name, fmi2Type type, fmi2String guid,
                                 fmi2String resources, const fmi2CallbackFunctions *cb,
                                 fmi2Boolean visible, fmi2Boolean logging)
{
    char directory[PATH_MAX], why[PATH_MAX + 3000];
    if (!cb) {
        fprintf(stderr, "fmi2_status_shim: fmi2Instantiate: functions is NULL: refused\n");
        return NULL;
    }
    if (check_instantiate_args(name, type, guid, resources, directory, sizeof directory, why,
                               sizeof why) != 0) {
        report(cb, name && valid_utf8(name) ? name : "", fmi2Error, "logStatusError", why);
        return NULL;
    }
    if (start_python(directory) != 0) {
        report(cb, name, fmi2Error, "logStatusError", python_error);
        return NULL;
    }
    if (!load_real(cb, name))
        return NULL;
    if (logging && python_note[0])
        report(cb, name, fmi2OK, "logAll", python_note);
    Instantiate f = (Instantiate)real("fmi2Instantiate");
    Instance *w = f ? calloc(1, sizeof *w) : NULL;
    char *location = malloc(strlen(directory) + 8);
    if (!w || !location) {
        free(w);
        free(location);
        report(cb, name, fmi2Error, "logStatusError", "fmi2Instantiate: out of memory");
        return NULL;
    }
    sprintf(location, "file://%s", directory); /* the one form pythonfmu 0.7 reads right */
    w->callbacks = *cb;
    w->logger = cb->logger;
    w->environment = cb->componentEnvironment;
    w->callbacks.logger = shim_logger;
    w->callbacks.componentEnvironment = w;
    w->host_logging = logging != 0;
    snprintf(w->name, sizeof w->name, "%s", name);
    refused = 0;
    pthread_mutex_t *everyone = process_instantiate_lock(); /* every extraction's */
    lock_instantiation(everyone);
    w->component = f(name, type, guid, location, &w->callbacks, visible, fmi2True);
    pthread_mutex_unlock(everyone);
    refused = 0;
    free(location);
    if (!w->component) {
        free(w);
        return NULL;
    }
    add_instance(w);
    return w->component;
}

EXPORT fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid,
                                     fmi2String resources, const fmi2CallbackFunctions *cb,
                                     fmi2Boolean visible, fmi2Boolean logging)
{
    pthread_mutex_lock(&instantiate_lock);
    fmi2Component c = instantiate(name, type, guid, resources, cb, visible, logging);
    pthread_mutex_unlock(&instantiate_lock);
    return c;
}

typedef fmi2Status (*FreeState)(fmi2Component, fmi2FMUstate *);

EXPORT void fmi2FreeInstance(fmi2Component c)
{
    Instance *w = instance_of(c, "fmi2FreeInstance");
    if (!w)
        return;
    FreeState free_state = (FreeState)real("fmi2FreeFMUstate");
    for (fmi2FMUstate s; (s = take_state_of(w)) != NULL;)
        if (free_state)
            free_state(c, &s); /* FMI 2.0: the instance's memory goes with it */
    remove_instance(w);
    void (*f)(fmi2Component) = (void (*)(fmi2Component))real("fmi2FreeInstance");
    if (f)
        f(c);
    free(w);
}

/* Answered here: a host asks before fmi2Instantiate, when pythonfmu's library (which gives
 * the same answers) cannot be loaded yet. */
EXPORT const char *fmi2GetTypesPlatform(void)
{
    return "default";
}

EXPORT const char *fmi2GetVersion(void)
{
    return "2.0";
}

EXPORT void finalizePythonInterpreter(void)
{
    void (*f)(void) = (void (*)(void))real("finalizePythonInterpreter");
    if (f)
        f();
}

/* Every other function: a live instance, CHECK (statements that may return refuse(w, ...)),
 * forward, then settle the status.  PARAMS is the parameter list, ARGS the argument names. */
#define FORWARD_TO(STORAGE, NAME, SYMBOL, PARAMS, ARGS, CHECK)                   \
    STORAGE fmi2Status NAME PARAMS                                               \
    {                                                                            \
        Instance *w = instance_of(c, SYMBOL);                                    \
        if (!w)                                                                  \
            return fmi2Error;                                                    \
        CHECK;                                                                   \
        typedef fmi2Status(*Fn) PARAMS;                                          \
        Fn f = (Fn)real(SYMBOL);                                                 \
        if (!f)                                                                  \
            return fmi2Fatal;                                                    \
        return settle_forwarded(w, f ARGS);                                      \
    }
#define FORWARD(NAME, PARAMS, ARGS) FORWARD_TO(EXPORT, NAME, #NAME, PARAMS, ARGS, (void)w)
/* an array function: n values at vr and v, neither NULL unless n is 0 */
#define FORWARD_ARRAYS(NAME, PARAMS, ARGS)                                                     \
    FORWARD_TO(EXPORT, NAME, #NAME, PARAMS, ARGS,                                              \
               if (n && (!vr || !v)) return refuse(w, #NAME ": %s is NULL for %zu values",     \
                                                   !vr ? "vr" : "value", n))
/* a state function: s must be a live state */
#define LIVE_STATE(NAME)                                                                       \
    if (!state_is_live(s))                                                                     \
        return refuse(w, NAME ": FMU state %p is %s: refused (a state from fmi2GetFMUstate "   \
                      "or fmi2DeSerializeFMUstate that fmi2FreeFMUstate has not freed)", s,    \
                      s ? "not live (freed, or never handed out)" : "NULL")

EXPORT fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n,
                                      const fmi2String cat[])
{
    Instance *w = instance_of(c, "fmi2SetDebugLogging");
    if (!w)
        return fmi2Error;
    if (on && n && !cat)
        return refuse(w, "fmi2SetDebugLogging: categories is NULL for %zu categories", n);
    for (size_t i = 0; on && i < n; i++)
        if (!cat[i] || !valid_utf8(cat[i]))
            return refuse(w, "fmi2SetDebugLogging: category %zu is %s", i,
                          cat[i] ? "not UTF-8" : "NULL");
    typedef fmi2Status (*Fn)(fmi2Component, fmi2Boolean, size_t, const fmi2String[]);
    Fn f = (Fn)real("fmi2SetDebugLogging");
    if (!f)
        return fmi2Fatal;
    w->host_logging = on != 0;
    /* pythonfmu keeps logging on, for every category (its messages are filtered in
     * shim_logger): given the host's list, it dropped every message whose category is not
     * in it, an fmi2Error's included (fmi2SetDebugLogging(fmi2True, 1, {"logAll"}), then a
     * refused fmi2SetReal: nothing logged); debug messages follow `on` as a whole */
    return settle_forwarded(w, f(c, fmi2True, 0, NULL));
}

FORWARD(fmi2SetupExperiment, (fmi2Component c, fmi2Boolean tolDefined, fmi2Real tol,
                              fmi2Real start, fmi2Boolean stopDefined, fmi2Real stop),
        (c, tolDefined, tol, start, stopDefined, stop))
FORWARD(fmi2EnterInitializationMode, (fmi2Component c), (c))
FORWARD(fmi2ExitInitializationMode, (fmi2Component c), (c))
FORWARD(fmi2Terminate, (fmi2Component c), (c))
FORWARD(fmi2Reset, (fmi2Component c), (c))
/* an array function the fast path may answer: FAST(w) returns 1 where it did */
#define FORWARD_ARRAYS_FAST(NAME, PARAMS, ARGS, FAST)                                          \
    FORWARD_TO(EXPORT, NAME, #NAME, PARAMS, ARGS,                                              \
               if (n && (!vr || !v)) return refuse(w, #NAME ": %s is NULL for %zu values",     \
                                                   !vr ? "vr" : "value", n);                   \
               if (FAST) return fmi2OK)
FORWARD_ARRAYS_FAST(fmi2GetReal, (fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                  fmi2Real v[]),
                    (c, vr, n, v), fast_get_real(&w->fast, vr, n, v))
FORWARD_ARRAYS(fmi2GetInteger, (fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                fmi2Integer v[]),
               (c, vr, n, v))
FORWARD_ARRAYS(fmi2GetBoolean, (fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                fmi2Boolean v[]),
               (c, vr, n, v))
FORWARD_ARRAYS(fmi2GetString, (fmi2Component c, const fmi2ValueReference vr[], size_t n,
                               fmi2String v[]),
               (c, vr, n, v))
FORWARD_ARRAYS_FAST(fmi2SetReal, (fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                  const fmi2Real v[]),
                    (c, vr, n, v), fast_set_real(&w->fast, vr, n, v))
FORWARD_ARRAYS(fmi2SetInteger, (fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                const fmi2Integer v[]),
               (c, vr, n, v))
FORWARD_ARRAYS(fmi2SetBoolean, (fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                const fmi2Boolean v[]),
               (c, vr, n, v))
/* strings: pythonfmu builds Python str from each, and crashed on one that is not UTF-8 */
FORWARD_TO(EXPORT, fmi2SetString, "fmi2SetString",
           (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2String v[]),
           (c, vr, n, v),
           if (n && (!vr || !v)) return refuse(w, "fmi2SetString: %s is NULL for %zu values",
                                               !vr ? "vr" : "value", n);
           for (size_t i = 0; i < n; i++) if (!v[i] || !valid_utf8(v[i]))
               return refuse(w, "fmi2SetString: value %zu (value reference %u) is %s: a "
                             "string must be UTF-8 text", i, vr[i], v[i] ? "not UTF-8" : "NULL"))
FORWARD_TO(static, real_fmi2GetFMUstate, "fmi2GetFMUstate", (fmi2Component c, fmi2FMUstate *s),
           (c, s), (void)w)
FORWARD_TO(EXPORT, fmi2SetFMUstate, "fmi2SetFMUstate", (fmi2Component c, fmi2FMUstate s), (c, s),
           LIVE_STATE("fmi2SetFMUstate"))
FORWARD_TO(static, real_fmi2FreeFMUstate, "fmi2FreeFMUstate", (fmi2Component c, fmi2FMUstate *s),
           (c, s), (void)w)
FORWARD_TO(EXPORT, fmi2SerializedFMUstateSize, "fmi2SerializedFMUstateSize",
           (fmi2Component c, fmi2FMUstate s, size_t *size), (c, s, size),
           LIVE_STATE("fmi2SerializedFMUstateSize");
           if (!size) return refuse(w, "fmi2SerializedFMUstateSize: size is NULL"))
FORWARD_TO(static, real_fmi2SerializeFMUstate, "fmi2SerializeFMUstate",
           (fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t size), (c, s, b, size), (void)w)
FORWARD_TO(static, real_fmi2DeSerializeFMUstate, "fmi2DeSerializeFMUstate",
           (fmi2Component c, const fmi2Byte b[], size_t size, fmi2FMUstate *s), (c, b, size, s),
           (void)w)

#include "fmu_states.c" /* the FMU-state calls' rules, shared with the FMI 3.0 shim */
static const StateNames STATES2 = {"fmi2FreeFMUstate", "fmi2SerializeFMUstate",
                                   "fmi2SerializedFMUstateSize", "fmi2DeSerializeFMUstate",
                                   "FMUstate"};

EXPORT fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *s)
{
    Instance *w = instance_of(c, "fmi2FreeFMUstate");
    return w ? (fmi2Status)states_free(w, c, s, (StateGetFn)real_fmi2FreeFMUstate, &STATES2)
             : fmi2Error;
}

EXPORT fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *s)
{
    Instance *w = instance_of(c, "fmi2GetFMUstate");
    return w ? (fmi2Status)states_get(w, c, s, (StateGetFn)real_fmi2GetFMUstate,
                                      (StateGetFn)real_fmi2FreeFMUstate, "fmi2GetFMUstate",
                                      &STATES2)
             : fmi2Error;
}

EXPORT fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte b[], size_t size,
                                          fmi2FMUstate *s)
{
    Instance *w = instance_of(c, "fmi2DeSerializeFMUstate");
    return w ? (fmi2Status)states_deserialize(w, c, (const unsigned char *)b, size, s,
                                              (StateDeserializeFn)real_fmi2DeSerializeFMUstate,
                                              (StateGetFn)real_fmi2FreeFMUstate, &STATES2)
             : fmi2Error;
}

EXPORT fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t size)
{
    Instance *w = instance_of(c, "fmi2SerializeFMUstate");
    return w ? (fmi2Status)states_serialize(w, c, s, (unsigned char *)b, size,
                                            (StateSizeFn)fmi2SerializedFMUstateSize,
                                            (StateSerializeFn)real_fmi2SerializeFMUstate, &STATES2)
             : fmi2Error;
}
FORWARD(fmi2GetDirectionalDerivative, (fmi2Component c, const fmi2ValueReference u[], size_t nu,
                                       const fmi2ValueReference z[], size_t nz,
                                       const fmi2Real dv[], fmi2Real dz[]),
        (c, u, nu, z, nz, dv, dz))
FORWARD(fmi2SetRealInputDerivatives, (fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                      const fmi2Integer order[], const fmi2Real v[]),
        (c, vr, n, order, v))
FORWARD(fmi2GetRealOutputDerivatives, (fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                       const fmi2Integer order[], fmi2Real v[]),
        (c, vr, n, order, v))
FORWARD_TO(EXPORT, fmi2DoStep, "fmi2DoStep",
           (fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean noSetPrior),
           (c, t, h, noSetPrior), if (fast_do_step(&w->fast, t, h)) return fmi2OK)
FORWARD(fmi2CancelStep, (fmi2Component c), (c))
FORWARD(fmi2GetStatus, (fmi2Component c, const fmi2StatusKind k, fmi2Status *v), (c, k, v))
FORWARD(fmi2GetRealStatus, (fmi2Component c, const fmi2StatusKind k, fmi2Real *v), (c, k, v))
FORWARD(fmi2GetIntegerStatus, (fmi2Component c, const fmi2StatusKind k, fmi2Integer *v), (c, k, v))
FORWARD(fmi2GetBooleanStatus, (fmi2Component c, const fmi2StatusKind k, fmi2Boolean *v), (c, k, v))
FORWARD(fmi2GetStringStatus, (fmi2Component c, const fmi2StatusKind k, fmi2String *v), (c, k, v))
