/*
 * heli_ctrl: a designed controller of the 3-DOF helicopter as plain C.
 *
 * One controller per build: the LQR / LQR+I (any discrete linear law
 * z+ = A z + B w, [Vs, Vd] = C z + D w + v0, w = [x_hat (6); r (4)]) or the
 * condensed, move-blocked MPC (OSQP's generated solver inside), behind an
 * estimator: the rig's encoder rate filter 50/(s+50) (Tustin) or the Kalman
 * filter on the IMU (fixed gain by gap, periodic gain, or time-varying).
 * Sizes are compile-time constants of heli_ctrl_dims.h; the design's numbers
 * are the const tables of heli_ctrl_data.c. Nothing is allocated: the
 * context is a plain struct the caller owns (static storage, or zero-filled).
 *
 * Units: angles rad, rates rad/s, voltages V, time s. Signals in the order
 *   encoders  [p, e, lambda]   (encoder elevation: true elevation - e_offset)
 *   imu       [gx, gy, gz, ax, ay, az]  raw body rates rad/s and specific
 *             force m/s^2, or NULL when no new sample arrived this step
 *             (a NaN entry: that sensor had no new sample)
 *   reference [p_ref, e_dot_ref, lambda_ref, e_ref]
 *   x_hat     [p, p_dot, e, e_dot, lambda, lambda_dot]  (encoder elevation)
 *   u_out     [Vf, Vb], always finite and inside [v_min, v_max]
 *
 * Entrance and exit (heli_shape.h, as the Python controllers): a sample whose
 * estimate or reference is not finite skips the law; the reference of a good
 * sample is shaped to the design's envelope (mpc.envelope); the command is
 * clamped per motor, and through bad samples the linear laws hold their last
 * good command HOLD_S, then hover (mpc.guard), the MPC its plan, then hover.
 *
 * Real-time use: call heli_ctrl_step once per period (dt of the data),
 * nothing in it blocks, allocates or raises; its cost is bounded by the
 * QP's iteration cap.
 */
#ifndef HELI_CTRL_H
#define HELI_CTRL_H

#include <stddef.h>

#include "heli_ctrl_dims.h"
#include "heli_shape.h"

