/*
 * loader.c: the library an FMI host loads (binaries/<platform>/<modelIdentifier>.so).
 *
 * Part of the airbearing FMI 2.0 co-simulation runtime for Python slaves. This library
 * references no Python symbol, so any host can dlopen it. At fmi2Instantiate it
 *
 *  1. turns the resource URI into a folder and reads resources/airbearing_runtime.cfg,
 *     written at build time: the Python the FMU was built for (its version, libpython,
 *     prefix and site-packages), the slave's module and class, and the bridge's file name;
 *  2. applies an override if there is one: the file named by $AIRBEARING_FMU_PYTHON, else
 *     $XDG_CONFIG_HOME/airbearing/fmu-python.cfg (default ~/.config/...), same keys;
 *  3. uses the process's Python if one is already loaded (a Python host such as fmpy or
 *     libcosimpy, or an earlier FMU of ours), else dlopens the recorded libpython with
 *     RTLD_GLOBAL; the versions must agree (the bridge is compiled for one version);
 *  4. dlopens the bridge (bridge.c, beside this file) and forwards every FMI call to it.
 *
 * Nothing is finalised or unloaded: libpython and the bridge stay loaded for the life of
 * the process (the interpreter may hold objects the host can still reach), so unloading
 * and reloading this library is safe. Build (see sources/README in the FMU):
 *   gcc -std=c99 -O2 -fPIC -shared -fvisibility=hidden -I. loader.c -o MODEL.so -ldl -lpthread
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <errno.h>
#include <pthread.h>
#include <pwd.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "ab_runtime.h"

#define EXPORT __attribute__((visibility("default")))
#define CONFIG_NAME "airbearing_runtime.cfg"
#define OVERRIDE_VAR "AIRBEARING_FMU_PYTHON"

typedef struct {
    char version[32];      /* the Python the bridge was compiled for (the FMU's record) */
    char over_version[32]; /* what an override file says it names ("" if it says nothing) */
    char libpython[AB_PATH];
    char bridge[256];
} loader_settings;

static const ab_bridge *g_bridge; /* set by the first successful fmi2Instantiate */
static pthread_mutex_t g_lock = PTHREAD_MUTEX_INITIALIZER; /* one fmi2Instantiate at a time */

static void fail(const fmi2CallbackFunctions *f, const char *instance, const char *fmt, ...)
{
    char msg[3 * AB_PATH];
    va_list args;
    va_start(args, fmt);
    vsnprintf(msg, sizeof msg, fmt, args);
    va_end(args);
    if (f && f->logger) {
        /* the message as the format with '%' doubled (hosts such as fmpy do not read varargs) */
        char esc[2 * sizeof msg];
        size_t n = 0;
        for (const char *p = msg; *p && n + 2 < sizeof esc; p++) {
            if (*p == '%') esc[n++] = '%';
            esc[n++] = *p;
        }
        esc[n] = '\0';
        f->logger(f->componentEnvironment, instance ? instance : "", fmi2Error, "logStatusError", esc);
    }
    else
        fprintf(stderr, "%s\n", msg);
}

static int from_hex(int c)
{
    if (c >= '0' && c <= '9') return c - '0';
    if (c >= 'a' && c <= 'f') return c - 'a' + 10;
    if (c >= 'A' && c <= 'F') return c - 'A' + 10;
    return -1;
}

/* file:///a/b, file:/a/b, file://localhost/a/b or a plain absolute path -> /a/b (percent-decoded) */
static int uri_to_path(const char *uri, char *out, size_t size)
{
    if (!uri) return -1;
    const char *p = uri;
    if (!strncmp(p, "file://localhost/", 17)) p += 16;
    else if (!strncmp(p, "file:///", 8)) p += 7;
    else if (!strncmp(p, "file:/", 6)) p += 5;
    if (*p != '/') return -1;
    size_t n = 0;
    for (; *p; p++) {
        int c = (unsigned char)*p;
        if (c == '%' && from_hex(p[1]) >= 0 && from_hex(p[2]) >= 0) {
            c = from_hex(p[1]) * 16 + from_hex(p[2]);
            p += 2;
        }
        if (n + 1 >= size) return -1;
        out[n++] = (char)c;
    }
    while (n > 1 && out[n - 1] == '/') n--;
    out[n] = '\0';
    return 0;
}

static char *trim(char *s)
{
    while (*s == ' ' || *s == '\t') s++;
    size_t n = strlen(s);
    while (n && (s[n - 1] == ' ' || s[n - 1] == '\t' || s[n - 1] == '\n' || s[n - 1] == '\r')) s[--n] = '\0';
    return s;
}

