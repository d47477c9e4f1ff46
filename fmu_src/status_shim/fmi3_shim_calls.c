/* The FMI 3.0 calls after instantiation: forwarded with their statuses settled, the FMU
 * states as FMI 3.0 says, and the functions this FMU does not support answered with
 * fmi3Error.  Included by fmi3_status_shim.c (which says why each piece is there). */

/* A live instance, CHECK (statements that may return refuse(w, ...)), forward, settle. */
#define FORWARD3_TO(STORAGE, NAME, SYMBOL, PARAMS, ARGS, CHECK)                  \
    STORAGE fmi3Status NAME PARAMS                                              \
    {                                                                           \
        Instance *w = instance_of(c, SYMBOL);                                   \
        if (!w)                                                                 \
            return fmi3Error;                                                   \
        CHECK;                                                                  \
        typedef fmi3Status(*Fn) PARAMS;                                         \
        Fn f = (Fn)real(SYMBOL);                                                \
        if (!f)                                                                 \
            return fmi3Fatal;                                                   \
        return settle_forwarded(w, f ARGS);                                     \
    }
#define FORWARD3(NAME, PARAMS, ARGS) FORWARD3_TO(EXPORT, NAME, #NAME, PARAMS, ARGS, (void)w)
/* get/set of nvr references and nValues values: neither array NULL where it has elements;
 * the slave checks nValues against the variables (fmi3_status_shim_values); FAST(w): 1 where
 * the fast path answered (every reference a scalar it knows, nValues = nvr) */
#define VALUES3_FAST(NAME, TYPE, FAST)                                                         \
    FORWARD3_TO(EXPORT, NAME, #NAME,                                                           \
                (fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, TYPE v[],          \
                 size_t nv),                                                                   \
                (c, vr, nvr, v, nv),                                                           \
                if ((nvr && !vr) || (nv && !v)) return refuse(w, #NAME ": %s is NULL for %zu " \
                    "values", nvr && !vr ? "valueReferences" : "values", nvr && !vr ? nvr : nv); \
                if (nv == nvr && (FAST)) return fmi3OK;                                        \
                n_values = (long long)nv)
#define VALUES3(NAME, TYPE) VALUES3_FAST(NAME, TYPE, 0)
/* FMI 3.0's FMU-state functions belong to the states where the FMU state is settable, which
 * Configuration Mode is not (the state machine of section 2.3) */
#define NOT_CONFIGURING3(NAME)                                                                 \
    if (w->configuring)                                                                        \
        return refuse(w, NAME " is not allowed in Configuration Mode (FMI 3.0: the FMU-state "  \
                      "functions belong to the states where the FMU state is settable; call "   \
                      "fmi3ExitConfigurationMode first)")
#define LIVE_STATE3(NAME)                                                                      \
    NOT_CONFIGURING3(NAME);                                                                    \
    if (!state_is_live(s))                                                                     \
        return refuse(w, NAME ": FMU state %p is %s: refused (a state from fmi3GetFMUState "   \
                      "or fmi3DeserializeFMUState that fmi3FreeFMUState has not freed)", s,    \
                      s ? "not live (freed, or never handed out)" : "NULL")

