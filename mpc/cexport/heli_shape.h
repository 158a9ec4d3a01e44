/*
 * heli_shape: the controller's entrance and exit, as in the Python controllers.
 *
 * Entrance: a sample is good iff the estimate and the reference are finite
 * (mpc.guard.sample_ok); the reference of a good sample is shaped to the
 * design's envelope (mpc.envelope.shape_reference): pitch to +-p_max,
 * elevation between the table and a margin below the upper stop and within
 * e_step of the measured elevation, the elevation-rate request bounded and
 * shrinking to 0 near either elevation bound, travel within travel_step of
 * the measured travel.
 *
 * Exit: a good command [Vf, Vb] (already clamped per motor) is remembered
 * with its time; on a bad sample the command is the last good one while it
 * is at most hold_s old, else the hover voltages (mpc.guard.OutputHold).
 *
 * Plain C99 arithmetic in the order of the Python (min, max, +, *, fabs),
 * nothing allocated, no state but heli_hold_t. The numbers are those of the
 * Python modules, exported by mpc/cexport/data.py into heli_ctrl_data.c;
 * the envelope's layout (HELI_ENV_*) and the signal order (HELI_REF_*,
 * HELI_MEAS_*) are written into heli_ctrl_dims.h from the same Python.
 */
#ifndef HELI_SHAPE_H
#define HELI_SHAPE_H

#include "heli_ctrl_dims.h"

#ifdef __cplusplus
extern "C" {
#endif

/* The numbers of the entrance and exit (part of heli_ctrl_data_t). */
typedef struct {
    /* mpc.envelope.Envelope.as_vector(), elevations in encoder coordinates;
     * +-INFINITY entries bound nothing (mpc.envelope.OPEN: the law alone) */
    double env[HELI_N_ENV];
    double hold_s;    /* mpc.guard.HOLD_S: how long the last good command is held, s */
    double hold_tol;  /* mpc.guard.HOLD_TOL: slack of that comparison, s */
} heli_shape_data_t;

/* The guard's memory (part of heli_ctrl_t). */
typedef struct {
    double u[2];  /* last good [Vf, Vb], V */
    double t;     /* its time, s; -INFINITY: none since the last reset */
} heli_hold_t;

/* mpc.guard.sample_ok: 1 iff x_hat (6) and r (4) are non-NULL and x.x + r.r is
 * finite (an entry beyond ~1e154 counts as bad, as in the Python). */
int heli_sample_ok(const double x_hat[6], const double r[4]);

/* mpc.envelope.shape_reference: r_out (4) from r (4, Ref order), the
 * measurement meas (6, Meas order) and env (HELI_N_ENV). Returns the channels
 * changed, bit i for reference channel i (HELI_REF_*); 0: r_out == r bit for bit. */
int heli_shape_reference(const double r[4], const double meas[6], const double env[HELI_N_ENV],
                         double r_out[4]);

/* Forget the last good command (mpc.guard.OutputHold.reset). */
void heli_hold_reset(heli_hold_t *h);

/* OutputHold.good for a command u (2) already clamped: a finite one is
 * remembered with time t and 1 returned; a non-finite one returns 0 (the
 * caller then takes heli_hold_bad). */
int heli_hold_good(heli_hold_t *h, double t, const double u[2]);

/* OutputHold.bad at time t: the last good command while t - its time <=
 * hold_s + hold_tol (returns 1), else hover (2, returns 0). The held command
 * is clamped to [lo, hi], the clamp in force (it may have been tuned since). */
int heli_hold_bad(const heli_hold_t *h, const heli_shape_data_t *d, double t,
                  const double hover[2], double lo, double hi, double u[2]);

#ifdef __cplusplus
}
#endif

#endif /* HELI_SHAPE_H */
