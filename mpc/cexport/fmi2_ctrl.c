/*
 * FMI 2.0 Co-Simulation wrapper of an exported controller (heli_ctrl.h).
 *
 * Value references (modelDescription.xml, mpc/cexport/fmu.py):
 *   Real    0-2    inputs   encoder p, e, lambda (rad)
 *   Real    3-8    inputs   raw IMU gx, gy, gz (rad/s), ax, ay, az (m/s^2)
 *   Boolean 0      input    imu_new: a new IMU sample this step
 *   Real    10-13  inputs   p_ref, e_dot_ref, lambda_ref, e_ref
 *   Real    20-21  outputs  Vf, Vb (V)
 *   Integer 0-2    outputs  source, cause, iterations of the last controller step
 *   Integer 3-4    outputs  held, ref_shaped of that step (HELI_HELD_*, HELI_SHAPED_* bits)
 *   Real    30-40  tunable  p_max, e_min, e_max, v_min, v_max, IMU bias (6)
 *   Real    50     constant dt, the controller period (s)
 *
 * doStep(t, h) runs h / dt controller steps (h must be a whole multiple of
 * dt) on the inputs set before it; the outputs are the last step's command,
 * held until the next doStep (no direct feedthrough). Before the first
 * doStep they are the design's hover voltages. An MPC build has one solver
 * workspace: a second live instance is refused at instantiation.
 */
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <string.h>

#include "fmi2Functions.h"
#include "heli_ctrl.h"
#include "heli_ctrl_fmu.h" /* HELI_CTRL_GUID */

#define N_REAL 51

typedef struct {
    heli_ctrl_t ctx;
    fmi2CallbackFunctions cb;
    fmi2String name;
    int logging, initialised;
    double in[14];
    int imu_new;
    double u[2];
    heli_status_t st;
} instance_t;

static void logmsg(instance_t *c, fmi2Status s, const char *cat, const char *fmt, ...)
{
    if (!c || !c->cb.logger)
        return;
    if (s == fmi2OK && !c->logging)
        return;
    char buf[512];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(buf, sizeof(buf), fmt, ap);
    va_end(ap);
    c->cb.logger(c->cb.componentEnvironment, c->name, s, cat, "%s", buf);
}

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cats[])
{
    (void)n;
    (void)cats;
    if (!c)
        return fmi2Error;
    ((instance_t *)c)->logging = on;
    return fmi2OK;
}

static void hover_out(instance_t *c)
{
    c->u[0] = c->u[1] = heli_ctrl_data.Vs0 / 2.0;
    memset(&c->st, 0, sizeof(c->st));
    c->st.source = HELI_SRC_HOVER;
}

fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid,
                              fmi2String resources, const fmi2CallbackFunctions *cb,
                              fmi2Boolean visible, fmi2Boolean logging)
{
    (void)resources;
    (void)visible;
    if (!cb || !cb->allocateMemory || !cb->freeMemory)
        return NULL;
    if (type != fmi2CoSimulation || !guid || strcmp(guid, HELI_CTRL_GUID) != 0) {
        if (cb->logger)
            cb->logger(cb->componentEnvironment, name, fmi2Error, "logStatusError",
                       "heli_ctrl: needs Co-Simulation and GUID %s", HELI_CTRL_GUID);
        return NULL;
    }
    instance_t *c = cb->allocateMemory(1, sizeof(instance_t));
    if (!c)
        return NULL;
    memset(c, 0, sizeof(*c));
    c->cb = *cb;
    c->name = name;
    c->logging = logging;
    if (heli_ctrl_init(&c->ctx, &heli_ctrl_data) != 0) {
        logmsg(c, fmi2Error, "logStatusError",
               "heli_ctrl: another instance holds this controller's solver workspace");
        cb->freeMemory(c);
        return NULL;
    }
    hover_out(c);
    return c;
}

