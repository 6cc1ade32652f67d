/*
 * bridge.c: the Python side of the airbearing FMI 2.0 co-simulation runtime.
 *
 * Loaded by loader.c once a libpython is in the process (the host's, or the recorded one
 * loaded with RTLD_GLOBAL); compiled against that Python's headers and not linked to it.
 * It runs a pythonfmu.Fmi2Slave subclass: the slave's methods (get_real, set_real, do_step,
 * _get_fmu_state, ...) are called with the same arguments pythonfmu passes, so the
 * authoring side is unchanged.
 *
 * What differs from pythonfmu's own binary:
 *  - the interpreter: if the process has none running, one is started from the recorded
 *    prefix with an isolated PyConfig (nothing read from PYTHONHOME, PYTHONPATH or PATH) and
 *    the recorded site-packages are added with site.addsitedir; it is never finalised;
 *  - errors: a Python exception returns fmi2Error with "<instance>: <FMI function>: <type>:
 *    <message>" through the host's logger, and the instance goes to the error state of
 *    FMI 2.0 (section 2.1.3; get functions, fmi2SetFMUstate, fmi2Reset and fmi2FreeInstance
 *    remain allowed). No reference is released that is still in use;
 *  - per call: the tuple of value references is built once per distinct set of references
 *    and kept; the list handed to set_* is reused while the slave keeps no reference to it;
 *    bound methods are looked up once per instance.
 * Build: gcc -std=c99 -O2 -fPIC -shared -fvisibility=hidden -I<python include> -I. bridge.c
 *        -o <model>_pybridge.so -Wl,-z,nodelete   (not linked to libpython)
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>

#include <math.h>

#include <pthread.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "ab_runtime.h"

#define EXPORT __attribute__((visibility("default")))

enum { S_INSTANTIATED, S_INIT, S_STEP, S_TERMINATED, S_ERROR };

enum {
    M_SETUP, M_ENTER, M_EXIT, M_STEP, M_TERMINATE,
    M_GET_R, M_GET_I, M_GET_B, M_GET_S, M_SET_R, M_SET_I, M_SET_B, M_SET_S,
    M_GET_STATE, M_SET_STATE, N_METHODS
};
static const char *const METHOD_NAMES[N_METHODS] = {
    "setup_experiment", "enter_initialization_mode", "exit_initialization_mode", "do_step", "terminate",
    "get_real", "get_integer", "get_boolean", "get_string", "set_real", "set_integer", "set_boolean", "set_string",
    "_get_fmu_state", "_set_fmu_state",
};

#define N_KEYS 64

typedef struct {
    size_t n;
    fmi2ValueReference *vr;
    PyObject *key;    /* tuple of int */
    PyObject *values; /* list reused for set_*, or NULL */
} vr_entry;

typedef struct {
    char *name;
    char *model;
    fmi2CallbackFunctions cb;
    int logging_on;
    char **categories;
    size_t n_categories;
    PyObject *cls, *kwargs, *inst, *log_queue;
    PyObject *method[N_METHODS];
    vr_entry keys[N_KEYS];
    int n_keys, last_hit, next_evict;
    PyObject *strings; /* bytes returned by the last fmi2GetString */
    int state;
    double last_successful_time;
    int wants_to_terminate;
} Slave;

#define STATE_MAGIC 0x41425354u /* "ABST" */
typedef struct {
    unsigned magic;
    int mode;         /* the instance's state when it was saved */
    PyObject *obj;    /* what _get_fmu_state returned */
    PyObject *bytes;  /* its serialisation, made by fmi2SerializedFMUstateSize */
} SavedState;

static pthread_mutex_t g_start_lock = PTHREAD_MUTEX_INITIALIZER;

/* ---------------------------------------------------------------- the GIL */

static __thread int t_pinned; /* this thread's Python thread state is kept */

/* PyGILState_Ensure, keeping the thread state of each calling thread for the life of the thread:
 * without that, a host thread that has none (a C host, libcosim's workers) would have one made
 * and destroyed in every call, which costs several microseconds. */
static inline PyGILState_STATE gil_enter(void)
{
    PyGILState_STATE g = PyGILState_Ensure();
    if (!t_pinned) {
        (void)PyGILState_Ensure(); /* never released: the thread state outlives this call */
        t_pinned = 1;
    }
    return g;
}

/* ---------------------------------------------------------------- logging */

static int category_enabled(const Slave *s, const char *category)
{
    if (!s->n_categories) return 1;
    for (size_t i = 0; i < s->n_categories; i++)
        if (category && !strcmp(s->categories[i], category)) return 1;
    return 0;
}

/* Errors and fatal messages always reach the host; the rest only with logging on (and the category enabled). */
static void log_msg(const Slave *s, fmi2Status status, const char *category, const char *msg)
{
    if (!s->cb.logger) return;
    if (status < fmi2Error && !(s->logging_on && category_enabled(s, category))) return;
    /* The message is passed as the format, with '%' doubled: a C host that formats it prints it as
     * it is, and a host that cannot read varargs (fmpy's ctypes logger) still gets the text. */
    size_t n = 0, len = strlen(msg);
    char stack[4096], *buf = len * 2 + 1 <= sizeof stack ? stack : malloc(len * 2 + 1);
    if (!buf) return;
    for (const char *p = msg; *p; p++) {
        if (*p == '%') buf[n++] = '%';
        buf[n++] = *p;
    }
    buf[n] = '\0';
    s->cb.logger(s->cb.componentEnvironment, s->name, status, category ? category : "", buf);
    if (buf != stack) free(buf);
}

static void log_fmt(const Slave *s, fmi2Status status, const char *category, const char *fmt, ...)
{
    char msg[2048];
    va_list args;
    va_start(args, fmt);
    vsnprintf(msg, sizeof msg, fmt, args);
    va_end(args);
    log_msg(s, status, category, msg);
}

