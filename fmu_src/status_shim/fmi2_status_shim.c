/* FMI 2.0 status shim: lets a pythonfmu FMU answer bad input with fmi2Error.
 *
 * pythonfmu 0.7 turns every Python exception into fmi2Fatal: its C++ layer reads no status
 * from setters or lifecycle calls, so a slave cannot return fmi2Error.  FMI 2.0 wants
 * fmi2Error for a refused value (the instance stays usable: fmi2Reset, fmi2SetFMUstate) and
 * reserves fmi2Fatal for an instance that is beyond repair.  This library is the FMU's
 * binary (binaries/linux64/<modelIdentifier>.so); it forwards every fmi2 function to
 * pythonfmu's library, renamed to <modelIdentifier>_pythonfmu.so beside it, and where the
 * Python slave has marked the exception it raises as a refused input (by setting
 * fmi2_status_shim_refused = 1 just before raising), it turns that call's fmi2Fatal -- and the
 * fmi2Fatal status of the messages logged during it -- into fmi2Error.  Any other
 * exception stays fmi2Fatal.
 *
 * It also makes pythonfmu's FMU-state functions behave as FMI 2.0 says:
 *   fmi2FreeFMUstate sets *FMUstate to NULL (pythonfmu leaves it, so a second free released
 *     the state twice);
 *   fmi2GetFMUstate with *FMUstate != NULL overwrites that state (pythonfmu dropped it and
 *     leaked it): the old one is freed and the new one returned in its place;
 *   fmi2SerializeFMUstate with a buffer of the wrong size: fmi2Error for one too small
 *     (pythonfmu copied a truncated state), and only the state's bytes are copied into one
 *     too large (pythonfmu read past the end of its own buffer).
 *
 * It also starts the Python the FMU runs in where the host process has none (a C or C++
 * host: fmusim, OMSimulator, ecos's command line, harness/c_host/fmi2_host.c):
 * pythonfmu's library does not link libpython, so on its own it does not even load there
 * ("undefined symbol: _Py_NoneStruct").  fmi2Instantiate first calls start_python()
 * (start_python.c, included below: the order of decisions is described there): the host's
 * own Python if one runs in the process, else the interpreter recorded at build time in
 * resources/python_env.json, or the one BISTABLE_ABSORBER_PYTHON names; only then is
 * pythonfmu's library loaded.  Where that Python cannot be started, fmi2Instantiate returns
 * NULL with a logged message naming what was tried and the variable.  fmi2GetVersion and
 * fmi2GetTypesPlatform are answered here, without loading anything.
 *
 * build_fmu.py compiles it on Linux (gcc -shared -fPIC -pthread fmi2_status_shim.c -ldl
 * -DREAL_LIBRARY='"<modelIdentifier>_pythonfmu.so"'); other platforms keep pythonfmu's own
 * library (with its fmi2Fatal, and a host that must provide Python).  One thread at a time
 * per instance, as pythonfmu itself (one interpreter lock).
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <limits.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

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

/* Set to 1 by the Python slave just before it raises for a refused input (ctypes). */
EXPORT int fmi2_status_shim_refused = 0;

#include "start_python.c" /* start_python(): the Python pythonfmu's library needs */

static void *real_library;
static pthread_mutex_t real_lock = PTHREAD_MUTEX_INITIALIZER;

/* Log through the host's logger (stderr where it gave none). */
static void report(const fmi2CallbackFunctions *cb, fmi2String name, fmi2Status status,
                   const char *category, const char *message)
{
    if (cb && cb->logger)
        cb->logger(cb->componentEnvironment, name ? name : "", status, category, "%s", message);
    else
        fprintf(stderr, "fmi2_status_shim: %s\n", message);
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
    if (status == fmi2Fatal && fmi2_status_shim_refused)
        status = fmi2Error;
    fmi2_status_shim_refused = 0;
    return status;
}