#ifdef __cplusplus
extern "C" {
#endif

/* Which law produced a step's command (mirrors mpc.controller.Source). */
enum {
    HELI_SRC_QP = 0,     /* the MPC's own QP solution */
    HELI_SRC_PLAN = 1,   /* the previous plan, shifted to the current time; for the
                            linear laws the last good command, held (mpc.guard) */
    HELI_SRC_LQR = 2,    /* the MPC's LQR fallback u = u_ref - K dz */
    HELI_SRC_HOVER = 3,  /* the design's hover voltages */
    HELI_SRC_LAW = 4     /* the linear law (LQR / LQR+I controllers) */
};

/* Why a step did not use its own QP solution (mirrors mpc.controller.Cause). */
enum {
    HELI_CAUSE_NONE = 0,
    HELI_CAUSE_MAX_ITER = 1,   /* OSQP's iteration cap */
    HELI_CAUSE_STATUS = 2,     /* any other non-solved status (infeasible ...) */
    HELI_CAUSE_NONFINITE = 3,  /* NaN/inf in the solution or the command */
    HELI_CAUSE_BAD_INPUT = 5,  /* non-finite measurement, estimate or reference */
    HELI_CAUSE_DIVERGED = 6,   /* the plan predicts pitch or elevation beyond the rig's
                                  stops (a soft-limit violation larger than the room
                                  between the soft limit and the stop) */
    HELI_CAUSE_NOT_INIT = 7,   /* context not initialised (or released); no Python peer */
    HELI_N_CAUSES = 8
};

/* Controller and estimator kinds of heli_ctrl_data_t. */
enum { HELI_CTRL_LINEAR = 0, HELI_CTRL_MPC = 1 };
enum { HELI_EST_NONE = 0, HELI_EST_KALMAN = 1 };
enum { HELI_KF_GAP = 0, HELI_KF_PERIODIC = 1, HELI_KF_TV = 2 };

/* Tuning that changes without a new design (heli_ctrl_set_param). */
enum {
    HELI_PARAM_P_MAX = 0,   /* soft pitch limit of the MPC, rad (> 0) */
    HELI_PARAM_E_MIN = 1,   /* soft elevation limits of the MPC, rad (true elevation) */
    HELI_PARAM_E_MAX = 2,
    HELI_PARAM_V_MIN = 3,   /* per-motor clamp, V */
    HELI_PARAM_V_MAX = 4,
    HELI_PARAM_BIAS0 = 5,   /* IMU bias gx, gy, gz (rad/s), ax, ay, az (m/s^2): ids 5..10 */
    HELI_N_PARAMS = 11
};

/* Bits of heli_status_t.held. */
enum {
    HELI_HELD_ENCODERS = 7,  /* bits 0..2: a non-finite encoder angle, its last value kept */
    HELI_HELD_IMU = 8,       /* an infinite IMU entry (dropped: NaN means "no sample") */
    HELI_HELD_GUARD = 16     /* the law was skipped on a bad sample (a linear law also on
                                a non-finite command): the command is the guard's, the
                                source says which (held / plan, or hover) */
};

/* Bits of heli_status_t.ref_shaped: reference channel i (HELI_REF_* of
 * heli_ctrl_dims.h, the reference's order) was changed at the entrance. */
enum {
    HELI_SHAPED_P = 1 << HELI_REF_P,  /* also: beyond the MPC's soft pitch limit */
    HELI_SHAPED_E_DOT = 1 << HELI_REF_E_DOT,
    HELI_SHAPED_LAMBDA = 1 << HELI_REF_LAMBDA,
    HELI_SHAPED_E = 1 << HELI_REF_E
};

typedef struct {
    int source;       /* HELI_SRC_* */
    int cause;        /* HELI_CAUSE_* */
    int iterations;   /* OSQP iterations of this step (0 without a QP) */
    int qp_status;    /* OSQP status value (0 without a QP) */
    int corrected;    /* the Kalman filter used an IMU sample this step */
    int held;         /* HELI_HELD_* bits: bad measurements held, the guard acted */
    int ref_shaped;   /* HELI_SHAPED_* bits: the reference channels shaped this step */
} heli_status_t;

/* The exported design: every array row-major, sizes from heli_ctrl_dims.h. */
typedef struct {
    int ctrl_kind, est_kind;
    double dt, Vs0, v_min, v_max, e_offset;
    double rate_c, rate_wc;           /* encoder rate filter, hw.sim.rate_filter_coeffs */
    /* linear law (HELI_CTRL_LINEAR) */
    const double *law_A, *law_B, *law_C, *law_D, *law_v0;
    /* MPC (HELI_CTRL_MPC) */
    int mode;                          /* 0 pitch/elevation-rate, 1 travel */
    int idx[5], trk[2], ch[2];      /* idx: x_hat entry of each MPC state */
    int e_dot_index, p_index;
    int pi_e0, pi_edot, pi_pref, pi_uref, pi_uprev;
    double p_max, e_min, e_max, mpc_dt;
    int slack_p, slack_e;              /* QP variables of the soft limits' slacks (-1: none) */
    double slack_scale;                /* slack variable -> rad (1 / soft_weight) */
    double p_stop, e_stop_low, e_stop_high; /* the rig's stops, rad (true elevation) */
    const double *target;              /* (NC + 2, 2) */
    const double *K;                   /* (2, NC) */
    const double *F;                   /* (NU, NC) */
    const double *Gl, *Gu;             /* (M, NPI) */
    const double *l0, *u0, *q0;        /* (M), (M), (N) */
    const double *Eu;                  /* (NU, N) */
    const double *Fu;                  /* (NU, NC) */
    const double *U_unc;               /* (NU, NC) */
    const double *block_t;             /* (NB + 1): block starts and the horizon's end, s */
    const int *row_kind;               /* (M): which tunable sets l0/u0 (see heli_ctrl.c) */
    const int *soft_rows;              /* (N_SOFT) */
    const int *slack_rows;             /* (N_SLACK) */
    /* Kalman filter (HELI_EST_KALMAN) */
    int kf_kind;
    const double *kf_A, *kf_B, *kf_C, *kf_Q, *kf_R, *kf_P0;
    const double *kf_gains;            /* (KF_G, 6, 5) */
    const double *kf_H;                /* (KF_G, 6, 13): [M A, M B, K], M = I - K C */
    const double *kf_Hp;               /* (6, 13): [A, B, 0] */
    double bias[6];
    double l_h;
    /* the controller's entrance and exit (heli_shape.h) */
    heli_shape_data_t shape;
} heli_ctrl_data_t;

extern const heli_ctrl_data_t heli_ctrl_data;

typedef struct {
    unsigned magic;
    const heli_ctrl_data_t *d;
    double par[HELI_N_PARAMS];
    /* measurement front end */
    int have_enc;
    double enc_last[3], rate_z[3];
    double u_last[2];                  /* last command [Vf, Vb], the estimator's input */
    double xhat[6];
    /* linear law */
    double z[HELI_LAW_NZ > 0 ? HELI_LAW_NZ : 1];
    /* MPC */
    double gamma[2];
    double l0[HELI_MPC_M > 0 ? HELI_MPC_M : 1], u0[HELI_MPC_M > 0 ? HELI_MPC_M : 1];
    double pi[HELI_MPC_NPI > 0 ? HELI_MPC_NPI : 1];
    double q[HELI_MPC_N > 0 ? HELI_MPC_N : 1];
    double lo[HELI_MPC_M > 0 ? HELI_MPC_M : 1], hi[HELI_MPC_M > 0 ? HELI_MPC_M : 1];
    double plan_x[HELI_MPC_N > 0 ? HELI_MPC_N : 1];
    double plan_dz[HELI_MPC_NC > 0 ? HELI_MPC_NC : 1];
    double plan_uref[2], plan_t, u_prev[2];
    int have_plan, cold;
    /* Kalman filter */
    double kx[6], kP[36];
    long kcount;
    /* counters since the last reset */
    long steps, by_source[5], by_cause[HELI_N_CAUSES];
    /* the linear laws' bad-sample guard */
    heli_hold_t hold;
} heli_ctrl_t;

/* Number of bytes of heli_ctrl_t (for bindings that allocate it). */
size_t heli_ctrl_sizeof(void);

/* Initialise ctx from the exported data (normally &heli_ctrl_data) and reset it.
 * Returns 0, or -1 when the data do not match this build or (MPC) another
 * context holds the one solver workspace of the build. */
int heli_ctrl_init(heli_ctrl_t *ctx, const heli_ctrl_data_t *data);

/* Back to the state after init: filters, integrators, plan, guard, counters. */
void heli_ctrl_reset(heli_ctrl_t *ctx);

/* Give the solver workspace back (MPC builds); ctx is then uninitialised. */
void heli_ctrl_release(heli_ctrl_t *ctx);

/* One period: estimator, then controller. Returns 0, or -1 before init (the
 * command is then the design's hover voltages). status may be NULL. */
int heli_ctrl_step(heli_ctrl_t *ctx, double t, const double encoders[3],
                   const double imu[6], const double reference[4], double u_out[2],
                   heli_status_t *status);

/* The two halves of heli_ctrl_step, for loops that run their own estimator:
 * the estimate from the last command u_cmd [Vf, Vb] and the sensors, and the
 * command from an estimate. Same return and status as heli_ctrl_step. */
int heli_ctrl_estimate(heli_ctrl_t *ctx, const double u_cmd[2], const double encoders[3],
                       const double imu[6], double x_hat[6], heli_status_t *status);
int heli_ctrl_control(heli_ctrl_t *ctx, double t, const double x_hat[6],
                      const double reference[4], double u_out[2], heli_status_t *status);

/* Set a tunable (HELI_PARAM_*). Returns 0, or -1 for an unknown id, a value
 * out of its range, or a limit the design does not have. */
int heli_ctrl_set_param(heli_ctrl_t *ctx, int id, double value);
double heli_ctrl_get_param(const heli_ctrl_t *ctx, int id);

/* Counters since the last reset: out[0] steps, out[1..5] steps by source
 * (HELI_SRC_*), out[6..13] steps by cause (HELI_CAUSE_*). */
void heli_ctrl_counters(const heli_ctrl_t *ctx, long out[14]);

#ifdef __cplusplus
}
#endif

#endif /* HELI_CTRL_H */