/* Forward the slave's queued LogMsg(status, category, msg) entries and empty the queue. GIL held. */
/* Pass the slave's queued log messages to the host; how many were errors (fmi2Error or worse). */
static int drain_log(Slave *s)
{
    int errors = 0;
    PyObject *q = s->log_queue;
    if (!q || !PyList_Check(q) || PyList_GET_SIZE(q) == 0) return 0;
    PyObject *type, *value, *tb;
    PyErr_Fetch(&type, &value, &tb); /* keep a pending exception for the caller */
    Py_ssize_t n = PyList_GET_SIZE(q);
    for (Py_ssize_t i = 0; i < n; i++) {
        PyObject *item = PyList_GET_ITEM(q, i);
        PyObject *st = PyObject_GetAttrString(item, "status");
        PyObject *cat = PyObject_GetAttrString(item, "category");
        PyObject *msg = PyObject_GetAttrString(item, "msg");
        long status = st ? PyLong_AsLong(st) : (long)fmi2OK;
        const char *c = (cat && PyUnicode_Check(cat)) ? PyUnicode_AsUTF8(cat) : NULL;
        PyObject *text = msg ? PyObject_Str(msg) : NULL;
        const char *m = text ? PyUnicode_AsUTF8(text) : NULL;
        if (status < fmi2OK || status > fmi2Fatal) status = fmi2OK;
        if (m) {
            log_msg(s, (fmi2Status)status, c, m);
            if (status >= fmi2Error) errors++;
        }
        PyErr_Clear();
        Py_XDECREF(st);
        Py_XDECREF(cat);
        Py_XDECREF(msg);
        Py_XDECREF(text);
    }
    PyList_SetSlice(q, 0, n, NULL);
    PyErr_Clear();
    PyErr_Restore(type, value, tb);
    return errors;
}

/* The pending Python exception as one line, "Type: message"; cleared. GIL held. */
static void exception_text(char *out, size_t size, char **traceback_out)
{
    PyObject *type, *value, *tb;
    PyErr_Fetch(&type, &value, &tb);
    PyErr_NormalizeException(&type, &value, &tb);
    if (traceback_out) *traceback_out = NULL;
    const char *tname = type ? ((PyTypeObject *)type)->tp_name : "unknown error";
    PyObject *text = value ? PyObject_Str(value) : NULL;
    const char *t = text ? PyUnicode_AsUTF8(text) : NULL;
    PyErr_Clear();
    if (t && *t) snprintf(out, size, "%s: %s", tname, t);
    else snprintf(out, size, "%s", tname);
    if (traceback_out && type) {
        PyObject *mod = PyImport_ImportModule("traceback");
        PyObject *lines = mod ? PyObject_CallMethod(mod, "format_exception", "OOO", type, value ? value : Py_None,
                                                    tb ? tb : Py_None) : NULL;
        PyObject *empty = PyUnicode_FromString("");
        PyObject *joined = (lines && empty) ? PyUnicode_Join(empty, lines) : NULL;
        const char *j = joined ? PyUnicode_AsUTF8(joined) : NULL;
        if (j) *traceback_out = strdup(j);
        Py_XDECREF(mod);
        Py_XDECREF(lines);
        Py_XDECREF(empty);
        Py_XDECREF(joined);
        PyErr_Clear();
    }
    Py_XDECREF(text);
    Py_XDECREF(type);
    Py_XDECREF(value);
    Py_XDECREF(tb);
}

/* A Python exception in the slave: fmi2Error, the message to the host, the instance in the error state. */
static fmi2Status py_error(Slave *s, const char *where)
{
    char text[1600];
    char *tb = NULL;
    /* a call the slave refused as not allowed (fmus/fmi_base.py FmiUsageError: an output set, a fixed
     * parameter set in step mode) leaves the instance in its state, as the runtime's own refusals do */
    PyObject *type, *value, *trace;
    PyErr_Fetch(&type, &value, &trace);
    if (type && PyObject_HasAttrString(type, "keeps_fmu_state")) {
        PyObject *str = value ? PyObject_Str(value) : NULL;
        const char *msg = str ? PyUnicode_AsUTF8(str) : NULL;
        log_fmt(s, fmi2Error, "logStatusError", "%s: %s", s->name, msg ? msg : "a call that is not allowed");
        Py_XDECREF(str);
        Py_XDECREF(type);
        Py_XDECREF(value);
        Py_XDECREF(trace);
        PyErr_Clear();
        drain_log(s);
        return fmi2Error;
    }
    PyErr_Restore(type, value, trace);
    exception_text(text, sizeof text, s->logging_on ? &tb : NULL);
    /* a slave that logged the failure itself (fmus/fmi_base.py: one readable line, then its traceback) is not
     * repeated, nor is its traceback */
    int logged = drain_log(s) != 0;
    if (!logged)
        log_fmt(s, fmi2Error, "logStatusError", "%s: %s failed: %s", s->name, where, text);
    if (tb) {
        if (!logged) log_msg(s, fmi2OK, "logAll", tb);
        free(tb);
    }
    s->state = S_ERROR;
    return fmi2Error;
}

static fmi2Status misuse(Slave *s, const char *fmt, ...)
{
    char msg[1024];
    va_list args;
    va_start(args, fmt);
    vsnprintf(msg, sizeof msg, fmt, args);
    va_end(args);
    log_fmt(s, fmi2Error, "logStatusError", "%s: %s", s->name, msg);
    return fmi2Error;
}