/* -- the logger: messages logged while a refused input is being reported say fmi2Error -- */
typedef struct Wrapped {
    fmi2CallbackFunctions callbacks; /* what pythonfmu gets: our logger, env = this struct */
    fmi2CallbackLogger logger;       /* the host's */
    fmi2ComponentEnvironment environment;
    fmi2Component component;
    struct Wrapped *next;
} Wrapped;

static Wrapped *wrapped;

static void shim_logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status,
                        fmi2String category, fmi2String message, ...)
{
    Wrapped *w = (Wrapped *)env;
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
    if (status == fmi2Fatal && fmi2_status_shim_refused) {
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

EXPORT fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid,
                                     fmi2String resources, const fmi2CallbackFunctions *cb,
                                     fmi2Boolean visible, fmi2Boolean logging)
{
    if (!cb)
        return NULL;
    if (start_python(resources) != 0) {
        report(cb, name, fmi2Error, "logStatusError", python_error);
        return NULL;
    }
    if (!load_real(cb, name))
        return NULL;
    if (logging && python_note[0])
        report(cb, name, fmi2OK, "logAll", python_note);
    Instantiate f = (Instantiate)real("fmi2Instantiate");
    if (!f)
        return NULL;
    Wrapped *w = calloc(1, sizeof *w);
    if (!w)
        return NULL;
    w->callbacks = *cb;
    w->logger = cb->logger;
    w->environment = cb->componentEnvironment;
    w->callbacks.logger = shim_logger;
    w->callbacks.componentEnvironment = w;
    fmi2_status_shim_refused = 0;
    w->component = f(name, type, guid, resources, &w->callbacks, visible, logging);
    fmi2_status_shim_refused = 0;
    if (!w->component) {
        free(w);
        return NULL;
    }
    w->next = wrapped;
    wrapped = w;
    return w->component;
}

EXPORT void fmi2FreeInstance(fmi2Component c)
{
    void (*f)(fmi2Component) = (void (*)(fmi2Component))real("fmi2FreeInstance");
    if (f)
        f(c);
    for (Wrapped **p = &wrapped; *p; p = &(*p)->next)
        if ((*p)->component == c) {
            Wrapped *w = *p;
            *p = w->next;
            free(w);
            break;
        }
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

/* Every other function: forward, then settle the status.  PARAMS is the parameter list,
 * ARGS the argument names. */
#define FORWARD_TO(STORAGE, NAME, SYMBOL, PARAMS, ARGS)                         \
    STORAGE fmi2Status NAME PARAMS                                               \
    {                                                                            \
        typedef fmi2Status(*Fn) PARAMS;                                          \
        Fn f = (Fn)real(SYMBOL);                                                 \
        if (!f)                                                                  \
            return fmi2Fatal;                                                    \
        fmi2_status_shim_refused = 0;                                            \
        return settle(f ARGS);                                                   \
    }
#define FORWARD(NAME, PARAMS, ARGS) FORWARD_TO(EXPORT, NAME, #NAME, PARAMS, ARGS)

FORWARD(fmi2SetDebugLogging, (fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cat[]),
        (c, on, n, cat))
FORWARD(fmi2SetupExperiment, (fmi2Component c, fmi2Boolean tolDefined, fmi2Real tol,
                              fmi2Real start, fmi2Boolean stopDefined, fmi2Real stop),
        (c, tolDefined, tol, start, stopDefined, stop))
FORWARD(fmi2EnterInitializationMode, (fmi2Component c), (c))
FORWARD(fmi2ExitInitializationMode, (fmi2Component c), (c))
FORWARD(fmi2Terminate, (fmi2Component c), (c))
FORWARD(fmi2Reset, (fmi2Component c), (c))
FORWARD(fmi2GetReal, (fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real v[]),
        (c, vr, n, v))
FORWARD(fmi2GetInteger, (fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Integer v[]),
        (c, vr, n, v))
FORWARD(fmi2GetBoolean, (fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Boolean v[]),
        (c, vr, n, v))
FORWARD(fmi2GetString, (fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2String v[]),
        (c, vr, n, v))
FORWARD(fmi2SetReal, (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real v[]),
        (c, vr, n, v))
FORWARD(fmi2SetInteger, (fmi2Component c, const fmi2ValueReference vr[], size_t n,
                         const fmi2Integer v[]),
        (c, vr, n, v))
FORWARD(fmi2SetBoolean, (fmi2Component c, const fmi2ValueReference vr[], size_t n,
                         const fmi2Boolean v[]),
        (c, vr, n, v))
FORWARD(fmi2SetString, (fmi2Component c, const fmi2ValueReference vr[], size_t n,
                        const fmi2String v[]),
        (c, vr, n, v))
FORWARD_TO(static, real_fmi2GetFMUstate, "fmi2GetFMUstate", (fmi2Component c, fmi2FMUstate *s), (c, s))
FORWARD(fmi2SetFMUstate, (fmi2Component c, fmi2FMUstate s), (c, s))
FORWARD_TO(static, real_fmi2FreeFMUstate, "fmi2FreeFMUstate", (fmi2Component c, fmi2FMUstate *s), (c, s))
FORWARD(fmi2SerializedFMUstateSize, (fmi2Component c, fmi2FMUstate s, size_t *size), (c, s, size))
FORWARD_TO(static, real_fmi2SerializeFMUstate, "fmi2SerializeFMUstate",
           (fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t size), (c, s, b, size))

EXPORT fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *s)
{
    if (!s || !*s)
        return fmi2OK; /* nothing to free */
    fmi2Status status = real_fmi2FreeFMUstate(c, s);
    if (status <= fmi2Warning)
        *s = NULL;
    return status;
}

EXPORT fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *s)
{
    if (!s)
        return fmi2Error;
    fmi2FMUstate previous = *s, fresh = NULL;
    fmi2Status status = real_fmi2GetFMUstate(c, &fresh);
    if (status > fmi2Warning)
        return status; /* *s untouched */
    if (previous)
        real_fmi2FreeFMUstate(c, &previous); /* "overwritten": the old state is released */
    *s = fresh;
    return status;
}

