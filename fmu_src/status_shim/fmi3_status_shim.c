/* FMI 3.0 status shim: the FMI 3.0 FMU's binary, in front of pythonfmu3's library.
 *
 * What fmi2_status_shim.c does for pythonfmu 0.7, for pythonfmu3 0.3.4 (whose C++ layer is
 * the same design and has the same gaps, plus its own): this library is
 * binaries/x86_64-linux/<modelIdentifier>.so and forwards every fmi3 function to pythonfmu3's
 * library, renamed <modelIdentifier>_pythonfmu3.so beside it.
 *
 *  - Statuses: a refused value (the slave calls fmi3_status_shim_refuse() before raising) is
 *    fmi3Error, not pythonfmu3's fmi3Fatal, and its message is logged as fmi3Error; a call
 *    that logged a warning returns fmi3Warning.  The marks are per thread.
 *  - Messages: pythonfmu3 calls the logger without checking it (a host may pass NULL:
 *    segfault) and passes every message whatever loggingOn says; the shim's logger is always
 *    given, and drops only what is below fmi3Warning until the host asks for debug logging.
 *  - fmi3EnterInitializationMode: pythonfmu3 drops tolerance, startTime and stopTime; the
 *    shim keeps them for the slave (fmi3_status_shim_experiment, this thread's call).
 *  - Values: pythonfmu3 copies nValues values from what the slave returns, however many it
 *    returned (reading past the list); the slave checks nValues against its variables
 *    (fmi3_status_shim_values).  NULL arrays are refused here.
 *  - Functions pythonfmu3 does not implement throw a C++ exception out of a C function
 *    (std::terminate: the host aborts): fmi3GetFloat32 .. UInt32, Binary, Clock, the
 *    dependency queries, fmi3InstantiateScheduledExecution.  Those and the Model Exchange and
 *    event-mode functions of this Co-Simulation FMU without event mode are fmi3Error here.
 *  - fmi3InstantiateCoSimulation's arguments are checked (instanceName, instantiationToken,
 *    resourcePath: a path or a file URI, instantiate_args.c), the instances and FMU states it
 *    hands out recorded (instances.c), and fmi3FreeFMUState, fmi3GetFMUState on a live state,
 *    fmi3SerializeFMUState with a small or large buffer as in the FMI 2.0 shim; instantiation
 *    is serialised.
 *  - Python: started where the host has none, as for FMI 2.0 (start_python.c).
 *  - The fast path: fmi3DoStep, and fmi3GetFloat64 / fmi3SetFloat64 of scalar outputs and of
 *    the port's inputs, answered in C while the slave says the instance may step, as for FMI
 *    2.0 (fast_path.c; the slave's codes are by FMI 3.0 value reference, fmu3_base.py).
 *
 * build_fmu.py --fmi-version 3 compiles it on Linux (gcc -shared -fPIC -pthread
 * fmi3_status_shim.c -ldl -DREAL_LIBRARY='"<id>_pythonfmu3.so"').
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <errno.h>
#include <limits.h>
#include <math.h>
#include <pthread.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <strings.h>

#ifndef REAL_LIBRARY
#error "define REAL_LIBRARY, the file name of pythonfmu3's library"
#endif

#define EXPORT __attribute__((visibility("default")))

typedef void *fmi3Instance;
typedef void *fmi3InstanceEnvironment;
typedef void *fmi3FMUState;
typedef uint32_t fmi3ValueReference;
typedef double fmi3Float64;
typedef int32_t fmi3Int32;
typedef int64_t fmi3Int64;
typedef uint64_t fmi3UInt64;
typedef _Bool fmi3Boolean;
typedef char fmi3Char;
typedef const fmi3Char *fmi3String;
typedef uint8_t fmi3Byte;
typedef enum { fmi3OK, fmi3Warning, fmi3Discard, fmi3Error, fmi3Fatal } fmi3Status;
typedef void (*fmi3LogMessageCallback)(fmi3InstanceEnvironment, fmi3Status, fmi3String, fmi3String);
typedef void (*fmi3IntermediateUpdateCallback)(fmi3InstanceEnvironment, fmi3Float64, fmi3Boolean,
                                               fmi3Boolean, fmi3Boolean, fmi3Boolean,
                                               fmi3Boolean *, fmi3Float64 *);

/* the names the shared files (instantiate_args.c, instances.c) were written with */
typedef void *fmi2Component;
typedef void *fmi2FMUstate;
typedef const char *fmi2String;
typedef enum { fmi2ModelExchange, fmi2CoSimulation } fmi2Type;
typedef fmi3ValueReference fmi2ValueReference;
typedef fmi3Float64 fmi2Real;
#define SHIM_HOST_FIELDS                                                                      \
    int configuring; /* in Configuration Mode (fmi3EnterConfigurationMode .. its exit) */     \
    fmi3LogMessageCallback logger; /* the host's (may be NULL) */                            \
    fmi3InstanceEnvironment environment;                                                      \
    int logging_on; /* the log categories loggingOn enabled (fmi3Reset goes back to them) */  \
    FastPath fast; /* the slave's compiled communication step (fast_path.c) */

