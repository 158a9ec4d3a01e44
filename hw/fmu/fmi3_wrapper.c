/* FMI 3.0 Model Exchange + Co-Simulation interface of the rig's plant.
 *
 * The same core (heli_core.c) and generated model (heli_model.c) as the
 * FMI 2 wrapper. Co-Simulation: fixed-step RK4 inside fmi3DoStep, inputs
 * held, no event mode. Every misuse returns fmi3Error and logs the reason
 * through the host's logMessage callback; nothing aborts. Only fmi3*
 * symbols are exported. The functions for features this model does not have
 * (other variable types, clocks, configuration mode) are in fmi3_unused.c.
 */
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi3_instance.h"

#define SNAP_MAGIC 0x33494c48u /* "HLI3" */
#define SNAP_VERSION 2u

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
    case ST_STEP: return "StepMode";
    case ST_TERMINATED: return "Terminated";
    default: return "?";
    }
}

void heli3_log(Inst *c, fmi3Status status, const char *category, const char *fmt, ...) {
    if (!c || !c->log) return;
    if (status == fmi3OK && !c->logging) return;
    char buf[512];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(buf, sizeof(buf), fmt, ap);
    va_end(ap);
    c->log(c->env, status, category, buf);
}

fmi3Status heli3_fail(Inst *c, const char *fn, const char *why) {
    heli3_log(c, fmi3Error, "logStatusError", "%s: %s", fn, why);
    return fmi3Error;
}

int heli3_bad_state(Inst *c, const char *fn, int allowed) {
    if (c->state & allowed) return 0;
    heli3_log(c, fmi3Error, "logStatusError", "%s: not allowed in state %s", fn,
            state_name(c->state));
    return 1;
}

int heli3_bad_type(Inst *c, const char *fn, int type) {
    if (c->type == type) return 0;
    heli3_log(c, fmi3Error, "logStatusError", "%s: only for %s instances", fn,
            type == IS_ME ? "Model Exchange" : "Co-Simulation");
    return 1;
}

/* ---- inquire, instantiate, free ------------------------------------------------------- */

const char *fmi3GetVersion(void) { return fmi3Version; }

static Inst *instantiate(fmi3String instanceName, fmi3String token, fmi3Boolean loggingOn,
                         fmi3InstanceEnvironment env, fmi3LogMessageCallback logMessage,
                         int type) {
    if (!token || strcmp(token, HELI_GUID) != 0) {
        if (logMessage)
            logMessage(env, fmi3Error, "logStatusError",
                       "fmi3Instantiate: instantiationToken does not match this binary");
        return NULL;
    }
    if (heli_libm_init()) {
        if (logMessage)
            logMessage(env, fmi3Error, "logStatusError",
                       "fmi3Instantiate: the math library (libm.so.6) was not found");
        return NULL;
    }
    const char *name = instanceName ? instanceName : "heli";
    Inst *c = (Inst *)calloc(1, sizeof(Inst));
    if (!c) return NULL;
    c->name = (char *)malloc(strlen(name) + 1);
    if (!c->name) {
        free(c);
        return NULL;
    }
    strcpy(c->name, name);
    c->log = logMessage;
    c->env = env;
    c->type = type;
    c->state = ST_INSTANTIATED;
    c->logging = loggingOn ? 1 : 0;
    heli_init(&c->m);
    return c;
}

fmi3Instance fmi3InstantiateModelExchange(fmi3String instanceName, fmi3String instantiationToken,
                                          fmi3String resourcePath, fmi3Boolean visible,
                                          fmi3Boolean loggingOn,
                                          fmi3InstanceEnvironment instanceEnvironment,
                                          fmi3LogMessageCallback logMessage) {
    (void)resourcePath;
    (void)visible;
    return instantiate(instanceName, instantiationToken, loggingOn, instanceEnvironment,
                       logMessage, IS_ME);
}

