/*
 * fmi3_host.c -- a small FMI 3.0 Co-Simulation importer in plain C (the FMI 3.0 sibling of
 * fmi2_host.c): no Python, no FMI library, only dlopen() and the standard's C API.
 *
 *   fmi3_host --dir UNZIPDIR --id MODELIDENTIFIER --token INSTANTIATIONTOKEN
 *             --stop T --step H [--start T0] [--tol X]
 *             [--set VR=VALUE ...] [--get VR[:COUNT],...] [--reset] [--state]
 *
 * It runs a fixed-step co-simulation and prints the Float64 variables of --get (COUNT values
 * each: an array's elements; default 1) as CSV on stdout, every value with 17 significant
 * digits, in sections introduced by "# run: NAME": "main"; with --reset the run again after
 * fmi3Reset ("reset"); with --state the second half again from a state saved half way with
 * fmi3GetFMUState ("restored") and from its serialized bytes ("deserialized"), each tail
 * starting with the row of the half-way point.  The FMU's messages go to stderr.  A call
 * returning fmi3Error or worse ends the program with exit status 1.
 *
 * Build:  gcc -std=c99 -O2 -Wall -o fmi3_host fmi3_host.c -ldl
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <time.h>
#include <stdbool.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

typedef void *fmi3Instance;
typedef void *fmi3FMUState;
typedef uint32_t fmi3ValueReference;
typedef enum { fmi3OK, fmi3Warning, fmi3Discard, fmi3Error, fmi3Fatal } fmi3Status;
typedef void (*LogMessage)(void *, fmi3Status, const char *, const char *);
typedef fmi3Instance (*InstantiateCoSimulation)(const char *, const char *, const char *, bool,
                                                bool, bool, bool, const fmi3ValueReference[],
                                                size_t, void *, LogMessage, void *);

static void *lib;
static fmi3Instance instance;
#define MAX_VARS 64

static void *fn(const char *name)
{
    void *f = dlsym(lib, name);
    if (!f) {
        fprintf(stderr, "fmi3_host: %s is not exported: %s\n", name, dlerror());
        exit(1);
    }
    return f;
}

static void check(fmi3Status status, const char *call)
{
    if (status > fmi3Discard) {
        fprintf(stderr, "fmi3_host: %s returned status %d\n", call, (int)status);
        exit(1);
    }
}

static void log_message(void *env, fmi3Status status, const char *category, const char *message)
{
    (void)env;
    fprintf(stderr, "[status %d] [%s] %s\n", (int)status, category ? category : "",
            message ? message : "");
}

/* the call ``name`` of the FMU with the arguments after it, its status checked */
#define CALL(TYPE, name, ...) check(((TYPE)fn(name))(__VA_ARGS__), name)
typedef fmi3Status (*Plain)(fmi3Instance);
typedef fmi3Status (*EnterInit)(fmi3Instance, bool, double, double, bool, double);
typedef fmi3Status (*Float64s)(fmi3Instance, const fmi3ValueReference[], size_t, double[], size_t);
typedef fmi3Status (*SetFloat64s)(fmi3Instance, const fmi3ValueReference[], size_t,
                                  const double[], size_t);
typedef fmi3Status (*DoStep)(fmi3Instance, double, double, bool, bool *, bool *, bool *, double *);

/* Seconds since the host started fmi3InstantiateCoSimulation (stderr: "# timing: ..."), and
 * the time the first step ended (the cost of the steps after it: the main run's). */
static double started_at = -1, first_step_done = -1;

static double seconds(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}
typedef fmi3Status (*StateFn)(fmi3Instance, fmi3FMUState *);
typedef fmi3Status (*SetState)(fmi3Instance, fmi3FMUState);
typedef fmi3Status (*StateSize)(fmi3Instance, fmi3FMUState, size_t *);
typedef fmi3Status (*Serialize)(fmi3Instance, fmi3FMUState, uint8_t[], size_t);
typedef fmi3Status (*Deserialize)(fmi3Instance, const uint8_t[], size_t, fmi3FMUState *);

static fmi3ValueReference get_vr[MAX_VARS], set_vr[MAX_VARS];
static size_t get_count[MAX_VARS], n_get, n_set, n_values;
static double set_value[MAX_VARS];

static void print_row(double t)
{
    double *values = malloc((n_values ? n_values : 1) * sizeof *values);
    if (n_get)
        CALL(Float64s, "fmi3GetFloat64", instance, get_vr, n_get, values, n_values);
    printf("%.17g", t);
    for (size_t i = 0; i < n_values; i++)
        printf(",%.17g", values[i]);
    printf("\n");
    free(values);
}

static void header(const char *run)
{
    printf("# run: %s\ntime", run);
    for (size_t i = 0; i < n_get; i++)
        for (size_t k = 0; k < get_count[i]; k++)
            printf(",%u[%zu]", get_vr[i], k + 1);
    printf("\n");
}

/* steps k0 .. n-1 of a run from t0 over n steps of h, a row after each */
static void steps(double t0, double h, long k0, long n)
{
    for (long k = k0; k < n; k++) {
        bool event = false, terminate = false, early = false;
        double last = 0.0, t = t0 + k * h;
        CALL(DoStep, "fmi3DoStep", instance, t, h, false, &event, &terminate, &early, &last);
        if (started_at >= 0) {
            first_step_done = seconds();
            fprintf(stderr, "# timing: first fmi3DoStep done %.3f s after "
                    "fmi3InstantiateCoSimulation began\n", first_step_done - started_at);
            started_at = -1;
        }
        print_row(t0 + (k + 1) * h);
    }
}

