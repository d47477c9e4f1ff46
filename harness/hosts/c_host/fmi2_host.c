/*
 * fmi2_host.c -- a small FMI 2.0 Co-Simulation importer written in plain C.
 *
 * It loads the shared library of an already extracted FMU with dlopen(),
 * runs a fixed-step co-simulation and prints the requested real variables
 * as CSV on stdout.  Its purpose is to show that an FMU (here: one built
 * with pythonfmu) runs in an ordinary C host such as fmusim or OMSimulator,
 * not only inside a Python process.
 *
 *   fmi2_host --dir UNZIPDIR --id MODELIDENTIFIER --guid GUID
 *             --stop T --step H [--start T0] [--tol X]
 *             [--set VR=VALUE ...] [--get VR,VR,...]
 *             [--reset] [--state] [--debug-logging] [--no-finalize]
 *
 * Output (stdout): one or more sections, each introduced by a comment line
 *
 *   # run: NAME
 *   time,vr1,vr2,...
 *   0,1.0,0.0
 *   ...
 *
 * NAME is "main" for the normal run.  With --reset the instance is reset
 * with fmi2Reset after the first run and the whole run is repeated
 * ("reset").  With --state the FMU state is saved with fmi2GetFMUstate
 * half way (and serialized + deserialized), the run is finished, then the
 * saved state is restored with fmi2SetFMUstate and the second half is run
 * again ("restored"), and the same with the deserialized state
 * ("deserialized").  The tails start with the row of the half-way point.
 *
 * --debug-logging sets loggingOn in fmi2Instantiate (pythonfmu forwards no
 * messages at all without it, not even errors).  --no-finalize skips the
 * call of pythonfmu's finalizePythonInterpreter() at the end, i.e. behaves
 * like a generic FMI host (see the end of main()).
 *
 * Messages from the FMU's logger callback go to stderr with their status.
 * Any call returning fmi2Error or fmi2Fatal ends the program with exit
 * status 1 and a message on stderr.
 *
 * Build:  gcc -std=c99 -O2 -Wall -o fmi2_host fmi2_host.c -ldl -lm
 *
 * Note for pythonfmu FMUs: pythonfmu's own binary does not link libpython.
 * This project's FMUs start the Python they were built with themselves (their
 * status shim; docs/fmu.md, "Hosts"), so the host needs no variable at all
 * (env -i PATH=/usr/bin:/bin).  A plain pythonfmu FMU needs libpython
 * preloaded and the embedded interpreter pointed at an environment that has
 * its dependencies: harness/hosts/chost.py (c_host_environment).
 */
#define _GNU_SOURCE /* realpath */
#include <dlfcn.h>
#include <time.h>
#include <limits.h>
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

/* ------------------------------------------------------------------------ */
/* FMI 2.0 types (as in fmi2TypesPlatform.h / fmi2FunctionTypes.h of the    */
/* FMI 2.0 standard, only what this host needs)                             */
/* ------------------------------------------------------------------------ */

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

typedef enum {
    fmi2OK,
    fmi2Warning,
    fmi2Discard,
    fmi2Error,
    fmi2Fatal,
    fmi2Pending
} fmi2Status;

typedef enum { fmi2ModelExchange, fmi2CoSimulation } fmi2Type;

typedef void (*fmi2CallbackLogger)(fmi2ComponentEnvironment componentEnvironment,
                                   fmi2String instanceName, fmi2Status status,
                                   fmi2String category, fmi2String message, ...);
typedef void *(*fmi2CallbackAllocateMemory)(size_t nobj, size_t size);
typedef void (*fmi2CallbackFreeMemory)(void *obj);
typedef void (*fmi2StepFinished)(fmi2ComponentEnvironment componentEnvironment,
                                 fmi2Status status);

typedef struct {
    const fmi2CallbackLogger logger;
    const fmi2CallbackAllocateMemory allocateMemory;
    const fmi2CallbackFreeMemory freeMemory;
    const fmi2StepFinished stepFinished;
    const fmi2ComponentEnvironment componentEnvironment;
} fmi2CallbackFunctions;

