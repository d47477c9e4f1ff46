/* Bring up the Python an FMU needs in a process that has none (C/C++ hosts).
 *
 * Included by fmi2_status_shim.c (one translation unit, everything static but the exports
 * there).  pythonfmu 0.7's library does not link libpython: it expects the process to have
 * Python's symbols already (a Python host: fmpy, libcosimpy, ...).  In any other host its
 * dlopen fails ("undefined symbol: _Py_NoneStruct"), and where libpython was preloaded by
 * hand its own Py_Initialize() guesses the installation from PATH and PYTHONHOME.  So before
 * pythonfmu's library is loaded, fmi2Instantiate calls start_python(), which decides, in this
 * order:
 *
 *  1. A Python is already running in the process (Py_IsInitialized() is found among the
 *     process's global symbols and returns true: a Python host, or another FMU that started
 *     one): use it, change nothing.  BISTABLE_ABSORBER_PYTHON is not read: one process has
 *     one interpreter.
 *  2. Which Python: the one BISTABLE_ABSORBER_PYTHON names, if it is set and not empty --
 *     an interpreter (a path, or a command name looked up on PATH), a directory holding
 *     bin/python3 or bin/python (a virtual environment or an installation), or a .json file
 *     in the format of resources/python_env.json; an interpreter is run once, as
 *     `INTERPRETER -E resources/python_env.py`, to describe itself.  Otherwise the one
 *     recorded at build time, resources/python_env.json (the building interpreter).
 *  3. Its files must exist: the interpreter, its shared libpython and its standard library
 *     (os.py); else the FMU fails cleanly (below) before anything is loaded.
 *  4. libpython: where a libpython is loaded in the process but not initialised, that one
 *     (there cannot be two), if its version is the one described; else the described file,
 *     dlopen()ed with RTLD_GLOBAL so that pythonfmu's library links against it (if that very
 *     file is running already -- a host that loaded it with RTLD_LOCAL -- it is used as in 1).
 *  5. Start it the way that interpreter starts itself: the interpreter's path as the program
 *     name (CPython then finds a virtual environment's pyvenv.cfg and its site-packages,
 *     .pth files included), the host's PYTHON* variables ignored (as `python -E`; the
 *     override variable is the way to choose another Python), unbuffered stdio, no signal
 *     handlers (Py_InitializeEx(0): the host keeps its own).  Then, in Python: the described
 *     sys.path goes first on sys.path, and every module of the record's "requires" must be
 *     found (importlib.util.find_spec).  The GIL is released; pythonfmu's library sees a
 *     running interpreter and neither initialises nor finalises it.  The shim does not
 *     finalise it either: Python stays up until the process exits (no Py_Finalize during
 *     exit(), which is where pythonfmu 0.7 made C hosts abort after numba had loaded LLVM).
 *
 * Failing cleanly: where a step fails, fmi2Instantiate returns NULL and logs, as fmi2Error,
 * what was tried (the path), why, and that BISTABLE_ABSORBER_PYTHON chooses another Python.
 * Nothing is loaded before step 4; a failure after step 5 (a module missing) leaves that
 * interpreter running, and every later fmi2Instantiate in the process fails with the same
 * message.  Linux (glibc) only, as the shim.
 */
#include <errno.h>
#include <limits.h>
#include <pthread.h>
#include <spawn.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <unistd.h>
#include <wchar.h>

#define OVERRIDE_VARIABLE "BISTABLE_ABSORBER_PYTHON"
#define ENV_RECORD "python_env.json"
#define ENV_PROBE "python_env.py"
#define ENV_FORMAT "bistable-absorber python_env 1"
#define SELF_CONTAINED "self-contained" /* the record's "kind" of a self-contained build */

extern char **environ;

/* What the shim reads of an environment description (the rest is for the Python side). */
typedef struct {
    char format[64];
    char abi[16];            /* "3.11" */
    char python_version[32]; /* "3.11.7" */
    char executable[PATH_MAX];
    char libpython[PATH_MAX];
    char stdlib[PATH_MAX];
    char requires[512]; /* "numpy, numba" (joined) */
    char kind[32];      /* "self-contained": the FMU's own runtime (paths relative to resources/) */
    char preload[4096]; /* libraries the runtime needs besides glibc, loaded first (joined) */
    char *json;         /* the whole text, handed to the start-up check */
} PyEnv;

static pthread_mutex_t python_lock = PTHREAD_MUTEX_INITIALIZER;
static int python_started;        /* 1: usable (ours or the host's) */
static int python_failed;         /* 1: ours started, but the check failed: final */
static char python_error[8192];   /* why not (start_python's message) */
static char python_note[2048];    /* what was done, for the debug log */

/* -- a small JSON reader: top-level string fields (and arrays of strings, joined) --------- */
typedef struct {
    const char *p, *end;
} Json;

static void json_ws(Json *j)
{
    while (j->p < j->end && (*j->p == ' ' || *j->p == '\n' || *j->p == '\r' || *j->p == '\t'))
        j->p++;
}

