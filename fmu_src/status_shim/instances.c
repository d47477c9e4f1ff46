/* The instances and FMU states this library has handed out, so that no call passes pythonfmu
 * a pointer it did not make.
 *
 * Included by fmi2_status_shim.c and fmi3_status_shim.c (SHIM_HOST_FIELDS: the host's side).  pythonfmu 0.7 takes an fmi2Component and an fmi2FMUstate
 * as they come: an FMU state is a Python object, and a NULL or freed one made pythonfmu
 * build its arguments from NULL ("NULL object passed to Py_BuildValue"), return fmi2Fatal
 * and release references it does not own -- the third such call crashed the process
 * (measured through fmpy, issue 20: after fmi2FreeFMUstate fmpy holds NULL, and
 * fmi2SetFMUstate, fmi2SerializeFMUstate or the size query with it segfaulted).  So every
 * instance (fmi2Instantiate .. fmi2FreeInstance) and every state (fmi2GetFMUstate or
 * fmi2DeSerializeFMUstate .. fmi2FreeFMUstate, or the free of its instance) is recorded
 * here, and a call that names one not recorded is refused with fmi2Error before it reaches
 * pythonfmu.  One lock guards both lists: hosts call from several threads (libcosim steps
 * its instances on worker threads).  The lock is never held while pythonfmu runs.
 */

#ifndef SHIM_HOST_FIELDS /* the FMI 2.0 shim's; fmi3_status_shim.c defines its own */
#define SHIM_HOST_FIELDS                                                                       \
    fmi2CallbackFunctions callbacks; /* what pythonfmu gets: the shim's logger, env = this */ \
    fmi2CallbackLogger logger;       /* the host's */                                         \
    fmi2ComponentEnvironment environment;                                                      \
    FastPath fast; /* the slave's compiled communication step (fast_path.c) */
#endif

typedef struct Instance {
    SHIM_HOST_FIELDS
    fmi2Component component; /* pythonfmu's */
    char name[256];          /* the instance name, for the shim's own messages */
    int host_logging;        /* loggingOn, then fmi2SetDebugLogging: debug messages wanted */
    struct Instance *next;
} Instance;

typedef struct LiveState {
    fmi2FMUstate state;
    Instance *owner; /* freed with it at fmi2FreeInstance */
    struct LiveState *next;
} LiveState;

static pthread_mutex_t registry_lock = PTHREAD_MUTEX_INITIALIZER;
static Instance *instances;
static LiveState *live_states;

static void add_instance(Instance *w)
{
    pthread_mutex_lock(&registry_lock);
    w->next = instances;
    instances = w;
    pthread_mutex_unlock(&registry_lock);
}

/* The record of component c, or NULL where c is not a live instance of this library. */
static Instance *find_instance(fmi2Component c)
{
    pthread_mutex_lock(&registry_lock);
    Instance *w = instances;
    while (w && (!c || w->component != c))
        w = w->next;
    pthread_mutex_unlock(&registry_lock);
    return w;
}

static void remove_instance(Instance *w)
{
    pthread_mutex_lock(&registry_lock);
    for (Instance **p = &instances; *p; p = &(*p)->next)
        if (*p == w) {
            *p = w->next;
            break;
        }
    pthread_mutex_unlock(&registry_lock);
}

static void add_state(fmi2FMUstate s, Instance *owner)
{
    LiveState *l = malloc(sizeof *l);
    if (!l)
        return; /* out of memory: the state will be refused, never misused */
    l->state = s;
    l->owner = owner;
    pthread_mutex_lock(&registry_lock);
    l->next = live_states;
    live_states = l;
    pthread_mutex_unlock(&registry_lock);
}

/* Whether s is a state handed out by an instance of this library and not freed since.  A
 * state may be used by another instance of the same FMU (the Python side checks that it
 * fits). */
static int state_is_live(fmi2FMUstate s)
{
    pthread_mutex_lock(&registry_lock);
    LiveState *l = live_states;
    while (l && (!s || l->state != s))
        l = l->next;
    pthread_mutex_unlock(&registry_lock);
    return l != NULL;
}

/* Forget s; 1 if it was live. */
static int remove_state(fmi2FMUstate s)
{
    int found = 0;
    pthread_mutex_lock(&registry_lock);
    for (LiveState **p = &live_states; *p; p = &(*p)->next)
        if ((*p)->state == s) {
            LiveState *l = *p;
            *p = l->next;
            free(l);
            found = 1;
            break;
        }
    pthread_mutex_unlock(&registry_lock);
    return found;
}

/* Forget one state of owner and return it (NULL: none left). */
static fmi2FMUstate take_state_of(Instance *owner)
{
    fmi2FMUstate s = NULL;
    pthread_mutex_lock(&registry_lock);
    for (LiveState **p = &live_states; *p; p = &(*p)->next)
        if ((*p)->owner == owner) {
            LiveState *l = *p;
            s = l->state;
            *p = l->next;
            free(l);
            break;
        }
    pthread_mutex_unlock(&registry_lock);
    return s;
}