fmi3Instance fmi3InstantiateCoSimulation(
    fmi3String instanceName, fmi3String instantiationToken, fmi3String resourcePath,
    fmi3Boolean visible, fmi3Boolean loggingOn, fmi3Boolean eventModeUsed,
    fmi3Boolean earlyReturnAllowed, const fmi3ValueReference requiredIntermediateVariables[],
    size_t nRequiredIntermediateVariables, fmi3InstanceEnvironment instanceEnvironment,
    fmi3LogMessageCallback logMessage, fmi3IntermediateUpdateCallback intermediateUpdate) {
    (void)resourcePath;
    (void)visible;
    (void)earlyReturnAllowed;
    (void)requiredIntermediateVariables;
    (void)intermediateUpdate;
    if (eventModeUsed || nRequiredIntermediateVariables > 0) {
        if (logMessage)
            logMessage(instanceEnvironment, fmi3Error, "logStatusError",
                       "fmi3InstantiateCoSimulation: no event mode and no intermediate "
                       "variables in this FMU (hasEventMode=false)");
        return NULL;
    }
    return instantiate(instanceName, instantiationToken, loggingOn, instanceEnvironment,
                       logMessage, IS_CS);
}

fmi3Instance fmi3InstantiateScheduledExecution(
    fmi3String instanceName, fmi3String instantiationToken, fmi3String resourcePath,
    fmi3Boolean visible, fmi3Boolean loggingOn, fmi3InstanceEnvironment instanceEnvironment,
    fmi3LogMessageCallback logMessage, fmi3ClockUpdateCallback clockUpdate,
    fmi3LockPreemptionCallback lockPreemption, fmi3UnlockPreemptionCallback unlockPreemption) {
    (void)instanceName;
    (void)instantiationToken;
    (void)resourcePath;
    (void)visible;
    (void)loggingOn;
    (void)clockUpdate;
    (void)lockPreemption;
    (void)unlockPreemption;
    if (logMessage)
        logMessage(instanceEnvironment, fmi3Error, "logStatusError",
                   "fmi3InstantiateScheduledExecution: not supported by this FMU");
    return NULL;
}

void fmi3FreeInstance(fmi3Instance instance) {
    Inst *c = (Inst *)instance;
    if (!c) return;
    free(c->name);
    free(c);
}

fmi3Status fmi3SetDebugLogging(fmi3Instance instance, fmi3Boolean loggingOn, size_t nCategories,
                               const fmi3String categories[]) {
    (void)nCategories;
    (void)categories;
    CHECK("fmi3SetDebugLogging", ST_ANY);
    c->logging = loggingOn ? 1 : 0;
    return fmi3OK;
}

/* ---- initialization, termination, reset ----------------------------------------------- */

fmi3Status fmi3EnterInitializationMode(fmi3Instance instance, fmi3Boolean toleranceDefined,
                                       fmi3Float64 tolerance, fmi3Float64 startTime,
                                       fmi3Boolean stopTimeDefined, fmi3Float64 stopTime) {
    (void)toleranceDefined;
    (void)tolerance;
    CHECK("fmi3EnterInitializationMode", ST_INSTANTIATED);
    if (!isfinite(startTime))
        return heli3_fail(c, "fmi3EnterInitializationMode", "startTime must be finite");
    if (stopTimeDefined && !(stopTime >= startTime))
        return heli3_fail(c, "fmi3EnterInitializationMode", "stopTime must not precede startTime");
    c->m.s.time = startTime;
    c->state = ST_INIT;
    return fmi3OK;
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance instance) {
    CHECK("fmi3ExitInitializationMode", ST_INIT);
    char why[256];
    if (heli_check_params(&c->m, why, sizeof(why)))
        return heli3_fail(c, "fmi3ExitInitializationMode", why);
    c->state = c->type == IS_ME ? ST_EVENT : ST_STEP;
    return fmi3OK;
}

fmi3Status fmi3EnterEventMode(fmi3Instance instance) {
    CHECK("fmi3EnterEventMode", ST_EVENT | ST_CONT);
    if (heli3_bad_type(c, "fmi3EnterEventMode", IS_ME)) return fmi3Error;
    c->state = ST_EVENT;
    return fmi3OK;
}

