/* Handing a call to the Python slave, and the slave handing the instance back to the fast path:
 * one owner for both status shims (fmi2_status_shim.c, fmi3_status_shim.c include it after
 * instances.c; FAST_ARM_NAME is each one's exported name for the arm).
 *
 * While a call is forwarded, the fast path is off (the slave takes the instance over, and
 * arms it again at the end where it may step: FAST_ARM_NAME, from inside that call) and this
 * thread's `calling` instance is the one forwarded, so that an arm reaches the right one. */

#ifndef FAST_ARM_NAME
#error "define FAST_ARM_NAME, the shim's exported name of the fast path's arm"
#endif

/* Called by the Python slave (ctypes) at the end of a call it answered, where the instance
 * may step: the shim answers the every-step calls with these callbacks until the next call
 * it forwards (fast_path.c). */
EXPORT void FAST_ARM_NAME(void *step, void *output, void **arrays, long long *dims, double *live,
                          const long long *codes, size_t n_codes, long long inputs_set_slot)
{
    if (!calling || !step || !output || !arrays || !dims || !live || !codes)
        return;
    calling->fast = (FastPath){1, (FastStep)step, (FastOutput)output, arrays, dims, live,
                               codes, n_codes, inputs_set_slot};
}

/* Before a call goes to the slave: the fast path off, the thread's calling instance set, the
 * status marks clear; returns the calling instance to restore after the call. */
static struct Instance *forwarding(struct Instance *w)
{
    struct Instance *outer = calling;
    w->fast.armed = 0;
    calling = w;
    refused = warned = 0;
    return outer;
}

/* FORWARDED: the call made with w forwarded (above), the calling instance restored, the status
 * settled by the shim's own settle() */
#define settle_forwarded(W, CALL)                                                            \
    ({                                                                                       \
        struct Instance *outer_ = forwarding(W);                                             \
        __typeof__(CALL) status_ = (CALL);                                                   \
        calling = outer_;                                                                    \
        settle(status_);                                                                     \
    })
