/*
 * heli_ctrl: the runtime of an exported controller (see heli_ctrl.h).
 *
 * Each function mirrors one piece of the Python implementation, named at
 * the function; the equality tests of mpc/cexport bind the two.
 */
#include "heli_ctrl.h"
#include "heli_kalman.h"
#include "heli_shape.h"

#include <math.h>
#include <string.h>

#if HELI_MPC_N > 0
#include "osqp.h"
#include "heli_qp_workspace.h"
#include "heli_kkt.h"
#define SOLVER heli_qp_solver
#endif

#define HELI_MAGIC 0x48454c49u /* "HELI" */
#define NX 6
#define NY 5
#define NW 10 /* w = [x_hat (6); r (4)] */
#define INF 1e30 /* OSQP_INFTY: a bound beyond it means "no bound" */

/* Row kinds of the MPC's constraint rows: which tunable gives l0 / u0. */
enum { ROW_FIXED = 0, ROW_MOTOR = 1, ROW_P_LO = 2, ROW_P_HI = 3, ROW_E_LO = 4, ROW_E_HI = 5 };

#if HELI_MPC_N > 0
static const heli_ctrl_t *solver_owner; /* the one context using the generated workspace */
/* Per constraint row, which parameter maps are nonzero (bit 0: Gl, bit 1: Gu) and
 * whether Gu is Gl (bit 2): the bounds' products skip the zero rows (one-sided soft
 * limits, slack bounds) and compute a shared row once. Set by init. */
static unsigned char g_rows[HELI_MPC_M];
#endif

static double clampd(double v, double lo, double hi)
{
    /* min(max(v, lo), hi) as Python's scalar clamp (NaN passes through) */
    double a = v < lo ? lo : v;
    return a > hi ? hi : a;
}

static int finite_n(const double *v, int n)
{
    double s = 0.0;
    for (int i = 0; i < n; i++)
        s += v[i] * 0.0; /* 0 for finite, NaN for NaN or inf */
    return s == 0.0;
}

static void hover(const heli_ctrl_t *ctx, double u[2])
{
    const heli_ctrl_data_t *d = ctx ? ctx->d : &heli_ctrl_data;
    double v = d->Vs0 / 2.0;
    double lo = ctx ? ctx->par[HELI_PARAM_V_MIN] : d->v_min;
    double hi = ctx ? ctx->par[HELI_PARAM_V_MAX] : d->v_max;
    u[0] = u[1] = clampd(v, lo, hi);
}

static void set_status(heli_status_t *st, int src, int cause, int iters, int qps)
{
    if (st) {
        st->source = src;
        st->cause = cause;
        st->iterations = iters;
        st->qp_status = qps;
    }
}

static void count(heli_ctrl_t *ctx, int src, int cause)
{
    ctx->steps++;
    if (src >= 0 && src < 5)
        ctx->by_source[src]++;
    if (cause >= 0 && cause < HELI_N_CAUSES)
        ctx->by_cause[cause]++;
}

size_t heli_ctrl_sizeof(void) { return sizeof(heli_ctrl_t); }

static int initialised(const heli_ctrl_t *ctx)
{
    return ctx != NULL && ctx->magic == HELI_MAGIC && ctx->d != NULL;
}

/* ---- tunables ------------------------------------------------------------------- */

static void mpc_bounds(heli_ctrl_t *ctx)
{
#if HELI_MPC_N > 0
    const heli_ctrl_data_t *d = ctx->d;
    double half_vs0 = 0.5 * d->Vs0;
    for (int i = 0; i < HELI_MPC_M; i++) {
        double l = d->l0[i], u = d->u0[i];
        switch (d->row_kind[i]) {
        case ROW_MOTOR: /* mpc.qp: v_min - Vs0/2 <= [Vf_k, Vb_k] deviation <= v_max - Vs0/2 */
            l = ctx->par[HELI_PARAM_V_MIN] - half_vs0;
            u = ctx->par[HELI_PARAM_V_MAX] - half_vs0;
            break;
        case ROW_P_LO: l = -ctx->par[HELI_PARAM_P_MAX]; break;
        case ROW_P_HI: u = ctx->par[HELI_PARAM_P_MAX]; break;
        case ROW_E_LO: l = ctx->par[HELI_PARAM_E_MIN]; break;
        case ROW_E_HI: u = ctx->par[HELI_PARAM_E_MAX]; break;
        default: break;
        }
        ctx->l0[i] = l;
        ctx->u0[i] = u;
    }
#else
    (void)ctx;
#endif
}

