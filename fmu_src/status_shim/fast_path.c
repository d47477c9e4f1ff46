/* The fast path: a master's every-step calls answered in C, without the interpreter.
 *
 * Included by fmi2_status_shim.c.  Through pythonfmu, one fmi2DoStep or fmi2GetReal costs
 * ~25 us of Python (pythonfmu's C++ layer, the slave's FMI checks, its method) where the
 * physics of a communication step is often a fraction of a microsecond (dense output inside
 * one integrator step).  So the Python slave, at the end of every call it answers, hands the
 * shim its compiled communication step (bistable_absorber/fast_path.py: two numba C
 * callbacks on the arrays the slave owns) whenever the instance may step ("arms" it,
 * fmi2_status_shim_fast_arm, from inside that call: the thread's `calling` instance); the
 * shim then answers these calls itself while they stay on the happy path:
 *
 *   fmi2DoStep      the callback does the step (the slave's checks, the same numbers) or
 *                   says FALLBACK: anything else (an error to explain, a failed step's
 *                   fmi2Discard) is forwarded to the slave;
 *   fmi2GetReal     every value reference a scalar output the callback computes;
 *   fmi2SetReal     every value reference a coupling input and every value finite: stored
 *                   where the next step reads it (the slave reads it back on its next call).
 *
 * Every other call, and these where they leave the happy path, disarm the fast path and go
 * to the slave, which first takes over what the fast calls did (its time, its inputs) and
 * arms again at the end if the instance may step.  So the two paths never disagree about the
 * instance's state: at any moment exactly one of them holds it.
 */

typedef long long (*FastStep)(double, double, void **, long long *, double *);
typedef double (*FastOutput)(long long, void **, long long *, double *);

typedef struct FastPath {
    int armed;
    FastStep step;
    FastOutput output;
    void **arrays;             /* the slave's arrays (fast_path.ARRAYS) */
    long long *dims;           /* comm_step's dims */
    double *live;              /* comm_step's live vector */
    const long long *codes;    /* by value reference: >= 0 output k; <= -2 input at live[-2 - code] */
    size_t n_codes;
    long long inputs_set_slot; /* live[...] = 1 once an input was set here */
} FastPath;

/* The instance whose call this thread is forwarding to the slave (the one it may arm). */
static __thread struct Instance *calling;

static long long fast_code(const FastPath *fp, fmi2ValueReference vr)
{
    return vr < fp->n_codes ? fp->codes[vr] : -1;
}

static int fast_do_step(FastPath *fp, fmi2Real t, fmi2Real h)
{
    return fp->armed && fp->step(t, h, fp->arrays, fp->dims, fp->live) == 0;
}

static int fast_get_real(FastPath *fp, const fmi2ValueReference vr[], size_t n, fmi2Real v[])
{
    if (!fp->armed)
        return 0;
    for (size_t i = 0; i < n; i++)
        if (fast_code(fp, vr[i]) < 0)
            return 0;
    for (size_t i = 0; i < n; i++)
        v[i] = fp->output(fast_code(fp, vr[i]), fp->arrays, fp->dims, fp->live);
    return 1;
}

static int fast_set_real(FastPath *fp, const fmi2ValueReference vr[], size_t n, const fmi2Real v[])
{
    if (!fp->armed)
        return 0;
    for (size_t i = 0; i < n; i++) /* all or nothing, as the slave's vector set */
        if (fast_code(fp, vr[i]) > -2 || !isfinite(v[i]))
            return 0;
    for (size_t i = 0; i < n; i++)
        fp->live[-2 - fast_code(fp, vr[i])] = v[i];
    if (n)
        fp->live[fp->inputs_set_slot] = 1.0;
    return 1;
}
