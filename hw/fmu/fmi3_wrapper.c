/* FMI 3.0 Model Exchange + Co-Simulation interface of the rig's plant.
 *
 * The same core (heli_core.c) and generated model (heli_model.c) as the
 * FMI 2 wrapper. Co-Simulation: fixed-step RK4 inside fmi3DoStep, inputs
 * held, no event mode. Every misuse returns fmi3Error and logs the reason
 * through the host's logMessage callback; nothing aborts. Only fmi3*
 * symbols are exported.
 */
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi3Functions.h"
#include "heli_core.h"

enum {
    ST_INSTANTIATED = 1 << 0,
    ST_INIT = 1 << 1,
    ST_EVENT = 1 << 2,
    ST_CONT = 1 << 3,
    ST_STEP = 1 << 4,
    ST_TERMINATED = 1 << 5,
};
#define ST_RUNNING (ST_EVENT | ST_CONT | ST_STEP)
#define ST_ANY (ST_INSTANTIATED | ST_INIT | ST_RUNNING | ST_TERMINATED)

#define SNAP_MAGIC 0x33494c48u /* "HLI3" */
#define SNAP_VERSION 1u
#define IS_ME 0
#define IS_CS 1

typedef struct {
    HeliModel m;
    fmi3LogMessageCallback log;
    fmi3InstanceEnvironment env;
    char *name;
    int type;
    int state;
    int logging;
} Inst;

typedef struct {
    unsigned int magic, version, nx, ntheta;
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

static void log_msg(Inst *c, fmi3Status status, const char *category, const char *fmt, ...) {
    if (!c || !c->log) return;
    if (status == fmi3OK && !c->logging) return;
    char buf[512];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(buf, sizeof(buf), fmt, ap);
    va_end(ap);
    c->log(c->env, status, category, buf);
}

static fmi3Status fail(Inst *c, const char *fn, const char *why) {
    log_msg(c, fmi3Error, "logStatusError", "%s: %s", fn, why);
    return fmi3Error;
}

static int bad_state(Inst *c, const char *fn, int allowed) {
    if (c->state & allowed) return 0;
    log_msg(c, fmi3Error, "logStatusError", "%s: not allowed in state %s", fn,
            state_name(c->state));
    return 1;
}

static int bad_type(Inst *c, const char *fn, int type) {
    if (c->type == type) return 0;
    log_msg(c, fmi3Error, "logStatusError", "%s: only for %s instances", fn,
            type == IS_ME ? "Model Exchange" : "Co-Simulation");
    return 1;
}

#define CHECK(fn, allowed)                                                                     \
    Inst *c = (Inst *)instance;                                                                \
    if (!c) return fmi3Error;                                                                  \
    if (bad_state(c, fn, allowed)) return fmi3Error;                                           \
    log_msg(c, fmi3OK, "logCalls", "%s", fn)

#define CHECK_PTR(fn, p, n)                                                                    \
    if ((n) > 0 && !(p)) return fail(c, fn, "null array argument")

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
        return fail(c, "fmi3EnterInitializationMode", "startTime must be finite");
    if (stopTimeDefined && !(stopTime >= startTime))
        return fail(c, "fmi3EnterInitializationMode", "stopTime must not precede startTime");
    c->m.s.time = startTime;
    c->state = ST_INIT;
    return fmi3OK;
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance instance) {
    CHECK("fmi3ExitInitializationMode", ST_INIT);
    char why[256];
    if (heli_check_params(&c->m, why, sizeof(why)))
        return fail(c, "fmi3ExitInitializationMode", why);
    c->state = c->type == IS_ME ? ST_EVENT : ST_STEP;
    return fmi3OK;
}

