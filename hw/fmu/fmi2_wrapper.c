/* FMI 2.0 Model Exchange + Co-Simulation interface of the rig's plant.
 *
 * One binary serves both interface types. Co-Simulation integrates with
 * fixed-step RK4 inside fmi2DoStep (inputs held over the step); Model
 * Exchange hands the derivatives to the host's solver. Every misuse returns
 * fmi2Error and logs the reason through the host's logger; nothing aborts.
 * Only the fmi2* functions are exported (hidden visibility + version script).
 */
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <string.h>

#include "fmi2Functions.h"
#include "heli_core.h"

/* FMI 2.0 state machine (spec section 3.2.3 and 4.2.4), one bit per state */
enum {
    ST_INSTANTIATED = 1 << 0,
    ST_INIT = 1 << 1,
    ST_EVENT = 1 << 2,
    ST_CONT = 1 << 3,
    ST_STEP_COMPLETE = 1 << 4,
    ST_STEP_FAILED = 1 << 5,
    ST_TERMINATED = 1 << 6,
};
#define ST_RUNNING (ST_EVENT | ST_CONT | ST_STEP_COMPLETE | ST_STEP_FAILED)
#define ST_ANY (ST_INSTANTIATED | ST_INIT | ST_RUNNING | ST_TERMINATED)

#define SNAP_MAGIC 0x494c4548u /* "HELI" */
#define SNAP_VERSION 2u

typedef struct {
    HeliModel m;
    fmi2CallbackFunctions cb;
    char *name;
    fmi2Type type;
    int state;
    int logging;
} Inst;

typedef struct {
    unsigned int magic, version, nx, ntheta;
    int type;  /* interface type of the instance the state was taken from */
    int state; /* its FMI mode: restored with the data (a fresh instance resumes there) */
    HeliData s;
} Snapshot;

static const char *state_name(int st) {
    switch (st) {
    case ST_INSTANTIATED: return "Instantiated";
    case ST_INIT: return "InitializationMode";
    case ST_EVENT: return "EventMode";
    case ST_CONT: return "ContinuousTimeMode";
    case ST_STEP_COMPLETE: return "StepComplete";
    case ST_STEP_FAILED: return "StepFailed";
    case ST_TERMINATED: return "Terminated";
    default: return "?";
    }
}

static void log_msg(Inst *c, fmi2Status status, const char *category, const char *fmt, ...) {
    if (!c || !c->cb.logger) return;
    if (status == fmi2OK && !c->logging) return;
    char buf[512];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(buf, sizeof(buf), fmt, ap);
    va_end(ap);
    /* the message goes as an argument, never as the format */
    c->cb.logger(c->cb.componentEnvironment, c->name, status, category, "%s", buf);
}

static fmi2Status fail(Inst *c, const char *fn, const char *why) {
    log_msg(c, fmi2Error, "logStatusError", "%s: %s", fn, why);
    return fmi2Error;
}

/* 0 when fn may be called in the current state, else logs and returns 1 */
static int bad_state(Inst *c, const char *fn, int allowed) {
    if (!c) return 1;
    if (c->state & allowed) return 0;
    log_msg(c, fmi2Error, "logStatusError", "%s: not allowed in state %s", fn,
            state_name(c->state));
    return 1;
}

static int bad_type(Inst *c, const char *fn, fmi2Type type) {
    if (c->type == type) return 0;
    log_msg(c, fmi2Error, "logStatusError", "%s: only for %s instances", fn,
            type == fmi2ModelExchange ? "Model Exchange" : "Co-Simulation");
    return 1;
}

#define CHECK(fn, allowed)                                                                     \
    Inst *c = (Inst *)comp;                                                                    \
    if (!c) return fmi2Error;                                                                  \
    if (bad_state(c, fn, allowed)) return fmi2Error;                                           \
    log_msg(c, fmi2OK, "logCalls", "%s", fn)

#define CHECK_PTR(fn, p, n)                                                                    \
    if ((n) > 0 && !(p)) return fail(c, fn, "null array argument")

