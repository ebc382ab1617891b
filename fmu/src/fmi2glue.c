/* CableRobotPlant — FMI 2.0 Co-Simulation glue around model.c. The FMI headers come from the
 * importer (fmpy's build, TwinCAT, Simulink, ...), as the standard intends. */
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"
#include "model.h"
#include "variables.h"

typedef enum { ST_INSTANTIATED, ST_INIT, ST_STEPPING, ST_TERMINATED, ST_ERROR } Phase;

typedef struct {
    Model model;
    Phase phase;
    fmi2CallbackFunctions cb;
    char name[128];
    int logging;
    double time;
} Component;

static void logmsg(Component *c, fmi2Status status, const char *category, const char *fmt, ...) {
    if (!c->cb.logger) return;
    if (!c->logging && status == fmi2OK) return;
    char buf[512];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(buf, sizeof buf, fmt, ap);
    va_end(ap);
    c->cb.logger(c->cb.componentEnvironment, c->name, status, category, "%s", buf);
}

static fmi2Status fail(Component *c, fmi2Status status, const char *fmt, const char *what) {
    logmsg(c, status, status == fmi2Error ? "logStatusError" : "logStatusDiscard", fmt, what);
    if (status == fmi2Error) c->phase = ST_ERROR;
    return status;
}

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component comp, fmi2Boolean on, size_t n, const fmi2String cats[]) {
    (void)n; (void)cats;
    ((Component *)comp)->logging = on;
    return fmi2OK;
}

fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid, fmi2String location,
                              const fmi2CallbackFunctions *functions, fmi2Boolean visible,
                              fmi2Boolean loggingOn) {
    (void)location; (void)visible;
    if (type != fmi2CoSimulation) return NULL;
    if (!guid || strcmp(guid, MODEL_GUID) != 0) {
        if (functions && functions->logger)
            functions->logger(functions->componentEnvironment, name, fmi2Error, "logStatusError",
                              "GUID %s does not match this binary (%s)", guid ? guid : "(null)", MODEL_GUID);
        return NULL;
    }
    Component *c = calloc(1, sizeof *c);
    if (!c) return NULL;
    if (functions) c->cb = *functions;
    snprintf(c->name, sizeof c->name, "%s", name ? name : "CableRobotPlant");
    c->logging = loggingOn;
    model_set_defaults(&c->model);
    c->phase = ST_INSTANTIATED;
    return c;
}

void fmi2FreeInstance(fmi2Component comp) { free(comp); }

fmi2Status fmi2SetupExperiment(fmi2Component comp, fmi2Boolean tolDefined, fmi2Real tol, fmi2Real start,
                               fmi2Boolean stopDefined, fmi2Real stop) {
    (void)tolDefined; (void)tol; (void)stopDefined; (void)stop;
    ((Component *)comp)->time = start;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component comp) {
    Component *c = comp;
    c->phase = ST_INIT;
    return fmi2OK;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component comp) {
    Component *c = comp;
    const Params *p = &c->model.p;
    if (!(p->h > 0.0) || !(p->mass > 0.0) || !(p->cam_rate > 0.0) || p->cam_latency < 0 ||
        p->cam_latency >= CAM_BUF)
        return fail(c, fmi2Error, "%s", "invalid parameters: step, mass and camera rate must be > 0, latency < 16");
    for (int k = 0; k < N_MOTORS; k++) {
        const MotorParams *mp = &p->mot[k];
        if (!(mp->inertia > 0.0 && mp->gear_ratio > 0.0 && mp->drum_radius > 0.0 && mp->resistance > 0.0 &&
              mp->current_tau > 0.0))
            return fail(c, fmi2Error, "%s", "invalid motor parameters: inertia, gear, drum, resistance, tau must be > 0");
    }
    model_initialize(&c->model);
    c->phase = ST_STEPPING;
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component comp) {
    ((Component *)comp)->phase = ST_TERMINATED;
    return fmi2OK;
}

fmi2Status fmi2Reset(fmi2Component comp) {
    Component *c = comp;
    memset(&c->model, 0, sizeof c->model);
    model_set_defaults(&c->model);
    c->phase = ST_INSTANTIATED;
    c->time = 0.0;
    return fmi2OK;
}

#define GET_SET(TYPE, FTYPE, CTYPE, REF)                                                                   \
    fmi2Status fmi2Get##TYPE(fmi2Component comp, const fmi2ValueReference vr[], size_t n, FTYPE v[]) { \
        Component *c = comp;                                                                        \
        for (size_t i = 0; i < n; i++) {                                                            \
            const CTYPE *p = REF(&c->model, vr[i]);                                                 \
            if (!p) return fail(c, fmi2Error, "get: unknown value reference %s", #TYPE);            \
            v[i] = (FTYPE)*p;                                                                       \
        }                                                                                           \
        return fmi2OK;                                                                              \
    }                                                                                               \
    fmi2Status fmi2Set##TYPE(fmi2Component comp, const fmi2ValueReference vr[], size_t n,           \
                             const FTYPE v[]) {                                                     \
        Component *c = comp;                                                                        \
        for (size_t i = 0; i < n; i++) {                                                            \
            int kind = var_kind(vr[i]);                                                             \
            if (kind == KIND_OUTPUT || (kind == KIND_PARAMETER && c->phase == ST_STEPPING))         \
                return fail(c, fmi2Error, "set: %s variable is not settable now", #TYPE);           \
            CTYPE *p = REF(&c->model, vr[i]);                                                       \
            if (!p) return fail(c, fmi2Error, "set: unknown value reference %s", #TYPE);            \
            *p = v[i];                                                                              \
        }                                                                                           \
        return fmi2OK;                                                                              \
    }

GET_SET(Real, fmi2Real, double, real_ref)
GET_SET(Integer, fmi2Integer, int, int_ref)
GET_SET(Boolean, fmi2Boolean, int, bool_ref)

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2String v[]) {
    (void)vr; (void)v;
    return n ? fail(c, fmi2Error, "%s", "this model has no String variables") : fmi2OK;
}
fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2String v[]) {
    (void)vr; (void)v;
    return n ? fail(c, fmi2Error, "%s", "this model has no String variables") : fmi2OK;
}