#define NOT_AFTER_ERROR(s, fn)                                                                           \
    do {                                                                                                 \
        if ((s)->state == S_ERROR)                                                                       \
            return misuse((s), "%s is not allowed after an error: call fmi2SetFMUstate, fmi2Reset or "   \
                               "fmi2FreeInstance (FMI 2.0, section 2.1.3)", fn);                         \
    } while (0)

static const char *STATE_NAMES[] = {"the instantiated state", "initialization mode", "step mode",
                                     "the terminated state", "the error state"};

/* A call that FMI 2.0's co-simulation state machine (section 4.2.4) does not allow in the instance's state:
 * fmi2Error naming the call, the state and what comes first; the instance keeps its state. */
#define ONLY_IN(s, fn, wanted, first)                                                                    \
    do {                                                                                                 \
        NOT_AFTER_ERROR(s, fn);                                                                          \
        if ((s)->state != (wanted))                                                                      \
            return misuse((s), "%s is not allowed in %s: %s (FMI 2.0, section 4.2.4)", fn,               \
                          STATE_NAMES[(s)->state], first);                                               \
    } while (0)

/* ---------------------------------------------------------------- the interpreter */

static int add_site_dirs(const ab_config *cfg, char *err, size_t size)
{
    PyObject *site = PyImport_ImportModule("site");
    if (!site) {
        char text[512];
        exception_text(text, sizeof text, NULL);
        snprintf(err, size, "cannot import site in the Python at %s (%s)", cfg->home, text);
        return -1;
    }
    for (int i = 0; i < cfg->n_site; i++) {
        if (access(cfg->site[i], R_OK) != 0) {
            snprintf(err, size, "the site-packages %s named in %s does not exist: install the FMU's Python "
                     "environment there, or name another in $AIRBEARING_FMU_PYTHON", cfg->site[i], cfg->config_source);
            Py_DECREF(site);
            return -1;
        }
        PyObject *r = PyObject_CallMethod(site, "addsitedir", "s", cfg->site[i]);
        if (!r) {
            char text[512];
            exception_text(text, sizeof text, NULL);
            snprintf(err, size, "site.addsitedir(%s) failed: %s", cfg->site[i], text);
            Py_DECREF(site);
            return -1;
        }
        Py_DECREF(r);
    }
    Py_DECREF(site);
    return 0;
}

static int g_started_python; /* this runtime started the interpreter (a host without Python of its own) */

/* Start an interpreter if the process has none. It is never finalised. 0 or -1 with err. */
static int ensure_python(const ab_config *cfg, char *err, size_t size)
{
    if (Py_IsInitialized()) return 0;
    g_started_python = 1;
    char probe[AB_PATH + 64];
    snprintf(probe, sizeof probe, "%s/lib", cfg->home);
    if (access(probe, R_OK) != 0) {
        snprintf(err, size, "the Python prefix %s named in %s does not exist: install that Python, or name "
                 "another in $AIRBEARING_FMU_PYTHON", cfg->home, cfg->config_source);
        return -1;
    }
    PyConfig config;
    PyConfig_InitIsolatedConfig(&config);
    config.site_import = 0;              /* the recorded site-packages are added below, nothing else */
    config.install_signal_handlers = 0;  /* the host's signals stay the host's */
    config.parse_argv = 0;
    PyStatus status = PyConfig_SetBytesString(&config, &config.home, cfg->home);
    if (!PyStatus_Exception(status)) status = Py_InitializeFromConfig(&config);
    PyConfig_Clear(&config);
    if (PyStatus_Exception(status)) {
        snprintf(err, size, "cannot start the Python at %s (%s%s%s)", cfg->home, status.func ? status.func : "",
                 status.func ? ": " : "", status.err_msg ? status.err_msg : "unknown error");
        return -1;
    }
    int rc = add_site_dirs(cfg, err, size);
    PyEval_SaveThread(); /* release the GIL: every call takes it with PyGILState_Ensure, from any thread */
    return rc;
}

/* ---------------------------------------------------------------- instances */

static void release_methods(Slave *s)
{
    for (int i = 0; i < N_METHODS; i++) Py_CLEAR(s->method[i]);
    Py_CLEAR(s->log_queue);
}

/* Create the slave object and look up its methods. GIL held. 0, or -1 with a Python exception. */
static int make_instance(Slave *s, const char **where)
{
    *where = "creating the slave";
    PyObject *args = PyTuple_New(0);
    if (!args) return -1;
    PyObject *inst = PyObject_Call(s->cls, args, s->kwargs);
    Py_DECREF(args);
    if (!inst) return -1;
    /* this runtime releases no reference twice after an exception (pythonfmu 0.7's does: fmus/fmi_base.py) */
    if (PyObject_SetAttrString(inst, "_airbearing_runtime", Py_True) != 0) PyErr_Clear();
    *where = "looking up the slave's methods";
    PyObject *method[N_METHODS] = {0};
    for (int i = 0; i < N_METHODS; i++) {
        method[i] = PyObject_GetAttrString(inst, METHOD_NAMES[i]);
        if (!method[i]) {
            for (int j = 0; j < i; j++) Py_DECREF(method[j]);
            Py_DECREF(inst);
            return -1;
        }
    }
    PyObject *queue = PyObject_CallMethod(inst, "_get_log_queue", NULL);
    if (!queue) {
        PyErr_Clear();
        queue = PyObject_GetAttrString(inst, "log_queue");
        if (!queue) PyErr_Clear();
    }
    release_methods(s);
    Py_XSETREF(s->inst, inst);
    memcpy(s->method, method, sizeof method);
    s->log_queue = queue;
    return 0;
}