EXPORT fmi3Status fmi3SetDebugLogging(fmi3Instance c, fmi3Boolean on, size_t n,
                                      const fmi3String cat[])
{
    Instance *w = instance_of(c, "fmi3SetDebugLogging");
    if (!w)
        return fmi3Error;
    if (n && !cat)
        return refuse(w, "fmi3SetDebugLogging: categories is NULL for %zu categories", n);
    int mask = n ? w->host_logging : LOG_ALL_CATEGORIES; /* nCategories = 0: all of them */
    for (size_t i = 0; i < n; i++) {
        if (!cat[i] || !valid_utf8(cat[i]))
            return refuse(w, "fmi3SetDebugLogging: category %zu is %s", i,
                          cat[i] ? "not UTF-8" : "NULL");
        int bit = log_category_bit(cat[i]);
        if (!bit)
            return refuse(w, "fmi3SetDebugLogging: category \"%.200s\" is not one of this FMU's "
                          "LogCategories (%s); nothing changed", cat[i], LOG_CATEGORY_NAMES);
        mask = on ? (mask | bit) : (mask & ~bit);
    }
    typedef fmi3Status (*Fn)(fmi3Instance, fmi3Boolean, size_t, const fmi3String[]);
    Fn f = (Fn)real("fmi3SetDebugLogging");
    if (!f)
        return fmi3Fatal;
    /* the categories the host enabled (shim_logger: FMI 3.0 2.3.1, logMessage only for them;
     * an error's message always) */
    w->host_logging = n ? mask : (on ? LOG_ALL_CATEGORIES : 0);
    /* pythonfmu3 keeps logging on, for every category: its logger drops a message whose
     * category is not in the list, an fmi3Error's included (FMI 3.0 wants those logged) */
    return settle_forwarded(w, f(c, 1, 0, NULL));
}

EXPORT fmi3Status fmi3EnterInitializationMode(fmi3Instance c, fmi3Boolean tol_defined,
                                              fmi3Float64 tol, fmi3Float64 start,
                                              fmi3Boolean stop_defined, fmi3Float64 stop)
{
    Instance *w = instance_of(c, "fmi3EnterInitializationMode");
    if (!w)
        return fmi3Error;
    typedef fmi3Status (*Fn)(fmi3Instance, fmi3Boolean, fmi3Float64, fmi3Float64, fmi3Boolean,
                             fmi3Float64);
    Fn f = (Fn)real("fmi3EnterInitializationMode");
    if (!f)
        return fmi3Fatal;
    experiment[0] = tol_defined ? 1.0 : 0.0;
    experiment[1] = tol;
    experiment[2] = start;
    experiment[3] = stop_defined ? 1.0 : 0.0;
    experiment[4] = stop;
    experiment_set = 1; /* pythonfmu3 drops them: the slave asks (fmu3_base.py) */
    fmi3Status status = settle_forwarded(w, f(c, tol_defined, tol, start, stop_defined, stop));
    experiment_set = 0;
    return status;
}

FORWARD3(fmi3ExitInitializationMode, (fmi3Instance c), (c))
/* fmi3EnterConfigurationMode (1) and fmi3ExitConfigurationMode (2): pythonfmu3 answers them
 * itself (fmi3OK in every state, the slave never told), so they are routed to the slave
 * through pythonfmu3's fmi3SetInt64 (one reference; the slave asks which call it is,
 * fmi3_status_shim_configuration: fmu3_base.Fmi3Face.set_int64), which keeps FMI 3.0's state
 * machine (Instantiated -> Configuration Mode -> Instantiated) and refuses calls out of order. */
static __thread int configuration_call;

EXPORT int fmi3_status_shim_configuration(void) { return configuration_call; }

static fmi3Status configuration_mode(fmi3Instance c, int call, const char *name)
{
    Instance *w = instance_of(c, name);
    if (!w)
        return fmi3Error;
    typedef fmi3Status (*Fn)(fmi3Instance, const fmi3ValueReference[], size_t,
                             const fmi3Int64[], size_t);
    Fn f = (Fn)real("fmi3SetInt64");
    if (!f)
        return fmi3Fatal;
    const fmi3ValueReference vr[1] = {0};
    const fmi3Int64 v[1] = {0};
    configuration_call = call;
    n_values = 1;
    fmi3Status status = settle_forwarded(w, f(c, vr, 1, v, 1));
    configuration_call = 0;
    if (status <= fmi3Warning)
        w->configuring = call == 1;
    return status;
}

EXPORT fmi3Status fmi3EnterConfigurationMode(fmi3Instance c)
{
    return configuration_mode(c, 1, "fmi3EnterConfigurationMode");
}