static void copy(char *dst, size_t size, const char *src)
{
    snprintf(dst, size, "%s", src);
}

/* Read "key = value" lines. With interpreter_only, only the interpreter's keys are taken
 * (an override file), and its site lines replace the recorded ones. Returns 0, or -1 with errno. */
static int read_config(const char *path, int interpreter_only, ab_config *cfg, loader_settings *ls,
                       char *err, size_t errsize)
{
    FILE *f = fopen(path, "r");
    if (!f) {
        snprintf(err, errsize, "cannot read %s: %s", path, strerror(errno));
        return -1;
    }
    char line[AB_PATH + 64];
    int site_reset = 0, lineno = 0;
    while (fgets(line, sizeof line, f)) {
        lineno++;
        char *s = trim(line);
        if (!*s || *s == '#') continue;
        char *eq = strchr(s, '=');
        if (!eq) {
            snprintf(err, errsize, "%s, line %d: expected key = value", path, lineno);
            fclose(f);
            return -1;
        }
        *eq = '\0';
        char *key = trim(s), *value = trim(eq + 1);
        if (!strcmp(key, "version")) {
            if (interpreter_only) copy(ls->over_version, sizeof ls->over_version, value);
            else copy(ls->version, sizeof ls->version, value);
        }
        else if (!strcmp(key, "libpython")) copy(ls->libpython, sizeof ls->libpython, value);
        else if (!strcmp(key, "home")) copy(cfg->home, sizeof cfg->home, value);
        else if (!strcmp(key, "site")) {
            if (interpreter_only && !site_reset) {
                cfg->n_site = 0;
                site_reset = 1;
            }
            if (cfg->n_site < AB_MAX_SITE) copy(cfg->site[cfg->n_site++], AB_PATH, value);
        } else if (interpreter_only) continue;
        else if (!strcmp(key, "module")) copy(cfg->module, sizeof cfg->module, value);
        else if (!strcmp(key, "class")) copy(cfg->class_name, sizeof cfg->class_name, value);
        else if (!strcmp(key, "guid")) copy(cfg->guid, sizeof cfg->guid, value);
        else if (!strcmp(key, "bridge")) copy(ls->bridge, sizeof ls->bridge, value);
    }
    fclose(f);
    return 0;
}

/* The per-user override file, or "" if none is set or present. An explicit $AIRBEARING_FMU_PYTHON must exist. */
static int override_path(char *out, size_t size, char *err, size_t errsize)
{
    const char *env = getenv(OVERRIDE_VAR);
    out[0] = '\0';
    if (env && *env) {
        if (access(env, R_OK) != 0) {
            snprintf(err, errsize, "%s=%s cannot be read (%s): point it at a file of interpreter settings "
                     "or unset it", OVERRIDE_VAR, env, strerror(errno));
            return -1;
        }
        copy(out, size, env);
        return 0;
    }
    char base[AB_PATH];
    const char *xdg = getenv("XDG_CONFIG_HOME");
    if (xdg && *xdg) copy(base, sizeof base, xdg);
    else {
        const char *home = getenv("HOME");
        if (!home || !*home) {
            struct passwd *pw = getpwuid(getuid());
            home = pw ? pw->pw_dir : NULL;
        }
        if (!home) return 0;
        snprintf(base, sizeof base, "%s/.config", home);
    }
    char candidate[AB_PATH + 64];
    snprintf(candidate, sizeof candidate, "%s/airbearing/fmu-python.cfg", base);
    if (access(candidate, R_OK) == 0) copy(out, size, candidate);
    return 0;
}

static void *python_symbol(void *lib, const char *name)
{
    void *sym = dlsym(RTLD_DEFAULT, name);
    if (!sym && lib) sym = dlsym(lib, name);
    return sym;
}

EXPORT const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
EXPORT const char *fmi2GetVersion(void) { return fmi2Version; }