/* ---- inquire, instantiate, free ------------------------------------------------------- */

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation,
                              const fmi2CallbackFunctions *functions, fmi2Boolean visible,
                              fmi2Boolean loggingOn) {
    (void)fmuResourceLocation;
    (void)visible;
    if (!functions || !functions->allocateMemory || !functions->freeMemory) return NULL;
    const char *name = instanceName ? instanceName : "heli";
    if (!fmuGUID || strcmp(fmuGUID, HELI_GUID) != 0 ||
        (fmuType != fmi2ModelExchange && fmuType != fmi2CoSimulation)) {
        if (functions->logger) {
            functions->logger(functions->componentEnvironment, name, fmi2Error,
                              "logStatusError", "%s",
                              fmuGUID && strcmp(fmuGUID, HELI_GUID) != 0
                                  ? "fmi2Instantiate: GUID does not match this binary"
                                  : "fmi2Instantiate: unknown fmuType");
        }
        return NULL;
    }
    if (heli_libm_init()) {
        if (functions->logger)
            functions->logger(functions->componentEnvironment, name, fmi2Error,
                              "logStatusError", "%s",
                              "fmi2Instantiate: the math library (libm.so.6) was not found");
        return NULL;
    }
    Inst *c = (Inst *)functions->allocateMemory(1, sizeof(Inst));
    if (!c) return NULL;
    c->name = (char *)functions->allocateMemory(strlen(name) + 1, 1);
    if (!c->name) {
        functions->freeMemory(c);
        return NULL;
    }
    strcpy(c->name, name);
    c->cb = *functions;
    c->type = fmuType;
    c->state = ST_INSTANTIATED;
    c->logging = loggingOn ? 1 : 0;
    heli_init(&c->m);
    log_msg(c, fmi2OK, "logCalls", "fmi2Instantiate(%s)",
            fmuType == fmi2ModelExchange ? "ModelExchange" : "CoSimulation");
    return c;
}

void fmi2FreeInstance(fmi2Component comp) {
    Inst *c = (Inst *)comp;
    if (!c) return;
    fmi2CallbackFreeMemory release = c->cb.freeMemory;
    release(c->name);
    release(c);
}

fmi2Status fmi2SetDebugLogging(fmi2Component comp, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[]) {
    (void)nCategories;
    (void)categories;
    CHECK("fmi2SetDebugLogging", ST_ANY);
    c->logging = loggingOn ? 1 : 0;
    return fmi2OK;
}

/* ---- initialization, termination, reset ----------------------------------------------- */

fmi2Status fmi2SetupExperiment(fmi2Component comp, fmi2Boolean toleranceDefined,
                               fmi2Real tolerance, fmi2Real startTime,
                               fmi2Boolean stopTimeDefined, fmi2Real stopTime) {
    (void)toleranceDefined;
    (void)tolerance;
    CHECK("fmi2SetupExperiment", ST_INSTANTIATED);
    if (!isfinite(startTime)) return fail(c, "fmi2SetupExperiment", "startTime must be finite");
    if (stopTimeDefined && !(stopTime >= startTime))
        return fail(c, "fmi2SetupExperiment", "stopTime must not precede startTime");
    c->m.s.time = startTime;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component comp) {
    CHECK("fmi2EnterInitializationMode", ST_INSTANTIATED);
    c->state = ST_INIT;
    return fmi2OK;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component comp) {
    CHECK("fmi2ExitInitializationMode", ST_INIT);
    char why[256];
    if (heli_check_params(&c->m, why, sizeof(why))) return fail(c, "fmi2ExitInitializationMode", why);
    c->state = c->type == fmi2ModelExchange ? ST_EVENT : ST_STEP_COMPLETE;
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component comp) {
    CHECK("fmi2Terminate", ST_RUNNING);
    c->state = ST_TERMINATED;
    return fmi2OK;
}

fmi2Status fmi2Reset(fmi2Component comp) {
    CHECK("fmi2Reset", ST_ANY);
    heli_init(&c->m);
    c->state = ST_INSTANTIATED;
    return fmi2OK;
}

/* ---- get / set ------------------------------------------------------------------------ */

fmi2Status fmi2GetReal(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr,
                       fmi2Real value[]) {
    CHECK("fmi2GetReal", ST_INIT | ST_RUNNING | ST_TERMINATED);
    CHECK_PTR("fmi2GetReal", vr, nvr);
    CHECK_PTR("fmi2GetReal", value, nvr);
    for (size_t i = 0; i < nvr; i++) {
        if (heli_get_real(&c->m, vr[i], &value[i])) {
            log_msg(c, fmi2Error, "logStatusError", "fmi2GetReal: unknown value reference %u",
                    vr[i]);
            return fmi2Error;
        }
    }
    return fmi2OK;
}