static size_t utf8_put(char *out, size_t pos, size_t cap, unsigned long c)
{
    unsigned char b[4];
    size_t n;
    if (c < 0x80) { b[0] = (unsigned char)c; n = 1; }
    else if (c < 0x800) { b[0] = 0xC0 | (c >> 6); b[1] = 0x80 | (c & 0x3F); n = 2; }
    else if (c < 0x10000) { b[0] = 0xE0 | (c >> 12); b[1] = 0x80 | ((c >> 6) & 0x3F);
                            b[2] = 0x80 | (c & 0x3F); n = 3; }
    else { b[0] = 0xF0 | (c >> 18); b[1] = 0x80 | ((c >> 12) & 0x3F);
           b[2] = 0x80 | ((c >> 6) & 0x3F); b[3] = 0x80 | (c & 0x3F); n = 4; }
    for (size_t i = 0; i < n; i++) {
        if (out && pos + 1 < cap)
            out[pos] = (char)b[i];
        pos++;
    }
    return pos;
}

static int json_hex4(Json *j, unsigned long *v)
{
    *v = 0;
    for (int i = 0; i < 4; i++, j->p++) {
        if (j->p >= j->end)
            return -1;
        char c = *j->p;
        *v <<= 4;
        if (c >= '0' && c <= '9') *v |= (unsigned long)(c - '0');
        else if (c >= 'a' && c <= 'f') *v |= (unsigned long)(c - 'a' + 10);
        else if (c >= 'A' && c <= 'F') *v |= (unsigned long)(c - 'A' + 10);
        else return -1;
    }
    return 0;
}

/* A string at j->p (the opening quote); decoded into out (NUL-terminated, cut at cap) unless
 * out is NULL.  Returns the decoded length, or -1 on a syntax error. */
static long json_string(Json *j, char *out, size_t cap)
{
    size_t pos = 0;
    if (j->p >= j->end || *j->p != '"')
        return -1;
    j->p++;
    while (j->p < j->end && *j->p != '"') {
        unsigned long c = (unsigned char)*j->p++;
        if (c == '\\') {
            if (j->p >= j->end)
                return -1;
            char e = *j->p++;
            switch (e) {
            case '"': c = '"'; break;
            case '\\': c = '\\'; break;
            case '/': c = '/'; break;
            case 'b': c = '\b'; break;
            case 'f': c = '\f'; break;
            case 'n': c = '\n'; break;
            case 'r': c = '\r'; break;
            case 't': c = '\t'; break;
            case 'u':
                if (json_hex4(j, &c))
                    return -1;
                if (c >= 0xD800 && c < 0xDC00 && j->p + 6 <= j->end && j->p[0] == '\\' &&
                    j->p[1] == 'u') {
                    unsigned long lo;
                    Json k = {j->p + 2, j->end};
                    if (!json_hex4(&k, &lo) && lo >= 0xDC00 && lo < 0xE000) {
                        c = 0x10000 + ((c - 0xD800) << 10) + (lo - 0xDC00);
                        j->p = k.p;
                    }
                }
                pos = utf8_put(out, pos, cap, c);
                continue;
            default:
                return -1;
            }
        }
        if (out && pos + 1 < cap)
            out[pos] = (char)c;
        pos++;
    }
    if (j->p >= j->end)
        return -1;
    j->p++; /* closing quote */
    if (out && cap)
        out[pos < cap ? pos : cap - 1] = '\0';
    return (long)pos;
}

static int json_skip(Json *j, int depth);

static int json_skip_container(Json *j, char close, int depth)
{
    j->p++;
    json_ws(j);
    if (j->p < j->end && *j->p == close) {
        j->p++;
        return 0;
    }
    for (;;) {
        json_ws(j);
        if (close == '}') {
            if (json_string(j, NULL, 0) < 0)
                return -1;
            json_ws(j);
            if (j->p >= j->end || *j->p++ != ':')
                return -1;
        }
        if (json_skip(j, depth + 1))
            return -1;
        json_ws(j);
        if (j->p >= j->end)
            return -1;
        if (*j->p == ',') {
            j->p++;
            continue;
        }
        if (*j->p == close) {
            j->p++;
            return 0;
        }
        return -1;
    }
}

static int json_skip(Json *j, int depth)
{
    json_ws(j);
    if (j->p >= j->end || depth > 64)
        return -1;
    switch (*j->p) {
    case '"': return json_string(j, NULL, 0) < 0 ? -1 : 0;
    case '{': return json_skip_container(j, '}', depth);
    case '[': return json_skip_container(j, ']', depth);
    default: /* number, true, false, null */
        while (j->p < j->end && !strchr(",}] \t\r\n", *j->p))
            j->p++;
        return 0;
    }
}

/* The value at j->p into out: a string, or an array of strings joined with ", " (other
 * values: skipped, out left empty). */