static __thread int refused, warned;
static __thread long long n_values = -1; /* the nValues of this thread's get/set call */
static __thread int experiment_set;
static __thread double experiment[5]; /* toleranceDefined, tolerance, start, stopDefined, stop */

EXPORT void fmi3_status_shim_refuse(void) { refused = 1; }

static __thread char invalid_state[512];

EXPORT void fmi3_status_shim_invalid_state(const char *why)
{
    static const char old[] = "fmi2DeSerializeFMUstate";
    if (why && !strncmp(why, old, sizeof old - 1)) /* the shared slave's name for the call */
        snprintf(invalid_state, sizeof invalid_state, "fmi3DeserializeFMUState%s",
                 why + sizeof old - 1);
    else
        snprintf(invalid_state, sizeof invalid_state, "%s", why ? why : "invalid state");
}

/* fmi3EnterInitializationMode's arguments, for the slave (1), or 0 outside that call. */
EXPORT int fmi3_status_shim_experiment(double out[5])
{
    if (!experiment_set)
        return 0;
    memcpy(out, experiment, sizeof experiment);
    return 1;
}

/* The nValues of the get/set call running in this thread (-1: none). */
EXPORT long long fmi3_status_shim_values(void) { return n_values; }

/* The slave's time after the fmi3DoStep it answers with fmi3Discard, this thread's call:
 * lastSuccessfulTime (pythonfmu3 has no field for it; the currentCommunicationPoint may lie a
 * rounding behind the FMU's time). */
static __thread int discard_time_set;
static __thread double discard_time;

EXPORT void fmi3_status_shim_discard_time(double t)
{
    discard_time = t;
    discard_time_set = 1;
}

#include "start_python.c"
#include "instantiate_lock.c" /* one lock for every instantiation in the process */
#include "instantiate_args.c" /* valid_utf8, resource_directory, has_slave_files */
#include "fast_path.c"        /* fmi3DoStep, scalar fmi3GetFloat64 / fmi3SetFloat64 in C */
#include "instances.c"
#define FAST_ARM_NAME fmi3_status_shim_fast_arm
#include "forwarding.c"       /* a call handed to the slave; the slave arming the fast path */

static void *real_library;
static pthread_mutex_t real_lock = PTHREAD_MUTEX_INITIALIZER;
static pthread_mutex_t instantiate_lock = PTHREAD_MUTEX_INITIALIZER;

static void report(fmi3LogMessageCallback log, void *env, fmi3Status status, const char *message)
{
    if (log)
        log(env, status, status >= fmi3Error ? "logStatusError" : "logAll", message);
    else
        fprintf(stderr, "fmi3_status_shim: %s\n", message);
}

