/*
 * fuzz_worker.c -- the C side of the FMI fuzzer (tests/fmu/test_fmu_fuzz.py): a host with no
 * Python in its process that runs FMI 2.0 calls on one FMU's library as told, one request a
 * line on stdin, one reply a line on stdout, speaking fuzz_worker.py's protocol (see there).
 *
 *   fuzz_worker UNZIPDIR MODELIDENTIFIER GUID
 *
 * Build (beside fuzz_worker_common.h): gcc -std=c99 -O1 -Wall -o fuzz_worker fuzz_worker.c -ldl
 */
#include "fuzz_worker_common.h"

typedef void *fmi2Component;
typedef unsigned int fmi2ValueReference;
typedef int fmi2Status;
typedef void (*Logger)(void *, const char *, fmi2Status, const char *, const char *, ...);
typedef struct {
    Logger logger;
    void *(*allocateMemory)(size_t, size_t);
    void (*freeMemory)(void *);
    void (*stepFinished)(void *, fmi2Status);
    void *env;
} Callbacks;

#define MAX_VALUES 64

static fmi2Component inst[MAX_INSTANCES];
static char resource_uri[PATH_MAX + 16];
static const char *guid;
static const StateCalls state_calls = {"fmi2GetFMUstate", "fmi2SetFMUstate", "fmi2FreeFMUstate",
                                       "fmi2SerializedFMUstateSize", "fmi2SerializeFMUstate",
                                       "fmi2DeSerializeFMUstate"};

static void logger(void *env, const char *name, fmi2Status status, const char *category,
                   const char *message, ...)
{
    (void)env; (void)name; (void)category; (void)message;
    size_t len = strlen(logged);
    if (len + 8 < sizeof logged)
        snprintf(logged + len, sizeof logged - len, "%s%d", len ? "," : "", status);
}

static Callbacks callbacks = {logger, calloc, free, NULL, NULL};

int main(int argc, char **argv)
{
    start_worker(argc, argv, "fuzz_worker", "linux64", "GUID");
    snprintf(resource_uri, sizeof resource_uri, "file://%s/resources", argv[1]);
    guid = argv[3];
    char line[65536], values[MAX_VALUES * 32];
    char *cmd;
    long i;
    while ((cmd = next_request(line, sizeof line, values, &i))) {
        fmi2Component c = inst[i];
        fmi2Status st = 0;
        if (!strcmp(cmd, "new")) {
            int logging = (int)whole();
            char name[32];
            snprintf(name, sizeof name, "fuzz%ld", i);
            fmi2Component (*f)(const char *, int, const char *, const char *, const Callbacks *,
                               int, int) = fn("fmi2Instantiate");
            inst[i] = f(name, 1, guid, resource_uri, &callbacks, 0, logging);
            st = inst[i] ? 0 : 3;
        } else if (!strcmp(cmd, "free")) {
            void (*f)(fmi2Component) = fn("fmi2FreeInstance");
            f(c);
            inst[i] = NULL;
        } else if (!strcmp(cmd, "debug")) {
            fmi2Status (*f)(fmi2Component, int, size_t, const char **) = fn("fmi2SetDebugLogging");
            st = f(c, (int)whole(), 0, NULL);
        } else if (!strcmp(cmd, "setup")) {
            fmi2Status (*f)(fmi2Component, int, double, double, int, double) =
                fn("fmi2SetupExperiment");
            int tol_defined = (int)whole();
            double tol = num(), start = num();
            int stop_defined = (int)whole();
            st = f(c, tol_defined, tol, start, stop_defined, num());
        } else if (!strcmp(cmd, "enter") || !strcmp(cmd, "exit") || !strcmp(cmd, "term")
                   || !strcmp(cmd, "reset")) {
            const char *name = cmd[1] == 'n' ? "fmi2EnterInitializationMode"
                             : cmd[1] == 'x' ? "fmi2ExitInitializationMode"
                             : cmd[0] == 't' ? "fmi2Terminate" : "fmi2Reset";
            fmi2Status (*f)(fmi2Component) = fn(name);
            st = f(c);
        } else if (!strcmp(cmd, "setr") || !strcmp(cmd, "getr") || !strcmp(cmd, "seti")
                   || !strcmp(cmd, "geti")) {
            size_t n = (size_t)whole();
            fmi2ValueReference vr[MAX_VALUES];
            double r[MAX_VALUES];
            int k[MAX_VALUES];
            if (n > MAX_VALUES) n = MAX_VALUES;
            for (size_t j = 0; j < n; j++) vr[j] = (fmi2ValueReference)whole();
            int real = cmd[3] == 'r', set = cmd[0] == 's';
            for (size_t j = 0; set && j < n; j++) { r[j] = num(); k[j] = (int)r[j]; }
            const char *name = real ? (set ? "fmi2SetReal" : "fmi2GetReal")
                                    : (set ? "fmi2SetInteger" : "fmi2GetInteger");
            fmi2Status (*f)(fmi2Component, const fmi2ValueReference *, size_t, void *) = fn(name);
            st = f(c, vr, n, real ? (void *)r : (void *)k);
            for (size_t j = 0; !set && st <= 1 && j < n; j++) {
                size_t len = strlen(values);
                if (real) snprintf(values + len, sizeof values - len, "%s%.17g", j ? " " : "", r[j]);
                else snprintf(values + len, sizeof values - len, "%s%d", j ? " " : "", k[j]);
            }
        } else if (!strcmp(cmd, "step")) {
            fmi2Status (*f)(fmi2Component, double, double, int) = fn("fmi2DoStep");
            double t = num();
            st = f(c, t, num(), 0);
        } else {
            st = state_call(c, cmd, values, sizeof values, &state_calls);
        }
        reply(st, st == -1 ? "bad-request" : values);
    }
    return 0;
}
