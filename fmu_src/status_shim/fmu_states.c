/* The FMU-state calls as FMI 2.0 and 3.0 say, where pythonfmu (0.7, and pythonfmu3 0.3.4) does
 * not: one owner for both status shims (included after instances.c and forwarding.c; each shim
 * keeps its exported functions, which name their pythonfmu counterparts and their version's
 * words, StateNames).  Statuses are the versions' shared numbers (OK 0, Warning 1, Error 3).
 *
 *  - free: a NULL pointer to the state is refused, a NULL state ignored, a state not live
 *    refused (pythonfmu released it twice), and the host's pointer set to NULL;
 *  - get: a state already at *s is "overwritten" (FMI): released, not leaked;
 *  - deserialise: bytes the slave finds are no state of this FMU (it marks them:
 *    fmi2/fmi3_status_shim_invalid_state) are refused here, with its reason;
 *  - serialise: a buffer too small is refused (pythonfmu wrote a truncated state), and only
 *    the state is written into one too large (pythonfmu read past its own buffer). */

typedef int (*StateGetFn)(void *c, void **s); /* pythonfmu's get and free: (c, &state) */
typedef int (*StateSizeFn)(void *c, void *s, size_t *size);
typedef int (*StateSerializeFn)(void *c, void *s, unsigned char *b, size_t size);
typedef int (*StateDeserializeFn)(void *c, const unsigned char *b, size_t size, void **s);

typedef struct {
    const char *free, *serialize, *size, *deserialize; /* this version's function names */
    const char *state;                                 /* its argument: FMUstate / FMUState */
} StateNames;

static int states_free(Instance *w, void *c, void **s, StateGetFn real_free, const StateNames *n)
{
    if (!s)
        return refuse(w, "%s: %s is NULL (a pointer to the state is expected)", n->free, n->state);
    if (!*s)
        return 0; /* FMI: a NULL state is ignored */
    if (!remove_state(*s))
        return refuse(w, "%s: FMU state %p is not live (freed already, or never handed out): "
                      "refused", n->free, *s);
    int status = real_free(c, s);
    *s = NULL;
    return status;
}

static int states_get(Instance *w, void *c, void **s, StateGetFn real_get, StateGetFn real_free,
                      const char *function, const StateNames *n)
{
    if (!s)
        return refuse(w, "%s: %s is NULL (a pointer to the state is expected)", function, n->state);
    void *previous = *s, *fresh = NULL;
    int status = real_get(c, &fresh);
    if (status > 1)
        return status; /* *s untouched */
    if (previous && remove_state(previous))
        real_free(c, &previous); /* "overwritten": the old state is released */
    add_state(fresh, w);
    *s = fresh;
    return status;
}

static int states_deserialize(Instance *w, void *c, const unsigned char *b, size_t size, void **s,
                              StateDeserializeFn real, StateGetFn real_free, const StateNames *n)
{
    if (!s || (size && !b))
        return refuse(w, "%s: %s is NULL", n->deserialize, !s ? n->state : "serializedState");
    void *fresh = NULL;
    invalid_state[0] = 0;
    int status = real(c, b, size, &fresh);
    if (status > 1)
        return status;
    if (invalid_state[0]) { /* no state of this FMU: refused here, not when it is set */
        real_free(c, &fresh);
        return refuse(w, "%s", invalid_state);
    }
    add_state(fresh, w);
    *s = fresh;
    return status;
}

static int states_serialize(Instance *w, void *c, void *s, unsigned char *b, size_t size,
                            StateSizeFn size_of, StateSerializeFn real, const StateNames *n)
{
    size_t needed = 0;
    int status = size_of(c, s, &needed);
    if (status > 1)
        return status;
    if (size < needed || !b)
        return refuse(w, "%s: buffer of %zu bytes%s is too small: the state needs %zu (%s)",
                      n->serialize, size, b ? "" : " (NULL)", needed, n->size);
    status = real(c, s, b, needed);
    if (size > needed)
        memset(b + needed, 0, size - needed);
    return status;
}