static int json_text(Json *j, char *out, size_t cap)
{
    json_ws(j);
    out[0] = '\0';
    if (j->p < j->end && *j->p == '"')
        return json_string(j, out, cap) < 0 ? -1 : 0;
    if (j->p < j->end && *j->p == '[') {
        Json k = *j;
        size_t used = 0;
        k.p++;
        for (;;) {
            json_ws(&k);
            if (k.p < k.end && *k.p == '"') {
                char item[PATH_MAX];
                if (json_string(&k, item, sizeof item) < 0)
                    return -1;
                if (used + strlen(item) + 3 < cap) {
                    if (used)
                        strcpy(out + used, ", "), used += 2;
                    strcpy(out + used, item);
                    used += strlen(item);
                }
                json_ws(&k);
                if (k.p < k.end && *k.p == ',') {
                    k.p++;
                    continue;
                }
                if (k.p < k.end && *k.p == ']') {
                    j->p = k.p + 1;
                    return 0;
                }
            }
            break; /* not an array of strings: skip it whole */
        }
        out[0] = '\0';
    }
    return json_skip(j, 0);
}

/* Fill env's fields from the JSON text (env->json is set to a copy). 0, or -1 if it is not
 * a JSON object. */
static int parse_env(const char *text, size_t n, PyEnv *env)
{
    memset(env, 0, sizeof *env);
    Json j = {text, text + n};
    struct { const char *key; char *field; size_t cap; } fields[] = {
        {"format", env->format, sizeof env->format},
        {"abi", env->abi, sizeof env->abi},
        {"python_version", env->python_version, sizeof env->python_version},
        {"executable", env->executable, sizeof env->executable},
        {"libpython", env->libpython, sizeof env->libpython},
        {"stdlib", env->stdlib, sizeof env->stdlib},
        {"requires", env->requires, sizeof env->requires},
        {"kind", env->kind, sizeof env->kind},
        {"preload", env->preload, sizeof env->preload},
    };
    json_ws(&j);
    if (j.p >= j.end || *j.p != '{')
        return -1;
    j.p++;
    json_ws(&j);
    if (j.p < j.end && *j.p == '}')
        j.p++;
    else
        for (;;) {
            char key[64];
            json_ws(&j);
            if (json_string(&j, key, sizeof key) < 0)
                return -1;
            json_ws(&j);
            if (j.p >= j.end || *j.p++ != ':')
                return -1;
            size_t i, nf = sizeof fields / sizeof fields[0];
            for (i = 0; i < nf; i++)
                if (!strcmp(key, fields[i].key))
                    break;
            if (i < nf ? json_text(&j, fields[i].field, fields[i].cap) : json_skip(&j, 0))
                return -1;
            json_ws(&j);
            if (j.p < j.end && *j.p == ',') {
                j.p++;
                continue;
            }
            if (j.p < j.end && *j.p == '}')
                break;
            return -1;
        }
    env->json = malloc(n + 1);
    if (!env->json)
        return -1;
    memcpy(env->json, text, n);
    env->json[n] = '\0';
    return 0;
}

/* -- files and processes ------------------------------------------------------------------ */
static char *read_file(const char *path, size_t *n)
{
    FILE *f = fopen(path, "rb");
    if (!f)
        return NULL;
    size_t cap = 1 << 14, len = 0;
    char *buf = malloc(cap);
    while (buf) {
        size_t got = fread(buf + len, 1, cap - len - 1, f);
        len += got;
        if (len + 1 < cap)
            break;
        char *bigger = realloc(buf, cap *= 2);
        if (!bigger) {
            free(buf);
            buf = NULL;
        } else
            buf = bigger;
    }
    fclose(f);
    if (buf) {
        buf[len] = '\0';
        *n = len;
    }
    return buf;
}

static int is_file(const char *path)
{
    struct stat st;
    return path[0] && stat(path, &st) == 0 && S_ISREG(st.st_mode);
}

static int is_dir(const char *path)
{
    struct stat st;
    return path[0] && stat(path, &st) == 0 && S_ISDIR(st.st_mode);
}

/* Run `python -E probe` and return its standard output (malloc'ed), or NULL with a reason in
 * why.  A python without a slash is looked up on PATH. */