void fmi2FreeInstance(fmi2Component comp)
{
    instance_t *c = comp;
    if (!c)
        return;
    heli_ctrl_release(&c->ctx);
    c->cb.freeMemory(c);
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean tol_on, fmi2Real tol, fmi2Real t0,
                               fmi2Boolean stop_on, fmi2Real t1)
{
    (void)tol_on; (void)tol; (void)t0; (void)stop_on; (void)t1;
    return c ? fmi2OK : fmi2Error;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) { return c ? fmi2OK : fmi2Error; }

fmi2Status fmi2ExitInitializationMode(fmi2Component comp)
{
    instance_t *c = comp;
    if (!c)
        return fmi2Error;
    c->initialised = 1;
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component c) { return c ? fmi2OK : fmi2Error; }

fmi2Status fmi2Reset(fmi2Component comp)
{
    instance_t *c = comp;
    if (!c)
        return fmi2Error;
    heli_ctrl_reset(&c->ctx);
    memset(c->in, 0, sizeof(c->in));
    c->imu_new = 0;
    c->initialised = 0;
    hover_out(c);
    return fmi2OK;
}

static int param_id(fmi2ValueReference vr) { return vr >= 30 && vr <= 40 ? (int)vr - 30 : -1; }

fmi2Status fmi2GetReal(fmi2Component comp, const fmi2ValueReference vr[], size_t n, fmi2Real v[])
{
    instance_t *c = comp;
    if (!c)
        return fmi2Error;
    for (size_t i = 0; i < n; i++) {
        fmi2ValueReference r = vr[i];
        if (r <= 8)
            v[i] = c->in[r];
        else if (r >= 10 && r <= 13)
            v[i] = c->in[r - 1];
        else if (r == 20 || r == 21)
            v[i] = c->u[r - 20];
        else if (param_id(r) >= 0)
            v[i] = heli_ctrl_get_param(&c->ctx, param_id(r));
        else if (r == 50)
            v[i] = heli_ctrl_data.dt;
        else {
            logmsg(c, fmi2Error, "logStatusError", "GetReal: no Real with value reference %u", r);
            return fmi2Error;
        }
    }
    return fmi2OK;
}

fmi2Status fmi2SetReal(fmi2Component comp, const fmi2ValueReference vr[], size_t n,
                       const fmi2Real v[])
{
    instance_t *c = comp;
    if (!c)
        return fmi2Error;
    for (size_t i = 0; i < n; i++) {
        fmi2ValueReference r = vr[i];
        if (r <= 8) {
            c->in[r] = v[i];
        } else if (r >= 10 && r <= 13) {
            c->in[r - 1] = v[i];
        } else if (param_id(r) >= 0) {
            if (heli_ctrl_set_param(&c->ctx, param_id(r), v[i]) != 0) {
                logmsg(c, fmi2Error, "logStatusError",
                       "SetReal: value %g rejected for tunable %u (out of range, or the "
                       "design has no such limit)", v[i], r);
                return fmi2Error;
            }
        } else {
            logmsg(c, fmi2Error, "logStatusError",
                   "SetReal: value reference %u is not a settable Real", r);
            return fmi2Error;
        }
    }
    return fmi2OK;
}

fmi2Status fmi2GetInteger(fmi2Component comp, const fmi2ValueReference vr[], size_t n,
                          fmi2Integer v[])
{
    instance_t *c = comp;
    if (!c)
        return fmi2Error;
    for (size_t i = 0; i < n; i++) {
        if (vr[i] == 0)
            v[i] = c->st.source;
        else if (vr[i] == 1)
            v[i] = c->st.cause;
        else if (vr[i] == 2)
            v[i] = c->st.iterations;
        else if (vr[i] == 3)
            v[i] = c->st.held;
        else if (vr[i] == 4)
            v[i] = c->st.ref_shaped;
        else
            return fmi2Error;
    }
    return fmi2OK;
}

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                          const fmi2Integer v[])
{
    (void)c; (void)vr; (void)v;
    return n == 0 ? fmi2OK : fmi2Error; /* no Integer inputs */
}