int heli_ctrl_set_param(heli_ctrl_t *ctx, int id, double value)
{
    if (!initialised(ctx) || id < 0 || id >= HELI_N_PARAMS || !isfinite(value))
        return -1;
    double *p = ctx->par;
    switch (id) {
    case HELI_PARAM_P_MAX:
        if (!(value > 0.0))
            return -1;
        break;
    case HELI_PARAM_E_MIN:
    case HELI_PARAM_E_MAX:
        if (!HELI_MPC_HAS_E)
            return -1;
        if (id == HELI_PARAM_E_MIN ? !(value < p[HELI_PARAM_E_MAX]) : !(value > p[HELI_PARAM_E_MIN]))
            return -1;
        break;
    case HELI_PARAM_V_MIN:
        if (!(value < p[HELI_PARAM_V_MAX]))
            return -1;
        break;
    case HELI_PARAM_V_MAX:
        if (!(value > p[HELI_PARAM_V_MIN]))
            return -1;
        break;
    default:
        break;
    }
    p[id] = value;
    mpc_bounds(ctx);
    return 0;
}

double heli_ctrl_get_param(const heli_ctrl_t *ctx, int id)
{
    if (!initialised(ctx) || id < 0 || id >= HELI_N_PARAMS)
        return NAN;
    return ctx->par[id];
}

/* ---- init / reset --------------------------------------------------------------- */

int heli_ctrl_init(heli_ctrl_t *ctx, const heli_ctrl_data_t *data)
{
    if (ctx == NULL || data == NULL)
        return -1;
    if (data->ctrl_kind != (HELI_MPC_N > 0 ? HELI_CTRL_MPC : HELI_CTRL_LINEAR)
        || data->est_kind != (HELI_KF_G > 0 || HELI_KF_HAS_TV ? HELI_EST_KALMAN : HELI_EST_NONE)) {
        ctx->magic = 0;
        return -1;
    }
#if HELI_MPC_N > 0
    if (solver_owner != NULL && solver_owner != ctx && solver_owner->magic == HELI_MAGIC)
        return -1;
    /* the dense KKT solve and products of the condensed QP (heli_kkt.h) */
    if (heli_kkt_install(&SOLVER) != 0) {
        ctx->magic = 0;
        return -1;
    }
    solver_owner = ctx;
    for (int i = 0; i < HELI_MPC_M; i++) {
        const double *gl = data->Gl + i * HELI_MPC_NPI, *gu = data->Gu + i * HELI_MPC_NPI;
        int kind = 4;
        for (int j = 0; j < HELI_MPC_NPI; j++) {
            kind |= (gl[j] != 0.0) | (gu[j] != 0.0) << 1;
            if (gl[j] != gu[j])
                kind &= ~4;
        }
        g_rows[i] = (unsigned char)kind;
    }
#endif
    memset(ctx, 0, sizeof(*ctx));
    ctx->d = data;
    ctx->par[HELI_PARAM_P_MAX] = data->p_max;
    ctx->par[HELI_PARAM_E_MIN] = data->e_min;
    ctx->par[HELI_PARAM_E_MAX] = data->e_max;
    ctx->par[HELI_PARAM_V_MIN] = data->v_min;
    ctx->par[HELI_PARAM_V_MAX] = data->v_max;
    for (int i = 0; i < 6; i++)
        ctx->par[HELI_PARAM_BIAS0 + i] = data->bias[i];
    ctx->magic = HELI_MAGIC;
    mpc_bounds(ctx);
    heli_ctrl_reset(ctx);
    return 0;
}

