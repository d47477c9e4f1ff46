/* One lock for every pythonfmu instantiation in the process, whichever FMU library it goes
 * through (issue 31).
 *
 * Included by fmi2_status_shim.c and fmi3_status_shim.c, after start_python.c (py_symbol).
 * pythonfmu's instantiation (0.7's fmi2Instantiate, pythonfmu3's fmi3InstantiateCoSimulation)
 * runs Python that is process-wide: it inserts its resources folder at the front of
 * sys.path, imports the slave module *by its name* (resources/slavemodule.txt:
 * "BistableAbsorber", "BistableAbsorber3") from there, then looks the module up again in
 * sys.modules; and the slave's workarounds take the module out of sys.modules again at the
 * end (pythonfmu_fixes.finish_second_run, fmu3_base.Fmi3Face.__init__: the next instance
 * imports its own extraction's file).  Every extraction of an FMU loads its own copy of this
 * library, with its own statics: the library's own instantiate_lock serialised the
 * instantiations of one extraction only.  Two threads instantiating through two extractions
 * (the same FMU extracted twice, two builds) interleaved there: one thread's import returned
 * while another's workaround had just taken the module out of sys.modules, and CPython's
 * PyImport_ImportModule failed with KeyError 'BistableAbsorber' -- "[ctor] findClass" fmi2Fatal
 * for 1.5-47 % of the calls (FMI 3.0: KeyError 'BistableAbsorber3', then a segfault in
 * pythonfmu3); or the import found the other extraction's folder first on sys.path.
 *
 * The lock is a pthread mutex that the first library to ask creates and leaves in the one
 * thing every copy shares, the interpreter: a capsule at sys._bistable_absorber_instantiate_lock
 * (created under the GIL, so two copies asking at once find one).  It is never freed (the
 * libraries stay mapped too: RTLD_NODELETE).  Where Python lacks the functions, each library
 * falls back to a lock of its own (as before).  Taken only while pythonfmu instantiates, after
 * the library's own instantiate_lock (always in that order), never with the GIL held: a
 * caller holding the GIL waits with it released (pythonfmu takes the GIL inside). */

#define INSTANTIATE_LOCK_ATTRIBUTE "_bistable_absorber_instantiate_lock"
#define INSTANTIATE_LOCK_CAPSULE "bistable_absorber.instantiate_lock"

/* The process-wide instantiation lock (see above); Python must be running. */
static pthread_mutex_t *process_instantiate_lock(void)
{
    static pthread_mutex_t own = PTHREAD_MUTEX_INITIALIZER; /* no Python API: this library's */
    static pthread_mutex_t lookup = PTHREAD_MUTEX_INITIALIZER;
    static pthread_mutex_t *found;
    pthread_mutex_lock(&lookup);
    if (found) {
        pthread_mutex_unlock(&lookup);
        return found;
    }
    int (*gil_ensure)(void) = (int (*)(void))py_symbol(NULL, "PyGILState_Ensure");
    void (*gil_release)(int) = (void (*)(int))py_symbol(NULL, "PyGILState_Release");
    void *(*sys_get)(const char *) = (void *(*)(const char *))py_symbol(NULL, "PySys_GetObject");
    int (*sys_set)(const char *, void *) =
        (int (*)(const char *, void *))py_symbol(NULL, "PySys_SetObject");
    void *(*capsule_new)(void *, const char *, void *) =
        (void *(*)(void *, const char *, void *))py_symbol(NULL, "PyCapsule_New");
    int (*capsule_valid)(void *, const char *) =
        (int (*)(void *, const char *))py_symbol(NULL, "PyCapsule_IsValid");
    void *(*capsule_pointer)(void *, const char *) =
        (void *(*)(void *, const char *))py_symbol(NULL, "PyCapsule_GetPointer");
    void (*dec_ref)(void *) = (void (*)(void *))py_symbol(NULL, "Py_DecRef");
    void (*err_clear)(void) = (void (*)(void))py_symbol(NULL, "PyErr_Clear");
    pthread_mutex_t *lock = NULL;
    if (gil_ensure && gil_release && sys_get && sys_set && capsule_new && capsule_valid &&
        capsule_pointer && dec_ref && err_clear) {
        int state = gil_ensure();
        void *capsule = sys_get(INSTANTIATE_LOCK_ATTRIBUTE); /* borrowed */
        if (capsule && capsule_valid(capsule, INSTANTIATE_LOCK_CAPSULE))
            lock = (pthread_mutex_t *)capsule_pointer(capsule, INSTANTIATE_LOCK_CAPSULE);
        else if ((lock = malloc(sizeof *lock)) != NULL) {
            pthread_mutex_init(lock, NULL);
            /* the capsule's name must outlive it: this library is never unloaded */
            capsule = capsule_new(lock, INSTANTIATE_LOCK_CAPSULE, NULL);
            if (!capsule || sys_set(INSTANTIATE_LOCK_ATTRIBUTE, capsule) != 0) {
                free(lock);
                lock = NULL;
            }
            if (capsule)
                dec_ref(capsule);
        }
        err_clear();
        gil_release(state);
    }
    found = lock ? lock : &own;
    pthread_mutex_unlock(&lookup);
    return found;
}

/* Take the process-wide lock; a caller that holds the GIL waits with it released (the thread
 * that has the lock needs the GIL to finish). */
static void lock_instantiation(pthread_mutex_t *lock)
{
    if (pthread_mutex_trylock(lock) == 0)
        return;
    int (*gil_check)(void) = (int (*)(void))py_symbol(NULL, "PyGILState_Check");
    void *(*this_thread)(void) = (void *(*)(void))py_symbol(NULL, "PyGILState_GetThisThreadState");
    void *(*save_thread)(void) = (void *(*)(void))py_symbol(NULL, "PyEval_SaveThread");
    void (*restore_thread)(void *) = (void (*)(void *))py_symbol(NULL, "PyEval_RestoreThread");
    if (gil_check && this_thread && save_thread && restore_thread && this_thread() &&
        gil_check()) {
        void *thread_state = save_thread();
        pthread_mutex_lock(lock);
        restore_thread(thread_state);
    } else
        pthread_mutex_lock(lock);
}