static fmi2Component instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                                 fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                                 fmi2Boolean visible, fmi2Boolean loggingOn)
{
    static ab_config cfg; /* large: not on the host's stack (calls are serialised by g_lock) */
    loader_settings ls;
    char err[3 * AB_PATH], config_file[AB_PATH + 64], over[2 * AB_PATH];
    Dl_info self;

    memset(&cfg, 0, sizeof cfg);
    memset(&ls, 0, sizeof ls);
    if (!dladdr((void *)&instantiate, &self) || !self.dli_fname) {
        fail(functions, instanceName, "airbearing runtime: cannot find the path of its own library");
        return NULL;
    }
    const char *slash = strrchr(self.dli_fname, '/');
    const char *base = slash ? slash + 1 : self.dli_fname;
    snprintf(cfg.model, sizeof cfg.model, "%.*s", (int)strcspn(base, "."), base);
    if (fmuType != fmi2CoSimulation) {
        fail(functions, instanceName, "%s: only co-simulation is supported (fmi2Instantiate with fmuType %d)",
             cfg.model, (int)fmuType);
        return NULL;
    }
    if (uri_to_path(fmuResourceLocation, cfg.resources, sizeof cfg.resources) != 0) {
        fail(functions, instanceName, "%s: fmuResourceLocation %s is not a file URI of the extracted resources "
             "folder", cfg.model, fmuResourceLocation ? fmuResourceLocation : "(null)");
        return NULL;
    }
    if (access(cfg.resources, F_OK) != 0) { /* the host's mistake, not the FMU's */
        fail(functions, instanceName, "%s: fmuResourceLocation %s names a folder that does not exist: the host "
             "must give the resources folder of the FMU's extracted archive (file:///.../resources)", cfg.model,
             fmuResourceLocation);
        return NULL;
    }
    snprintf(config_file, sizeof config_file, "%s/%s", cfg.resources, CONFIG_NAME);
    if (read_config(config_file, 0, &cfg, &ls, err, sizeof err) != 0) {
        fail(functions, instanceName, "%s: %s (the FMU is incomplete: rebuild it)", cfg.model, err);
        return NULL;
    }
    copy(cfg.config_source, sizeof cfg.config_source, config_file);
    if (override_path(over, sizeof over, err, sizeof err) != 0) {
        fail(functions, instanceName, "%s: %s", cfg.model, err);
        return NULL;
    }
    if (over[0]) {
        if (read_config(over, 1, &cfg, &ls, err, sizeof err) != 0) {
            fail(functions, instanceName, "%s: override %s", cfg.model, err);
            return NULL;
        }
        copy(cfg.config_source, sizeof cfg.config_source, over);
        if (ls.over_version[0] && strcmp(ls.over_version, ls.version) != 0) {
            fail(functions, instanceName, "%s: override %s names Python %s, but this FMU's runtime was built for "
                 "Python %s: name a Python %s there, or rebuild the FMU with that Python", cfg.model, over,
                 ls.over_version, ls.version, ls.version);
            return NULL;
        }
    }

    /* the process's Python (a Python host, or an earlier FMU), else the recorded libpython */
    void *libpython = NULL;
    if (!dlsym(RTLD_DEFAULT, "Py_IsInitialized")) {
        libpython = dlopen(ls.libpython, RTLD_NOW | RTLD_GLOBAL);
        if (!libpython) {
            fail(functions, instanceName, "%s: cannot load the Python library %s named in %s (%s): install that "
                 "Python with the FMU's dependencies, or name another in $%s (docs/interop.md)",
                 cfg.model, ls.libpython, cfg.config_source, dlerror(), OVERRIDE_VAR);
            return NULL;
        }
    }
    const char *(*get_version)(void) = (const char *(*)(void))python_symbol(libpython, "Py_GetVersion");
    size_t vlen = strlen(ls.version);
    if (!get_version || !vlen || strncmp(get_version(), ls.version, vlen) != 0 ||
        (get_version()[vlen] != '.' && get_version()[vlen] != ' ' && get_version()[vlen] != '+')) {
        const char *running = get_version ? get_version() : "(unknown)";
        fail(functions, instanceName, "%s: the process runs Python %.*s but this FMU's runtime was built for "
             "Python %s (%s): run it with that Python, or rebuild the FMU with this one", cfg.model,
             (int)strcspn(running, " "), running, ls.version, cfg.config_source);
        return NULL;
    }

    if (!g_bridge) {
        char bridge_path[AB_PATH + 256];
        snprintf(bridge_path, sizeof bridge_path, "%.*s/%s", (int)(slash ? slash - self.dli_fname : 1),
                 slash ? self.dli_fname : ".", ls.bridge);
        void *lib = dlopen(bridge_path, RTLD_NOW | RTLD_LOCAL);
        if (!lib) {
            fail(functions, instanceName, "%s: cannot load the runtime's Python bridge %s: %s (rebuild the FMU, "
                 "sources/ has the code)", cfg.model, bridge_path, dlerror());
            return NULL;
        }
        ab_bridge_getter get = (ab_bridge_getter)dlsym(lib, AB_BRIDGE_SYMBOL);
        const ab_bridge *b = get ? get() : NULL;
        if (!b || b->abi != AB_BRIDGE_ABI) {
            fail(functions, instanceName, "%s: %s is not a bridge of this runtime (ABI %d): rebuild the FMU",
                 cfg.model, bridge_path, AB_BRIDGE_ABI);
            return NULL;
        }
        g_bridge = b;
    }
    return g_bridge->instantiate(&cfg, instanceName, fmuGUID, functions, visible, loggingOn);
}