void heli_ctrl_release(heli_ctrl_t *ctx)
{
    if (ctx == NULL)
        return;
#if HELI_MPC_N > 0
    if (solver_owner == ctx)
        solver_owner = NULL;
#endif
    ctx->magic = 0;
}

void heli_ctrl_reset(heli_ctrl_t *ctx)
{
    if (!initialised(ctx))
        return;
    const heli_ctrl_data_t *d = ctx->d;
    ctx->have_enc = 0;
    /* hw.sim.run_loop starts the estimator from the hover input */
    ctx->u_last[0] = ctx->u_last[1] = d->Vs0 / 2.0;
    memset(ctx->xhat, 0, sizeof(ctx->xhat));
    memset(ctx->z, 0, sizeof(ctx->z));
    ctx->gamma[0] = ctx->gamma[1] = 0.0;
    ctx->have_plan = 0;
    ctx->plan_t = 0.0;
    ctx->u_prev[0] = ctx->u_prev[1] = 0.0;
    ctx->cold = 1;
    memset(ctx->kx, 0, sizeof(ctx->kx));
    if (d->kf_P0)
        memcpy(ctx->kP, d->kf_P0, sizeof(ctx->kP));
    ctx->kcount = 0;
    heli_hold_reset(&ctx->hold);
    ctx->steps = 0;
    memset(ctx->by_source, 0, sizeof(ctx->by_source));
    memset(ctx->by_cause, 0, sizeof(ctx->by_cause));
}

void heli_ctrl_counters(const heli_ctrl_t *ctx, long out[14])
{
    memset(out, 0, 14 * sizeof(long));
    if (!initialised(ctx))
        return;
    out[0] = ctx->steps;
    for (int i = 0; i < 5; i++)
        out[1 + i] = ctx->by_source[i];
    for (int i = 0; i < HELI_N_CAUSES; i++)
        out[6 + i] = ctx->by_cause[i];
}

/* ---- the controller's entrance -------------------------------------------------- */

/* The reference at the controller's entrance, for a good sample: shaped to
 * the design's envelope (mpc.envelope.shape_reference, every controller),
 * then, for the MPC in pitch/elevation-rate mode, the pitch held to its soft
 * limit (the reference governor of mpc.controller.MpcController._deviation).
 * Returns the HELI_SHAPED_* bits of the channels changed. */
static int shape_reference(const heli_ctrl_t *ctx, const double x_hat[6], const double r_in[4],
                           double r_out[4])
{
    int changed = heli_shape_reference(r_in, x_hat, ctx->d->shape.env, r_out);
    if (ctx->d->ctrl_kind == HELI_CTRL_MPC && ctx->d->mode == 0) {
        double pm = ctx->par[HELI_PARAM_P_MAX];
        double p = clampd(r_out[HELI_REF_P], -pm, pm);
        if (p != r_in[HELI_REF_P])
            changed |= HELI_SHAPED_P;
        r_out[HELI_REF_P] = p;
    }
    return changed;
}

/* The guard at the exit of a linear law (mpc.guard.OutputHold.bad): the last
 * good command while it is recent, else hover; flagged in the status. */
static void guard_hold(heli_ctrl_t *ctx, double t, int cause, double u[2], heli_status_t *st)
{
    double hv[2];
    hover(ctx, hv);
    int held = heli_hold_bad(&ctx->hold, &ctx->d->shape, t, hv, ctx->par[HELI_PARAM_V_MIN],
                             ctx->par[HELI_PARAM_V_MAX], u);
    set_status(st, held ? HELI_SRC_PLAN : HELI_SRC_HOVER, cause, 0, 0);
    st->held |= HELI_HELD_GUARD;
}

/* Bad-measurement hold at the estimator's entrance: a non-finite encoder
 * angle is replaced by its last good value (the rate filter then sees the
 * axis at rest) and flagged, so the controller treats the step as bad input
 * (mpc.controller: Cause.BAD_INPUT; the Python loop gives a linear law's NaN
 * command the hover input); a non-finite IMU entry is a sample that did not
 * arrive. Returns the held bits (bit i: encoder i, bit 3: an IMU entry). */