typedef fmi2Component fmi2InstantiateTYPE(fmi2String instanceName, fmi2Type fmuType,
                                          fmi2String fmuGUID, fmi2String fmuResourceLocation,
                                          const fmi2CallbackFunctions *functions,
                                          fmi2Boolean visible, fmi2Boolean loggingOn);
typedef void fmi2FreeInstanceTYPE(fmi2Component c);
typedef fmi2Status fmi2SetDebugLoggingTYPE(fmi2Component c, fmi2Boolean loggingOn,
                                           size_t nCategories, const fmi2String categories[]);
typedef fmi2Status fmi2SetupExperimentTYPE(fmi2Component c, fmi2Boolean toleranceDefined,
                                           fmi2Real tolerance, fmi2Real startTime,
                                           fmi2Boolean stopTimeDefined, fmi2Real stopTime);
typedef fmi2Status fmi2EnterInitializationModeTYPE(fmi2Component c);
typedef fmi2Status fmi2ExitInitializationModeTYPE(fmi2Component c);
typedef fmi2Status fmi2TerminateTYPE(fmi2Component c);
typedef fmi2Status fmi2ResetTYPE(fmi2Component c);
typedef fmi2Status fmi2GetRealTYPE(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                   fmi2Real value[]);
typedef fmi2Status fmi2SetRealTYPE(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                   const fmi2Real value[]);
typedef fmi2Status fmi2DoStepTYPE(fmi2Component c, fmi2Real currentCommunicationPoint,
                                  fmi2Real communicationStepSize,
                                  fmi2Boolean noSetFMUStatePriorToCurrentPoint);
typedef fmi2Status fmi2GetFMUstateTYPE(fmi2Component c, fmi2FMUstate *FMUstate);
typedef fmi2Status fmi2SetFMUstateTYPE(fmi2Component c, fmi2FMUstate FMUstate);
typedef fmi2Status fmi2FreeFMUstateTYPE(fmi2Component c, fmi2FMUstate *FMUstate);
typedef fmi2Status fmi2SerializedFMUstateSizeTYPE(fmi2Component c, fmi2FMUstate FMUstate,
                                                  size_t *size);
typedef fmi2Status fmi2SerializeFMUstateTYPE(fmi2Component c, fmi2FMUstate FMUstate,
                                             fmi2Byte serializedState[], size_t size);
typedef fmi2Status fmi2DeSerializeFMUstateTYPE(fmi2Component c,
                                               const fmi2Byte serializedState[], size_t size,
                                               fmi2FMUstate *FMUstate);

/* ------------------------------------------------------------------------ */
/* Helpers                                                                  */
/* ------------------------------------------------------------------------ */

static const char *status_name(fmi2Status s)
{
    switch (s) {
    case fmi2OK: return "OK";
    case fmi2Warning: return "Warning";
    case fmi2Discard: return "Discard";
    case fmi2Error: return "Error";
    case fmi2Fatal: return "Fatal";
    case fmi2Pending: return "Pending";
    default: return "?";
    }
}

static void die(const char *fmt, ...)
{
    va_list ap;
    va_start(ap, fmt);
    fputs("fmi2_host: error: ", stderr);
    vfprintf(stderr, fmt, ap);
    fputc('\n', stderr);
    va_end(ap);
    exit(1);
}

/* Logger callback: the FMI 2.0 standard defines `message` as a printf
 * format string followed by its arguments. */
static void logger(fmi2ComponentEnvironment env, fmi2String instanceName, fmi2Status status,
                   fmi2String category, fmi2String message, ...)
{
    va_list ap;
    (void)env;
    fprintf(stderr, "[%s] %s (%s): ", status_name(status), instanceName ? instanceName : "?",
            category ? category : "");
    va_start(ap, message);
    vfprintf(stderr, message ? message : "", ap);
    va_end(ap);
    fputc('\n', stderr);
}

/* Abort on fmi2Error/fmi2Fatal, report fmi2Warning/fmi2Discard/fmi2Pending. */
static fmi2Status check(fmi2Status s, const char *call)
{
    if (s == fmi2Error || s == fmi2Fatal)
        die("%s returned fmi2%s", call, status_name(s));
    if (s != fmi2OK)
        fprintf(stderr, "fmi2_host: %s returned fmi2%s\n", call, status_name(s));
    return s;
}
#define CALL(expr, name) check((expr), (name))