static fmi3Status refuse(const Instance *w, const char *format, ...)
{
    char message[1024];
    va_list ap;
    va_start(ap, format);
    vsnprintf(message, sizeof message, format, ap);
    va_end(ap);
    report(w ? w->logger : NULL, w ? w->environment : NULL, fmi3Error, message);
    return fmi3Error;
}

static Instance *instance_of(fmi3Instance c, const char *function)
{
    Instance *w = find_instance(c);
    if (!w)
        refuse(NULL, "%s: instance %p is not a live instance of this FMU (NULL, freed with "
               "fmi3FreeInstance, or another FMU's): refused", function, c);
    return w;
}

static void *load_real(fmi3LogMessageCallback log, void *env)
{
    pthread_mutex_lock(&real_lock);
    if (!real_library) {
        Dl_info info;
        char path[PATH_MAX], message[PATH_MAX + 1024];
        own_directory(path, sizeof path);
        if (strlen(path) + strlen(REAL_LIBRARY) + 1 <= sizeof path) {
            strcat(path, REAL_LIBRARY);
            real_library = dlopen(path, RTLD_NOW | RTLD_LOCAL);
            if (!real_library) {
                snprintf(message, sizeof message, "fmi3_status_shim: cannot load %s: %s", path,
                         dlerror());
                report(log, env, fmi3Error, message);
            } else if (dladdr((void *)&load_real, &info) && info.dli_fname) {
                /* the slave's exit handlers point into this library: keep it mapped */
                dlopen(info.dli_fname, RTLD_NOW | RTLD_NOLOAD | RTLD_NODELETE);
            }
        }
    }
    pthread_mutex_unlock(&real_lock);
    return real_library;
}

static void *real(const char *name) { return real_library ? dlsym(real_library, name) : NULL; }

static fmi3Status settle(fmi3Status status)
{
    if (status == fmi3Fatal && refused)
        status = fmi3Error;
    if (status == fmi3OK && warned)
        status = fmi3Warning;
    refused = warned = 0;
    n_values = -1;
    return status;
}

/* The modelDescription's LogCategories (pythonfmu's, fmu3_base.Fmi3Face.log's categories):
 * an instance's host_logging is the set the host enabled, one bit each (FMI 3.0 2.3.1:
 * loggingOn = true enables all, false none; fmi3SetDebugLogging turns the listed ones, or
 * with nCategories = 0 all, on or off).  logMessage is called only for an enabled category
 * (logAll: every message), and always for fmi3Error and fmi3Fatal (this FMU's decision, as the
 * FMI 2.0 build's: a refusal always says why). */
static const char *const log_categories[] = {"logStatusWarning", "logStatusDiscard",
                                             "logStatusError", "logStatusFatal", "logAll"};
#define LOG_CATEGORY_NAMES "logStatusWarning, logStatusDiscard, logStatusError, logStatusFatal, logAll"
#define LOG_ALL_CATEGORIES 0x1f
#define LOG_ALL_BIT 0x10

static int log_category_bit(const char *name)
{
    for (size_t i = 0; name && i < sizeof log_categories / sizeof *log_categories; i++)
        if (!strcmp(name, log_categories[i]))
            return 1 << i;
    return 0;
}

static int log_enabled(const Instance *w, fmi3Status status, const char *category)
{
    if (status >= fmi3Error)
        return 1;
    int bit = log_category_bit(category);
    if (!bit) /* a category of no name: by its status */
        bit = status == fmi3Warning ? 1 : status == fmi3Discard ? 2 : LOG_ALL_BIT;
    return (w->host_logging & (bit | LOG_ALL_BIT)) != 0;
}