fmi3Status fmi3Terminate(fmi3Instance instance) {
    CHECK("fmi3Terminate", ST_RUNNING);
    c->state = ST_TERMINATED;
    return fmi3OK;
}

fmi3Status fmi3Reset(fmi3Instance instance) {
    CHECK("fmi3Reset", ST_ANY);
    heli_init(&c->m);
    c->state = ST_INSTANTIATED;
    return fmi3OK;
}

/* ---- Float64 get / set ---------------------------------------------------------------- */

fmi3Status fmi3GetFloat64(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                          fmi3Float64 values[], size_t nValues) {
    CHECK("fmi3GetFloat64", ST_INIT | ST_RUNNING | ST_TERMINATED);
    CHECK_PTR("fmi3GetFloat64", vr, nvr);
    CHECK_PTR("fmi3GetFloat64", values, nvr);
    if (nValues != nvr) return heli3_fail(c, "fmi3GetFloat64", "nValues must equal the number of scalars");
    for (size_t i = 0; i < nvr; i++) {
        if (vr[i] == HELI_VR_TIME) {
            values[i] = c->m.s.time;
        } else if (heli_get_real(&c->m, vr[i], &values[i])) {
            heli3_log(c, fmi3Error, "logStatusError", "fmi3GetFloat64: unknown value reference %u",
                    vr[i]);
            return fmi3Error;
        }
    }
    return fmi3OK;
}

fmi3Status fmi3SetFloat64(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                          const fmi3Float64 values[], size_t nValues) {
    CHECK("fmi3SetFloat64", ST_INSTANTIATED | ST_INIT | ST_RUNNING);
    CHECK_PTR("fmi3SetFloat64", vr, nvr);
    CHECK_PTR("fmi3SetFloat64", values, nvr);
    if (nValues != nvr) return heli3_fail(c, "fmi3SetFloat64", "nValues must equal the number of scalars");
    for (size_t i = 0; i < nvr; i++) {
        if (vr[i] == HELI_VR_TIME) return heli3_fail(c, "fmi3SetFloat64", "time cannot be set");
    }
    char why[384];
    if (heli_set_batch(&c->m, vr, values, nvr, c->state & (ST_INSTANTIATED | ST_INIT) ? 0 : 1,
                       "fmi3ExitInitializationMode", why, sizeof(why)))
        return heli3_fail(c, "fmi3SetFloat64", why);
    return fmi3OK;
}

/* ---- FMU state ------------------------------------------------------------------------ */

static int snap_ok(const Snapshot *s) {
    return s && s->magic == SNAP_MAGIC && s->version == SNAP_VERSION && s->nx == HELI_NX &&
           s->ntheta == HELI_NTHETA && (s->state & ST_ANY) && !(s->state & (s->state - 1));
}

fmi3Status fmi3GetFMUState(fmi3Instance instance, fmi3FMUState *FMUState) {
    CHECK("fmi3GetFMUState", ST_ANY);
    if (!FMUState) return heli3_fail(c, "fmi3GetFMUState", "null FMUState pointer");
    Snapshot *s = (Snapshot *)*FMUState;
    if (!s) {
        s = (Snapshot *)malloc(sizeof(Snapshot));
        if (!s) return heli3_fail(c, "fmi3GetFMUState", "out of memory");
    }
    s->magic = SNAP_MAGIC;
    s->version = SNAP_VERSION;
    s->nx = HELI_NX;
    s->ntheta = HELI_NTHETA;
    s->type = (int)c->type;
    s->state = c->state;
    s->s = c->m.s;
    *FMUState = s;
    return fmi3OK;
}