EXPORT fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                                     fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                                     fmi2Boolean visible, fmi2Boolean loggingOn)
{
    pthread_mutex_lock(&g_lock);
    fmi2Component c = instantiate(instanceName, fmuType, fmuGUID, fmuResourceLocation, functions, visible,
                                  loggingOn);
    pthread_mutex_unlock(&g_lock);
    return c;
}

/* Every other FMI function forwards to the bridge (a component exists only if it was loaded). */
#define B g_bridge
EXPORT void fmi2FreeInstance(fmi2Component c) { if (c && B) B->freeInstance(c); }
EXPORT fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cat[])
{ return B->setDebugLogging(c, on, n, cat); }
EXPORT fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean tolDef, fmi2Real tol, fmi2Real t0,
                                      fmi2Boolean stopDef, fmi2Real stop)
{ return B->setupExperiment(c, tolDef, tol, t0, stopDef, stop); }
EXPORT fmi2Status fmi2EnterInitializationMode(fmi2Component c) { return B->enterInitializationMode(c); }
EXPORT fmi2Status fmi2ExitInitializationMode(fmi2Component c) { return B->exitInitializationMode(c); }
EXPORT fmi2Status fmi2Terminate(fmi2Component c) { return B->terminate(c); }
EXPORT fmi2Status fmi2Reset(fmi2Component c) { return B->reset(c); }
EXPORT fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real v[])
{ return B->getReal(c, vr, n, v); }
EXPORT fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Integer v[])
{ return B->getInteger(c, vr, n, v); }
EXPORT fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Boolean v[])
{ return B->getBoolean(c, vr, n, v); }
EXPORT fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2String v[])
{ return B->getString(c, vr, n, v); }
EXPORT fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real v[])
{ return B->setReal(c, vr, n, v); }
EXPORT fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer v[])
{ return B->setInteger(c, vr, n, v); }
EXPORT fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Boolean v[])
{ return B->setBoolean(c, vr, n, v); }
EXPORT fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2String v[])
{ return B->setString(c, vr, n, v); }
EXPORT fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *s) { return B->getFMUstate(c, s); }
EXPORT fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate s) { return B->setFMUstate(c, s); }
EXPORT fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *s) { return B->freeFMUstate(c, s); }
EXPORT fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate s, size_t *n)
{ return B->serializedFMUstateSize(c, s, n); }
EXPORT fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t n)
{ return B->serializeFMUstate(c, s, b, n); }
EXPORT fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte b[], size_t n, fmi2FMUstate *s)
{ return B->deSerializeFMUstate(c, b, n, s); }
EXPORT fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference u[], size_t nu,
                                               const fmi2ValueReference z[], size_t nz, const fmi2Real dv[],
                                               fmi2Real dz[])
{ return B->getDirectionalDerivative(c, u, nu, z, nz, dv, dz); }
EXPORT fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                              const fmi2Integer order[], const fmi2Real v[])
{ return B->setRealInputDerivatives(c, vr, n, order, v); }
EXPORT fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                               const fmi2Integer order[], fmi2Real v[])
{ return B->getRealOutputDerivatives(c, vr, n, order, v); }
EXPORT fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean noSetPrior)
{ return B->doStep(c, t, h, noSetPrior); }
EXPORT fmi2Status fmi2CancelStep(fmi2Component c) { return B->cancelStep(c); }
EXPORT fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind k, fmi2Status *v) { return B->getStatus(c, k, v); }
EXPORT fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind k, fmi2Real *v)
{ return B->getRealStatus(c, k, v); }
EXPORT fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind k, fmi2Integer *v)
{ return B->getIntegerStatus(c, k, v); }
EXPORT fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind k, fmi2Boolean *v)
{ return B->getBooleanStatus(c, k, v); }
EXPORT fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind k, fmi2String *v)
{ return B->getStringStatus(c, k, v); }