static void shim_logger(fmi3InstanceEnvironment env, fmi3Status status, fmi3String category,
                        fmi3String message)
{
    Instance *w = (Instance *)env;
    if (status == fmi3Warning)
        warned = 1;
    if (!w || !log_enabled(w, status == fmi3Fatal && refused ? fmi3Error : status, category))
        return;
    const char *shown = message ? message : "";
    if (status == fmi3Fatal && refused) {
        static const char fatal_prefix[] = "Fatal py exception encountered: ";
        status = fmi3Error;
        category = "logStatusError";
        if (!strncmp(shown, fatal_prefix, sizeof fatal_prefix - 1))
            shown += sizeof fatal_prefix - 1;
    }
    if (w->logger)
        w->logger(w->environment, status, category ? category : "", shown);
}

/* This FMU's instantiationToken (modelDescription.xml, two folders above this library). */
static const char *own_token(void)
{
    static char token[128];
    static int read_once;
    if (read_once)
        return token;
    read_once = 1;
    char path[PATH_MAX], head[8192];
    own_directory(path, sizeof path);
    strncat(path, "../../modelDescription.xml", sizeof path - strlen(path) - 1);
    FILE *f = fopen(path, "r");
    if (!f)
        return token;
    size_t n = fread(head, 1, sizeof head - 1, f);
    fclose(f);
    head[n] = '\0';
    const char *root = strstr(head, "<fmiModelDescription");
    const char *end = root ? strchr(root, '>') : NULL;
    const char *at = root ? strstr(root, " instantiationToken=\"") : NULL;
    if (at && end && at < end) {
        at += 21;
        const char *close = strchr(at, '"');
        if (close && (size_t)(close - at) < sizeof token)
            memcpy(token, at, (size_t)(close - at)), token[close - at] = '\0';
    }
    return token;
}

typedef fmi3Instance (*Instantiate)(fmi3String, fmi3String, fmi3String, fmi3Boolean, fmi3Boolean,
                                    fmi3Boolean, fmi3Boolean, const fmi3ValueReference[], size_t,
                                    fmi3InstanceEnvironment, fmi3LogMessageCallback,
                                    fmi3IntermediateUpdateCallback);