static void *load_symbol(void *lib, const char *name, int required)
{
    void *p = dlsym(lib, name);
    if (!p && required)
        die("symbol %s not found in FMU library: %s", name, dlerror());
    return p;
}

/* file:// URI of an absolute path; bytes other than unreserved characters
 * and '/' are percent-encoded (RFC 3986). */
static char *path_to_uri(const char *path)
{
    const char *hex = "0123456789ABCDEF";
    size_t n = strlen(path);
    char *uri = malloc(8 + 3 * n + 1);
    char *o;
    if (!uri)
        die("out of memory");
    o = uri + sprintf(uri, "file://");
    for (const unsigned char *p = (const unsigned char *)path; *p; p++) {
        if ((*p >= 'a' && *p <= 'z') || (*p >= 'A' && *p <= 'Z') || (*p >= '0' && *p <= '9') ||
            strchr("/-._~", *p)) {
            *o++ = (char)*p;
        } else {
            *o++ = '%';
            *o++ = hex[*p >> 4];
            *o++ = hex[*p & 15];
        }
    }
    *o = '\0';
    return uri;
}

/* Same test as Python's math.isclose(a, b) with its default rel_tol=1e-9;
 * used so that the communication points are exactly those of fmpy. */
static int isclose(double a, double b)
{
    return fabs(a - b) <= 1e-9 * fmax(fabs(a), fabs(b));
}

/* ------------------------------------------------------------------------ */
/* Command line                                                             */
/* ------------------------------------------------------------------------ */

#define MAX_VARS 256

typedef struct {
    const char *dir, *id, *guid;
    double start, stop, step, tol;
    int has_tol, reset, state, debug_logging, no_finalize;
    size_t n_set, n_get;
    fmi2ValueReference set_vr[MAX_VARS], get_vr[MAX_VARS];
    fmi2Real set_val[MAX_VARS];
} Options;

static void usage(void)
{
    fputs("usage: fmi2_host --dir UNZIPDIR --id MODELIDENTIFIER --guid GUID --stop T --step H\n"
          "                 [--start T0] [--tol X] [--set VR=VALUE ...] [--get VR,VR,...]\n"
          "                 [--reset] [--state] [--debug-logging] [--no-finalize]\n",
          stderr);
    exit(2);
}

static double parse_double(const char *s, const char *what)
{
    char *end;
    double v = strtod(s, &end);
    if (end == s || *end != '\0')
        die("invalid number for %s: '%s'", what, s);
    return v;
}

static fmi2ValueReference parse_vr(const char *s, char **end)
{
    unsigned long v = strtoul(s, end, 10);
    if (*end == s || v > 0xFFFFFFFFUL)
        die("invalid value reference in '%s'", s);
    return (fmi2ValueReference)v;
}

static void parse_args(int argc, char **argv, Options *o)
{
    int have_stop = 0, have_step = 0;
    memset(o, 0, sizeof *o);
    for (int i = 1; i < argc; i++) {
        const char *a = argv[i];
#define NEXT() (i + 1 < argc ? argv[++i] : (usage(), (char *)NULL))
        if (!strcmp(a, "--dir")) o->dir = NEXT();
        else if (!strcmp(a, "--id")) o->id = NEXT();
        else if (!strcmp(a, "--guid")) o->guid = NEXT();
        else if (!strcmp(a, "--start")) o->start = parse_double(NEXT(), "--start");
        else if (!strcmp(a, "--stop")) { o->stop = parse_double(NEXT(), "--stop"); have_stop = 1; }
        else if (!strcmp(a, "--step")) { o->step = parse_double(NEXT(), "--step"); have_step = 1; }
        else if (!strcmp(a, "--tol")) { o->tol = parse_double(NEXT(), "--tol"); o->has_tol = 1; }
        else if (!strcmp(a, "--reset")) o->reset = 1;
        else if (!strcmp(a, "--state")) o->state = 1;
        else if (!strcmp(a, "--debug-logging")) o->debug_logging = 1;
        else if (!strcmp(a, "--no-finalize")) o->no_finalize = 1;
        else if (!strcmp(a, "--set")) {
            const char *s = NEXT();
            char *end;
            if (o->n_set == MAX_VARS) die("too many --set");
            o->set_vr[o->n_set] = parse_vr(s, &end);
            if (*end != '=') die("--set expects VR=VALUE, got '%s'", s);
            o->set_val[o->n_set] = parse_double(end + 1, "--set");
            o->n_set++;
        } else if (!strcmp(a, "--get")) {
            char *s = NEXT();
            while (*s) {
                char *end;
                if (o->n_get == MAX_VARS) die("too many --get");
                o->get_vr[o->n_get++] = parse_vr(s, &end);
                if (*end == ',') end++;
                else if (*end != '\0') die("--get expects VR,VR,..., got '%s'", s);
                s = end;
            }
        } else usage();
#undef NEXT
    }
    if (!o->dir || !o->id || !o->guid || !have_stop || !have_step)
        usage();
    if (!(o->step > 0) || !(o->stop > o->start))
        die("need --step > 0 and --stop > --start");
}

