/*
 * fuzz3_worker.c -- the C side of the FMI 3.0 fuzzer (tests/fmu/test_fmu3_fuzz.py): a host
 * with no Python in its process that runs FMI 3.0 calls on one FMU's library as told, one
 * request a line on stdin, one reply a line on stdout, speaking fuzz3_worker.py's protocol
 * (see there; dump and load, which carry a state to another worker, are that worker's only).
 *
 *   fuzz3_worker UNZIPDIR MODELIDENTIFIER INSTANTIATIONTOKEN
 *
 * Build (beside fuzz_worker_common.h): gcc -std=c99 -O1 -Wall -o fuzz3_worker fuzz3_worker.c -ldl
 */
#include "fuzz_worker_common.h" /* first: it sets _GNU_SOURCE */

#include <stdbool.h>
#include <stdint.h>

typedef void *fmi3Instance;
typedef uint32_t fmi3ValueReference;
typedef int fmi3Status;
typedef void (*LogMessage)(void *, fmi3Status, const char *, const char *);

#define MAX_VALUES 256
#define GUARD 64 /* elements past nValues a getter must not write */
#define MAX_CATEGORIES 16

static fmi3Instance inst[MAX_INSTANCES];
static char resources[PATH_MAX + 2];
static const char *token;
static char *categories[MAX_CATEGORIES]; /* the modelDescription's <LogCategories>, in order */
static int n_categories;
static const StateCalls state_calls = {"fmi3GetFMUState", "fmi3SetFMUState", "fmi3FreeFMUState",
                                       "fmi3SerializedFMUStateSize", "fmi3SerializeFMUState",
                                       "fmi3DeserializeFMUState"};

static int category_index(const char *name)
{
    for (int k = 0; name && k < n_categories; k++)
        if (!strcmp(name, categories[k]))
            return k;
    return 9; /* NULL, or not declared */
}

static void log_message(void *env, fmi3Status status, const char *category, const char *message)
{
    (void)env; (void)message;
    size_t len = strlen(logged);
    if (len + 16 < sizeof logged)
        snprintf(logged + len, sizeof logged - len, "%s%d", len ? "," : "",
                 10 * status + category_index(category));
}

/* the names of the <Category> elements of UNZIPDIR/modelDescription.xml, in order */
static void read_categories(const char *unzipdir)
{
    char path[PATH_MAX];
    snprintf(path, sizeof path, "%s/modelDescription.xml", unzipdir);
    FILE *f = fopen(path, "rb");
    if (!f)
        return;
    static char xml[1 << 22];
    size_t n = fread(xml, 1, sizeof xml - 1, f);
    fclose(f);
    xml[n] = 0;
    for (char *p = strstr(xml, "<Category"); p && n_categories < MAX_CATEGORIES;
         p = strstr(p + 1, "<Category")) {
        char *end = strchr(p, '>'), *name = strstr(p, "name=\"");
        if (!end || !name || name > end)
            continue;
        name += 6;
        char *close = strchr(name, '"');
        if (!close)
            continue;
        categories[n_categories++] = strndup(name, (size_t)(close - name));
    }
}

/* a number as fuzz3_worker.py converts it: int(float(s)), wrapped as ctypes wraps it */
static int64_t integer(double d)
{
    return d == d && d > -9223372036854775808.0 && d < 9223372036854775808.0 ? (int64_t)d : 0;
}

/* setf|seti|setu|getf|geti|getu I NVR VR.. NV [V..]: values of type f (fmi3Float64),
 * i (fmi3Int32), u (fmi3UInt64); a getter's NV values into `values`, "overrun" after them
 * where the FMU wrote past nValues */
static fmi3Status values_call(fmi3Instance c, const char *cmd, char *values, size_t size)
{
    fmi3ValueReference vr[MAX_VALUES];
    size_t nvr = (size_t)whole(), nv;
    if (nvr > MAX_VALUES) nvr = MAX_VALUES;
    for (size_t j = 0; j < nvr; j++) vr[j] = (fmi3ValueReference)whole();
    nv = (size_t)whole();
    if (nv > MAX_VALUES) nv = MAX_VALUES;
    char type = cmd[3];
    int set = cmd[0] == 's';
    static double f[MAX_VALUES + GUARD];
    static int32_t i32[MAX_VALUES + GUARD];
    static uint64_t u64[MAX_VALUES + GUARD];
    for (size_t j = 0; j < nv + GUARD; j++) {
        double d = set && j < nv ? num() : 7.0;
        f[j] = d;
        i32[j] = set ? (int32_t)integer(d) : -7;
        u64[j] = set ? (uint64_t)integer(d) : 7;
        if (set && j < nv && d >= 9223372036854775808.0) /* past int64: as Python's % 2**64 */
            u64[j] = (uint64_t)d;
    }
    const char *name = type == 'f' ? (set ? "fmi3SetFloat64" : "fmi3GetFloat64")
                     : type == 'i' ? (set ? "fmi3SetInt32" : "fmi3GetInt32")
                                   : (set ? "fmi3SetUInt64" : "fmi3GetUInt64");
    void *data = type == 'f' ? (void *)f : type == 'i' ? (void *)i32 : (void *)u64;
    fmi3Status (*call)(fmi3Instance, const fmi3ValueReference *, size_t, void *, size_t) = fn(name);
    fmi3Status st = call(c, vr, nvr, data, nv);
    if (set)
        return st;
    for (size_t j = 0; st <= 1 && j < nv; j++) {
        if (type == 'f') append(values, size, "%.17g", f[j]);
        else if (type == 'i') append(values, size, "%d", i32[j]);
        else append(values, size, "%llu", (unsigned long long)u64[j]);
    }
    int overrun = 0;
    for (size_t j = nv; j < nv + GUARD; j++)
        overrun |= type == 'f' ? f[j] != 7.0 : type == 'i' ? i32[j] != -7 : u64[j] != 7;
    if (overrun)
        append(values, size, "overrun");
    return st;
}

