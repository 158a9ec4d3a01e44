/*
 * heli_shape: reference shaping and the bad-sample guard (see heli_shape.h).
 *
 * Each function mirrors the Python function named at it, operation for
 * operation, so that the shaped reference and the held command are the same
 * doubles (the equality tests of mpc/cexport bind the two).
 */
#include "heli_shape.h"

#include <math.h>
#include <stddef.h>

/* Python's min(a, b) and max(a, b): the first argument unless the second is
 * strictly smaller (larger); a NaN second argument gives the first. */
static double py_min(double a, double b) { return b < a ? b : a; }
static double py_max(double a, double b) { return b > a ? b : a; }

/* mpc.envelope._clip: min(max(a, lo), hi) */
static double clip(double a, double lo, double hi) { return py_min(py_max(a, lo), hi); }

int heli_sample_ok(const double x_hat[6], const double r[4])
{
    if (x_hat == NULL || r == NULL)
        return 0;
    /* float(x_hat @ x_hat + r @ r) is finite: one sum per vector, then their sum */
    double sx = 0.0, sr = 0.0;
    for (int i = 0; i < 6; i++)
        sx += x_hat[i] * x_hat[i];
    for (int i = 0; i < 4; i++)
        sr += r[i] * r[i];
    return isfinite(sx + sr) != 0;
}

int heli_shape_reference(const double r[4], const double meas[6], const double env[HELI_N_ENV],
                         double r_out[4])
{
    const double p_max = env[HELI_ENV_P_MAX], e_min = env[HELI_ENV_E_MIN];
    const double e_max = env[HELI_ENV_E_MAX], e_dot_max = env[HELI_ENV_E_DOT_MAX];
    const double e_gain = env[HELI_ENV_E_GAIN], step = env[HELI_ENV_TRAVEL_STEP];
    const double e_step = env[HELI_ENV_E_STEP];
    const double e = meas[HELI_MEAS_E], lam = meas[HELI_MEAS_LAMBDA];
    double out[4];
    out[HELI_REF_P] = clip(r[HELI_REF_P], -p_max, p_max);
    /* elevation: the table .. below the upper stop, then a carrot e_step ahead of e */
    double e_c = clip(r[HELI_REF_E], e_min, e_max);
    double d_e = e_c - e;
    out[HELI_REF_E] = fabs(d_e) <= e_step ? e_c : e + clip(d_e, -e_step, e_step);
    /* elevation rate: +-e_dot_max, towards a bound at most e_gain times the room left */
    double hi = py_max(py_min(e_dot_max, e_gain * (e_max - e)), -e_dot_max);
    double lo = py_min(py_max(-e_dot_max, e_gain * (e_min - e)), e_dot_max);
    out[HELI_REF_E_DOT] = clip(r[HELI_REF_E_DOT], lo, hi);
    /* travel: a carrot at most travel_step from the measured travel */
    double d_lam = r[HELI_REF_LAMBDA] - lam;
    out[HELI_REF_LAMBDA] = fabs(d_lam) <= step ? r[HELI_REF_LAMBDA]
                                                : lam + clip(d_lam, -step, step);
    int changed = 0;
    for (int i = 0; i < 4; i++) {
        changed |= (out[i] != r[i]) << i;
        r_out[i] = out[i];
    }
    return changed;
}

void heli_hold_reset(heli_hold_t *h)
{
    /* OutputHold.reset: no good command yet (the hover stands in for it) */
    h->u[0] = h->u[1] = 0.0;
    h->t = -INFINITY;
}

int heli_hold_good(heli_hold_t *h, double t, const double u[2])
{
    if (!isfinite(u[0] + u[1]))
        return 0;
    h->u[0] = u[0];
    h->u[1] = u[1];
    h->t = t;
    return 1;
}

int heli_hold_bad(const heli_hold_t *h, const heli_shape_data_t *d, double t,
                  const double hover[2], double lo, double hi, double u[2])
{
    /* a NaN time compares false: hover, as in the Python */
    if (t - h->t <= d->hold_s + d->hold_tol) {
        u[0] = clip(h->u[0], lo, hi);
        u[1] = clip(h->u[1], lo, hi);
        return 1;
    }
    u[0] = hover[0];
    u[1] = hover[1];
    return 0;
}