static int hold_bad_measurements(heli_ctrl_t *ctx, const double enc[3], double enc_ok[3],
                                 const double imu[6], double imu_ok[6])
{
    int held = 0;
    for (int i = 0; i < 3; i++) {
        if (enc != NULL && isfinite(enc[i])) {
            enc_ok[i] = enc[i];
        } else {
            enc_ok[i] = ctx->have_enc ? ctx->enc_last[i] : 0.0;
            held |= 1 << i;
        }
    }
    if (imu != NULL) {
        for (int i = 0; i < 6; i++) {
            imu_ok[i] = isfinite(imu[i]) ? imu[i] : NAN;
            if (!isfinite(imu[i]) && !isnan(imu[i]))
                held |= 8; /* inf; NaN is the protocol's "no new sample" */
        }
    }
    return held;
}

/* ---- estimators ----------------------------------------------------------------- */

/* The rig block's rate filter wc s / (s + wc), Tustin (hw.sim._meas_expr):
 * z_k = ((1 - c) z_{k-1} + c (theta_{k-1} + theta_k)) / (1 + c), rate = wc (theta - z). */
static void rate_filter(heli_ctrl_t *ctx, const double ang[3], double x[6])
{
    const double c = ctx->d->rate_c, wc = ctx->d->rate_wc;
    if (!ctx->have_enc) { /* hw.sim.filter_init: at rest at the first angles */
        for (int i = 0; i < 3; i++) {
            ctx->rate_z[i] = ang[i];
            ctx->enc_last[i] = ang[i];
        }
        ctx->have_enc = 1;
    }
    for (int i = 0; i < 3; i++) {
        double z = ((1 - c) * ctx->rate_z[i] + c * (ctx->enc_last[i] + ang[i])) / (1 + c);
        ctx->rate_z[i] = z;
        ctx->enc_last[i] = ang[i];
        x[2 * i] = ang[i];
        x[2 * i + 1] = wc * (ang[i] - z);
    }
}

int heli_ctrl_estimate(heli_ctrl_t *ctx, const double u_cmd[2], const double encoders[3],
                       const double imu[6], double x_hat[6], heli_status_t *status)
{
    if (status)
        memset(status, 0, sizeof(*status));
    if (!initialised(ctx)) {
        memset(x_hat, 0, 6 * sizeof(double));
        set_status(status, HELI_SRC_HOVER, HELI_CAUSE_NOT_INIT, 0, 0);
        return -1;
    }
    double enc[3], im[6];
    int held = hold_bad_measurements(ctx, encoders, enc, imu, im);
    int corrected = 0;
    (void)u_cmd;
    if (ctx->d->est_kind == HELI_EST_NONE) {
        rate_filter(ctx, enc, ctx->xhat);
    } else {
#if HELI_KF_G > 0 || HELI_KF_HAS_TV
        double u[2] = {u_cmd ? u_cmd[0] : ctx->u_last[0], u_cmd ? u_cmd[1] : ctx->u_last[1]};
        corrected = heli_kalman_step(ctx, u, imu ? im : NULL, ctx->xhat);
#endif
        held &= 8; /* the Kalman filter does not read the encoders */
    }
    memcpy(x_hat, ctx->xhat, sizeof(ctx->xhat));
    if (status) {
        status->corrected = corrected;
        status->held = held;
    }
    return 0;
}

/* ---- linear law ----------------------------------------------------------------- */

static void to_motors_vsvd(const heli_ctrl_t *ctx, double vs, double vd, double u[2])
{
    /* hw.model.vs_vd_to_vf_vb, then the rig's per-motor clamp */
    u[0] = clampd((vs - vd) / 2.0, ctx->par[HELI_PARAM_V_MIN], ctx->par[HELI_PARAM_V_MAX]);
    u[1] = clampd((vs + vd) / 2.0, ctx->par[HELI_PARAM_V_MIN], ctx->par[HELI_PARAM_V_MAX]);
}