static char *run_probe(const char *python, const char *probe, size_t *n, char *why, size_t whyn)
{
    int fds[2];
    if (pipe(fds)) {
        snprintf(why, whyn, "pipe() failed: %s", strerror(errno));
        return NULL;
    }
    posix_spawn_file_actions_t actions;
    posix_spawn_file_actions_init(&actions);
    posix_spawn_file_actions_adddup2(&actions, fds[1], 1);
    posix_spawn_file_actions_addclose(&actions, fds[0]);
    posix_spawn_file_actions_addclose(&actions, fds[1]);
    char *argv[] = {(char *)python, "-E", (char *)probe, NULL};
    pid_t pid;
    int rc = strchr(python, '/') ? posix_spawn(&pid, python, &actions, NULL, argv, environ)
                                 : posix_spawnp(&pid, python, &actions, NULL, argv, environ);
    posix_spawn_file_actions_destroy(&actions);
    close(fds[1]);
    if (rc) {
        close(fds[0]);
        snprintf(why, whyn, "it cannot be run: %s", strerror(rc));
        return NULL;
    }
    size_t cap = 1 << 14, len = 0;
    char *buf = malloc(cap);
    for (;;) {
        if (buf && len + 1 >= cap) {
            char *bigger = realloc(buf, cap *= 2);
            if (!bigger) {
                free(buf);
                buf = NULL;
            } else
                buf = bigger;
        }
        char sink[4096];
        ssize_t got = buf ? read(fds[0], buf + len, cap - len - 1) : read(fds[0], sink, sizeof sink);
        if (got < 0 && errno == EINTR)
            continue;
        if (got <= 0)
            break;
        if (buf)
            len += (size_t)got;
    }
    close(fds[0]);
    int status = 0;
    pid_t waited;
    do
        waited = waitpid(pid, &status, 0);
    while (waited < 0 && errno == EINTR);
    if (waited == pid && !(WIFEXITED(status) && WEXITSTATUS(status) == 0)) {
        if (WIFEXITED(status) && WEXITSTATUS(status) == 127)
            snprintf(why, whyn, "it cannot be run (exit status 127: not found)");
        else if (WIFEXITED(status))
            snprintf(why, whyn, "`%s -E %s` exited with status %d", python, probe,
                     WEXITSTATUS(status));
        else
            snprintf(why, whyn, "`%s -E %s` was killed by signal %d", python, probe,
                     WIFSIGNALED(status) ? WTERMSIG(status) : 0);
        free(buf);
        return NULL;
    }
    if (!buf) {
        snprintf(why, whyn, "out of memory");
        return NULL;
    }
    buf[len] = '\0';
    *n = len;
    return buf;
}

/* The directory of this library's file, with a trailing slash ("" if unknown). */
static void own_directory(char *out, size_t cap)
{
    Dl_info info;
    out[0] = '\0';
    if (!dladdr((void *)&own_directory, &info) || !info.dli_fname)
        return;
    const char *slash = strrchr(info.dli_fname, '/');
    size_t dir = slash ? (size_t)(slash - info.dli_fname + 1) : 0;
    if (dir + 1 > cap)
        return;
    memcpy(out, info.dli_fname, dir);
    out[dir] = '\0';
}

/* resources/NAME of this FMU: beside binaries/linux64/ (where this library is), else in
 * resource_directory (fmuResourceLocation, decoded by instantiate_args.c). */
static void resource_path(const char *resource_directory, const char *name, char *out, size_t cap)
{
    char dir[PATH_MAX], resolved[PATH_MAX];
    own_directory(dir, sizeof dir);
    snprintf(out, cap, "%s../../resources/%s", dir, name);
    if (is_file(out)) {
        if (realpath(out, resolved))
            snprintf(out, cap, "%s", resolved);
        return;
    }
    if (resource_directory)
        snprintf(out, cap, "%s/%s", resource_directory, name);
}

/* -- the decision ------------------------------------------------------------------------- */
typedef int (*IntFn)(void);

/* Python (indented for the `if` it follows in BOOTSTRAP and HOST_CHECK): numba targets the
 * best of the CPUs a self-contained FMU's compiled core was compiled for (its record's
 * "numba_cpus": [name, [/proc/cpuinfo flags it needs]], best first, the last for any x86-64)
 * that this machine has; BISTABLE_ABSORBER_NUMBA_CPU names one of them instead. */
#define NUMBA_CPU_CHOICE \
    "def _bistable_absorber_cpu(env):\n" \
    "    import os\n" \
    "    try:\n" \
    "        with open('/proc/cpuinfo') as f:\n" \
    "            have = set(next(l for l in f if l.startswith('flags')).split(':')[1].split())\n" \
    "    except Exception:\n" \
    "        have = set()\n" \
    "    forced = os.environ.get('BISTABLE_ABSORBER_NUMBA_CPU')\n" \
    "    cpus = env['numba_cpus']\n" \
    "    os.environ['NUMBA_CPU_NAME'] = next(\n" \
    "        (c for c, needs in cpus if (c == forced if forced else set(needs) <= have)),\n" \
    "        cpus[-1][0])\n" \
    "    os.environ['NUMBA_CPU_FEATURES'] = ''\n" \
    "    os.environ.pop('NUMBA_CACHE_DIR', None)\n"

static const char BOOTSTRAP[] =
    NUMBA_CPU_CHOICE
    "def _bistable_absorber_start():\n"
    "    import sys\n"
    "    try:\n"
    "        import importlib.util, json\n"
    "        env = json.loads(sys._bistable_absorber_env)\n"
    "        record = json.loads(sys._bistable_absorber_record or '{}')\n"
    "        first = [p for p in env.get('sys_path') or [] if isinstance(p, str)]\n"
    "        sys.path[:] = first + [p for p in sys.path if p not in first]\n"
    "        if env.get('numba_cpus'):\n" /* the CPUs its shipped compiled core is for */
    "            _bistable_absorber_cpu(env)\n"
    "        missing = [m for m in record.get('requires') or []\n"
    "                   if importlib.util.find_spec(m) is None]\n"
    "        sys._bistable_absorber_error = (\n"
    "            ('it lacks ' + ', '.join(missing) + ' (sys.path: ' + ', '.join(sys.path) + ')')\n"
    "            if missing else '')\n"
    "    except BaseException as exc:\n"
    "        sys._bistable_absorber_error = ('its start-up check failed: %s: %s'\n"
    "                                        % (type(exc).__name__, exc))\n"
    "_bistable_absorber_start()\n"
    "del _bistable_absorber_start, _bistable_absorber_cpu\n";