EXPORT fmi3Status fmi3ExitConfigurationMode(fmi3Instance c)
{
    return configuration_mode(c, 2, "fmi3ExitConfigurationMode");
}

FORWARD3(fmi3Terminate, (fmi3Instance c), (c))
/* fmi3Reset: "the same state as if newly created", the log categories loggingOn enabled too */
FORWARD3_TO(EXPORT, fmi3Reset, "fmi3Reset", (fmi3Instance c), (c),
            w->host_logging = w->logging_on; w->configuring = 0)
VALUES3_FAST(fmi3GetFloat64, fmi3Float64, fast_get_real(&w->fast, vr, nvr, v))
VALUES3(fmi3GetInt32, fmi3Int32)
VALUES3(fmi3GetInt64, fmi3Int64)
VALUES3(fmi3GetUInt64, fmi3UInt64)
VALUES3(fmi3GetBoolean, fmi3Boolean)
VALUES3(fmi3GetString, fmi3String)
VALUES3_FAST(fmi3SetFloat64, const fmi3Float64, fast_set_real(&w->fast, vr, nvr, v))
VALUES3(fmi3SetInt32, const fmi3Int32)
VALUES3(fmi3SetInt64, const fmi3Int64)
VALUES3(fmi3SetUInt64, const fmi3UInt64)
VALUES3(fmi3SetBoolean, const fmi3Boolean)
/* strings: pythonfmu3 builds Python str from each (NULL or not UTF-8: a crash) */
FORWARD3_TO(EXPORT, fmi3SetString, "fmi3SetString",
            (fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, const fmi3String v[],
             size_t nv),
            (c, vr, nvr, v, nv),
            if ((nvr && !vr) || (nv && !v)) return refuse(w, "fmi3SetString: an array is NULL");
            if (nv != nvr) return refuse(w, "fmi3SetString: nValues = %zu for %zu value "
                                         "references (this FMU has no string arrays)", nv, nvr);
            for (size_t i = 0; i < nv; i++) if (!v[i] || !valid_utf8(v[i]))
                return refuse(w, "fmi3SetString: value %zu is %s: a string must be UTF-8 text",
                              i, v[i] ? "not UTF-8" : "NULL");
            n_values = (long long)nv)

EXPORT fmi3Status fmi3DoStep(fmi3Instance c, fmi3Float64 t, fmi3Float64 h,
                             fmi3Boolean no_set_prior, fmi3Boolean *event_handling,
                             fmi3Boolean *terminate, fmi3Boolean *early_return,
                             fmi3Float64 *last_time)
{
    Instance *w = instance_of(c, "fmi3DoStep");
    if (!w)
        return fmi3Error;
    if (!event_handling || !terminate || !early_return || !last_time)
        return refuse(w, "fmi3DoStep: %s is NULL (an output argument)",
                      !event_handling ? "eventHandlingNeeded" : !terminate ? "terminateSimulation"
                      : !early_return ? "earlyReturn" : "lastSuccessfulTime");
    typedef fmi3Status (*Fn)(fmi3Instance, fmi3Float64, fmi3Float64, fmi3Boolean, fmi3Boolean *,
                             fmi3Boolean *, fmi3Boolean *, fmi3Float64 *);
    Fn f = (Fn)real("fmi3DoStep");
    if (!f)
        return fmi3Fatal;
    *event_handling = *terminate = *early_return = 0; /* no events, never early */
    if (fast_do_step(&w->fast, t, h)) { /* the slave's lastSuccessfulTime of a whole step */
        *last_time = t + h;
        return fmi3OK;
    }
    *last_time = t;
    discard_time_set = 0;
    fmi3Status status = settle_forwarded(w, f(c, t, h, no_set_prior, event_handling, terminate,
                                              early_return, last_time));
    if (status == fmi3Discard && discard_time_set)
        *last_time = discard_time; /* where the FMU stayed */
    return status;
}