fmi2Status fmi2SetReal(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr,
                       const fmi2Real value[]) {
    CHECK("fmi2SetReal", ST_INSTANTIATED | ST_INIT | ST_RUNNING);
    CHECK_PTR("fmi2SetReal", vr, nvr);
    CHECK_PTR("fmi2SetReal", value, nvr);
    char why[384];
    /* states are initial values: set before initialization ends (Model Exchange
     * sets them later through fmi2SetContinuousStates) */
    if (heli_set_batch(&c->m, vr, value, nvr, c->state & (ST_INSTANTIATED | ST_INIT) ? 0 : 1,
                       "fmi2ExitInitializationMode", why, sizeof(why)))
        return fail(c, "fmi2SetReal", why);
    return fmi2OK;
}

static fmi2Status no_vars(Inst *c, const char *fn, size_t nvr) {
    if (nvr == 0) return fmi2OK;
    log_msg(c, fmi2Error, "logStatusError", "%s: this model has no such variables", fn);
    return fmi2Error;
}

fmi2Status fmi2GetInteger(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr,
                          fmi2Integer value[]) {
    (void)vr;
    (void)value;
    CHECK("fmi2GetInteger", ST_INIT | ST_RUNNING | ST_TERMINATED);
    return no_vars(c, "fmi2GetInteger", nvr);
}
fmi2Status fmi2GetBoolean(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr,
                          fmi2Boolean value[]) {
    (void)vr;
    (void)value;
    CHECK("fmi2GetBoolean", ST_INIT | ST_RUNNING | ST_TERMINATED);
    return no_vars(c, "fmi2GetBoolean", nvr);
}
fmi2Status fmi2GetString(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr,
                         fmi2String value[]) {
    (void)vr;
    (void)value;
    CHECK("fmi2GetString", ST_INIT | ST_RUNNING | ST_TERMINATED);
    return no_vars(c, "fmi2GetString", nvr);
}
fmi2Status fmi2SetInteger(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr,
                          const fmi2Integer value[]) {
    (void)vr;
    (void)value;
    CHECK("fmi2SetInteger", ST_INSTANTIATED | ST_INIT | ST_RUNNING);
    return no_vars(c, "fmi2SetInteger", nvr);
}
fmi2Status fmi2SetBoolean(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr,
                          const fmi2Boolean value[]) {
    (void)vr;
    (void)value;
    CHECK("fmi2SetBoolean", ST_INSTANTIATED | ST_INIT | ST_RUNNING);
    return no_vars(c, "fmi2SetBoolean", nvr);
}
fmi2Status fmi2SetString(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr,
                         const fmi2String value[]) {
    (void)vr;
    (void)value;
    CHECK("fmi2SetString", ST_INSTANTIATED | ST_INIT | ST_RUNNING);
    return no_vars(c, "fmi2SetString", nvr);
}

/* ---- FMU state ------------------------------------------------------------------------ */

fmi2Status fmi2GetFMUstate(fmi2Component comp, fmi2FMUstate *FMUstate) {
    CHECK("fmi2GetFMUstate", ST_ANY);
    if (!FMUstate) return fail(c, "fmi2GetFMUstate", "null FMUstate pointer");
    Snapshot *s = (Snapshot *)*FMUstate;
    if (!s) {
        s = (Snapshot *)c->cb.allocateMemory(1, sizeof(Snapshot));
        if (!s) return fail(c, "fmi2GetFMUstate", "out of memory");
    }
    s->magic = SNAP_MAGIC;
    s->version = SNAP_VERSION;
    s->nx = HELI_NX;
    s->ntheta = HELI_NTHETA;
    s->type = (int)c->type;
    s->state = c->state;
    s->s = c->m.s;
    *FMUstate = s;
    return fmi2OK;
}

static int snap_ok(const Snapshot *s) {
    return s && s->magic == SNAP_MAGIC && s->version == SNAP_VERSION && s->nx == HELI_NX &&
           s->ntheta == HELI_NTHETA && (s->state & ST_ANY) && !(s->state & (s->state - 1));
}