EXPORT fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t size)
{
    size_t needed = 0;
    fmi2Status status = fmi2SerializedFMUstateSize(c, s, &needed);
    if (status > fmi2Warning)
        return status;
    if (size < needed) {
        Wrapped *w = wrapped;
        while (w && w->component != c)
            w = w->next;
        if (w && w->logger)
            w->logger(w->environment, "", fmi2Error, "logStatusError",
                      "fmi2SerializeFMUstate: buffer of %zu bytes is too small: the state needs "
                      "%zu (fmi2SerializedFMUstateSize)", size, needed);
        return fmi2Error;
    }
    status = real_fmi2SerializeFMUstate(c, s, b, needed);
    if (size > needed)
        memset(b + needed, 0, size - needed);
    return status;
}
FORWARD(fmi2DeSerializeFMUstate, (fmi2Component c, const fmi2Byte b[], size_t size, fmi2FMUstate *s),
        (c, b, size, s))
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
FORWARD(fmi2DoStep, (fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean noSetPrior),
        (c, t, h, noSetPrior))
FORWARD(fmi2CancelStep, (fmi2Component c), (c))
FORWARD(fmi2GetStatus, (fmi2Component c, const fmi2StatusKind k, fmi2Status *v), (c, k, v))
FORWARD(fmi2GetRealStatus, (fmi2Component c, const fmi2StatusKind k, fmi2Real *v), (c, k, v))
FORWARD(fmi2GetIntegerStatus, (fmi2Component c, const fmi2StatusKind k, fmi2Integer *v), (c, k, v))
FORWARD(fmi2GetBooleanStatus, (fmi2Component c, const fmi2StatusKind k, fmi2Boolean *v), (c, k, v))
FORWARD(fmi2GetStringStatus, (fmi2Component c, const fmi2StatusKind k, fmi2String *v), (c, k, v))