/* ------------------------------------------------------------------------ */
/* The FMU                                                                  */
/* ------------------------------------------------------------------------ */

typedef struct {
    void *lib;
    fmi2InstantiateTYPE *Instantiate;
    fmi2FreeInstanceTYPE *FreeInstance;
    fmi2SetDebugLoggingTYPE *SetDebugLogging;
    fmi2SetupExperimentTYPE *SetupExperiment;
    fmi2EnterInitializationModeTYPE *EnterInitializationMode;
    fmi2ExitInitializationModeTYPE *ExitInitializationMode;
    fmi2TerminateTYPE *Terminate;
    fmi2ResetTYPE *Reset;
    fmi2GetRealTYPE *GetReal;
    fmi2SetRealTYPE *SetReal;
    fmi2DoStepTYPE *DoStep;
    /* optional: state handling */
    fmi2GetFMUstateTYPE *GetFMUstate;
    fmi2SetFMUstateTYPE *SetFMUstate;
    fmi2FreeFMUstateTYPE *FreeFMUstate;
    fmi2SerializedFMUstateSizeTYPE *SerializedFMUstateSize;
    fmi2SerializeFMUstateTYPE *SerializeFMUstate;
    fmi2DeSerializeFMUstateTYPE *DeSerializeFMUstate;
} Fmu;

static void load_fmu(Fmu *f, const char *dir, const char *id)
{
    char path[PATH_MAX];
    if (snprintf(path, sizeof path, "%s/binaries/linux64/%s.so", dir, id) >= (int)sizeof path)
        die("path too long");
    f->lib = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!f->lib)
        die("dlopen(%s) failed: %s", path, dlerror());
#define REQ(name) *(void **)&f->name = load_symbol(f->lib, "fmi2" #name, 1)
#define OPT(name) *(void **)&f->name = load_symbol(f->lib, "fmi2" #name, 0)
    REQ(Instantiate); REQ(FreeInstance); REQ(SetupExperiment);
    REQ(EnterInitializationMode); REQ(ExitInitializationMode); REQ(Terminate);
    REQ(GetReal); REQ(SetReal); REQ(DoStep);
    OPT(SetDebugLogging); OPT(Reset);
    OPT(GetFMUstate); OPT(SetFMUstate); OPT(FreeFMUstate);
    OPT(SerializedFMUstateSize); OPT(SerializeFMUstate); OPT(DeSerializeFMUstate);
#undef REQ
#undef OPT
}

static void print_header(const char *run, const Options *o)
{
    printf("# run: %s\ntime", run);
    for (size_t i = 0; i < o->n_get; i++)
        printf(",%u", o->get_vr[i]);
    putchar('\n');
}

static void print_row(fmi2Component c, const Fmu *f, const Options *o, double time)
{
    fmi2Real values[MAX_VARS];
    if (o->n_get)
        CALL(f->GetReal(c, o->get_vr, o->n_get, values), "fmi2GetReal");
    printf("%.17g", time);
    for (size_t i = 0; i < o->n_get; i++)
        printf(",%.17g", values[i]);
    putchar('\n');
}

/* fmi2SetupExperiment, start values, initialization mode; prints the row at
 * the start time. */