static void free_slave(Slave *s)
{
    release_methods(s);
    Py_CLEAR(s->inst);
    Py_CLEAR(s->cls);
    Py_CLEAR(s->kwargs);
    Py_CLEAR(s->strings);
    for (int i = 0; i < s->n_keys; i++) {
        Py_CLEAR(s->keys[i].key);
        Py_CLEAR(s->keys[i].values);
        free(s->keys[i].vr);
    }
    for (size_t i = 0; i < s->n_categories; i++) free(s->categories[i]);
    free(s->categories);
    free(s->name);
    free(s->model);
    free(s);
}

static fmi2Component instantiate(const ab_config *cfg, fmi2String instanceName, fmi2String fmuGUID,
                                 const fmi2CallbackFunctions *functions, fmi2Boolean visible, fmi2Boolean loggingOn)
{
    Slave *s = calloc(1, sizeof *s);
    if (!s) return NULL;
    s->name = strdup(instanceName ? instanceName : "");
    s->model = strdup(cfg->model);
    if (functions) s->cb = *functions;
    s->logging_on = loggingOn == fmi2True;
    if (!s->name || !s->model) {
        free(s->name);
        free(s->model);
        free(s);
        return NULL;
    }
    if (cfg->guid[0] && (!fmuGUID || strcmp(fmuGUID, cfg->guid) != 0)) {
        misuse(s, "fmi2Instantiate: GUID %s is not this FMU's (%s %s): use the model description of the same "
                  "FMU file", fmuGUID ? fmuGUID : "(null)", cfg->model, cfg->guid);
        free_slave(s);
        return NULL;
    }
    char err[3 * AB_PATH];
    pthread_mutex_lock(&g_start_lock);
    int rc = ensure_python(cfg, err, sizeof err);
    pthread_mutex_unlock(&g_start_lock);
    if (rc != 0) {
        misuse(s, "fmi2Instantiate: %s", err);
        free_slave(s); /* no Python object was made */
        return NULL;
    }
    PyGILState_STATE gil = gil_enter();
    const char *where = "adding the resources folder to sys.path";
    PyObject *sys_path = PySys_GetObject("path"); /* borrowed */
    PyObject *res = PyUnicode_DecodeFSDefault(cfg->resources);
    PyObject *module = NULL;
    int ok = 0;
    if (sys_path && res) {
        int present = PySequence_Contains(sys_path, res);
        if (present == 0) present = PyList_Insert(sys_path, 0, res) == 0 ? 1 : -1;
        if (present == 1) {
            where = "importing the slave's module";
            module = PyImport_ImportModule(cfg->module);
            if (module) {
                where = "finding the slave class";
                s->cls = PyObject_GetAttrString(module, cfg->class_name);
                s->kwargs = s->cls ? Py_BuildValue("{s:s,s:O,s:O}", "instance_name", s->name, "resources", res,
                                                   "visible", visible ? Py_True : Py_False) : NULL;
                ok = s->kwargs && make_instance(s, &where) == 0;
            }
        }
    }
    if (!ok) {
        char text[1600];
        char *tb = NULL;
        int missing = PyErr_ExceptionMatches(PyExc_ModuleNotFoundError);
        exception_text(text, sizeof text, s->logging_on ? &tb : NULL);
        drain_log(s);
        /* a package the slave imports is not installed where this interpreter looks: say which interpreter */
        const char *hint = !missing ? "" : g_started_python
            ? " (install it in the FMU's Python, named in resources/airbearing_runtime.cfg, or name another Python "
              "in $AIRBEARING_FMU_PYTHON)"
            : " (in a Python host the FMU runs in the host's own interpreter, whatever the FMU recorded: install the "
              "package in the Python that runs the host)";
        misuse(s, "fmi2Instantiate: %s (%s.%s from %s) failed: %s%s", where, cfg->module, cfg->class_name,
               cfg->resources, text, hint);
        if (tb) {
            log_msg(s, fmi2OK, "logAll", tb);
            free(tb);
        }
        Py_XDECREF(module);
        Py_XDECREF(res);
        free_slave(s);
        PyGILState_Release(gil);
        return NULL;
    }
    drain_log(s);
    Py_XDECREF(module);
    Py_XDECREF(res);
    s->state = S_INSTANTIATED;
    PyGILState_Release(gil);
    return s;
}

static void freeInstance(fmi2Component c)
{
    Slave *s = c;
    if (!s) return;
    if (!Py_IsInitialized()) {
        /* a Python host that has already finalised its interpreter (a free from an exit handler):
         * the Python objects are gone with it; release only the C side */
        memset(s->method, 0, sizeof s->method);
        s->inst = s->cls = s->kwargs = s->log_queue = s->strings = NULL;
        for (int i = 0; i < s->n_keys; i++) s->keys[i].key = s->keys[i].values = NULL;
        free_slave(s);
        return;
    }
    PyGILState_STATE gil = gil_enter();
    drain_log(s);
    free_slave(s);
    PyGILState_Release(gil);
}

static fmi2Status setDebugLogging(fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cats[])
{
    Slave *s = c;
    for (size_t i = 0; i < s->n_categories; i++) free(s->categories[i]);
    free(s->categories);
    s->categories = NULL;
    s->n_categories = 0;
    s->logging_on = on == fmi2True;
    if (n && cats) {
        s->categories = calloc(n, sizeof *s->categories);
        if (!s->categories) return fmi2Error;
        for (size_t i = 0; i < n; i++)
            if (cats[i] && (s->categories[s->n_categories] = strdup(cats[i]))) s->n_categories++;
    }
    return fmi2OK;
}

/* ---------------------------------------------------------------- calls */

/* Call a bound method with nargs arguments (GIL held); steals nothing. NULL with an exception on failure. */
static inline PyObject *call(PyObject *method, PyObject *a, PyObject *b, size_t nargs)
{
    PyObject *args[3] = {NULL, a, b};
    return PyObject_Vectorcall(method, args + 1, nargs | PY_VECTORCALL_ARGUMENTS_OFFSET, NULL);
}