/* A self-contained FMU in a Python host: the host's interpreter runs it (one process, one
 * interpreter), its own packages where the host has them, the FMU's (its record's
 * site_packages, appended to sys.path) for those it lacks, if the host's Python is the
 * version they were built for; else the error names both versions. */
static const char HOST_CHECK[] =
    NUMBA_CPU_CHOICE
    "def _bistable_absorber_host():\n"
    "    import sys\n"
    "    try:\n"
    "        import importlib.util, json, os\n"
    "        env = json.loads(sys._bistable_absorber_env)\n"
    "        base = sys._bistable_absorber_base\n"
    "        need = [m for m in env.get('requires') or [] if importlib.util.find_spec(m) is None]\n"
    "        have = '%d.%d' % sys.version_info[:2]\n"
    "        error = ''\n"
    "        if need and have != env.get('abi'):\n"
    "            error = ('the host runs Python %s (%s), which lacks %s, and the packages this FMU '\n"
    "                     'carries are built for Python %s: run it in a Python %s host, in one '\n"
    "                     'that has %s installed, or in a host without Python (a C host)'\n"
    "                     % (sys.version.split()[0], sys.executable, ', '.join(need),\n"
    "                        env.get('python_version'), env.get('abi'), ', '.join(need)))\n"
    "        elif need:\n"
    "            if 'numba' in need and env.get('numba_cpus'):\n"
    "                _bistable_absorber_cpu(env)\n"
    "            sys.path += [os.path.join(base, p) for p in env.get('site_packages') or []]\n"
    "            importlib.invalidate_caches()\n"
    "            still = [m for m in need if importlib.util.find_spec(m) is None]\n"
    "            if still:\n"
    "                error = 'its own packages lack %s' % ', '.join(still)\n"
    "        sys._bistable_absorber_error = error\n"
    "    except BaseException as exc:\n"
    "        sys._bistable_absorber_error = ('its check of the host Python failed: %s: %s'\n"
    "                                        % (type(exc).__name__, exc))\n"
    "_bistable_absorber_host()\n"
    "del _bistable_absorber_host, _bistable_absorber_cpu\n";

/* Where the Python came from, for the messages. */
static char source[PATH_MAX + 128];

static int fail(const PyEnv *env, const char *fmt, ...)
    __attribute__((format(printf, 2, 3)));

static int fail(const PyEnv *env, const char *fmt, ...)
{
    char what[4096];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(what, sizeof what, fmt, ap);
    va_end(ap);
    const char *abi = env && env->abi[0] ? env->abi : "3";
    const char *requires = env && env->requires[0] ? env->requires : "numpy";
    if (env && !strcmp(env->kind, SELF_CONTAINED)) {
        snprintf(python_error, sizeof python_error,
                 "cannot start the Python this FMU carries: %s (%s; a self-contained FMU never "
                 "starts another Python, and %s is not read). It needs Linux x86-64 with the "
                 "glibc and CPU its documentation/runtime.html names; a damaged extraction is "
                 "the other cause: extract the FMU again.", what, source, OVERRIDE_VARIABLE);
        return -1;
    }
    snprintf(python_error, sizeof python_error,
             "cannot start the Python this FMU runs in: %s (the Python of %s). Set %s to a "
             "Python %s interpreter that has %s installed (a path such as "
             "/path/to/venv/bin/python, a virtual environment's directory, or a python_env.json "
             "file), or rebuild the FMU with that interpreter (build_fmu.py).",
             what, source, OVERRIDE_VARIABLE, abi, requires);
    return -1;
}

/* The description of the Python to start: the override's, else the record's.  0, or -1 with
 * python_error set. */