#if HELI_MPC_N == 0
/* mpc.baseline._LinearController.step: v = D w + v0 + C z, z+ = A z + B w;
 * on a bad sample the law (and its integrator) is skipped, the guard answers. */
static void linear_control(heli_ctrl_t *ctx, double t, const double w[NW], int bad, double u[2],
                           heli_status_t *st)
{
    const heli_ctrl_data_t *d = ctx->d;
    if (bad) {
        guard_hold(ctx, t, HELI_CAUSE_BAD_INPUT, u, st);
        return;
    }
    double v[2];
    for (int i = 0; i < 2; i++) {
        double s = 0.0;
        for (int j = 0; j < NW; j++)
            s += d->law_D[i * NW + j] * w[j];
        v[i] = s + d->law_v0[i];
    }
#if HELI_LAW_NZ > 0
    for (int i = 0; i < 2; i++) {
        double s = 0.0;
        for (int j = 0; j < HELI_LAW_NZ; j++)
            s += d->law_C[i * HELI_LAW_NZ + j] * ctx->z[j];
        v[i] = v[i] + s;
    }
    double zn[HELI_LAW_NZ];
    for (int i = 0; i < HELI_LAW_NZ; i++) {
        double s = 0.0, b = 0.0;
        for (int j = 0; j < HELI_LAW_NZ; j++)
            s += d->law_A[i * HELI_LAW_NZ + j] * ctx->z[j];
        for (int j = 0; j < NW; j++)
            b += d->law_B[i * NW + j] * w[j];
        zn[i] = s + b;
    }
    if (finite_n(zn, HELI_LAW_NZ))
        memcpy(ctx->z, zn, sizeof(zn));
#endif
    to_motors_vsvd(ctx, v[0], v[1], u);
    if (!heli_hold_good(&ctx->hold, t, u)) { /* OutputHold.good: an overflow is bad */
        guard_hold(ctx, t, HELI_CAUSE_NONFINITE, u, st);
        return;
    }
    set_status(st, HELI_SRC_LAW, HELI_CAUSE_NONE, 0, 0);
}
#endif

/* ---- MPC ------------------------------------------------------------------------ */

#if HELI_MPC_N > 0
#define NU (2 * HELI_MPC_NB)

/* mpc.controller.MpcController._to_motors: [Vs_tilde, Vd] -> clamped [Vf, Vb],
 * remembering the applied [Vs_tilde, Vd]. */
static void mpc_to_motors(heli_ctrl_t *ctx, const double du[2], double u[2])
{
    const double Vs0 = ctx->d->Vs0;
    to_motors_vsvd(ctx, Vs0 + du[0], du[1], u);
    ctx->u_prev[0] = u[0] + u[1] - Vs0;
    ctx->u_prev[1] = u[1] - u[0];
}

/* Input [Vs_tilde, Vd] at the start of block k of the stored plan (mpc.qp.inputs). */
static void plan_input(const heli_ctrl_t *ctx, int k, double du[2])
{
    const heli_ctrl_data_t *d = ctx->d;
    for (int i = 0; i < 2; i++) {
        int row = 2 * k + i;
        double s = 0.0, f = 0.0;
        for (int j = 0; j < HELI_MPC_N; j++)
            s += d->Eu[row * HELI_MPC_N + j] * ctx->plan_x[j];
        for (int j = 0; j < HELI_MPC_NC; j++)
            f += d->Fu[row * HELI_MPC_NC + j] * ctx->plan_dz[j];
        du[i] = s + f + ctx->plan_uref[i];
    }
}

/* Block of the stored plan that covers time t, or -1 (MpcController._plan_block;
 * the blocks may differ in length). */
static int plan_block(const heli_ctrl_t *ctx, double t)
{
    if (!ctx->have_plan)
        return -1;
    const double *bt = ctx->d->block_t;
    double s = t - ctx->plan_t + 1e-9;
    if (!(s >= 0.0 && s < bt[HELI_MPC_NB]))
        return -1;
    int k = 0;
    while (k + 1 < HELI_MPC_NB && s >= bt[k + 1])
        k++;
    return k;
}