/* -- FMU states -------------------------------------------------------------------------- */
FORWARD3_TO(static, real_get_state, "fmi3GetFMUState", (fmi3Instance c, fmi3FMUState *s), (c, s),
            (void)w)
FORWARD3_TO(static, real_free_state, "fmi3FreeFMUState", (fmi3Instance c, fmi3FMUState *s),
            (c, s), (void)w)
FORWARD3_TO(EXPORT, fmi3SetFMUState, "fmi3SetFMUState", (fmi3Instance c, fmi3FMUState s), (c, s),
            LIVE_STATE3("fmi3SetFMUState"))
FORWARD3_TO(EXPORT, fmi3SerializedFMUStateSize, "fmi3SerializedFMUStateSize",
            (fmi3Instance c, fmi3FMUState s, size_t *size), (c, s, size),
            LIVE_STATE3("fmi3SerializedFMUStateSize");
            if (!size) return refuse(w, "fmi3SerializedFMUStateSize: size is NULL"))
FORWARD3_TO(static, real_serialize, "fmi3SerializeFMUState",
            (fmi3Instance c, fmi3FMUState s, fmi3Byte b[], size_t size), (c, s, b, size), (void)w)
FORWARD3_TO(static, real_deserialize, "fmi3DeserializeFMUState",
            (fmi3Instance c, const fmi3Byte b[], size_t size, fmi3FMUState *s), (c, b, size, s),
            (void)w)

#include "fmu_states.c" /* the FMU-state calls' rules, shared with the FMI 2.0 shim */
static const StateNames STATES3 = {"fmi3FreeFMUState", "fmi3SerializeFMUState",
                                   "fmi3SerializedFMUStateSize", "fmi3DeserializeFMUState",
                                   "FMUState"};

EXPORT fmi3Status fmi3FreeFMUState(fmi3Instance c, fmi3FMUState *s)
{
    Instance *w = instance_of(c, "fmi3FreeFMUState");
    if (w)
        NOT_CONFIGURING3("fmi3FreeFMUState");
    return w ? (fmi3Status)states_free(w, c, s, (StateGetFn)real_free_state, &STATES3) : fmi3Error;
}

EXPORT fmi3Status fmi3GetFMUState(fmi3Instance c, fmi3FMUState *s)
{
    Instance *w = instance_of(c, "fmi3GetFMUState");
    if (w)
        NOT_CONFIGURING3("fmi3GetFMUState");
    return w ? (fmi3Status)states_get(w, c, s, (StateGetFn)real_get_state,
                                      (StateGetFn)real_free_state, "fmi3GetFMUState", &STATES3)
             : fmi3Error;
}

EXPORT fmi3Status fmi3DeserializeFMUState(fmi3Instance c, const fmi3Byte b[], size_t size,
                                          fmi3FMUState *s)
{
    Instance *w = instance_of(c, "fmi3DeserializeFMUState");
    if (w)
        NOT_CONFIGURING3("fmi3DeserializeFMUState");
    return w ? (fmi3Status)states_deserialize(w, c, b, size, s,
                                              (StateDeserializeFn)real_deserialize,
                                              (StateGetFn)real_free_state, &STATES3)
             : fmi3Error;
}

EXPORT fmi3Status fmi3SerializeFMUState(fmi3Instance c, fmi3FMUState s, fmi3Byte b[], size_t size)
{
    Instance *w = instance_of(c, "fmi3SerializeFMUState");
    if (w)
        NOT_CONFIGURING3("fmi3SerializeFMUState");
    return w ? (fmi3Status)states_serialize(w, c, s, b, size,
                                            (StateSizeFn)fmi3SerializedFMUStateSize,
                                            (StateSerializeFn)real_serialize, &STATES3)
             : fmi3Error;
}