fmi2Status fmi2SetFMUstate(fmi2Component comp, fmi2FMUstate FMUstate) {
    CHECK("fmi2SetFMUstate", ST_ANY);
    const Snapshot *s = (const Snapshot *)FMUstate;
    if (!snap_ok(s)) return fail(c, "fmi2SetFMUstate", "not a state of this FMU");
    if (s->type != (int)c->type)
        return fail(c, "fmi2SetFMUstate", s->type == (int)fmi2ModelExchange
                        ? "a state of a Model Exchange instance cannot be set into a "
                          "Co-Simulation instance"
                        : "a state of a Co-Simulation instance cannot be set into a "
                          "Model Exchange instance");
    c->m.s = s->s;
    c->state = s->state;
    heli_touch(&c->m);
    return fmi2OK;
}

fmi2Status fmi2FreeFMUstate(fmi2Component comp, fmi2FMUstate *FMUstate) {
    CHECK("fmi2FreeFMUstate", ST_ANY);
    if (!FMUstate) return fail(c, "fmi2FreeFMUstate", "null FMUstate pointer");
    if (*FMUstate) c->cb.freeMemory(*FMUstate);
    *FMUstate = NULL;
    return fmi2OK;
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component comp, fmi2FMUstate FMUstate, size_t *size) {
    CHECK("fmi2SerializedFMUstateSize", ST_ANY);
    if (!snap_ok((const Snapshot *)FMUstate))
        return fail(c, "fmi2SerializedFMUstateSize", "not a state of this FMU");
    if (!size) return fail(c, "fmi2SerializedFMUstateSize", "null size pointer");
    *size = sizeof(Snapshot);
    return fmi2OK;
}

fmi2Status fmi2SerializeFMUstate(fmi2Component comp, fmi2FMUstate FMUstate,
                                 fmi2Byte serializedState[], size_t size) {
    CHECK("fmi2SerializeFMUstate", ST_ANY);
    if (!snap_ok((const Snapshot *)FMUstate))
        return fail(c, "fmi2SerializeFMUstate", "not a state of this FMU");
    if (!serializedState || size < sizeof(Snapshot))
        return fail(c, "fmi2SerializeFMUstate", "buffer too small");
    memcpy(serializedState, FMUstate, sizeof(Snapshot));
    return fmi2OK;
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component comp, const fmi2Byte serializedState[],
                                   size_t size, fmi2FMUstate *FMUstate) {
    CHECK("fmi2DeSerializeFMUstate", ST_ANY);
    if (!serializedState || size != sizeof(Snapshot) || !FMUstate)
        return fail(c, "fmi2DeSerializeFMUstate", "serialized state has the wrong size");
    Snapshot tmp;
    memcpy(&tmp, serializedState, sizeof(Snapshot));
    if (!snap_ok(&tmp)) return fail(c, "fmi2DeSerializeFMUstate", "not a state of this FMU");
    Snapshot *s = (Snapshot *)*FMUstate;
    if (!s) {
        s = (Snapshot *)c->cb.allocateMemory(1, sizeof(Snapshot));
        if (!s) return fail(c, "fmi2DeSerializeFMUstate", "out of memory");
    }
    *s = tmp;
    *FMUstate = s;
    return fmi2OK;
}

/* ---- directional derivatives (exact, from the CasADi Jacobian) ------------------------ */