/* MpcController._diverging: the plan's largest soft-limit violations (its slack
 * variables in rad, CondensedQp.slack) reach the rig's stops, the room being that
 * between the soft limit and the stop (divergence_limits, from the limits in use).
 * e0: the true elevation now; an arm already outside the elevation limits (at rest
 * on the table) may be predicted there. */
static int diverging(const heli_ctrl_t *ctx, const double *sol, double e0)
{
    const heli_ctrl_data_t *d = ctx->d;
    const double *par = ctx->par;
    double sp = sol[d->slack_p] * d->slack_scale;
    if (sp > d->p_stop - par[HELI_PARAM_P_MAX])
        return 1;
    if (!HELI_MPC_HAS_E || d->slack_e < 0)
        return 0;
    double se = sol[d->slack_e] * d->slack_scale;
    double lo = par[HELI_PARAM_E_MIN] - d->e_stop_low, hi = d->e_stop_high - par[HELI_PARAM_E_MAX];
    /* min and max as Python's: the first of equal values */
    double room = hi < lo ? hi : lo;
    room = 0.0 > room ? 0.0 : room;
    double now = par[HELI_PARAM_E_MIN] - e0, above = e0 - par[HELI_PARAM_E_MAX];
    now = above > now ? above : now;
    now = 0.0 > now ? 0.0 : now;
    return se > room + now;
}

/* MpcController._plan_or_hover */
static int plan_or_hover(heli_ctrl_t *ctx, double t, double u[2])
{
    int k = plan_block(ctx, t);
    if (k >= 0) {
        double du[2];
        plan_input(ctx, k, du);
        mpc_to_motors(ctx, du, u);
        return HELI_SRC_PLAN;
    }
    hover(ctx, u);
    return HELI_SRC_HOVER;
}

/* mpc.controller.MpcController._step, with the QP of mpc.qp.CondensedQp;
 * shaped: the HELI_SHAPED_* bits of the entrance (the travel carrot). */