/* -- what this FMU does not support: fmi3Error (pythonfmu3 aborts the host on several) ------ */
#define UNSUPPORTED(NAME, PARAMS, WHY)                                                  \
    EXPORT fmi3Status NAME PARAMS                                                       \
    {                                                                                   \
        Instance *w = instance_of(c, #NAME);                                            \
        return w ? refuse(w, #NAME ": not supported: " WHY) : fmi3Error;                \
    }
#define NO_TYPE(NAME, TYPE, WHAT)                                                              \
    EXPORT fmi3Status NAME(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, TYPE v[], \
                           size_t nv)                                                          \
    {                                                                                          \
        (void)vr, (void)v, (void)nv;                                                           \
        Instance *w = instance_of(c, #NAME);                                                   \
        if (!w)                                                                                \
            return fmi3Error;                                                                  \
        return nvr ? refuse(w, #NAME ": this FMU has no " WHAT " variables (value reference "  \
                            "%u is of another type)", vr ? vr[0] : 0u) : fmi3OK;               \
    }
#define NO_EVENTS "this Co-Simulation FMU has no event mode and no clocks"
NO_TYPE(fmi3GetFloat32, float, "Float32")
NO_TYPE(fmi3SetFloat32, const float, "Float32")
NO_TYPE(fmi3GetInt8, int8_t, "Int8")
NO_TYPE(fmi3SetInt8, const int8_t, "Int8")
NO_TYPE(fmi3GetUInt8, uint8_t, "UInt8")
NO_TYPE(fmi3SetUInt8, const uint8_t, "UInt8")
NO_TYPE(fmi3GetInt16, int16_t, "Int16")
NO_TYPE(fmi3SetInt16, const int16_t, "Int16")
NO_TYPE(fmi3GetUInt16, uint16_t, "UInt16")
NO_TYPE(fmi3SetUInt16, const uint16_t, "UInt16")
NO_TYPE(fmi3GetUInt32, uint32_t, "UInt32")
NO_TYPE(fmi3SetUInt32, const uint32_t, "UInt32")
UNSUPPORTED(fmi3GetBinary, (fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,
                            size_t sizes[], fmi3Byte *v[], size_t nv), "no Binary variables")
UNSUPPORTED(fmi3SetBinary, (fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,
                            const size_t sizes[], const fmi3Byte *const v[], size_t nv),
            "no Binary variables")
UNSUPPORTED(fmi3GetClock, (fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,
                           fmi3Boolean v[]), NO_EVENTS)
UNSUPPORTED(fmi3SetClock, (fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,
                           const fmi3Boolean v[]), NO_EVENTS)
UNSUPPORTED(fmi3GetNumberOfVariableDependencies, (fmi3Instance c, fmi3ValueReference vr,
                                                  size_t *n), "the modelDescription lists them")
UNSUPPORTED(fmi3GetVariableDependencies, (fmi3Instance c, fmi3ValueReference d, size_t ed[],
                                          fmi3ValueReference in[], size_t ei[], int kinds[],
                                          size_t n), "the modelDescription lists them")
UNSUPPORTED(fmi3GetDirectionalDerivative, (fmi3Instance c, const fmi3ValueReference u[], size_t nu,
                                           const fmi3ValueReference k[], size_t nk,
                                           const fmi3Float64 s[], size_t ns, fmi3Float64 v[],
                                           size_t nv), "providesDirectionalDerivatives is false")
UNSUPPORTED(fmi3GetAdjointDerivative, (fmi3Instance c, const fmi3ValueReference u[], size_t nu,
                                       const fmi3ValueReference k[], size_t nk,
                                       const fmi3Float64 s[], size_t ns, fmi3Float64 v[],
                                       size_t nv), "providesAdjointDerivatives is false")
UNSUPPORTED(fmi3GetOutputDerivatives, (fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,
                                       const fmi3Int32 order[], fmi3Float64 v[], size_t nv),
            "maxOutputDerivativeOrder is 0")
UNSUPPORTED(fmi3EnterEventMode, (fmi3Instance c), NO_EVENTS)
UNSUPPORTED(fmi3EnterStepMode, (fmi3Instance c), NO_EVENTS)
UNSUPPORTED(fmi3EvaluateDiscreteStates, (fmi3Instance c), NO_EVENTS)
UNSUPPORTED(fmi3UpdateDiscreteStates, (fmi3Instance c, fmi3Boolean *a, fmi3Boolean *b,
                                       fmi3Boolean *d, fmi3Boolean *e, fmi3Boolean *f,
                                       fmi3Float64 *t), NO_EVENTS)
UNSUPPORTED(fmi3GetIntervalDecimal, (fmi3Instance c, const fmi3ValueReference vr[], size_t n,
                                     fmi3Float64 v[], int q[]), NO_EVENTS)
UNSUPPORTED(fmi3GetIntervalFraction, (fmi3Instance c, const fmi3ValueReference vr[], size_t n,
                                      fmi3UInt64 v[], fmi3UInt64 r[], int q[]), NO_EVENTS)
UNSUPPORTED(fmi3GetShiftDecimal, (fmi3Instance c, const fmi3ValueReference vr[], size_t n,
                                  fmi3Float64 v[]), NO_EVENTS)
UNSUPPORTED(fmi3GetShiftFraction, (fmi3Instance c, const fmi3ValueReference vr[], size_t n,
                                   fmi3UInt64 v[], fmi3UInt64 r[]), NO_EVENTS)
UNSUPPORTED(fmi3SetIntervalDecimal, (fmi3Instance c, const fmi3ValueReference vr[], size_t n,
                                     const fmi3Float64 v[]), NO_EVENTS)
UNSUPPORTED(fmi3SetIntervalFraction, (fmi3Instance c, const fmi3ValueReference vr[], size_t n,
                                      const fmi3UInt64 v[], const fmi3UInt64 r[]), NO_EVENTS)
UNSUPPORTED(fmi3SetShiftDecimal, (fmi3Instance c, const fmi3ValueReference vr[], size_t n,
                                  const fmi3Float64 v[]), NO_EVENTS)
UNSUPPORTED(fmi3SetShiftFraction, (fmi3Instance c, const fmi3ValueReference vr[], size_t n,
                                   const fmi3UInt64 v[], const fmi3UInt64 r[]), NO_EVENTS)
UNSUPPORTED(fmi3ActivateModelPartition, (fmi3Instance c, fmi3ValueReference clock,
                                         fmi3Float64 t), NO_EVENTS)
#define ME_ONLY "a Model Exchange function; this FMU is for Co-Simulation only"
UNSUPPORTED(fmi3EnterContinuousTimeMode, (fmi3Instance c), ME_ONLY)
UNSUPPORTED(fmi3CompletedIntegratorStep, (fmi3Instance c, fmi3Boolean no_set, fmi3Boolean *e,
                                          fmi3Boolean *t), ME_ONLY)
UNSUPPORTED(fmi3SetTime, (fmi3Instance c, fmi3Float64 t), ME_ONLY)
UNSUPPORTED(fmi3SetContinuousStates, (fmi3Instance c, const fmi3Float64 x[], size_t n), ME_ONLY)
UNSUPPORTED(fmi3GetContinuousStateDerivatives, (fmi3Instance c, fmi3Float64 d[], size_t n), ME_ONLY)
UNSUPPORTED(fmi3GetEventIndicators, (fmi3Instance c, fmi3Float64 e[], size_t n), ME_ONLY)
UNSUPPORTED(fmi3GetContinuousStates, (fmi3Instance c, fmi3Float64 x[], size_t n), ME_ONLY)
UNSUPPORTED(fmi3GetNominalsOfContinuousStates, (fmi3Instance c, fmi3Float64 x[], size_t n), ME_ONLY)
UNSUPPORTED(fmi3GetNumberOfEventIndicators, (fmi3Instance c, size_t *n), ME_ONLY)
UNSUPPORTED(fmi3GetNumberOfContinuousStates, (fmi3Instance c, size_t *n), ME_ONLY)