/* row of [xdot; y] for an unknown, column of [x; u; d] for a known, or -1 */
static int unknown_row(unsigned int vr) {
    int i;
    switch (heli_vr_kind(vr, &i)) {
    case HELI_KIND_DERIV: return i;
    case HELI_KIND_OUTPUT: return HELI_NX + i;
    default: return -1;
    }
}
static int known_col(unsigned int vr) {
    int i;
    switch (heli_vr_kind(vr, &i)) {
    case HELI_KIND_STATE: return i;
    case HELI_KIND_INPUT: return HELI_NX + i;
    case HELI_KIND_DIST: return HELI_NX + HELI_NU + i;
    default: return -1;
    }
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component comp, const fmi2ValueReference vUnknown_ref[],
                                        size_t nUnknown, const fmi2ValueReference vKnown_ref[],
                                        size_t nKnown, const fmi2Real dvKnown[],
                                        fmi2Real dvUnknown[]) {
    CHECK("fmi2GetDirectionalDerivative", ST_INIT | ST_RUNNING);
    CHECK_PTR("fmi2GetDirectionalDerivative", vUnknown_ref, nUnknown);
    CHECK_PTR("fmi2GetDirectionalDerivative", dvUnknown, nUnknown);
    CHECK_PTR("fmi2GetDirectionalDerivative", vKnown_ref, nKnown);
    CHECK_PTR("fmi2GetDirectionalDerivative", dvKnown, nKnown);
    for (size_t j = 0; j < nKnown; j++) {
        if (known_col(vKnown_ref[j]) < 0) {
            log_msg(c, fmi2Error, "logStatusError",
                    "fmi2GetDirectionalDerivative: value reference %u is not a state or input",
                    vKnown_ref[j]);
            return fmi2Error;
        }
        /* in Co-Simulation the knowns are the inputs (the state is internal) */
        if (c->type == fmi2CoSimulation && known_col(vKnown_ref[j]) < HELI_NX) {
            log_msg(c, fmi2Error, "logStatusError",
                    "fmi2GetDirectionalDerivative: Co-Simulation knowns must be inputs, got %u",
                    vKnown_ref[j]);
            return fmi2Error;
        }
    }
    for (size_t i = 0; i < nUnknown; i++) {
        if (unknown_row(vUnknown_ref[i]) < 0) {
            log_msg(c, fmi2Error, "logStatusError",
                    "fmi2GetDirectionalDerivative: value reference %u is not a derivative or "
                    "output", vUnknown_ref[i]);
            return fmi2Error;
        }
    }
    const double *J = heli_jacobian(&c->m);
    for (size_t i = 0; i < nUnknown; i++) {
        int r = unknown_row(vUnknown_ref[i]);
        double acc = 0.0;
        for (size_t j = 0; j < nKnown; j++)
            acc += J[(size_t)known_col(vKnown_ref[j]) * HELI_NZ + (size_t)r] * dvKnown[j];
        dvUnknown[i] = acc;
    }
    return fmi2OK;
}

/* ---- Model Exchange ------------------------------------------------------------------- */

fmi2Status fmi2EnterEventMode(fmi2Component comp) {
    CHECK("fmi2EnterEventMode", ST_EVENT | ST_CONT);
    if (bad_type(c, "fmi2EnterEventMode", fmi2ModelExchange)) return fmi2Error;
    c->state = ST_EVENT;
    return fmi2OK;
}

fmi2Status fmi2NewDiscreteStates(fmi2Component comp, fmi2EventInfo *info) {
    CHECK("fmi2NewDiscreteStates", ST_EVENT);
    if (bad_type(c, "fmi2NewDiscreteStates", fmi2ModelExchange)) return fmi2Error;
    if (!info) return fail(c, "fmi2NewDiscreteStates", "null eventInfo");
    /* no discrete states, no time events: the clamp is continuous */
    info->newDiscreteStatesNeeded = fmi2False;
    info->terminateSimulation = fmi2False;
    info->nominalsOfContinuousStatesChanged = fmi2False;
    info->valuesOfContinuousStatesChanged = fmi2False;
    info->nextEventTimeDefined = fmi2False;
    info->nextEventTime = 0.0;
    return fmi2OK;
}

fmi2Status fmi2EnterContinuousTimeMode(fmi2Component comp) {
    CHECK("fmi2EnterContinuousTimeMode", ST_EVENT);
    if (bad_type(c, "fmi2EnterContinuousTimeMode", fmi2ModelExchange)) return fmi2Error;
    c->state = ST_CONT;
    return fmi2OK;
}

fmi2Status fmi2CompletedIntegratorStep(fmi2Component comp,
                                       fmi2Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi2Boolean *enterEventMode,
                                       fmi2Boolean *terminateSimulation) {
    (void)noSetFMUStatePriorToCurrentPoint;
    CHECK("fmi2CompletedIntegratorStep", ST_CONT);
    if (bad_type(c, "fmi2CompletedIntegratorStep", fmi2ModelExchange)) return fmi2Error;
    if (!enterEventMode || !terminateSimulation)
        return fail(c, "fmi2CompletedIntegratorStep", "null result pointer");
    *enterEventMode = fmi2False;
    *terminateSimulation = fmi2False;
    return fmi2OK;
}