static void initialize(fmi2Component c, const Fmu *f, const Options *o)
{
    CALL(f->SetupExperiment(c, o->has_tol ? fmi2True : fmi2False, o->has_tol ? o->tol : 0.0,
                            o->start, fmi2True, o->stop),
         "fmi2SetupExperiment");
    if (o->n_set)
        CALL(f->SetReal(c, o->set_vr, o->n_set, o->set_val), "fmi2SetReal");
    CALL(f->EnterInitializationMode(c), "fmi2EnterInitializationMode");
    CALL(f->ExitInitializationMode(c), "fmi2ExitInitializationMode");
    print_row(c, f, o, o->start);
}

/* Fixed-step loop from step index n0 (time start + n0*step) to the stop
 * time.  Communication points are start + n*step, the last step is cut at
 * the stop time (the same points as fmpy.simulate_fmu).  If save_at >= 0,
 * save_fn(c, time) is called after the step that ends at index save_at. */
typedef void SaveFn(fmi2Component c, const Fmu *f, double time);

/* Seconds since the host started fmi2Instantiate (printed to stderr: "# timing: ..."), and
 * the time the first step ended (the cost of the steps after it: the main run's). */
static double started_at = -1, first_step_done = -1;

static double seconds(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

static void step_loop(fmi2Component c, const Fmu *f, const Options *o, long n0, double time,
                      long save_at, SaveFn *save_fn)
{
    long n = n0;
    while (!(time > o->stop || isclose(time, o->stop))) {
        double next = o->start + (double)(n + 1) * o->step;
        if (next > o->stop && !isclose(next, o->stop))
            next = o->stop;
        fmi2Status s = CALL(f->DoStep(c, time, next - time, fmi2False), "fmi2DoStep");
        if (s == fmi2Discard || s == fmi2Pending)
            die("fmi2DoStep at t=%g did not complete (fmi2%s)", time, status_name(s));
        if (started_at >= 0) {
            first_step_done = seconds();
            fprintf(stderr, "# timing: first fmi2DoStep done %.3f s after fmi2Instantiate began\n",
                    first_step_done - started_at);
            started_at = -1;
        }
        time = next;
        n++;
        print_row(c, f, o, time);
        if (n == save_at && save_fn)
            save_fn(c, f, time);
    }
}

/* ---- state save/restore (--state) ---- */

static fmi2FMUstate saved_state = NULL;        /* from fmi2GetFMUstate */
static fmi2FMUstate deserialized_state = NULL; /* from fmi2DeSerializeFMUstate */
static double saved_time;

static void save_state(fmi2Component c, const Fmu *f, double time)
{
    size_t size = 0;
    fmi2Byte *bytes;
    saved_time = time;
    CALL(f->GetFMUstate(c, &saved_state), "fmi2GetFMUstate");
    if (!saved_state)
        die("fmi2GetFMUstate returned a NULL state");
    if (f->SerializedFMUstateSize && f->SerializeFMUstate && f->DeSerializeFMUstate) {
        CALL(f->SerializedFMUstateSize(c, saved_state, &size), "fmi2SerializedFMUstateSize");
        bytes = malloc(size ? size : 1);
        if (!bytes)
            die("out of memory");
        CALL(f->SerializeFMUstate(c, saved_state, bytes, size), "fmi2SerializeFMUstate");
        CALL(f->DeSerializeFMUstate(c, bytes, size, &deserialized_state),
             "fmi2DeSerializeFMUstate");
        fprintf(stderr, "fmi2_host: state saved at t=%.17g, serialized size %zu bytes\n", time,
                size);
        free(bytes);
    } else {
        fprintf(stderr, "fmi2_host: state saved at t=%.17g (no serialization functions)\n",
                time);
    }
}

static void free_state(fmi2Component c, const Fmu *f, fmi2FMUstate *state)
{
    if (!*state)
        return;
    if (f->FreeFMUstate) {
        CALL(f->FreeFMUstate(c, state), "fmi2FreeFMUstate");
        /* The standard says fmi2FreeFMUstate sets *FMUstate to NULL. */
        if (*state)
            fprintf(stderr, "fmi2_host: note: fmi2FreeFMUstate did not set *FMUstate to NULL\n");
    }
    *state = NULL;
}

/* ------------------------------------------------------------------------ */

int main(int argc, char **argv)
{
    Options o;
    Fmu f;
    char resources[PATH_MAX], absdir[PATH_MAX];
    char *uri;
    long n_half;

    parse_args(argc, argv, &o);
    if (!realpath(o.dir, absdir))
        die("cannot resolve --dir '%s'", o.dir);
    load_fmu(&f, absdir, o.id);
    if (o.reset && !f.Reset)
        die("--reset: the FMU has no fmi2Reset");
    if (o.state && !(f.GetFMUstate && f.SetFMUstate))
        die("--state: the FMU has no fmi2GetFMUstate/fmi2SetFMUstate");

    if (snprintf(resources, sizeof resources, "%s/resources", absdir) >= (int)sizeof resources)
        die("path too long");
    uri = path_to_uri(resources);

    /* must stay valid for the lifetime of the instance (the FMU keeps the pointer) */
    static const fmi2CallbackFunctions callbacks = {logger, calloc, free, NULL, NULL};
    started_at = seconds();
    fmi2Component c = f.Instantiate("instance", fmi2CoSimulation, o.guid, uri, &callbacks,
                                    fmi2False, o.debug_logging ? fmi2True : fmi2False);
    if (!c)
        die("fmi2Instantiate failed (resource location %s)", uri);
    fprintf(stderr, "# timing: fmi2Instantiate took %.3f s\n", seconds() - started_at);
    if (o.debug_logging && f.SetDebugLogging)
        CALL(f.SetDebugLogging(c, fmi2True, 0, NULL), "fmi2SetDebugLogging");

    /* number of steps to the half-way point where --state saves the state */
    n_half = (long)floor((o.stop - o.start) / o.step / 2.0);
    if (n_half < 1)
        n_half = 1;

    /* the normal run */
    print_header("main", &o);
    initialize(c, &f, &o);
    step_loop(c, &f, &o, 0, o.start, o.state ? n_half : -1, save_state);
    fprintf(stderr, "# timing: main run after its first step %.6f s\n", seconds() - first_step_done);

    if (o.state) {
        if (!saved_state)
            die("--state: the run was too short to save a state");
        /* restore the state from fmi2GetFMUstate and finish again */
        CALL(f.SetFMUstate(c, saved_state), "fmi2SetFMUstate");
        print_header("restored", &o);
        print_row(c, &f, &o, saved_time);
        step_loop(c, &f, &o, n_half, saved_time, -1, NULL);
        /* the same with the serialized/deserialized copy */
        if (deserialized_state) {
            CALL(f.SetFMUstate(c, deserialized_state), "fmi2SetFMUstate");
            print_header("deserialized", &o);
            print_row(c, &f, &o, saved_time);
            step_loop(c, &f, &o, n_half, saved_time, -1, NULL);
        }
        free_state(c, &f, &saved_state);
        free_state(c, &f, &deserialized_state);
    }

    CALL(f.Terminate(c), "fmi2Terminate");

    if (o.reset) {
        /* back to the state after fmi2Instantiate; run everything again */
        CALL(f.Reset(c), "fmi2Reset");
        print_header("reset", &o);
        initialize(c, &f, &o);
        step_loop(c, &f, &o, 0, o.start, -1, NULL);
        CALL(f.Terminate(c), "fmi2Terminate");
    }

    fflush(stdout);
    f.FreeInstance(c);
    free(uri);
    if (!o.no_finalize) {
        /* pythonfmu only: finalize the embedded interpreter now, while all
         * libraries are still loaded.  Otherwise pythonfmu does it from a
         * static destructor during exit(), after the destructors of the
         * libraries Python loaded later; with numba (llvmlite's LLVM) the
         * process then often aborts ("free(): corrupted unsorted chunks",
         * exit status 134) after a successful simulation.  Generic hosts
         * don't know this symbol (and dlclose() does not unload the
         * library).  Not part of FMI; other FMUs lack the symbol. */
        void (*finalize)(void) = NULL;
        *(void **)&finalize = dlsym(f.lib, "finalizePythonInterpreter");
        if (finalize)
            finalize();
    }
    /* No dlclose(): it would not unload pythonfmu's library anyway. */
    return 0;
}