fmi2Status fmi2GetBoolean(fmi2Component comp, const fmi2ValueReference vr[], size_t n,
                          fmi2Boolean v[])
{
    instance_t *c = comp;
    if (!c)
        return fmi2Error;
    for (size_t i = 0; i < n; i++) {
        if (vr[i] != 0)
            return fmi2Error;
        v[i] = c->imu_new;
    }
    return fmi2OK;
}

fmi2Status fmi2SetBoolean(fmi2Component comp, const fmi2ValueReference vr[], size_t n,
                          const fmi2Boolean v[])
{
    instance_t *c = comp;
    if (!c)
        return fmi2Error;
    for (size_t i = 0; i < n; i++) {
        if (vr[i] != 0)
            return fmi2Error;
        c->imu_new = v[i] != fmi2False;
    }
    return fmi2OK;
}

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2String v[])
{
    (void)c; (void)vr; (void)v;
    return n == 0 ? fmi2OK : fmi2Error;
}

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                         const fmi2String v[])
{
    (void)c; (void)vr; (void)v;
    return n == 0 ? fmi2OK : fmi2Error;
}

fmi2Status fmi2DoStep(fmi2Component comp, fmi2Real t, fmi2Real h, fmi2Boolean no_prior)
{
    instance_t *c = comp;
    (void)no_prior;
    if (!c || !c->initialised)
        return fmi2Error;
    const double dt = heli_ctrl_data.dt;
    double k = h / dt;
    long steps = (long)floor(k + 0.5);
    if (!(steps >= 1 && fabs(k - (double)steps) < 1e-6)) {
        logmsg(c, fmi2Error, "logStatusError",
               "DoStep: step size %g s is not a whole multiple of the controller period %g s",
               h, dt);
        return fmi2Error;
    }
    for (long i = 0; i < steps; i++)
        heli_ctrl_step(&c->ctx, t + (double)i * dt, c->in, c->imu_new ? c->in + 3 : NULL,
                       c->in + 9, c->u, &c->st);
    return fmi2OK;
}

fmi2Status fmi2CancelStep(fmi2Component c) { (void)c; return fmi2Error; }

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *v)
{
    (void)c; (void)s; (void)v;
    return fmi2Discard;
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *v)
{
    (void)c; (void)s; (void)v;
    return fmi2Discard;
}

fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *v)
{
    (void)c; (void)s; (void)v;
    return fmi2Discard;
}

fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *v)
{
    (void)c; (void)s; (void)v;
    return fmi2Discard;
}

fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *v)
{
    (void)c; (void)s; (void)v;
    return fmi2Discard;
}

/* Not offered (canGetAndSetFMUstate, providesDirectionalDerivative ... are false). */
fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *s) { (void)c; (void)s; return fmi2Error; }
fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate s) { (void)c; (void)s; return fmi2Error; }
fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *s) { (void)c; (void)s; return fmi2Error; }
fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate s, size_t *n)
{
    (void)c; (void)s; (void)n;
    return fmi2Error;
}
fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t n)
{
    (void)c; (void)s; (void)b; (void)n;
    return fmi2Error;
}
fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte b[], size_t n, fmi2FMUstate *s)
{
    (void)c; (void)b; (void)n; (void)s;
    return fmi2Error;
}
fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference u[], size_t nu,
                                        const fmi2ValueReference z[], size_t nz,
                                        const fmi2Real dv[], fmi2Real dz[])
{
    (void)c; (void)u; (void)nu; (void)z; (void)nz; (void)dv; (void)dz;
    return fmi2Error;
}
fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                       const fmi2Integer o[], const fmi2Real v[])
{
    (void)c; (void)vr; (void)n; (void)o; (void)v;
    return fmi2Error;
}
fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                        const fmi2Integer o[], fmi2Real v[])
{
    (void)c; (void)vr; (void)n; (void)o; (void)v;
    return fmi2Error;
}