static int choose_python(const char *resource_directory, const PyEnv *record, PyEnv *env)
{
    const char *override = getenv(OVERRIDE_VARIABLE);
    char why[1024];
    if (!override || !override[0]) {
        *env = *record;
        return 0;
    }
    snprintf(source, sizeof source, "%s=%s", OVERRIDE_VARIABLE, override);
    size_t len = strlen(override), n = 0;
    char *text = NULL;
    if (len > 5 && !strcmp(override + len - 5, ".json")) {
        text = read_file(override, &n);
        if (!text)
            return fail(record, "cannot read the description %s: %s", override, strerror(errno));
    } else {
        char python[PATH_MAX], probe[PATH_MAX];
        snprintf(python, sizeof python, "%s", override);
        if (is_dir(override)) {
            const char *names[] = {"bin/python3", "bin/python"};
            python[0] = '\0';
            for (int i = 0; i < 2 && !python[0]; i++) {
                char candidate[PATH_MAX];
                snprintf(candidate, sizeof candidate, "%s/%s", override, names[i]);
                if (access(candidate, X_OK) == 0)
                    snprintf(python, sizeof python, "%s", candidate);
            }
            if (!python[0])
                return fail(record, "the directory %s has no bin/python3 or bin/python", override);
        } else if (strchr(override, '/') && access(override, X_OK) != 0) {
            return fail(record, "the interpreter %s %s", override,
                        errno == ENOENT ? "does not exist" : "cannot be run");
        }
        resource_path(resource_directory, ENV_PROBE, probe, sizeof probe);
        if (!is_file(probe))
            return fail(record, "the FMU has no resources/%s to describe %s with (%s)", ENV_PROBE,
                        python, probe);
        text = run_probe(python, probe, &n, why, sizeof why);
        if (!text)
            return fail(record, "the interpreter %s could not describe itself: %s", python, why);
    }
    if (parse_env(text, n, env) || strcmp(env->format, ENV_FORMAT)) {
        free(text);
        free(env->json);
        env->json = NULL;
        return fail(record, "%s does not describe a Python environment (expected a JSON object "
                    "with \"format\": \"%s\", as resources/%s)", override, ENV_FORMAT, ENV_RECORD);
    }
    free(text);
    snprintf(env->requires, sizeof env->requires, "%s", record->requires);
    return 0;
}

/* A self-contained FMU's record names its runtime relative to resources/ (the folder of the
 * record): make those paths absolute.  -1 (python_error set) where one does not fit. */
static int resolve_bundled(const char *record_path, PyEnv *env)
{
    char dir[PATH_MAX], joined[PATH_MAX];
    const char *slash = strrchr(record_path, '/');
    size_t n = slash ? (size_t)(slash - record_path) : 0;
    if (n + 1 > sizeof dir)
        return fail(env, "the path %s is too long", record_path);
    memcpy(dir, record_path, n);
    dir[n] = '\0';
    char *fields[] = {env->executable, env->libpython, env->stdlib};
    for (size_t i = 0; i < sizeof fields / sizeof fields[0]; i++) {
        if (!fields[i][0] || fields[i][0] == '/')
            continue;
        if ((size_t)snprintf(joined, sizeof joined, "%s/%s", dir, fields[i]) >= sizeof joined)
            return fail(env, "the path %s/%s is too long", dir, fields[i]);
        memcpy(fields[i], joined, strlen(joined) + 1);
    }
    return 0;
}

/* Load the libraries a self-contained runtime needs besides glibc (its record's "preload",
 * relative to the record's folder), so that its extension modules find them by soname. */
static int preload_bundled(const char *record_path, const PyEnv *env)
{
    char list[sizeof env->preload], path[PATH_MAX];
    const char *slash = strrchr(record_path, '/');
    int dir = slash ? (int)(slash - record_path) : 0;
    snprintf(list, sizeof list, "%s", env->preload);
    for (char *save = NULL, *item = strtok_r(list, ", ", &save); item;
         item = strtok_r(NULL, ", ", &save)) {
        snprintf(path, sizeof path, "%.*s/%s", dir, record_path, item);
        if (!dlopen(path, RTLD_NOW | RTLD_GLOBAL))
            return fail(env, "its library %s does not load: %s", path, dlerror());
    }
    return 0;
}

static void *py_symbol(void *lib, const char *name)
{
    return dlsym(lib ? lib : RTLD_DEFAULT, name);
}

/* A check in Python (BOOTSTRAP, HOST_CHECK) run with the values it reads as sys attributes
 * (names[i] = values[i], UTF-8 text, removed after); what it leaves in
 * sys._bistable_absorber_error (the empty string: passed) is copied into out, or why there
 * is none ("<what> raised", "<what> gave no answer").  -1 where lib (NULL: the process's
 * symbols) lacks the functions it needs.  The caller holds the GIL. */
static int run_check(void *lib, const char *code, const char *what, const char *const names[],
                     const char *const values[], int n, char *out, size_t cap)
{
    int (*run_string)(const char *) = (int (*)(const char *))py_symbol(lib, "PyRun_SimpleString");
    int (*sys_set)(const char *, void *) =
        (int (*)(const char *, void *))py_symbol(lib, "PySys_SetObject");
    void *(*sys_get)(const char *) = (void *(*)(const char *))py_symbol(lib, "PySys_GetObject");
    void *(*from_utf8)(const char *) = (void *(*)(const char *))py_symbol(lib, "PyUnicode_FromString");
    const char *(*as_utf8)(void *) = (const char *(*)(void *))py_symbol(lib, "PyUnicode_AsUTF8");
    void (*dec_ref)(void *) = (void (*)(void *))py_symbol(lib, "Py_DecRef");
    void (*err_clear)(void) = (void (*)(void))py_symbol(lib, "PyErr_Clear");
    if (!run_string || !sys_set || !sys_get || !from_utf8 || !as_utf8 || !dec_ref || !err_clear)
        return -1;
    for (int i = 0; i < n; i++) {
        void *text = from_utf8(values[i]); /* NULL (undecodable): the check says so */
        err_clear();
        sys_set(names[i], text);
        if (text)
            dec_ref(text);
    }
    if (run_string(code) != 0)
        snprintf(out, cap, "%s raised (traceback on stderr)", what);
    else {
        void *message = sys_get("_bistable_absorber_error"); /* borrowed */
        const char *text = message ? as_utf8(message) : NULL;
        if (!text)
            err_clear();
        snprintf(out, cap, text ? "%s" : "%s gave no answer", text ? text : what);
    }
    for (int i = 0; i < n; i++)
        sys_set(names[i], NULL);
    sys_set("_bistable_absorber_error", NULL);
    err_clear();
    return 0;
}