static fmi3Instance instantiate(fmi3String name, fmi3String token, fmi3String resources,
                                fmi3Boolean visible, fmi3Boolean logging, fmi3Boolean event_mode,
                                fmi3Boolean early_return, void *env, fmi3LogMessageCallback log)
{
    char directory[PATH_MAX], why[PATH_MAX + 3000], reason[PATH_MAX + 256];
    const char *own = own_token();
    if (!name || !name[0] || !valid_utf8(name)) {
        snprintf(why, sizeof why, "fmi3InstantiateCoSimulation: instanceName is %s: it must be "
                 "a non-empty UTF-8 string", !name ? "NULL" : !name[0] ? "empty" : "not UTF-8");
    } else if (!token || (own[0] && strcmp(token, own))) {
        snprintf(why, sizeof why, "fmi3InstantiateCoSimulation: instantiationToken %.200s is not "
                 "this FMU's: its modelDescription.xml has \"%s\"", token ? token : "NULL", own);
    } else if (event_mode) {
        snprintf(why, sizeof why, "fmi3InstantiateCoSimulation: eventModeUsed = true is refused: "
                 "this FMU has no event mode (hasEventMode = false)");
    } else if (!resources) {
        snprintf(why, sizeof why, "fmi3InstantiateCoSimulation: resourcePath is NULL: it must be "
                 "the path of the FMU's resources folder");
    } else if (resource_directory(resources, directory, sizeof directory, reason, sizeof reason)
               || has_slave_files(directory, reason, sizeof reason)) {
        snprintf(why, sizeof why, "fmi3InstantiateCoSimulation: resourcePath \"%.2000s\" is "
                 "refused: %s", resources, reason);
    } else if (start_python(directory) != 0) {
        snprintf(why, sizeof why, "%s", python_error);
    } else {
        why[0] = '\0';
    }
    if (why[0]) {
        report(log, env, fmi3Error, why);
        return NULL;
    }
    if (!load_real(log, env))
        return NULL;
    if (logging && python_note[0])
        report(log, env, fmi3OK, python_note);
    Instantiate f = (Instantiate)real("fmi3InstantiateCoSimulation");
    Instance *w = f ? calloc(1, sizeof *w) : NULL;
    char *location = malloc(strlen(directory) + 2);
    if (!w || !location) {
        free(w);
        free(location);
        report(log, env, fmi3Error, "fmi3InstantiateCoSimulation: out of memory");
        return NULL;
    }
    sprintf(location, "%s/", directory); /* FMI 3.0's form: a path with a trailing separator */
    w->logger = log;
    w->environment = env;
    w->host_logging = logging ? LOG_ALL_CATEGORIES : 0; /* the categories enabled */
    w->logging_on = w->host_logging;
    snprintf(w->name, sizeof w->name, "%s", name);
    refused = 0;
    pthread_mutex_t *everyone = process_instantiate_lock(); /* every extraction's */
    lock_instantiation(everyone);
    w->component = f(name, token, location, visible, 1, 0, early_return, NULL, 0, w, shim_logger,
                     NULL);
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

EXPORT fmi3Instance fmi3InstantiateCoSimulation(
    fmi3String name, fmi3String token, fmi3String resources, fmi3Boolean visible,
    fmi3Boolean logging, fmi3Boolean event_mode, fmi3Boolean early_return,
    const fmi3ValueReference required[], size_t n_required, fmi3InstanceEnvironment env,
    fmi3LogMessageCallback log, fmi3IntermediateUpdateCallback update)
{
    (void)required, (void)n_required, (void)update; /* no intermediate update: never called */
    pthread_mutex_lock(&instantiate_lock);
    fmi3Instance c = instantiate(name, token, resources, visible, logging, event_mode,
                                 early_return, env, log);
    pthread_mutex_unlock(&instantiate_lock);
    return c;
}

EXPORT fmi3Instance fmi3InstantiateModelExchange(fmi3String name, fmi3String token,
                                                 fmi3String resources, fmi3Boolean visible,
                                                 fmi3Boolean logging, fmi3InstanceEnvironment env,
                                                 fmi3LogMessageCallback log)
{
    (void)name, (void)token, (void)resources, (void)visible, (void)logging;
    report(log, env, fmi3Error, "fmi3InstantiateModelExchange: this FMU is for Co-Simulation only");
    return NULL;
}

EXPORT fmi3Instance fmi3InstantiateScheduledExecution(
    fmi3String name, fmi3String token, fmi3String resources, fmi3Boolean visible,
    fmi3Boolean logging, fmi3InstanceEnvironment env, fmi3LogMessageCallback log, void *clock,
    void *lock, void *unlock)
{
    (void)name, (void)token, (void)resources, (void)visible, (void)logging, (void)clock;
    (void)lock, (void)unlock;
    report(log, env, fmi3Error, "fmi3InstantiateScheduledExecution: this FMU is for "
           "Co-Simulation only");
    return NULL;
}

typedef fmi3Status (*FreeState)(fmi3Instance, fmi3FMUState *);

EXPORT void fmi3FreeInstance(fmi3Instance c)
{
    Instance *w = c ? instance_of(c, "fmi3FreeInstance") : NULL;
    if (!w)
        return; /* FMI 3.0: NULL is ignored */
    FreeState free_state = (FreeState)real("fmi3FreeFMUState");
    for (fmi3FMUState s; (s = take_state_of(w)) != NULL;)
        if (free_state)
            free_state(c, &s);
    remove_instance(w);
    void (*f)(fmi3Instance) = (void (*)(fmi3Instance))real("fmi3FreeInstance");
    if (f)
        f(c);
    free(w);
}

EXPORT const char *fmi3GetVersion(void) { return "3.0"; }

EXPORT void finalizePythonInterpreter(void)
{
    void (*f)(void) = (void (*)(void))real("finalizePythonInterpreter");
    if (f)
        f();
}

#include "fmi3_shim_calls.c" /* the forwarded calls, the FMU states, the unsupported ones */