static fmi2Status call_simple(Slave *s, int m, const char *fn, int new_state)
{
    NOT_AFTER_ERROR(s, fn);
    PyGILState_STATE gil = gil_enter();
    PyObject *r = call(s->method[m], NULL, NULL, 0);
    fmi2Status status = fmi2OK;
    if (!r) status = py_error(s, fn);
    else {
        Py_DECREF(r);
        drain_log(s);
        if (new_state >= 0) s->state = new_state;
    }
    PyGILState_Release(gil);
    return status;
}

static fmi2Status setupExperiment(fmi2Component c, fmi2Boolean tolDef, fmi2Real tol, fmi2Real t0,
                                  fmi2Boolean stopDef, fmi2Real stop)
{
    Slave *s = c;
    ONLY_IN(s, "fmi2SetupExperiment", S_INSTANTIATED, "it comes before fmi2EnterInitializationMode");
    PyGILState_STATE gil = gil_enter();
    PyObject *args[4] = {NULL, PyFloat_FromDouble(t0), stopDef ? PyFloat_FromDouble(stop) : Py_NewRef(Py_None),
                         tolDef ? PyFloat_FromDouble(tol) : Py_NewRef(Py_None)};
    fmi2Status status = fmi2OK;
    PyObject *r = (args[1] && args[2] && args[3])
                      ? PyObject_Vectorcall(s->method[M_SETUP], args + 1, 3 | PY_VECTORCALL_ARGUMENTS_OFFSET, NULL)
                      : NULL;
    for (int i = 1; i < 4; i++) Py_XDECREF(args[i]);
    if (!r) status = py_error(s, "fmi2SetupExperiment");
    else {
        Py_DECREF(r);
        drain_log(s);
    }
    PyGILState_Release(gil);
    return status;
}

static fmi2Status enterInitializationMode(fmi2Component c)
{
    ONLY_IN((Slave *)c, "fmi2EnterInitializationMode", S_INSTANTIATED,
            "it comes once, after fmi2Instantiate or fmi2Reset");
    return call_simple(c, M_ENTER, "fmi2EnterInitializationMode", S_INIT);
}

static fmi2Status exitInitializationMode(fmi2Component c)
{
    ONLY_IN((Slave *)c, "fmi2ExitInitializationMode", S_INIT, "call fmi2EnterInitializationMode first");
    return call_simple(c, M_EXIT, "fmi2ExitInitializationMode", S_STEP);
}

static fmi2Status terminate(fmi2Component c)
{
    return call_simple(c, M_TERMINATE, "fmi2Terminate", S_TERMINATED);
}

static fmi2Status reset(fmi2Component c)
{
    Slave *s = c;
    PyGILState_STATE gil = gil_enter();
    const char *where;
    fmi2Status status = fmi2OK;
    drain_log(s);
    if (make_instance(s, &where) != 0) status = py_error(s, "fmi2Reset");
    else {
        Py_CLEAR(s->strings);
        s->state = S_INSTANTIATED;
        s->wants_to_terminate = 0;
        s->last_successful_time = 0.0;
        drain_log(s);
    }
    PyGILState_Release(gil);
    return status;
}

static fmi2Status doStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean noSetPrior)
{
    (void)noSetPrior;
    Slave *s = c;
    ONLY_IN(s, "fmi2DoStep", S_STEP,
            s->state == S_TERMINATED ? "the instance was terminated (fmi2Reset starts it again)"
                                     : "call fmi2EnterInitializationMode and fmi2ExitInitializationMode first");
    if (!(h > 0.0 && isfinite(h)) || !isfinite(t))
        return misuse(s, "fmi2DoStep: communicationStepSize %g at currentCommunicationPoint %g: the step must be a "
                         "finite number of seconds > 0 from a finite time", h, t);
    PyGILState_STATE gil = gil_enter();
    PyObject *pt = PyFloat_FromDouble(t), *ph = PyFloat_FromDouble(h);
    PyObject *r = (pt && ph) ? call(s->method[M_STEP], pt, ph, 2) : NULL;
    Py_XDECREF(pt);
    Py_XDECREF(ph);
    fmi2Status status = fmi2OK;
    int done = r ? PyObject_IsTrue(r) : -1;
    Py_XDECREF(r);
    if (done < 0) status = py_error(s, "fmi2DoStep");
    else {
        drain_log(s);
        if (done) s->last_successful_time = t + h;
        else {
            /* do_step returned False: the step was not completed (FMI 2.0: fmi2Discard) */
            s->last_successful_time = t;
            s->wants_to_terminate = 1;
            status = fmi2Discard;
        }
    }
    PyGILState_Release(gil);
    return status;
}

static fmi2Status cancelStep(fmi2Component c)
{
    return misuse(c, "fmi2CancelStep is not supported (the FMU does not run asynchronously)");
}