static void mpc_control(heli_ctrl_t *ctx, double t, const double xh[6], const double r[4],
                        int bad, int shaped, double u[2], heli_status_t *st)
{
    const heli_ctrl_data_t *d = ctx->d;
    OSQPSolver *solver = &SOLVER;
    if (bad || !finite_n(xh, 6) || !finite_n(r, 4)) {
        int src = plan_or_hover(ctx, t, u);
        set_status(st, src, HELI_CAUSE_BAD_INPUT, 0, 0);
        st->held |= HELI_HELD_GUARD;
        return;
    }
    /* _deviation: target for the tracked references, dz_0 = [x - x_ref; gamma] */
    double r_t[2] = {r[d->ch[0]], r[d->ch[1]]};
    double ref[HELI_MPC_NC + 2], dz[HELI_MPC_NC];
    for (int i = 0; i < HELI_MPC_NC + 2; i++)
        ref[i] = d->target[2 * i] * r_t[0] + d->target[2 * i + 1] * r_t[1];
    for (int i = 0; i < HELI_MPC_NX; i++)
        dz[i] = xh[d->idx[i]] - ref[i];
    dz[HELI_MPC_NX] = ctx->gamma[0];
    dz[HELI_MPC_NX + 1] = ctx->gamma[1];
    const double *u_ref = ref + HELI_MPC_NC;
    /* _fill: the parameter vector pi */
    double *pi = ctx->pi;
    memcpy(pi, dz, sizeof(dz));
    pi[d->pi_e0] = xh[2] + d->e_offset; /* true elevation */
    pi[d->pi_edot] = ref[d->e_dot_index];
    pi[d->pi_pref] = ref[d->p_index];
    pi[d->pi_uref] = u_ref[0];
    pi[d->pi_uref + 1] = u_ref[1];
    pi[d->pi_uprev] = ctx->u_prev[0];
    pi[d->pi_uprev + 1] = ctx->u_prev[1];
    if (ctx->cold) { /* CondensedQp.warm_start_unconstrained */
        double x0[HELI_MPC_N], y0[HELI_MPC_M];
        memset(x0, 0, sizeof(x0));
        memset(y0, 0, sizeof(y0));
        for (int i = 0; i < NU; i++) {
            double s = 0.0;
            for (int j = 0; j < HELI_MPC_NC; j++)
                s += d->U_unc[i * HELI_MPC_NC + j] * dz[j];
            x0[i] = s;
        }
        for (int i = 0; i < HELI_MPC_N_SLACK; i++)
            y0[d->slack_rows[i]] = -1.0;
        osqp_warm_start(solver, x0, y0);
        ctx->cold = 0;
    }
    /* CondensedQp.vectors: q = q0 + [F dz; 0], l = l0 + Gl pi, u = u0 + Gu pi */
    for (int i = 0; i < HELI_MPC_N; i++)
        ctx->q[i] = d->q0[i];
    for (int i = 0; i < NU; i++) {
        double s = 0.0;
        for (int j = 0; j < HELI_MPC_NC; j++)
            s += d->F[i * HELI_MPC_NC + j] * dz[j];
        ctx->q[i] = s;
    }
    for (int i = 0; i < HELI_MPC_M; i++) {
        const double *gl = d->Gl + i * HELI_MPC_NPI, *gu = d->Gu + i * HELI_MPC_NPI;
        const int g = g_rows[i];
        double sl = 0.0, su = 0.0;
        if (g & 1)
            for (int j = 0; j < HELI_MPC_NPI; j++)
                sl += gl[j] * pi[j];
        if (g & 4)
            su = sl;
        else if (g & 2)
            for (int j = 0; j < HELI_MPC_NPI; j++)
                su += gu[j] * pi[j];
        double lo = ctx->l0[i] + sl, hi = ctx->u0[i] + su;
        ctx->lo[i] = lo > -INF ? lo : -INF;
        ctx->hi[i] = hi < INF ? hi : INF;
    }
    osqp_update_data_vec(solver, ctx->q, ctx->lo, ctx->hi);
    osqp_solve(solver);
    int status = (int)solver->info->status_val;
    int iters = (int)solver->info->iter;
    const double *sol = solver->solution->x;
    int cause = HELI_CAUSE_NONE, src;
    double du[2];
    /* "solved inaccurate" met 10x the tolerances: a usable move, not a failure */
    if (status != OSQP_SOLVED && status != OSQP_SOLVED_INACCURATE)
        cause = status == OSQP_MAX_ITER_REACHED ? HELI_CAUSE_MAX_ITER : HELI_CAUSE_STATUS;
    else if (!finite_n(sol, HELI_MPC_N))
        cause = HELI_CAUSE_NONFINITE;
    else if (diverging(ctx, sol, pi[d->pi_e0]))
        cause = HELI_CAUSE_DIVERGED;
    if (cause == HELI_CAUSE_NONE) {
        memcpy(ctx->plan_x, sol, HELI_MPC_N * sizeof(double));
        memcpy(ctx->plan_dz, dz, sizeof(dz));
        ctx->plan_uref[0] = u_ref[0];
        ctx->plan_uref[1] = u_ref[1];
        ctx->plan_t = t;
        ctx->have_plan = 1;
        plan_input(ctx, 0, du);
        src = HELI_SRC_QP;
    } else {
        int k = plan_block(ctx, t);
        if (k >= 0) {
            plan_input(ctx, k, du);
            src = HELI_SRC_PLAN;
        } else { /* the LQR the unconstrained MPC reproduces: u = u_ref - K dz */
            for (int i = 0; i < 2; i++) {
                double s = 0.0;
                for (int j = 0; j < HELI_MPC_NC; j++)
                    s += d->K[i * HELI_MPC_NC + j] * dz[j];
                du[i] = u_ref[i] - s;
            }
            src = HELI_SRC_LQR;
        }
    }
    mpc_to_motors(ctx, du, u);
    if (!finite_n(u, 2)) {
        src = plan_or_hover(ctx, t, u);
        set_status(st, src, HELI_CAUSE_NONFINITE, iters, status);
        return;
    }
    /* conditional integration (anti-windup): hold while a limit binds, eq. (20) otherwise */
    int frozen = src != HELI_SRC_QP;
    if (!frozen) {
        double lo = ctx->par[HELI_PARAM_V_MIN] + 1e-3, hi = ctx->par[HELI_PARAM_V_MAX] - 1e-3;
        frozen = u[0] <= lo || u[1] <= lo || u[0] >= hi || u[1] >= hi;
    }
    if (!frozen && HELI_MPC_N_SOFT > 0) {
        const double *y = solver->solution->y;
        double s = 0.0;
        for (int i = 0; i < HELI_MPC_N_SOFT; i++)
            s += y[d->soft_rows[i]] * y[d->soft_rows[i]];
        frozen = s > 1e-4; /* some |multiplier| above ~1e-2 */
    }
    if (!frozen) {
        /* the travel carrot keeps the travel error at its bound on the way: not
         * integrated (MpcController._step, the carrot mask) */
        int carrot = (shaped & HELI_SHAPED_LAMBDA) != 0;
        double g0 = ctx->gamma[0] + (carrot && d->ch[0] == HELI_REF_LAMBDA ? 0.0
                                     : d->mpc_dt * (xh[d->idx[d->trk[0]]] - r_t[0]));
        double g1 = ctx->gamma[1] + (carrot && d->ch[1] == HELI_REF_LAMBDA ? 0.0
                                     : d->mpc_dt * (xh[d->idx[d->trk[1]]] - r_t[1]));
        ctx->gamma[0] = g0;
        ctx->gamma[1] = g1;
    }
    set_status(st, src, cause, iters, status);
}
#endif