fmi3Status fmi3SetFMUState(fmi3Instance instance, fmi3FMUState FMUState) {
    CHECK("fmi3SetFMUState", ST_ANY);
    const Snapshot *s = (const Snapshot *)FMUState;
    if (!snap_ok(s)) return heli3_fail(c, "fmi3SetFMUState", "not a state of this FMU");
    if (s->type != (int)c->type)
        return heli3_fail(c, "fmi3SetFMUState", s->type == (int)IS_ME
                        ? "a state of a Model Exchange instance cannot be set into a "
                          "Co-Simulation instance"
                        : "a state of a Co-Simulation instance cannot be set into a "
                          "Model Exchange instance");
    c->m.s = s->s;
    c->state = s->state;
    heli_touch(&c->m);
    return fmi3OK;
}

fmi3Status fmi3FreeFMUState(fmi3Instance instance, fmi3FMUState *FMUState) {
    CHECK("fmi3FreeFMUState", ST_ANY);
    if (!FMUState) return heli3_fail(c, "fmi3FreeFMUState", "null FMUState pointer");
    free(*FMUState);
    *FMUState = NULL;
    return fmi3OK;
}

fmi3Status fmi3SerializedFMUStateSize(fmi3Instance instance, fmi3FMUState FMUState,
                                      size_t *size) {
    CHECK("fmi3SerializedFMUStateSize", ST_ANY);
    if (!snap_ok((const Snapshot *)FMUState) || !size)
        return heli3_fail(c, "fmi3SerializedFMUStateSize", "not a state of this FMU");
    *size = sizeof(Snapshot);
    return fmi3OK;
}

fmi3Status fmi3SerializeFMUState(fmi3Instance instance, fmi3FMUState FMUState,
                                 fmi3Byte serializedState[], size_t size) {
    CHECK("fmi3SerializeFMUState", ST_ANY);
    if (!snap_ok((const Snapshot *)FMUState))
        return heli3_fail(c, "fmi3SerializeFMUState", "not a state of this FMU");
    if (!serializedState || size < sizeof(Snapshot))
        return heli3_fail(c, "fmi3SerializeFMUState", "buffer too small");
    memcpy(serializedState, FMUState, sizeof(Snapshot));
    return fmi3OK;
}

fmi3Status fmi3DeserializeFMUState(fmi3Instance instance, const fmi3Byte serializedState[],
                                   size_t size, fmi3FMUState *FMUState) {
    CHECK("fmi3DeserializeFMUState", ST_ANY);
    if (!serializedState || size != sizeof(Snapshot) || !FMUState)
        return heli3_fail(c, "fmi3DeserializeFMUState", "serialized state has the wrong size");
    Snapshot tmp;
    memcpy(&tmp, serializedState, sizeof(Snapshot));
    if (!snap_ok(&tmp)) return heli3_fail(c, "fmi3DeserializeFMUState", "not a state of this FMU");
    Snapshot *s = (Snapshot *)*FMUState;
    if (!s) {
        s = (Snapshot *)malloc(sizeof(Snapshot));
        if (!s) return heli3_fail(c, "fmi3DeserializeFMUState", "out of memory");
    }
    *s = tmp;
    *FMUState = s;
    return fmi3OK;
}

/* ---- directional and adjoint derivatives (exact, from the CasADi Jacobian) ------------- */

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

static fmi3Status check_refs(Inst *c, const char *fn, const fmi3ValueReference unknowns[],
                             size_t nU, const fmi3ValueReference knowns[], size_t nK) {
    for (size_t j = 0; j < nK; j++) {
        if (known_col(knowns[j]) < 0 || (c->type == IS_CS && known_col(knowns[j]) < HELI_NX)) {
            heli3_log(c, fmi3Error, "logStatusError",
                    "%s: value reference %u is not a valid known (state or input)", fn, knowns[j]);
            return fmi3Error;
        }
    }
    for (size_t i = 0; i < nU; i++) {
        if (unknown_row(unknowns[i]) < 0) {
            heli3_log(c, fmi3Error, "logStatusError",
                    "%s: value reference %u is not a derivative or output", fn, unknowns[i]);
            return fmi3Error;
        }
    }
    return fmi3OK;
}