/* The cached tuple of value references (and the entry holding it). GIL held. NULL with an exception. */
static vr_entry *vr_key(Slave *s, const fmi2ValueReference vr[], size_t n)
{
    const size_t bytes = n * sizeof *vr;
    vr_entry *e = &s->keys[s->last_hit];
    if (s->n_keys && e->n == n && !memcmp(e->vr, vr, bytes)) return e;
    for (int i = 0; i < s->n_keys; i++) {
        e = &s->keys[i];
        if (e->n == n && !memcmp(e->vr, vr, bytes)) {
            s->last_hit = i;
            return e;
        }
    }
    PyObject *key = PyTuple_New((Py_ssize_t)n);
    fmi2ValueReference *copy = malloc(bytes ? bytes : 1);
    if (!key || !copy) {
        Py_XDECREF(key);
        free(copy);
        if (!PyErr_Occurred()) PyErr_NoMemory();
        return NULL;
    }
    for (size_t i = 0; i < n; i++) {
        PyObject *v = PyLong_FromUnsignedLong(vr[i]);
        if (!v) {
            Py_DECREF(key);
            free(copy);
            return NULL;
        }
        PyTuple_SET_ITEM(key, (Py_ssize_t)i, v);
    }
    memcpy(copy, vr, bytes);
    int slot;
    if (s->n_keys < N_KEYS) slot = s->n_keys++;
    else {
        slot = s->next_evict;
        s->next_evict = (s->next_evict + 1) % N_KEYS;
        Py_CLEAR(s->keys[slot].key);
        Py_CLEAR(s->keys[slot].values);
        free(s->keys[slot].vr);
    }
    e = &s->keys[slot];
    e->n = n;
    e->vr = copy;
    e->key = key;
    e->values = NULL;
    s->last_hit = slot;
    return e;
}

/* The list to pass the values in: the entry's, reused when the slave kept no reference to it. */
static PyObject *values_list(vr_entry *e)
{
    if (e->values && Py_REFCNT(e->values) == 1 && PyList_GET_SIZE(e->values) == (Py_ssize_t)e->n) return e->values;
    Py_CLEAR(e->values);
    e->values = PyList_New((Py_ssize_t)e->n);
    if (e->values)
        for (size_t i = 0; i < e->n; i++) PyList_SET_ITEM(e->values, (Py_ssize_t)i, Py_NewRef(Py_None));
    return e->values;
}

static inline void put(PyObject *list, size_t i, PyObject *v)
{
    PyObject *old = PyList_GET_ITEM(list, (Py_ssize_t)i);
    PyList_SET_ITEM(list, (Py_ssize_t)i, v);
    Py_DECREF(old);
}

typedef enum { K_REAL, K_INTEGER, K_BOOLEAN, K_STRING } kind_t;

static fmi2Status get_values(Slave *s, int m, const char *fn, kind_t kind, const fmi2ValueReference vr[],
                             size_t n, void *out)
{
    if (n == 0) return fmi2OK;
    PyGILState_STATE gil = gil_enter();
    fmi2Status status = fmi2OK;
    vr_entry *e = vr_key(s, vr, n);
    PyObject *r = e ? call(s->method[m], e->key, NULL, 1) : NULL;
    PyObject *seq = r ? PySequence_Fast(r, "the slave's getter did not return a sequence") : NULL;
    if (!seq) {
        status = py_error(s, fn);
        goto done;
    }
    if ((size_t)PySequence_Fast_GET_SIZE(seq) != n) {
        PyErr_Format(PyExc_ValueError, "%s returned %zd values for %zu value references", METHOD_NAMES[m],
                     PySequence_Fast_GET_SIZE(seq), n);
        status = py_error(s, fn);
        goto done;
    }
    PyObject **items = PySequence_Fast_ITEMS(seq);
    if (kind == K_STRING) {
        PyObject *keep = PyList_New((Py_ssize_t)n);
        if (!keep) {
            status = py_error(s, fn);
            goto done;
        }
        for (size_t i = 0; i < n; i++) {
            PyObject *b = PyUnicode_Check(items[i]) ? PyUnicode_AsUTF8String(items[i]) : NULL;
            if (!b) {
                if (!PyErr_Occurred()) PyErr_Format(PyExc_TypeError, "value %zu is not a str", i);
                Py_DECREF(keep);
                status = py_error(s, fn);
                goto done;
            }
            PyList_SET_ITEM(keep, (Py_ssize_t)i, b);
            ((fmi2String *)out)[i] = PyBytes_AS_STRING(b);
        }
        Py_XSETREF(s->strings, keep); /* valid until the next fmi2GetString of this instance */
    } else {
        for (size_t i = 0; i < n; i++) {
            PyObject *v = items[i];
            if (kind == K_REAL) {
                double d = PyFloat_CheckExact(v) ? PyFloat_AS_DOUBLE(v) : PyFloat_AsDouble(v);
                if (d == -1.0 && PyErr_Occurred()) {
                    status = py_error(s, fn);
                    goto done;
                }
                ((fmi2Real *)out)[i] = d;
            } else if (kind == K_INTEGER) {
                long x = PyLong_AsLong(v);
                if (x == -1 && PyErr_Occurred()) {
                    status = py_error(s, fn);
                    goto done;
                }
                ((fmi2Integer *)out)[i] = (fmi2Integer)x;
            } else {
                int b = PyObject_IsTrue(v);
                if (b < 0) {
                    status = py_error(s, fn);
                    goto done;
                }
                ((fmi2Boolean *)out)[i] = b ? fmi2True : fmi2False;
            }
        }
    }
    drain_log(s);
done:
    Py_XDECREF(seq);
    Py_XDECREF(r);
    PyGILState_Release(gil);
    return status;
}

static fmi2Status set_values(Slave *s, int m, const char *fn, kind_t kind, const fmi2ValueReference vr[],
                             size_t n, const void *in)
{
    NOT_AFTER_ERROR(s, fn);
    if (n == 0) return fmi2OK;
    PyGILState_STATE gil = gil_enter();
    fmi2Status status = fmi2OK;
    vr_entry *e = vr_key(s, vr, n);
    PyObject *list = e ? values_list(e) : NULL;
    if (!list) {
        status = py_error(s, fn);
        goto done;
    }
    for (size_t i = 0; i < n; i++) {
        PyObject *v;
        switch (kind) {
        case K_REAL: v = PyFloat_FromDouble(((const fmi2Real *)in)[i]); break;
        case K_INTEGER: v = PyLong_FromLong(((const fmi2Integer *)in)[i]); break;
        case K_BOOLEAN: v = PyBool_FromLong(((const fmi2Boolean *)in)[i]); break;
        default: {
            const char *str = ((const fmi2String *)in)[i];
            v = PyUnicode_FromString(str ? str : "");
        }
        }
        if (!v) {
            status = py_error(s, fn);
            goto done;
        }
        put(list, i, v);
    }
    PyObject *r = call(s->method[m], e->key, list, 2);
    if (!r) status = py_error(s, fn);
    else {
        Py_DECREF(r);
        drain_log(s);
    }
done:
    PyGILState_Release(gil);
    return status;
}