/* The controller half of a step; bad: the measurement front end flagged this step. */
static int control(heli_ctrl_t *ctx, double t, const double x_hat[6], const double reference[4],
                   int bad, double u_out[2], heli_status_t *status)
{
    heli_status_t local;
    heli_status_t *st = status ? status : &local;
    int corrected = status ? status->corrected : 0, held = status ? status->held : 0;
    memset(st, 0, sizeof(*st));
    st->corrected = corrected;
    st->held = held;
    if (!initialised(ctx)) {
        hover(NULL, u_out);
        set_status(st, HELI_SRC_HOVER, HELI_CAUSE_NOT_INIT, 0, 0);
        return -1;
    }
    /* the entrance: a bad sample skips the law (mpc.guard.sample_ok), a good one
     * has its reference shaped */
    bad = bad || !heli_sample_ok(x_hat, reference);
    double w[NW];
    for (int i = 0; i < NW; i++)
        w[i] = NAN;
    if (!bad) {
        memcpy(w, x_hat, 6 * sizeof(double));
        st->ref_shaped = shape_reference(ctx, x_hat, reference, w + 6);
    }
#if HELI_MPC_N > 0
    if (ctx->d->ctrl_kind == HELI_CTRL_MPC)
        mpc_control(ctx, t, w, w + 6, bad, st->ref_shaped, u_out, st);
#else
    linear_control(ctx, t, w, bad, u_out, st);
#endif
    ctx->u_last[0] = u_out[0];
    ctx->u_last[1] = u_out[1];
    count(ctx, st->source, st->cause);
    return 0;
}

int heli_ctrl_control(heli_ctrl_t *ctx, double t, const double x_hat[6],
                      const double reference[4], double u_out[2], heli_status_t *status)
{
    if (status) /* no estimator ran: nothing of a previous step carries over */
        memset(status, 0, sizeof(*status));
    return control(ctx, t, x_hat, reference, 0, u_out, status);
}

int heli_ctrl_step(heli_ctrl_t *ctx, double t, const double encoders[3], const double imu[6],
                   const double reference[4], double u_out[2], heli_status_t *status)
{
    heli_status_t local;
    heli_status_t *st = status ? status : &local;
    double xh[6];
    if (heli_ctrl_estimate(ctx, NULL, encoders, imu, xh, st) != 0) {
        hover(NULL, u_out);
        return -1;
    }
    return control(ctx, t, xh, reference, (st->held & 7) != 0, u_out, st);
}