int main(int argc, char **argv)
{
    start_worker(argc, argv, "fuzz3_worker", "x86_64-linux", "INSTANTIATIONTOKEN");
    snprintf(resources, sizeof resources, "%s/resources/", argv[1]);
    token = argv[3];
    read_categories(argv[1]);
    static char line[1 << 20], values[MAX_VALUES * 32];
    char *cmd;
    long i;
    while ((cmd = next_request(line, sizeof line, values, &i))) {
        fmi3Instance c = inst[i];
        fmi3Status st = 0;
        if (!strcmp(cmd, "new")) {
            bool logging = whole() != 0, event_mode = whole() != 0;
            char name[32];
            snprintf(name, sizeof name, "fuzz%ld", i);
            fmi3Instance (*f)(const char *, const char *, const char *, bool, bool, bool, bool,
                              const fmi3ValueReference *, size_t, void *, LogMessage, void *) =
                fn("fmi3InstantiateCoSimulation");
            inst[i] = f(name, token, resources, false, logging, event_mode, false, NULL, 0, NULL,
                        log_message, NULL);
            st = inst[i] ? 0 : 3;
        } else if (!strcmp(cmd, "free")) {
            void (*f)(fmi3Instance) = fn("fmi3FreeInstance");
            f(c);
            inst[i] = NULL;
        } else if (!strcmp(cmd, "debug")) {
            bool on = whole() != 0;
            size_t n = (size_t)whole();
            const char *cats[MAX_CATEGORIES];
            if (n > MAX_CATEGORIES) n = MAX_CATEGORIES;
            for (size_t j = 0; j < n; j++) { char *w = word(); cats[j] = w ? w : ""; }
            fmi3Status (*f)(fmi3Instance, bool, size_t, const char *const *) =
                fn("fmi3SetDebugLogging");
            st = f(c, on, n, n ? cats : NULL);
        } else if (!strcmp(cmd, "enter")) {
            bool tol_defined = whole() != 0;
            double tol = num(), start = num();
            bool stop_defined = whole() != 0;
            fmi3Status (*f)(fmi3Instance, bool, double, double, bool, double) =
                fn("fmi3EnterInitializationMode");
            st = f(c, tol_defined, tol, start, stop_defined, num());
        } else if (!strcmp(cmd, "exit") || !strcmp(cmd, "term") || !strcmp(cmd, "reset")
                   || !strcmp(cmd, "cfg") || !strcmp(cmd, "xcfg")) {
            const char *name = !strcmp(cmd, "exit") ? "fmi3ExitInitializationMode"
                             : !strcmp(cmd, "term") ? "fmi3Terminate"
                             : !strcmp(cmd, "reset") ? "fmi3Reset"
                             : !strcmp(cmd, "cfg") ? "fmi3EnterConfigurationMode"
                                                   : "fmi3ExitConfigurationMode";
            fmi3Status (*f)(fmi3Instance) = fn(name);
            st = f(c);
        } else if (strlen(cmd) == 4 && (!strncmp(cmd, "set", 3) || !strncmp(cmd, "get", 3))
                   && strchr("fiu", cmd[3])) {
            st = values_call(c, cmd, values, sizeof values);
        } else if (!strcmp(cmd, "step")) {
            bool event = true, term = true, early = true;
            double last = -12345.0, t = num(), h = num();
            fmi3Status (*f)(fmi3Instance, double, double, bool, bool *, bool *, bool *,
                            double *) = fn("fmi3DoStep");
            st = f(c, t, h, false, &event, &term, &early, &last);
            snprintf(values, sizeof values, "%d %d %d %.17g", event, term, early, last);
        } else {
            st = state_call(c, cmd, values, sizeof values, &state_calls);
        }
        reply(st, st == -1 ? "bad-request" : values);
    }
    return 0;
}