#define GETTER(NAME, M, FN, KIND, T)                                                                     \
    static fmi2Status NAME(fmi2Component c, const fmi2ValueReference vr[], size_t n, T v[])             \
    {                                                                                                    \
        return get_values(c, M, FN, KIND, vr, n, v);                                                     \
    }
#define SETTER(NAME, M, FN, KIND, T)                                                                     \
    static fmi2Status NAME(fmi2Component c, const fmi2ValueReference vr[], size_t n, const T v[])       \
    {                                                                                                    \
        return set_values(c, M, FN, KIND, vr, n, v);                                                     \
    }
GETTER(getReal, M_GET_R, "fmi2GetReal", K_REAL, fmi2Real)
GETTER(getInteger, M_GET_I, "fmi2GetInteger", K_INTEGER, fmi2Integer)
GETTER(getBoolean, M_GET_B, "fmi2GetBoolean", K_BOOLEAN, fmi2Boolean)
GETTER(getString, M_GET_S, "fmi2GetString", K_STRING, fmi2String)
SETTER(setReal, M_SET_R, "fmi2SetReal", K_REAL, fmi2Real)
SETTER(setInteger, M_SET_I, "fmi2SetInteger", K_INTEGER, fmi2Integer)
SETTER(setBoolean, M_SET_B, "fmi2SetBoolean", K_BOOLEAN, fmi2Boolean)
SETTER(setString, M_SET_S, "fmi2SetString", K_STRING, fmi2String)

/* ---------------------------------------------------------------- FMU state */

static SavedState *as_state(Slave *s, fmi2FMUstate st, const char *fn)
{
    SavedState *p = st;
    if (!p || p->magic != STATE_MAGIC) {
        misuse(s, "%s: the FMU state is not one of this runtime's (freed, or from another FMU)", fn);
        return NULL;
    }
    return p;
}

static fmi2Status getFMUstate(fmi2Component c, fmi2FMUstate *out)
{
    Slave *s = c;
    NOT_AFTER_ERROR(s, "fmi2GetFMUstate");
    if (!out) return misuse(s, "fmi2GetFMUstate: FMUstate is NULL");
    PyGILState_STATE gil = gil_enter();
    fmi2Status status = fmi2OK;
    PyObject *obj = call(s->method[M_GET_STATE], NULL, NULL, 0);
    if (!obj) status = py_error(s, "fmi2GetFMUstate");
    else {
        SavedState *p = *out ? as_state(s, *out, "fmi2GetFMUstate") : NULL;
        if (*out && !p) {
            Py_DECREF(obj);
            status = fmi2Error;
        } else {
            if (!p) {
                p = calloc(1, sizeof *p);
                if (!p) {
                    Py_DECREF(obj);
                    PyGILState_Release(gil);
                    return misuse(s, "fmi2GetFMUstate: out of memory");
                }
                p->magic = STATE_MAGIC;
            }
            Py_XSETREF(p->obj, obj); /* FMI 2.0: a non-NULL *FMUstate is overwritten */
            Py_CLEAR(p->bytes);
            p->mode = s->state;
            *out = p;
            drain_log(s);
        }
    }
    PyGILState_Release(gil);
    return status;
}

static fmi2Status setFMUstate(fmi2Component c, fmi2FMUstate st)
{
    Slave *s = c;
    SavedState *p = as_state(s, st, "fmi2SetFMUstate");
    if (!p) return fmi2Error;
    PyGILState_STATE gil = gil_enter();
    fmi2Status status = fmi2OK;
    PyObject *r = call(s->method[M_SET_STATE], p->obj, NULL, 1);
    if (!r) status = py_error(s, "fmi2SetFMUstate");
    else {
        Py_DECREF(r);
        s->state = p->mode;
        s->wants_to_terminate = 0;
        drain_log(s);
    }
    PyGILState_Release(gil);
    return status;
}

static fmi2Status freeFMUstate(fmi2Component c, fmi2FMUstate *st)
{
    Slave *s = c;
    if (!st || !*st) return fmi2OK;
    SavedState *p = as_state(s, *st, "fmi2FreeFMUstate");
    if (!p) return fmi2Error;
    if (Py_IsInitialized()) { /* else the objects went with the host's interpreter */
        PyGILState_STATE gil = gil_enter();
        Py_CLEAR(p->obj);
        Py_CLEAR(p->bytes);
        PyGILState_Release(gil);
    }
    p->magic = 0;
    free(p);
    *st = NULL;
    return fmi2OK;
}

/* The state's bytes (made once per saved state). GIL held. */
static PyObject *state_bytes(Slave *s, SavedState *p)
{
    if (!p->bytes) {
        PyObject *r = PyObject_CallMethod(s->cls, "_fmu_state_to_bytes", "(O)", p->obj);
        if (r && !PyBytes_Check(r)) {
            PyErr_Format(PyExc_TypeError, "_fmu_state_to_bytes returned %s, not bytes", Py_TYPE(r)->tp_name);
            Py_CLEAR(r);
        }
        p->bytes = r;
    }
    return p->bytes;
}