/* HOST_CHECK in the host's running interpreter (under the GIL).  0, or -1 with python_error
 * set. */
static int check_host_python(const char *record_path, const PyEnv *record)
{
    int (*gil_ensure)(void) = (int (*)(void))py_symbol(NULL, "PyGILState_Ensure");
    void (*gil_release)(int) = (void (*)(int))py_symbol(NULL, "PyGILState_Release");
    if (!gil_ensure || !gil_release)
        return fail(record, "the host's Python lacks the embedding functions this FMU uses");
    char base[PATH_MAX], check[4096] = "";
    const char *slash = strrchr(record_path, '/');
    snprintf(base, sizeof base, "%.*s", slash ? (int)(slash - record_path) : 0, record_path);
    const char *names[] = {"_bistable_absorber_env", "_bistable_absorber_base"};
    const char *values[] = {record->json ? record->json : "{}", base};
    int state = gil_ensure();
    int missing = run_check(NULL, HOST_CHECK, "its check of the host Python", names, values, 2,
                            check, sizeof check);
    gil_release(state);
    if (missing)
        return fail(record, "the host's Python lacks the embedding functions this FMU uses");
    return check[0] ? fail(record, "%s", check) : 0;
}

/* See the top of this file.  0 when fmi2Instantiate may go on (python_note says how), -1
 * with python_error set otherwise. */