fmi3Status fmi3GetDirectionalDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[],
                                        size_t nUnknowns, const fmi3ValueReference knowns[],
                                        size_t nKnowns, const fmi3Float64 seed[], size_t nSeed,
                                        fmi3Float64 sensitivity[], size_t nSensitivity) {
    CHECK("fmi3GetDirectionalDerivative", ST_INIT | ST_RUNNING);
    if (nSeed != nKnowns || nSensitivity != nUnknowns || (nKnowns && (!knowns || !seed)) ||
        (nUnknowns && (!unknowns || !sensitivity)))
        return heli3_fail(c, "fmi3GetDirectionalDerivative", "array sizes do not match");
    if (check_refs(c, "fmi3GetDirectionalDerivative", unknowns, nUnknowns, knowns, nKnowns))
        return fmi3Error;
    const double *J = heli_jacobian(&c->m);
    for (size_t i = 0; i < nUnknowns; i++) {
        int r = unknown_row(unknowns[i]);
        double acc = 0.0;
        for (size_t j = 0; j < nKnowns; j++)
            acc += J[(size_t)known_col(knowns[j]) * HELI_NZ + (size_t)r] * seed[j];
        sensitivity[i] = acc;
    }
    return fmi3OK;
}

fmi3Status fmi3GetAdjointDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[],
                                    size_t nUnknowns, const fmi3ValueReference knowns[],
                                    size_t nKnowns, const fmi3Float64 seed[], size_t nSeed,
                                    fmi3Float64 sensitivity[], size_t nSensitivity) {
    CHECK("fmi3GetAdjointDerivative", ST_INIT | ST_RUNNING);
    if (nSeed != nUnknowns || nSensitivity != nKnowns || (nKnowns && (!knowns || !sensitivity)) ||
        (nUnknowns && (!unknowns || !seed)))
        return heli3_fail(c, "fmi3GetAdjointDerivative", "array sizes do not match");
    if (check_refs(c, "fmi3GetAdjointDerivative", unknowns, nUnknowns, knowns, nKnowns))
        return fmi3Error;
    const double *J = heli_jacobian(&c->m);
    for (size_t j = 0; j < nKnowns; j++) {
        size_t col = (size_t)known_col(knowns[j]);
        double acc = 0.0;
        for (size_t i = 0; i < nUnknowns; i++)
            acc += J[col * HELI_NZ + (size_t)unknown_row(unknowns[i])] * seed[i];
        sensitivity[j] = acc;
    }
    return fmi3OK;
}

fmi3Status fmi3EvaluateDiscreteStates(fmi3Instance instance) {
    CHECK("fmi3EvaluateDiscreteStates", ST_ANY);
    return fmi3OK; /* no discrete states */
}

fmi3Status fmi3UpdateDiscreteStates(fmi3Instance instance, fmi3Boolean *discreteStatesNeedUpdate,
                                    fmi3Boolean *terminateSimulation,
                                    fmi3Boolean *nominalsOfContinuousStatesChanged,
                                    fmi3Boolean *valuesOfContinuousStatesChanged,
                                    fmi3Boolean *nextEventTimeDefined,
                                    fmi3Float64 *nextEventTime) {
    CHECK("fmi3UpdateDiscreteStates", ST_EVENT);
    if (!discreteStatesNeedUpdate || !terminateSimulation || !nominalsOfContinuousStatesChanged ||
        !valuesOfContinuousStatesChanged || !nextEventTimeDefined || !nextEventTime)
        return heli3_fail(c, "fmi3UpdateDiscreteStates", "null result pointer");
    *discreteStatesNeedUpdate = fmi3False;
    *terminateSimulation = fmi3False;
    *nominalsOfContinuousStatesChanged = fmi3False;
    *valuesOfContinuousStatesChanged = fmi3False;
    *nextEventTimeDefined = fmi3False;
    *nextEventTime = 0.0;
    return fmi3OK;
}

/* ---- Model Exchange ------------------------------------------------------------------- */

fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance instance) {
    CHECK("fmi3EnterContinuousTimeMode", ST_EVENT);
    if (heli3_bad_type(c, "fmi3EnterContinuousTimeMode", IS_ME)) return fmi3Error;
    c->state = ST_CONT;
    return fmi3OK;
}

fmi3Status fmi3CompletedIntegratorStep(fmi3Instance instance,
                                       fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi3Boolean *enterEventMode,
                                       fmi3Boolean *terminateSimulation) {
    (void)noSetFMUStatePriorToCurrentPoint;
    CHECK("fmi3CompletedIntegratorStep", ST_CONT);
    if (!enterEventMode || !terminateSimulation)
        return heli3_fail(c, "fmi3CompletedIntegratorStep", "null result pointer");
    *enterEventMode = fmi3False;
    *terminateSimulation = fmi3False;
    return fmi3OK;
}

fmi3Status fmi3SetTime(fmi3Instance instance, fmi3Float64 time) {
    CHECK("fmi3SetTime", ST_EVENT | ST_CONT);
    if (heli3_bad_type(c, "fmi3SetTime", IS_ME)) return fmi3Error;
    if (!isfinite(time)) return heli3_fail(c, "fmi3SetTime", "time must be finite");
    c->m.s.time = time;
    return fmi3OK;
}

fmi3Status fmi3SetContinuousStates(fmi3Instance instance, const fmi3Float64 x[], size_t nx) {
    CHECK("fmi3SetContinuousStates", ST_CONT);
    if (heli3_bad_type(c, "fmi3SetContinuousStates", IS_ME)) return fmi3Error;
    if (nx != HELI_NX || !x) return heli3_fail(c, "fmi3SetContinuousStates", "wrong number of states");
    for (size_t i = 0; i < nx; i++) {
        if (!isfinite(x[i])) {
            heli3_log(c, fmi3Error, "logStatusError",
                    "fmi3SetContinuousStates: state %zu must be finite, got %g", i, x[i]);
            return fmi3Error;
        }
    }
    memcpy(c->m.s.x, x, sizeof(c->m.s.x));
    heli_touch(&c->m);
    return fmi3OK;
}

fmi3Status fmi3GetContinuousStateDerivatives(fmi3Instance instance, fmi3Float64 derivatives[],
                                             size_t nx) {
    CHECK("fmi3GetContinuousStateDerivatives", ST_INIT | ST_EVENT | ST_CONT | ST_TERMINATED);
    if (heli3_bad_type(c, "fmi3GetContinuousStateDerivatives", IS_ME)) return fmi3Error;
    if (nx != HELI_NX || !derivatives)
        return heli3_fail(c, "fmi3GetContinuousStateDerivatives", "wrong number of states");
    char why[256];
    if (heli_check_params(&c->m, why, sizeof(why)))
        return heli3_fail(c, "fmi3GetContinuousStateDerivatives", why);
    memcpy(derivatives, heli_derivatives(&c->m), sizeof(double) * HELI_NX);
    return fmi3OK;
}

fmi3Status fmi3GetEventIndicators(fmi3Instance instance, fmi3Float64 eventIndicators[], size_t n) {
    (void)eventIndicators;
    CHECK("fmi3GetEventIndicators", ST_INIT | ST_EVENT | ST_CONT | ST_TERMINATED);
    return n == 0 ? fmi3OK : heli3_fail(c, "fmi3GetEventIndicators", "this model has no event indicators");
}

fmi3Status fmi3GetContinuousStates(fmi3Instance instance, fmi3Float64 x[], size_t nx) {
    CHECK("fmi3GetContinuousStates", ST_INIT | ST_EVENT | ST_CONT | ST_TERMINATED);
    if (nx != HELI_NX || !x) return heli3_fail(c, "fmi3GetContinuousStates", "wrong number of states");
    memcpy(x, c->m.s.x, sizeof(c->m.s.x));
    return fmi3OK;
}

fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance instance, fmi3Float64 nominals[],
                                             size_t nx) {
    CHECK("fmi3GetNominalsOfContinuousStates", ST_ANY);
    if (nx != HELI_NX || !nominals)
        return heli3_fail(c, "fmi3GetNominalsOfContinuousStates", "wrong number of states");
    for (size_t i = 0; i < nx; i++) nominals[i] = 1.0;
    return fmi3OK;
}

fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance instance, size_t *n) {
    CHECK("fmi3GetNumberOfEventIndicators", ST_ANY);
    if (!n) return heli3_fail(c, "fmi3GetNumberOfEventIndicators", "null pointer");
    *n = 0;
    return fmi3OK;
}

fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance instance, size_t *n) {
    CHECK("fmi3GetNumberOfContinuousStates", ST_ANY);
    if (!n) return heli3_fail(c, "fmi3GetNumberOfContinuousStates", "null pointer");
    *n = HELI_NX;
    return fmi3OK;
}

/* ---- Co-Simulation -------------------------------------------------------------------- */

fmi3Status fmi3EnterStepMode(fmi3Instance instance) {
    CHECK("fmi3EnterStepMode", ST_STEP);
    return fmi3OK; /* no event mode: already in step mode after initialization */
}

fmi3Status fmi3GetOutputDerivatives(fmi3Instance instance, const fmi3ValueReference vr[],
                                    size_t nvr, const fmi3Int32 orders[], fmi3Float64 values[],
                                    size_t nValues) {
    (void)vr; (void)orders; (void)values; (void)nValues;
    CHECK("fmi3GetOutputDerivatives", ST_STEP | ST_TERMINATED);
    return nvr == 0 ? fmi3OK : heli3_fail(c, "fmi3GetOutputDerivatives", "maxOutputDerivativeOrder is 0");
}

fmi3Status fmi3DoStep(fmi3Instance instance, fmi3Float64 currentCommunicationPoint,
                      fmi3Float64 communicationStepSize, fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                      fmi3Boolean *eventHandlingNeeded, fmi3Boolean *terminateSimulation,
                      fmi3Boolean *earlyReturn, fmi3Float64 *lastSuccessfulTime) {
    (void)noSetFMUStatePriorToCurrentPoint;
    CHECK("fmi3DoStep", ST_STEP);
    if (heli3_bad_type(c, "fmi3DoStep", IS_CS)) return fmi3Error;
    if (!eventHandlingNeeded || !terminateSimulation || !earlyReturn || !lastSuccessfulTime)
        return heli3_fail(c, "fmi3DoStep", "null result pointer");
    *eventHandlingNeeded = fmi3False;
    *terminateSimulation = fmi3False;
    *earlyReturn = fmi3False;
    *lastSuccessfulTime = c->m.s.time;
    if (!(communicationStepSize >= 0.0) || !isfinite(communicationStepSize)) {
        heli3_log(c, fmi3Error, "logStatusError",
                "fmi3DoStep: communicationStepSize must be >= 0 s, got %g", communicationStepSize);
        return fmi3Error;
    }
    if (!isfinite(currentCommunicationPoint))
        return heli3_fail(c, "fmi3DoStep", "currentCommunicationPoint must be finite");
    char why[256];
    if (heli_check_params(&c->m, why, sizeof(why))) return heli3_fail(c, "fmi3DoStep", why);
    int rc = heli_step(&c->m, communicationStepSize);
    if (rc == 2) {
        heli3_log(c, fmi3Error, "logStatusError",
                  "fmi3DoStep: communicationStepSize %g s needs more than %g RK4 sub-steps of "
                  "h_max = %g s", communicationStepSize, HELI_MAX_SUBSTEPS, c->m.s.h_max);
        return fmi3Error;
    }
    if (rc)
        return heli3_fail(c, "fmi3DoStep", "the state became non-finite; the step was not taken");
    c->m.s.time = currentCommunicationPoint + communicationStepSize;
    *lastSuccessfulTime = c->m.s.time;
    return fmi3OK;
}