static fmi2Status serializedFMUstateSize(fmi2Component c, fmi2FMUstate st, size_t *size)
{
    Slave *s = c;
    SavedState *p = as_state(s, st, "fmi2SerializedFMUstateSize");
    if (!p) return fmi2Error;
    PyGILState_STATE gil = gil_enter();
    fmi2Status status = fmi2OK;
    PyObject *b = state_bytes(s, p);
    if (!b) status = py_error(s, "fmi2SerializedFMUstateSize");
    else {
        *size = (size_t)PyBytes_GET_SIZE(b);
        drain_log(s);
    }
    PyGILState_Release(gil);
    return status;
}

static fmi2Status serializeFMUstate(fmi2Component c, fmi2FMUstate st, fmi2Byte out[], size_t size)
{
    Slave *s = c;
    SavedState *p = as_state(s, st, "fmi2SerializeFMUstate");
    if (!p) return fmi2Error;
    PyGILState_STATE gil = gil_enter();
    fmi2Status status = fmi2OK;
    PyObject *b = state_bytes(s, p);
    if (!b) status = py_error(s, "fmi2SerializeFMUstate");
    else if ((size_t)PyBytes_GET_SIZE(b) != size) {
        status = misuse(s, "fmi2SerializeFMUstate: size %zu is not the %zd bytes fmi2SerializedFMUstateSize gave",
                        size, PyBytes_GET_SIZE(b));
    } else {
        memcpy(out, PyBytes_AS_STRING(b), size);
        drain_log(s);
    }
    PyGILState_Release(gil);
    return status;
}

static fmi2Status deSerializeFMUstate(fmi2Component c, const fmi2Byte in[], size_t size, fmi2FMUstate *out)
{
    Slave *s = c;
    if (!out) return misuse(s, "fmi2DeSerializeFMUstate: FMUstate is NULL");
    PyGILState_STATE gil = gil_enter();
    fmi2Status status = fmi2OK;
    PyObject *b = PyBytes_FromStringAndSize(in, (Py_ssize_t)size);
    PyObject *obj = b ? PyObject_CallMethod(s->cls, "_fmu_state_from_bytes", "(O)", b) : NULL;
    Py_XDECREF(b);
    SavedState *p = NULL;
    if (!obj) status = py_error(s, "fmi2DeSerializeFMUstate");
    else if (!(p = calloc(1, sizeof *p))) {
        Py_DECREF(obj);
        status = misuse(s, "fmi2DeSerializeFMUstate: out of memory");
    } else {
        p->magic = STATE_MAGIC;
        p->obj = obj;
        p->mode = S_STEP;
        *out = p;
        drain_log(s);
    }
    PyGILState_Release(gil);
    return status;
}

/* ---------------------------------------------------------------- unsupported and status */

static fmi2Status getDirectionalDerivative(fmi2Component c, const fmi2ValueReference u[], size_t nu,
                                           const fmi2ValueReference z[], size_t nz, const fmi2Real dv[], fmi2Real dz[])
{
    (void)u, (void)nu, (void)z, (void)nz, (void)dv, (void)dz;
    return misuse(c, "fmi2GetDirectionalDerivative is not supported (providesDirectionalDerivative is false)");
}

static fmi2Status setRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                          const fmi2Integer order[], const fmi2Real v[])
{
    (void)vr, (void)n, (void)order, (void)v;
    return misuse(c, "fmi2SetRealInputDerivatives is not supported (canInterpolateInputs is false)");
}

static fmi2Status getRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                           const fmi2Integer order[], fmi2Real v[])
{
    (void)vr, (void)n, (void)order, (void)v;
    return misuse(c, "fmi2GetRealOutputDerivatives is not supported (maxOutputDerivativeOrder is 0)");
}

static fmi2Status getStatus(fmi2Component c, const fmi2StatusKind k, fmi2Status *v)
{
    (void)c, (void)k, (void)v;
    return fmi2Discard; /* fmi2DoStepStatus and fmi2PendingStatus: steps are never asynchronous */
}

static fmi2Status getRealStatus(fmi2Component c, const fmi2StatusKind k, fmi2Real *v)
{
    Slave *s = c;
    if (k != fmi2LastSuccessfulTime) return fmi2Discard;
    *v = s->last_successful_time;
    return fmi2OK;
}

static fmi2Status getIntegerStatus(fmi2Component c, const fmi2StatusKind k, fmi2Integer *v)
{
    (void)c, (void)k, (void)v;
    return fmi2Discard;
}

static fmi2Status getBooleanStatus(fmi2Component c, const fmi2StatusKind k, fmi2Boolean *v)
{
    Slave *s = c;
    if (k != fmi2Terminated) return fmi2Discard;
    *v = s->wants_to_terminate ? fmi2True : fmi2False;
    return fmi2OK;
}

static fmi2Status getStringStatus(fmi2Component c, const fmi2StatusKind k, fmi2String *v)
{
    (void)c, (void)k, (void)v;
    return fmi2Discard;
}

static const ab_bridge BRIDGE = {
    AB_BRIDGE_ABI, instantiate, freeInstance, setDebugLogging, setupExperiment, enterInitializationMode,
    exitInitializationMode, terminate, reset, getReal, getInteger, getBoolean, getString, setReal, setInteger,
    setBoolean, setString, getFMUstate, setFMUstate, freeFMUstate, serializedFMUstateSize, serializeFMUstate,
    deSerializeFMUstate, getDirectionalDerivative, setRealInputDerivatives, getRealOutputDerivatives, doStep,
    cancelStep, getStatus, getRealStatus, getIntegerStatus, getBooleanStatus, getStringStatus,
};

EXPORT const ab_bridge *airbearing_bridge_v1(void) { return &BRIDGE; }