fmi2Status fmi2SetTime(fmi2Component comp, fmi2Real time) {
    CHECK("fmi2SetTime", ST_EVENT | ST_CONT);
    if (bad_type(c, "fmi2SetTime", fmi2ModelExchange)) return fmi2Error;
    if (!isfinite(time)) return fail(c, "fmi2SetTime", "time must be finite");
    c->m.s.time = time;
    return fmi2OK;
}

fmi2Status fmi2SetContinuousStates(fmi2Component comp, const fmi2Real x[], size_t nx) {
    CHECK("fmi2SetContinuousStates", ST_EVENT | ST_CONT);
    if (bad_type(c, "fmi2SetContinuousStates", fmi2ModelExchange)) return fmi2Error;
    if (nx != HELI_NX || !x) return fail(c, "fmi2SetContinuousStates", "wrong number of states");
    for (size_t i = 0; i < nx; i++) {
        if (!isfinite(x[i])) {
            log_msg(c, fmi2Error, "logStatusError",
                    "fmi2SetContinuousStates: state %zu must be finite, got %g", i, x[i]);
            return fmi2Error;
        }
    }
    memcpy(c->m.s.x, x, sizeof(c->m.s.x));
    heli_touch(&c->m);
    return fmi2OK;
}

fmi2Status fmi2GetDerivatives(fmi2Component comp, fmi2Real derivatives[], size_t nx) {
    CHECK("fmi2GetDerivatives", ST_INIT | ST_EVENT | ST_CONT | ST_TERMINATED);
    if (bad_type(c, "fmi2GetDerivatives", fmi2ModelExchange)) return fmi2Error;
    if (nx != HELI_NX || !derivatives) return fail(c, "fmi2GetDerivatives", "wrong number of states");
    char why[256];
    if (heli_check_params(&c->m, why, sizeof(why))) return fail(c, "fmi2GetDerivatives", why);
    memcpy(derivatives, heli_derivatives(&c->m), sizeof(double) * HELI_NX);
    return fmi2OK;
}

fmi2Status fmi2GetEventIndicators(fmi2Component comp, fmi2Real eventIndicators[], size_t ni) {
    (void)eventIndicators;
    CHECK("fmi2GetEventIndicators", ST_INIT | ST_EVENT | ST_CONT | ST_TERMINATED);
    if (bad_type(c, "fmi2GetEventIndicators", fmi2ModelExchange)) return fmi2Error;
    if (ni != 0) return fail(c, "fmi2GetEventIndicators", "this model has no event indicators");
    return fmi2OK;
}

fmi2Status fmi2GetContinuousStates(fmi2Component comp, fmi2Real x[], size_t nx) {
    CHECK("fmi2GetContinuousStates", ST_INIT | ST_EVENT | ST_CONT | ST_TERMINATED);
    if (bad_type(c, "fmi2GetContinuousStates", fmi2ModelExchange)) return fmi2Error;
    if (nx != HELI_NX || !x) return fail(c, "fmi2GetContinuousStates", "wrong number of states");
    memcpy(x, c->m.s.x, sizeof(c->m.s.x));
    return fmi2OK;
}

fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component comp, fmi2Real x_nominal[],
                                             size_t nx) {
    CHECK("fmi2GetNominalsOfContinuousStates", ST_ANY);
    if (bad_type(c, "fmi2GetNominalsOfContinuousStates", fmi2ModelExchange)) return fmi2Error;
    if (nx != HELI_NX || !x_nominal)
        return fail(c, "fmi2GetNominalsOfContinuousStates", "wrong number of states");
    for (size_t i = 0; i < nx; i++) x_nominal[i] = 1.0;
    return fmi2OK;
}

/* ---- Co-Simulation -------------------------------------------------------------------- */

fmi2Status fmi2SetRealInputDerivatives(fmi2Component comp, const fmi2ValueReference vr[],
                                       size_t nvr, const fmi2Integer order[],
                                       const fmi2Real value[]) {
    (void)vr;
    (void)order;
    (void)value;
    CHECK("fmi2SetRealInputDerivatives", ST_INSTANTIATED | ST_INIT | ST_STEP_COMPLETE);
    if (nvr == 0) return fmi2OK;
    return fail(c, "fmi2SetRealInputDerivatives",
                "inputs are held constant over a step (canInterpolateInputs=false)");
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component comp, const fmi2ValueReference vr[],
                                        size_t nvr, const fmi2Integer order[],
                                        fmi2Real value[]) {
    (void)vr;
    (void)order;
    (void)value;
    CHECK("fmi2GetRealOutputDerivatives", ST_STEP_COMPLETE | ST_STEP_FAILED);
    if (nvr == 0) return fmi2OK;
    return fail(c, "fmi2GetRealOutputDerivatives", "maxOutputDerivativeOrder is 0");
}

