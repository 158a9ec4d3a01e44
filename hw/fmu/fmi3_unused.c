/* FMI 3.0 functions for features this model does not have: variable types
 * other than Float64, binaries, clocks, configuration mode, run-time variable
 * dependencies. Each logs why and returns fmi3Error (or fmi3OK for an empty
 * request), so a host that probes them gets an answer, never a crash. */
#include "fmi3_instance.h"

/* ---- the other types: this model has none --------------------------------------------- */

#define NO_GETTER(NAME, T)                                                                     \
    fmi3Status NAME(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,         \
                    T values[], size_t nValues) {                                              \
        (void)vr;                                                                              \
        (void)values;                                                                          \
        (void)nValues;                                                                         \
        CHECK(#NAME, ST_ANY);                                                                  \
        if (nvr == 0) return fmi3OK;                                                           \
        return heli3_fail(c, #NAME, "this model has no variables of this type");                     \
    }
#define NO_SETTER(NAME, T)                                                                     \
    fmi3Status NAME(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,         \
                    const T values[], size_t nValues) {                                        \
        (void)vr;                                                                              \
        (void)values;                                                                          \
        (void)nValues;                                                                         \
        CHECK(#NAME, ST_ANY);                                                                  \
        if (nvr == 0) return fmi3OK;                                                           \
        return heli3_fail(c, #NAME, "this model has no variables of this type");                     \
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
    return nvr == 0 ? fmi3OK : heli3_fail(c, "fmi3GetBinary", "this model has no binary variables");
}

fmi3Status fmi3SetBinary(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                         const size_t valueSizes[], const fmi3Binary values[], size_t nValues) {
    (void)vr;
    (void)valueSizes;
    (void)values;
    (void)nValues;
    CHECK("fmi3SetBinary", ST_ANY);
    return nvr == 0 ? fmi3OK : heli3_fail(c, "fmi3SetBinary", "this model has no binary variables");
}

fmi3Status fmi3GetClock(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                        fmi3Clock values[]) {
    (void)vr;
    (void)values;
    CHECK("fmi3GetClock", ST_ANY);
    return nvr == 0 ? fmi3OK : heli3_fail(c, "fmi3GetClock", "this model has no clocks");
}

fmi3Status fmi3SetClock(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                        const fmi3Clock values[]) {
    (void)vr;
    (void)values;
    CHECK("fmi3SetClock", ST_ANY);
    return nvr == 0 ? fmi3OK : heli3_fail(c, "fmi3SetClock", "this model has no clocks");
}

/* ---- dependencies ---------------------------------------------------------------------- */

fmi3Status fmi3GetNumberOfVariableDependencies(fmi3Instance instance, fmi3ValueReference vr,
                                               size_t *nDependencies) {
    (void)vr;
    (void)nDependencies;
    CHECK("fmi3GetNumberOfVariableDependencies", ST_ANY);
    return heli3_fail(c, "fmi3GetNumberOfVariableDependencies",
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
    return heli3_fail(c, "fmi3GetVariableDependencies", "dependencies are given in modelDescription.xml");
}

/* ---- configuration mode and clocks: not used by this model ----------------------------- */

fmi3Status fmi3EnterConfigurationMode(fmi3Instance instance) {
    CHECK("fmi3EnterConfigurationMode", ST_ANY);
    return heli3_fail(c, "fmi3EnterConfigurationMode", "this model has no structural parameters");
}
fmi3Status fmi3ExitConfigurationMode(fmi3Instance instance) {
    CHECK("fmi3ExitConfigurationMode", ST_ANY);
    return heli3_fail(c, "fmi3ExitConfigurationMode", "this model has no structural parameters");
}

#define NO_CLOCKS(c) return heli3_fail(c, __func__, "this model has no clocks")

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