static void initialise(double t0, double stop, double tol)
{
    if (n_set)
        CALL(SetFloat64s, "fmi3SetFloat64", instance, set_vr, n_set, set_value, n_set);
    CALL(EnterInit, "fmi3EnterInitializationMode", instance, tol > 0, tol > 0 ? tol : 0.0, t0,
         true, stop);
    CALL(Plain, "fmi3ExitInitializationMode", instance);
}

int main(int argc, char **argv)
{
    const char *dir = NULL, *id = NULL, *token = NULL;
    double t0 = 0.0, stop = -1.0, h = -1.0, tol = 0.0;
    int reset = 0, state = 0;
    for (int i = 1; i < argc; i++) {
        const char *a = argv[i], *v = i + 1 < argc ? argv[i + 1] : NULL;
        if (!strcmp(a, "--reset")) { reset = 1; continue; }
        if (!strcmp(a, "--state")) { state = 1; continue; }
        if (!v) { fprintf(stderr, "fmi3_host: %s needs a value\n", a); return 2; }
        i++;
        if (!strcmp(a, "--dir")) dir = v;
        else if (!strcmp(a, "--id")) id = v;
        else if (!strcmp(a, "--token")) token = v;
        else if (!strcmp(a, "--start")) t0 = atof(v);
        else if (!strcmp(a, "--stop")) stop = atof(v);
        else if (!strcmp(a, "--step")) h = atof(v);
        else if (!strcmp(a, "--tol")) tol = atof(v);
        else if (!strcmp(a, "--set") && n_set < MAX_VARS) {
            const char *eq = strchr(v, '=');
            if (!eq) { fprintf(stderr, "fmi3_host: --set VR=VALUE\n"); return 2; }
            set_vr[n_set] = (fmi3ValueReference)strtoul(v, NULL, 10);
            set_value[n_set++] = atof(eq + 1);
        } else if (!strcmp(a, "--get")) {
            char *list = strdup(v);
            for (char *item = strtok(list, ","); item && n_get < MAX_VARS; item = strtok(NULL, ",")) {
                char *colon = strchr(item, ':');
                get_vr[n_get] = (fmi3ValueReference)strtoul(item, NULL, 10);
                get_count[n_get] = colon ? strtoul(colon + 1, NULL, 10) : 1;
                n_values += get_count[n_get++];
            }
            free(list);
        } else { fprintf(stderr, "fmi3_host: unknown option %s\n", a); return 2; }
    }
    if (!dir || !id || !token || stop <= t0 || h <= 0) {
        fprintf(stderr, "usage: fmi3_host --dir UNZIPDIR --id ID --token TOKEN --stop T --step H "
                "[--start T0] [--tol X] [--set VR=VALUE] [--get VR[:COUNT],...] [--reset] "
                "[--state]\n");
        return 2;
    }
    char path[4096], resources[4096];
    snprintf(path, sizeof path, "%s/binaries/x86_64-linux/%s.so", dir, id);
    snprintf(resources, sizeof resources, "%s/resources/", dir);
    lib = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!lib) { fprintf(stderr, "fmi3_host: cannot load %s: %s\n", path, dlerror()); return 1; }
    InstantiateCoSimulation instantiate = (InstantiateCoSimulation)fn("fmi3InstantiateCoSimulation");
    started_at = seconds();
    instance = instantiate("fmi3_host", token, resources, false, false, false, false, NULL, 0,
                           NULL, log_message, NULL);
    if (!instance) { fprintf(stderr, "fmi3_host: fmi3InstantiateCoSimulation failed\n"); return 1; }
    fprintf(stderr, "# timing: fmi3InstantiateCoSimulation took %.3f s\n", seconds() - started_at);
    long n = (long)((stop - t0) / h + 0.5), half = n / 2;
    initialise(t0, stop, tol);
    header("main");
    print_row(t0);
    steps(t0, h, 0, half);
    fmi3FMUState saved = NULL, decoded = NULL;
    uint8_t *bytes = NULL;
    size_t size = 0;
    if (state) {
        CALL(StateFn, "fmi3GetFMUState", instance, &saved);
        CALL(StateSize, "fmi3SerializedFMUStateSize", instance, saved, &size);
        bytes = malloc(size);
        CALL(Serialize, "fmi3SerializeFMUState", instance, saved, bytes, size);
        CALL(Deserialize, "fmi3DeserializeFMUState", instance, bytes, size, &decoded);
    }
    steps(t0, h, half, n);
    if (!state) /* (a saved state in the middle would count) */
        fprintf(stderr, "# timing: main run after its first step %.6f s\n",
                seconds() - first_step_done);
    if (state) {
        for (int which = 0; which < 2; which++) {
            CALL(SetState, "fmi3SetFMUState", instance, which ? decoded : saved);
            header(which ? "deserialized" : "restored");
            print_row(t0 + half * h);
            steps(t0, h, half, n);
        }
        CALL(StateFn, "fmi3FreeFMUState", instance, &saved);
        CALL(StateFn, "fmi3FreeFMUState", instance, &decoded);
        free(bytes);
    }
    if (reset) {
        CALL(Plain, "fmi3Reset", instance);
        initialise(t0, stop, tol);
        header("reset");
        print_row(t0);
        steps(t0, h, 0, n);
    }
    CALL(Plain, "fmi3Terminate", instance);
    ((void (*)(fmi3Instance))fn("fmi3FreeInstance"))(instance);
    /* pythonfmu3's library finalises Python from an exit handler registered before numba
     * loaded LLVM (fmu_library.guard_c_host_exit registers an earlier one); calling it here
     * is what a careful host does, and harmless where the FMU started Python itself */
    void (*finalize)(void) = (void (*)(void))dlsym(lib, "finalizePythonInterpreter");
    if (finalize)
        finalize();
    fflush(stdout);
    return 0;
}