static int start_python(const char *resource_directory)
{
    PyEnv record, env;
    char record_path[PATH_MAX], stdlib_landmark[PATH_MAX + 8];
    int result = -1;

    memset(&record, 0, sizeof record);
    memset(&env, 0, sizeof env);
    pthread_mutex_lock(&python_lock);
    if (python_started || python_failed) {
        result = python_started ? 0 : -1;
        goto done;
    }
    /* 1. a Python running in the process already */
    resource_path(resource_directory, ENV_RECORD, record_path, sizeof record_path);
    size_t n = 0;
    char *text = read_file(record_path, &n);
    IntFn is_initialized = (IntFn)dlsym(RTLD_DEFAULT, "Py_IsInitialized");
    if (is_initialized && is_initialized()) {
        if (text && !parse_env(text, n, &record) && !strcmp(record.kind, SELF_CONTAINED)) {
            snprintf(source, sizeof source, "the host process");
            if (check_host_python(record_path, &record)) {
                free(text);
                goto done;
            }
        }
        free(text);
        snprintf(python_note, sizeof python_note, "uses the Python already running in the "
                 "host process (%s is not read)", OVERRIDE_VARIABLE);
        python_started = 1;
        result = 0;
        goto done;
    }
    /* 2. which Python */
    snprintf(source, sizeof source, "the build, recorded in %s", record_path);
    if (!text || parse_env(text, n, &record) || strcmp(record.format, ENV_FORMAT)) {
        free(text);
        free(record.json);
        record.json = NULL;
        if (!getenv(OVERRIDE_VARIABLE) || !getenv(OVERRIDE_VARIABLE)[0]) {
            fail(NULL, "the FMU's record of it, %s, is missing or unreadable", record_path);
            goto done;
        }
        snprintf(record.format, sizeof record.format, "%s", ENV_FORMAT);
    } else
        free(text);
    int self_contained = !strcmp(record.kind, SELF_CONTAINED);
    if (self_contained) { /* its own runtime, whatever the machine has (no override) */
        snprintf(source, sizeof source, "the FMU's own runtime, recorded in %s", record_path);
        if (resolve_bundled(record_path, &record))
            goto done;
        env = record;
    } else if (choose_python(resource_directory, &record, &env))
        goto done;
    /* 3. its files */
    if (!env.executable[0] || !is_file(env.executable)) {
        fail(&env, "the interpreter %s does not exist", env.executable[0] ? env.executable : "(none)");
        goto done;
    }
    if (!env.libpython[0]) {
        fail(&env, "the interpreter %s has no shared libpython (built without --enable-shared)",
             env.executable);
        goto done;
    }
    if (!is_file(env.libpython)) {
        fail(&env, "its library %s does not exist", env.libpython);
        goto done;
    }
    snprintf(stdlib_landmark, sizeof stdlib_landmark, "%s/os.py", env.stdlib);
    if (!env.stdlib[0] || !is_file(stdlib_landmark)) {
        fail(&env, "its standard library %s does not exist", stdlib_landmark);
        goto done;
    }
    /* 4. libpython */
    void *lib = NULL;
    const char *(*get_version)(void) = NULL;
    if (is_initialized) { /* loaded, not running: that one or none */
        get_version = (const char *(*)(void))dlsym(RTLD_DEFAULT, "Py_GetVersion");
        const char *have = get_version ? get_version() : "?";
        size_t k = strlen(env.abi);
        if (!k || strncmp(have, env.abi, k) || have[k] != '.') {
            fail(&env, "the host process has another libpython loaded (Python %.20s), and a "
                 "process can hold one only; it needs Python %s", have, env.abi);
            goto done;
        }
    } else {
        if (self_contained && preload_bundled(record_path, &env))
            goto done;
        lib = dlopen(env.libpython, RTLD_NOW | RTLD_GLOBAL);
        if (!lib) {
            fail(&env, "its library %s does not load: %s", env.libpython, dlerror());
            goto done;
        }
        IntFn running = (IntFn)dlsym(lib, "Py_IsInitialized");
        if (running && running()) { /* the same libpython, running but loaded privately */
            snprintf(python_note, sizeof python_note, "uses the Python already running in the "
                     "host process (%s, loaded by the host with RTLD_LOCAL)", env.libpython);
            python_started = 1;
            result = 0;
            goto done;
        }
        get_version = (const char *(*)(void))dlsym(lib, "Py_GetVersion");
        const char *have = get_version ? get_version() : "?";
        size_t k = strlen(env.abi);
        if (k && (strncmp(have, env.abi, k) || have[k] != '.')) {
            fail(&env, "its library %s is Python %.20s, not %s", env.libpython, have, env.abi);
            goto done; /* stays loaded, unused */
        }
    }
    /* 5. start it */
    wchar_t *(*decode)(const char *, size_t *) =
        (wchar_t * (*)(const char *, size_t *)) py_symbol(lib, "Py_DecodeLocale");
    void (*set_program_name)(const wchar_t *) =
        (void (*)(const wchar_t *))py_symbol(lib, "Py_SetProgramName");
    void (*initialize_ex)(int) = (void (*)(int))py_symbol(lib, "Py_InitializeEx");
    void *(*save_thread)(void) = (void *(*)(void))py_symbol(lib, "PyEval_SaveThread");
    IntFn is_init = (IntFn)py_symbol(lib, "Py_IsInitialized");
    int *ignore_environment = (int *)py_symbol(lib, "Py_IgnoreEnvironmentFlag");
    int *unbuffered = (int *)py_symbol(lib, "Py_UnbufferedStdioFlag");
    int *no_user_site = (int *)py_symbol(lib, "Py_NoUserSiteDirectory");
    if (!decode || !set_program_name || !initialize_ex || !save_thread || !is_init ||
        !py_symbol(lib, "PyRun_SimpleString")) {
        fail(&env, "its library %s lacks the embedding functions this FMU uses "
             "(Py_SetProgramName, Py_InitializeEx, ...)", env.libpython);
        goto done;
    }
    static wchar_t *program_name; /* must outlive the interpreter */
    program_name = decode(env.executable, NULL);
    if (!program_name) {
        fail(&env, "the path %s cannot be decoded", env.executable);
        goto done;
    }
    if (ignore_environment)
        *ignore_environment = 1;
    if (unbuffered)
        *unbuffered = 1;
    if (self_contained && no_user_site) /* as `python -s`: not the user's site-packages */
        *no_user_site = 1;
    set_program_name(program_name);
    initialize_ex(0);
    if (!is_init()) {
        fail(&env, "Py_InitializeEx did not start it");
        goto done;
    }
    char check[4096] = "";
    const char *names[] = {"_bistable_absorber_env", "_bistable_absorber_record"};
    const char *values[] = {env.json ? env.json : "{}", record.json ? record.json : "{}"};
    if (run_check(lib, BOOTSTRAP, "its start-up check", names, values, 2, check, sizeof check))
        snprintf(check, sizeof check, "its library %s lacks PyRun_SimpleString, PySys_SetObject, "
                 "...", env.libpython);
    save_thread(); /* the GIL goes to whoever calls next (pythonfmu: PyGILState_Ensure) */
    if (check[0]) {
        fail(&env, "the interpreter %s started, but %s", env.executable, check);
        python_failed = 1; /* it runs now: nothing else can be started in this process */
        goto done;
    }
    const char *cpu = self_contained ? getenv("NUMBA_CPU_NAME") : NULL; /* set by BOOTSTRAP */
    snprintf(python_note, sizeof python_note, "started Python %s: %s (libpython %s), chosen by "
             "%s%s%s", env.python_version, env.executable, env.libpython, source,
             cpu ? "; its compiled core for the CPU " : "", cpu ? cpu : "");
    python_started = 1;
    result = 0;
done:
    free(record.json);
    if (env.json != record.json)
        free(env.json);
    pthread_mutex_unlock(&python_lock);
    return result;
}
