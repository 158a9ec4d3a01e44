"""modelDescription.xml and sources/buildDescription.xml of the FMI 3.0 artefact.

Same variables, value references, units and model structure as the FMI 2.0
FMU (:mod:`hw.fmu.layout`, :func:`hw.fmu.export.dependency_vrs`), in FMI 3.0
form: typed ``Float64`` variables, an independent ``time`` variable, and
dependencies by value reference.
"""

from __future__ import annotations

import datetime as _dt

from hw import model
from hw.fmu import layout
from hw.params import RigParams


def model_description_fmi3(params: RigParams, guid: str) -> str:
    from hw.fmu.export import (
        DEFAULT_STOP_TIME,
        LOG_CATEGORIES,
        _attrs,
        _unit_defs,
        dependency_vrs,
    )

    lag = model.has_lag(params)
    vs = layout.variables(model.theta_of(params), model.rest_state(params))
    vr_of_index = {i + 1: v.vr for i, v in enumerate(vs)}
    now = _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ")
    caps = dict(modelIdentifier=layout.MODEL_IDENTIFIER, canGetAndSetFMUState="true",
                canSerializeFMUState="true", providesDirectionalDerivatives="true",
                providesAdjointDerivatives="true")
    desc = (f"3-DOF lab helicopter plant (hw.model, rig {params.name}, "
            f"{'with' if lag else 'without'} motor lag); outputs e = true elevation - e_offset")
    out = ['<?xml version="1.0" encoding="UTF-8"?>',
           "<fmiModelDescription " + _attrs(
               fmiVersion="3.0", modelName="heli", instantiationToken=guid, description=desc,
               generationTool="helilab hw.fmu", generationDateAndTime=now,
               variableNamingConvention="structured") + ">",
           f"  <ModelExchange {_attrs(**caps, needsCompletedIntegratorStep='false')}/>",
           "  <CoSimulation " + _attrs(**caps, canHandleVariableCommunicationStepSize="true",
                                       hasEventMode="false", maxOutputDerivativeOrder="0")
           + "/>"]
    out += _unit_defs()
    out.append("  <LogCategories>")
    out += [f"    <Category {_attrs(name=n, description=d)}/>" for n, d in LOG_CATEGORIES]
    out.append("  </LogCategories>")
    out.append(f'  <DefaultExperiment startTime="0.0" stopTime="{DEFAULT_STOP_TIME}" '
               f'stepSize="{layout.H_MAX_DEFAULT}"/>')
    out.append("  <ModelVariables>")
    out.append("    " + "<Float64 " + _attrs(name="time", valueReference=layout.VR_TIME,
                                              description="simulation time",
                                              causality="independent",
                                              variability="continuous", unit="s") + "/>")
    for v in vs:
        out.append("    <Float64 " + _attrs(
            name=v.name, valueReference=v.vr, description=v.description,
            causality=v.causality, variability=v.variability, initial=v.initial, unit=v.unit,
            start=None if v.start is None else repr(v.start),
            derivative=None if v.derivative_of is None else vr_of_index[v.derivative_of])
            + "/>")
    out.append("  </ModelVariables>")
    outputs, derivs = dependency_vrs(params)
    out.append("  <ModelStructure>")
    out += [f'    <Output valueReference="{vr}" dependencies="{" ".join(map(str, d))}"/>'
            for vr, d in outputs]
    out += [f'    <ContinuousStateDerivative valueReference="{vr}" '
            f'dependencies="{" ".join(map(str, d))}"/>' for vr, d in derivs]
    out += [f'    <InitialUnknown valueReference="{vr}"/>' for vr, _ in outputs + derivs]
    out.append("  </ModelStructure>")
    out.append("</fmiModelDescription>")
    return "\n".join(out) + "\n"


def build_description_fmi3() -> str:
    """sources/buildDescription.xml: how to rebuild the binary from sources/."""
    from hw.fmu.export import SOURCES, wrapper_sources

    files = "\n".join(f'      <SourceFile name="{f}"/>' for f in (*SOURCES, *wrapper_sources(3)))
    return ('<?xml version="1.0" encoding="UTF-8"?>\n'
            '<fmiBuildDescription fmiVersion="3.0">\n'
            f'  <BuildConfiguration modelIdentifier="{layout.MODEL_IDENTIFIER}">\n'
            '    <SourceFileSet language="C99">\n'
            f"{files}\n"
            "    </SourceFileSet>\n"
            "    <!-- no libraries: heli_libm.c finds libm at instantiation -->\n"
            "  </BuildConfiguration>\n"
            "</fmiBuildDescription>\n")