fmi2Status fmi2DoStep(fmi2Component comp, fmi2Real currentCommunicationPoint,
                      fmi2Real communicationStepSize, fmi2Boolean noSetFMUStatePriorToCurrentPoint) {
    (void)noSetFMUStatePriorToCurrentPoint;
    CHECK("fmi2DoStep", ST_STEP_COMPLETE);
    if (bad_type(c, "fmi2DoStep", fmi2CoSimulation)) return fmi2Error;
    if (!(communicationStepSize >= 0.0) || !isfinite(communicationStepSize)) {
        log_msg(c, fmi2Error, "logStatusError",
                "fmi2DoStep: communicationStepSize must be >= 0 s, got %g", communicationStepSize);
        return fmi2Error;
    }
    if (!isfinite(currentCommunicationPoint))
        return fail(c, "fmi2DoStep", "currentCommunicationPoint must be finite");
    char why[256];
    if (heli_check_params(&c->m, why, sizeof(why))) return fail(c, "fmi2DoStep", why);
    int rc = heli_step(&c->m, communicationStepSize);
    if (rc == 2) {
        log_msg(c, fmi2Error, "logStatusError",
                "fmi2DoStep: communicationStepSize %g s needs more than %g RK4 sub-steps of "
                "h_max = %g s", communicationStepSize, HELI_MAX_SUBSTEPS, c->m.s.h_max);
        return fmi2Error;
    }
    if (rc) {
        c->state = ST_STEP_FAILED;
        return fail(c, "fmi2DoStep", "the state became non-finite; the step was not taken");
    }
    c->m.s.time = currentCommunicationPoint + communicationStepSize;
    return fmi2OK;
}

fmi2Status fmi2CancelStep(fmi2Component comp) {
    CHECK("fmi2CancelStep", ST_STEP_COMPLETE);
    return fail(c, "fmi2CancelStep", "doStep never returns fmi2Pending");
}

fmi2Status fmi2GetStatus(fmi2Component comp, const fmi2StatusKind s, fmi2Status *value) {
    (void)s;
    (void)value;
    CHECK("fmi2GetStatus", ST_STEP_COMPLETE | ST_STEP_FAILED | ST_TERMINATED);
    return fail(c, "fmi2GetStatus", "no asynchronous steps");
}

fmi2Status fmi2GetRealStatus(fmi2Component comp, const fmi2StatusKind s, fmi2Real *value) {
    CHECK("fmi2GetRealStatus", ST_STEP_COMPLETE | ST_STEP_FAILED | ST_TERMINATED);
    if (s == fmi2LastSuccessfulTime && value) {
        *value = c->m.s.time;
        return fmi2OK;
    }
    return fail(c, "fmi2GetRealStatus", "only fmi2LastSuccessfulTime is available");
}

fmi2Status fmi2GetIntegerStatus(fmi2Component comp, const fmi2StatusKind s, fmi2Integer *value) {
    (void)s;
    (void)value;
    CHECK("fmi2GetIntegerStatus", ST_STEP_COMPLETE | ST_STEP_FAILED | ST_TERMINATED);
    return fail(c, "fmi2GetIntegerStatus", "no integer status");
}

fmi2Status fmi2GetBooleanStatus(fmi2Component comp, const fmi2StatusKind s, fmi2Boolean *value) {
    CHECK("fmi2GetBooleanStatus", ST_STEP_COMPLETE | ST_STEP_FAILED | ST_TERMINATED);
    if (s == fmi2Terminated && value) {
        *value = fmi2False;
        return fmi2OK;
    }
    return fail(c, "fmi2GetBooleanStatus", "only fmi2Terminated is available");
}

fmi2Status fmi2GetStringStatus(fmi2Component comp, const fmi2StatusKind s, fmi2String *value) {
    (void)s;
    (void)value;
    CHECK("fmi2GetStringStatus", ST_STEP_COMPLETE | ST_STEP_FAILED | ST_TERMINATED);
    return fail(c, "fmi2GetStringStatus", "no string status");
}