fmi3Status fmi3EnterEventMode(fmi3Instance instance) {
    CHECK("fmi3EnterEventMode", ST_EVENT | ST_CONT);
    if (bad_type(c, "fmi3EnterEventMode", IS_ME)) return fmi3Error;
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
    if (nValues != nvr) return fail(c, "fmi3GetFloat64", "nValues must equal the number of scalars");
    for (size_t i = 0; i < nvr; i++) {
        if (vr[i] == HELI_VR_TIME) {
            values[i] = c->m.s.time;
        } else if (heli_get_real(&c->m, vr[i], &values[i])) {
            log_msg(c, fmi3Error, "logStatusError", "fmi3GetFloat64: unknown value reference %u",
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
    if (nValues != nvr) return fail(c, "fmi3SetFloat64", "nValues must equal the number of scalars");
    char why[256];
    for (size_t i = 0; i < nvr; i++) {
        int idx;
        int kind = heli_vr_kind(vr[i], &idx);
        if ((kind == HELI_KIND_STATE || kind == HELI_KIND_HMAX) &&
            !(c->state & (ST_INSTANTIATED | ST_INIT))) {
            log_msg(c, fmi3Error, "logStatusError",
                    "fmi3SetFloat64: value reference %u can only be set before "
                    "fmi3ExitInitializationMode", vr[i]);
            return fmi3Error;
        }
        if (vr[i] == HELI_VR_TIME) return fail(c, "fmi3SetFloat64", "time cannot be set");
        if (heli_set_real(&c->m, vr[i], values[i], why, sizeof(why)))
            return fail(c, "fmi3SetFloat64", why);
    }
    return fmi3OK;
}

/* ---- the other types: this model has none --------------------------------------------- */

#define NO_GETTER(NAME, T)                                                                     \
    fmi3Status NAME(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,         \
                    T values[], size_t nValues) {                                              \
        (void)vr;                                                                              \
        (void)values;                                                                          \
        (void)nValues;                                                                         \
        CHECK(#NAME, ST_ANY);                                                                  \
        if (nvr == 0) return fmi3OK;                                                           \
        return fail(c, #NAME, "this model has no variables of this type");                     \
    }
#define NO_SETTER(NAME, T)                                                                     \
    fmi3Status NAME(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,         \
                    const T values[], size_t nValues) {                                        \
        (void)vr;                                                                              \
        (void)values;                                                                          \
        (void)nValues;                                                                         \
        CHECK(#NAME, ST_ANY);                                                                  \
        if (nvr == 0) return fmi3OK;                                                           \
        return fail(c, #NAME, "this model has no variables of this type");                     \
    }

NO_GETTER(fmi3GetFloat32, fmi3Float32)
NO_GETTER(fmi3GetInt8, fmi3Int8)
NO_GETTER(fmi3GetUInt8, fmi3UInt8)
NO_GETTER(fmi3GetInt16, fmi3Int16)
NO_GETTER(fmi3GetUInt16, fmi3UInt16)
NO_GETTER(fmi3GetInt32, fmi3Int32)
NO_GETTER(fmi3GetUInt32, fmi3UInt32)
NO_GETTER(fmi3GetInt64, fmi3Int64)
NO_GETTER(fmi3GetUInt64, fmi3UInt64)
NO_GETTER(fmi3GetBoolean, fmi3Boolean)
NO_GETTER(fmi3GetString, fmi3String)
NO_SETTER(fmi3SetFloat32, fmi3Float32)
NO_SETTER(fmi3SetInt8, fmi3Int8)
NO_SETTER(fmi3SetUInt8, fmi3UInt8)
NO_SETTER(fmi3SetInt16, fmi3Int16)
NO_SETTER(fmi3SetUInt16, fmi3UInt16)
NO_SETTER(fmi3SetInt32, fmi3Int32)
NO_SETTER(fmi3SetUInt32, fmi3UInt32)
NO_SETTER(fmi3SetInt64, fmi3Int64)
NO_SETTER(fmi3SetUInt64, fmi3UInt64)
NO_SETTER(fmi3SetBoolean, fmi3Boolean)
NO_SETTER(fmi3SetString, fmi3String)

fmi3Status fmi3GetBinary(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                         size_t valueSizes[], fmi3Binary values[], size_t nValues) {
    (void)vr;
    (void)valueSizes;
    (void)values;
    (void)nValues;
    CHECK("fmi3GetBinary", ST_ANY);
    return nvr == 0 ? fmi3OK : fail(c, "fmi3GetBinary", "this model has no binary variables");
}

fmi3Status fmi3SetBinary(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                         const size_t valueSizes[], const fmi3Binary values[], size_t nValues) {
    (void)vr;
    (void)valueSizes;
    (void)values;
    (void)nValues;
    CHECK("fmi3SetBinary", ST_ANY);
    return nvr == 0 ? fmi3OK : fail(c, "fmi3SetBinary", "this model has no binary variables");
}

fmi3Status fmi3GetClock(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                        fmi3Clock values[]) {
    (void)vr;
    (void)values;
    CHECK("fmi3GetClock", ST_ANY);
    return nvr == 0 ? fmi3OK : fail(c, "fmi3GetClock", "this model has no clocks");
}

fmi3Status fmi3SetClock(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                        const fmi3Clock values[]) {
    (void)vr;
    (void)values;
    CHECK("fmi3SetClock", ST_ANY);
    return nvr == 0 ? fmi3OK : fail(c, "fmi3SetClock", "this model has no clocks");
}

/* ---- dependencies ---------------------------------------------------------------------- */

fmi3Status fmi3GetNumberOfVariableDependencies(fmi3Instance instance, fmi3ValueReference vr,
                                               size_t *nDependencies) {
    (void)vr;
    (void)nDependencies;
    CHECK("fmi3GetNumberOfVariableDependencies", ST_ANY);
    return fail(c, "fmi3GetNumberOfVariableDependencies",
                "dependencies are given in modelDescription.xml");
}

fmi3Status fmi3GetVariableDependencies(fmi3Instance instance, fmi3ValueReference dependent,
                                       size_t elementIndicesOfDependent[],
                                       fmi3ValueReference independents[],
                                       size_t elementIndicesOfIndependents[],
                                       fmi3DependencyKind dependencyKinds[],
                                       size_t nDependencies) {
    (void)dependent;
    (void)elementIndicesOfDependent;
    (void)independents;
    (void)elementIndicesOfIndependents;
    (void)dependencyKinds;
    (void)nDependencies;
    CHECK("fmi3GetVariableDependencies", ST_ANY);
    return fail(c, "fmi3GetVariableDependencies", "dependencies are given in modelDescription.xml");
}

/* ---- FMU state ------------------------------------------------------------------------ */

static int snap_ok(const Snapshot *s) {
    return s && s->magic == SNAP_MAGIC && s->version == SNAP_VERSION && s->nx == HELI_NX &&
           s->ntheta == HELI_NTHETA;
}

fmi3Status fmi3GetFMUState(fmi3Instance instance, fmi3FMUState *FMUState) {
    CHECK("fmi3GetFMUState", ST_ANY);
    if (!FMUState) return fail(c, "fmi3GetFMUState", "null FMUState pointer");
    Snapshot *s = (Snapshot *)*FMUState;
    if (!s) {
        s = (Snapshot *)malloc(sizeof(Snapshot));
        if (!s) return fail(c, "fmi3GetFMUState", "out of memory");
    }
    s->magic = SNAP_MAGIC;
    s->version = SNAP_VERSION;
    s->nx = HELI_NX;
    s->ntheta = HELI_NTHETA;
    s->s = c->m.s;
    *FMUState = s;
    return fmi3OK;
}

fmi3Status fmi3SetFMUState(fmi3Instance instance, fmi3FMUState FMUState) {
    CHECK("fmi3SetFMUState", ST_ANY);
    const Snapshot *s = (const Snapshot *)FMUState;
    if (!snap_ok(s)) return fail(c, "fmi3SetFMUState", "not a state of this FMU");
    c->m.s = s->s;
    heli_touch(&c->m);
    return fmi3OK;
}

fmi3Status fmi3FreeFMUState(fmi3Instance instance, fmi3FMUState *FMUState) {
    CHECK("fmi3FreeFMUState", ST_ANY);
    if (!FMUState) return fail(c, "fmi3FreeFMUState", "null FMUState pointer");
    free(*FMUState);
    *FMUState = NULL;
    return fmi3OK;
}

fmi3Status fmi3SerializedFMUStateSize(fmi3Instance instance, fmi3FMUState FMUState,
                                      size_t *size) {
    CHECK("fmi3SerializedFMUStateSize", ST_ANY);
    if (!snap_ok((const Snapshot *)FMUState) || !size)
        return fail(c, "fmi3SerializedFMUStateSize", "not a state of this FMU");
    *size = sizeof(Snapshot);
    return fmi3OK;
}

fmi3Status fmi3SerializeFMUState(fmi3Instance instance, fmi3FMUState FMUState,
                                 fmi3Byte serializedState[], size_t size) {
    CHECK("fmi3SerializeFMUState", ST_ANY);
    if (!snap_ok((const Snapshot *)FMUState))
        return fail(c, "fmi3SerializeFMUState", "not a state of this FMU");
    if (!serializedState || size < sizeof(Snapshot))
        return fail(c, "fmi3SerializeFMUState", "buffer too small");
    memcpy(serializedState, FMUState, sizeof(Snapshot));
    return fmi3OK;
}

fmi3Status fmi3DeserializeFMUState(fmi3Instance instance, const fmi3Byte serializedState[],
                                   size_t size, fmi3FMUState *FMUState) {
    CHECK("fmi3DeserializeFMUState", ST_ANY);
    if (!serializedState || size != sizeof(Snapshot) || !FMUState)
        return fail(c, "fmi3DeserializeFMUState", "serialized state has the wrong size");
    Snapshot tmp;
    memcpy(&tmp, serializedState, sizeof(Snapshot));
    if (!snap_ok(&tmp)) return fail(c, "fmi3DeserializeFMUState", "not a state of this FMU");
    Snapshot *s = (Snapshot *)*FMUState;
    if (!s) {
        s = (Snapshot *)malloc(sizeof(Snapshot));
        if (!s) return fail(c, "fmi3DeserializeFMUState", "out of memory");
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
            log_msg(c, fmi3Error, "logStatusError",
                    "%s: value reference %u is not a valid known (state or input)", fn, knowns[j]);
            return fmi3Error;
        }
    }
    for (size_t i = 0; i < nU; i++) {
        if (unknown_row(unknowns[i]) < 0) {
            log_msg(c, fmi3Error, "logStatusError",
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
        return fail(c, "fmi3GetDirectionalDerivative", "array sizes do not match");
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
        return fail(c, "fmi3GetAdjointDerivative", "array sizes do not match");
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

/* ---- configuration mode and clocks: not used by this model ----------------------------- */

fmi3Status fmi3EnterConfigurationMode(fmi3Instance instance) {
    CHECK("fmi3EnterConfigurationMode", ST_ANY);
    return fail(c, "fmi3EnterConfigurationMode", "this model has no structural parameters");
}
fmi3Status fmi3ExitConfigurationMode(fmi3Instance instance) {
    CHECK("fmi3ExitConfigurationMode", ST_ANY);
    return fail(c, "fmi3ExitConfigurationMode", "this model has no structural parameters");
}

#define NO_CLOCKS(c) return fail(c, __func__, "this model has no clocks")

fmi3Status fmi3GetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference vr[],
                                  size_t nvr, fmi3Float64 intervals[],
                                  fmi3IntervalQualifier qualifiers[]) {
    (void)vr; (void)nvr; (void)intervals; (void)qualifiers;
    CHECK("fmi3GetIntervalDecimal", ST_ANY);
    NO_CLOCKS(c);
}
fmi3Status fmi3GetIntervalFraction(fmi3Instance instance, const fmi3ValueReference vr[],
                                   size_t nvr, fmi3UInt64 counters[], fmi3UInt64 resolutions[],
                                   fmi3IntervalQualifier qualifiers[]) {
    (void)vr; (void)nvr; (void)counters; (void)resolutions; (void)qualifiers;
    CHECK("fmi3GetIntervalFraction", ST_ANY);
    NO_CLOCKS(c);
}
fmi3Status fmi3GetShiftDecimal(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                               fmi3Float64 shifts[]) {
    (void)vr; (void)nvr; (void)shifts;
    CHECK("fmi3GetShiftDecimal", ST_ANY);
    NO_CLOCKS(c);
}
fmi3Status fmi3GetShiftFraction(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                                fmi3UInt64 counters[], fmi3UInt64 resolutions[]) {
    (void)vr; (void)nvr; (void)counters; (void)resolutions;
    CHECK("fmi3GetShiftFraction", ST_ANY);
    NO_CLOCKS(c);
}
fmi3Status fmi3SetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference vr[],
                                  size_t nvr, const fmi3Float64 intervals[]) {
    (void)vr; (void)nvr; (void)intervals;
    CHECK("fmi3SetIntervalDecimal", ST_ANY);
    NO_CLOCKS(c);
}
fmi3Status fmi3SetIntervalFraction(fmi3Instance instance, const fmi3ValueReference vr[],
                                   size_t nvr, const fmi3UInt64 counters[],
                                   const fmi3UInt64 resolutions[]) {
    (void)vr; (void)nvr; (void)counters; (void)resolutions;
    CHECK("fmi3SetIntervalFraction", ST_ANY);
    NO_CLOCKS(c);
}
fmi3Status fmi3SetShiftDecimal(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                               const fmi3Float64 shifts[]) {
    (void)vr; (void)nvr; (void)shifts;
    CHECK("fmi3SetShiftDecimal", ST_ANY);
    NO_CLOCKS(c);
}
fmi3Status fmi3SetShiftFraction(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                                const fmi3UInt64 counters[], const fmi3UInt64 resolutions[]) {
    (void)vr; (void)nvr; (void)counters; (void)resolutions;
    CHECK("fmi3SetShiftFraction", ST_ANY);
    NO_CLOCKS(c);
}
fmi3Status fmi3ActivateModelPartition(fmi3Instance instance, fmi3ValueReference clockReference,
                                      fmi3Float64 activationTime) {
    (void)clockReference; (void)activationTime;
    CHECK("fmi3ActivateModelPartition", ST_ANY);
    NO_CLOCKS(c);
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
        return fail(c, "fmi3UpdateDiscreteStates", "null result pointer");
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
    if (bad_type(c, "fmi3EnterContinuousTimeMode", IS_ME)) return fmi3Error;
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
        return fail(c, "fmi3CompletedIntegratorStep", "null result pointer");
    *enterEventMode = fmi3False;
    *terminateSimulation = fmi3False;
    return fmi3OK;
}

fmi3Status fmi3SetTime(fmi3Instance instance, fmi3Float64 time) {
    CHECK("fmi3SetTime", ST_EVENT | ST_CONT);
    if (bad_type(c, "fmi3SetTime", IS_ME)) return fmi3Error;
    if (!isfinite(time)) return fail(c, "fmi3SetTime", "time must be finite");
    c->m.s.time = time;
    return fmi3OK;
}

fmi3Status fmi3SetContinuousStates(fmi3Instance instance, const fmi3Float64 x[], size_t nx) {
    CHECK("fmi3SetContinuousStates", ST_CONT);
    if (bad_type(c, "fmi3SetContinuousStates", IS_ME)) return fmi3Error;
    if (nx != HELI_NX || !x) return fail(c, "fmi3SetContinuousStates", "wrong number of states");
    for (size_t i = 0; i < nx; i++) {
        if (!isfinite(x[i])) {
            log_msg(c, fmi3Error, "logStatusError",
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
    if (bad_type(c, "fmi3GetContinuousStateDerivatives", IS_ME)) return fmi3Error;
    if (nx != HELI_NX || !derivatives)
        return fail(c, "fmi3GetContinuousStateDerivatives", "wrong number of states");
    char why[256];
    if (heli_check_params(&c->m, why, sizeof(why)))
        return fail(c, "fmi3GetContinuousStateDerivatives", why);
    memcpy(derivatives, heli_derivatives(&c->m), sizeof(double) * HELI_NX);
    return fmi3OK;
}

fmi3Status fmi3GetEventIndicators(fmi3Instance instance, fmi3Float64 eventIndicators[], size_t n) {
    (void)eventIndicators;
    CHECK("fmi3GetEventIndicators", ST_INIT | ST_EVENT | ST_CONT | ST_TERMINATED);
    return n == 0 ? fmi3OK : fail(c, "fmi3GetEventIndicators", "this model has no event indicators");
}

fmi3Status fmi3GetContinuousStates(fmi3Instance instance, fmi3Float64 x[], size_t nx) {
    CHECK("fmi3GetContinuousStates", ST_INIT | ST_EVENT | ST_CONT | ST_TERMINATED);
    if (nx != HELI_NX || !x) return fail(c, "fmi3GetContinuousStates", "wrong number of states");
    memcpy(x, c->m.s.x, sizeof(c->m.s.x));
    return fmi3OK;
}

fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance instance, fmi3Float64 nominals[],
                                             size_t nx) {
    CHECK("fmi3GetNominalsOfContinuousStates", ST_ANY);
    if (nx != HELI_NX || !nominals)
        return fail(c, "fmi3GetNominalsOfContinuousStates", "wrong number of states");
    for (size_t i = 0; i < nx; i++) nominals[i] = 1.0;
    return fmi3OK;
}

fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance instance, size_t *n) {
    CHECK("fmi3GetNumberOfEventIndicators", ST_ANY);
    if (!n) return fail(c, "fmi3GetNumberOfEventIndicators", "null pointer");
    *n = 0;
    return fmi3OK;
}

fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance instance, size_t *n) {
    CHECK("fmi3GetNumberOfContinuousStates", ST_ANY);
    if (!n) return fail(c, "fmi3GetNumberOfContinuousStates", "null pointer");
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
    return nvr == 0 ? fmi3OK : fail(c, "fmi3GetOutputDerivatives", "maxOutputDerivativeOrder is 0");
}

fmi3Status fmi3DoStep(fmi3Instance instance, fmi3Float64 currentCommunicationPoint,
                      fmi3Float64 communicationStepSize, fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                      fmi3Boolean *eventHandlingNeeded, fmi3Boolean *terminateSimulation,
                      fmi3Boolean *earlyReturn, fmi3Float64 *lastSuccessfulTime) {
    (void)noSetFMUStatePriorToCurrentPoint;
    CHECK("fmi3DoStep", ST_STEP);
    if (bad_type(c, "fmi3DoStep", IS_CS)) return fmi3Error;
    if (!eventHandlingNeeded || !terminateSimulation || !earlyReturn || !lastSuccessfulTime)
        return fail(c, "fmi3DoStep", "null result pointer");
    *eventHandlingNeeded = fmi3False;
    *terminateSimulation = fmi3False;
    *earlyReturn = fmi3False;
    *lastSuccessfulTime = c->m.s.time;
    if (!(communicationStepSize >= 0.0) || !isfinite(communicationStepSize)) {
        log_msg(c, fmi3Error, "logStatusError",
                "fmi3DoStep: communicationStepSize must be >= 0 s, got %g", communicationStepSize);
        return fmi3Error;
    }
    if (!isfinite(currentCommunicationPoint))
        return fail(c, "fmi3DoStep", "currentCommunicationPoint must be finite");
    char why[256];
    if (heli_check_params(&c->m, why, sizeof(why))) return fail(c, "fmi3DoStep", why);
    if (heli_step(&c->m, communicationStepSize))
        return fail(c, "fmi3DoStep", "the state became non-finite; the step was not taken");
    c->m.s.time = currentCommunicationPoint + communicationStepSize;
    *lastSuccessfulTime = c->m.s.time;
    return fmi3OK;
}