/* The whole state is one flat struct, so FMU state get/set/serialise is a copy. */
fmi2Status fmi2GetFMUstate(fmi2Component comp, fmi2FMUstate *state) {
    Component *c = comp;
    Component *copy = *state ? (Component *)*state : malloc(sizeof *copy);
    if (!copy) return fail(c, fmi2Error, "%s", "out of memory");
    *copy = *c;
    *state = copy;
    return fmi2OK;
}
fmi2Status fmi2SetFMUstate(fmi2Component comp, fmi2FMUstate state) {
    Component *c = comp;
    const Component *saved = state;
    c->model = saved->model;
    c->phase = saved->phase;
    c->time = saved->time;
    return fmi2OK;
}
fmi2Status fmi2FreeFMUstate(fmi2Component comp, fmi2FMUstate *state) {
    (void)comp;
    free(*state);
    *state = NULL;
    return fmi2OK;
}
fmi2Status fmi2SerializedFMUstateSize(fmi2Component comp, fmi2FMUstate state, size_t *size) {
    (void)comp; (void)state;
    *size = sizeof(Component);
    return fmi2OK;
}
fmi2Status fmi2SerializeFMUstate(fmi2Component comp, fmi2FMUstate state, fmi2Byte bytes[], size_t size) {
    if (size < sizeof(Component)) return fail(comp, fmi2Error, "%s", "buffer too small");
    memcpy(bytes, state, sizeof(Component));
    return fmi2OK;
}
fmi2Status fmi2DeSerializeFMUstate(fmi2Component comp, const fmi2Byte bytes[], size_t size,
                                   fmi2FMUstate *state) {
    if (size != sizeof(Component)) return fail(comp, fmi2Error, "%s", "serialized state has the wrong size");
    Component *copy = malloc(sizeof *copy);
    if (!copy) return fail(comp, fmi2Error, "%s", "out of memory");
    memcpy(copy, bytes, size);
    *state = copy;
    return fmi2OK;
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference u[], size_t nu,
                                        const fmi2ValueReference z[], size_t nz, const fmi2Real du[],
                                        fmi2Real dz[]) {
    (void)u; (void)nu; (void)z; (void)nz; (void)du; (void)dz;
    return fail(c, fmi2Error, "%s", "directional derivatives are not provided");
}
fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                       const fmi2Integer order[], const fmi2Real value[]) {
    (void)vr; (void)n; (void)order; (void)value;
    return fail(c, fmi2Error, "%s", "input derivatives are not supported");
}
fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                        const fmi2Integer order[], fmi2Real value[]) {
    (void)vr; (void)n; (void)order; (void)value;
    return fail(c, fmi2Error, "%s", "output derivatives are not supported");
}

fmi2Status fmi2DoStep(fmi2Component comp, fmi2Real t, fmi2Real dt, fmi2Boolean noSetPrior) {
    (void)noSetPrior;
    Component *c = comp;
    if (c->phase != ST_STEPPING) return fail(c, fmi2Error, "%s", "doStep outside the stepping phase");
    const double h = c->model.p.h;
    double ratio = dt / h;
    int64_t n = (int64_t)llround(ratio);
    if (n < 1 || fabs(ratio - (double)n) > 1e-6 * (double)n)
        return fail(c, fmi2Discard, "%s", "communication step must be a whole multiple of plant.step");
    const char *bad = model_check_inputs(&c->model);
    if (bad) return fail(c, fmi2Discard, "step refused: %s", bad);
    const char *err = model_step(&c->model, n);
    c->time = t + dt;
    if (err) return fail(c, fmi2Error, "%s", err);
    return fmi2OK;
}

fmi2Status fmi2CancelStep(fmi2Component c) { return fail(c, fmi2Error, "%s", "doStep is synchronous"); }

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *v) {
    (void)c; (void)s;
    *v = fmi2OK;
    return fmi2Discard;
}
fmi2Status fmi2GetRealStatus(fmi2Component comp, const fmi2StatusKind s, fmi2Real *v) {
    Component *c = comp;
    if (s == fmi2LastSuccessfulTime) {
        *v = c->time;
        return fmi2OK;
    }
    return fmi2Discard;
}
fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *v) {
    (void)c; (void)s; (void)v;
    return fmi2Discard;
}
fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *v) {
    (void)c; (void)s;
    *v = fmi2False;
    return fmi2Discard;
}
fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *v) {
    (void)c; (void)s; (void)v;
    return fmi2Discard;
}
