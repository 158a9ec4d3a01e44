/* Plant core shared by the FMI 2 and FMI 3 wrappers (see heli_core.h). */
#include "heli_core.h"

#include <math.h>
#include <stdio.h>
#include <string.h>

#include "heli_model.h"

/* internal to the FMU binary: only the wrapper's fmi* functions are exported */
#if defined(__GNUC__)
#pragma GCC visibility push(hidden)
#endif

void heli_init(HeliModel *m) {
    memset(m, 0, sizeof(*m));
    memcpy(m->s.theta, heli_theta_start, sizeof(m->s.theta));
    memcpy(m->s.x, heli_x_start, sizeof(m->s.x));
    m->s.h_max = HELI_H_MAX_START;
}

void heli_touch(HeliModel *m) {
    m->y_ok = 0;
    m->imu_ok = 0;
    m->xdot_ok = 0;
}

/* The rules of hw.params.FIELD_INFO: 'p' > 0, 'n' >= 0, 'g' |v| < pi/2,
 * 'a' any finite value. */
int heli_check_param(int k, double v, char *why, size_t n) {
    const char *name = heli_theta_names[k];
    if (!isfinite(v)) {
        snprintf(why, n, "parameter %s must be finite, got %g", name, v);
        return 1;
    }
    switch (heli_theta_rule[k]) {
    case 'p':
        if (!(v > 0.0)) {
            snprintf(why, n, "parameter %s must be > 0, got %g", name, v);
            return 1;
        }
        break;
    case 'n':
        if (!(v >= 0.0)) {
            snprintf(why, n, "parameter %s must be >= 0, got %g", name, v);
            return 1;
        }
        break;
    case 'g':
        if (!(fabs(v) < 1.5707963267948966)) {
            snprintf(why, n, "parameter %s must lie in (-pi/2, pi/2) rad, got %g", name, v);
            return 1;
        }
        break;
    default:
        break;
    }
#if HELI_LAG
    if (k == HELI_TH_TAU_M && !(v > 0.0)) {
        snprintf(why, n, "parameter tau_m must stay > 0 in this FMU (exported with the "
                 "motor-lag states), got %g", v);
        return 1;
    }
#else
    if (k == HELI_TH_TAU_M && v != 0.0) {
        snprintf(why, n, "parameter tau_m must stay 0 in this FMU (exported without the "
                 "motor-lag states; export with tau_m > 0 for them), got %g", v);
        return 1;
    }
#endif
    return 0;
}

int heli_check_params(const HeliModel *m, char *why, size_t n) {
    const double *t = m->s.theta;
    for (int k = 0; k < HELI_NTHETA; k++) {
        if (heli_check_param(k, t[k], why, n)) return 1;
    }
    if (!(t[HELI_TH_V_MIN] < t[HELI_TH_V_MAX])) {
        snprintf(why, n, "parameters v_min < v_max required, got %g >= %g",
                 t[HELI_TH_V_MIN], t[HELI_TH_V_MAX]);
        return 1;
    }
    /* hw.params.RigParams: the head must outweigh the counterweight */
    if (!(t[HELI_TH_M_C] * t[HELI_TH_L_C] < 2.0 * t[HELI_TH_M_P] * t[HELI_TH_L_H])) {
        snprintf(why, n, "parameters: the head must be heavier than the counterweight "
                 "(2 m_p l_h > m_c l_c), got 2*%g*%g <= %g*%g",
                 t[HELI_TH_M_P], t[HELI_TH_L_H], t[HELI_TH_M_C], t[HELI_TH_L_C]);
        return 1;
    }
    /* every rule of hw.params.CROSS_RULES (generated into heli_config.h) */
    return heli_cross_rules(t, why, n);
}

static int call4(HeliModel *m, int (*f)(const casadi_real **, casadi_real **, casadi_int *,
                                        casadi_real *, int),
                 const double *a0, const double *a1, const double *a2, const double *a3,
                 const double *a4, double *r0) {
    m->arg[0] = a0;
    m->arg[1] = a1;
    m->arg[2] = a2;
    m->arg[3] = a3;
    m->arg[4] = a4; /* HELI_SZ_ARG >= 5 by construction (export.py) */
    m->res[0] = r0;
    return f(m->arg, m->res, m->iw, m->w, 0);
}

int heli_step(HeliModel *m, double h) {
    if (h <= 0.0) return 0;
    double q = h / m->s.h_max - 1e-9;
    if (!(q <= HELI_MAX_SUBSTEPS)) return 2; /* a host's absurd step must not hang it */
    long n = (long)q; /* ceil(q) without libm: the core calls no libm function */
    if ((double)n < q) n++;
    if (n < 1) n = 1;
    double hs = h / (double)n;
    double x[HELI_NX];
    memcpy(x, m->s.x, sizeof(x));
    for (long i = 0; i < n; i++) {
        /* heli_rk4 = hw.model.rk4_step: the same code the Python simulator runs */
        call4(m, heli_rk4, x, m->s.u, m->s.theta, m->s.d, &hs, m->xn);
        memcpy(x, m->xn, sizeof(x));
    }
    for (int k = 0; k < HELI_NX; k++) {
        if (!isfinite(x[k])) return 1;
    }
    memcpy(m->s.x, x, sizeof(x));
    heli_touch(m);
    return 0;
}

/* The two blocks of y are evaluated separately, on demand: a host that reads only
 * the encoder outputs does not pay for the IMU's right-hand side. */
static void encoder_outputs(HeliModel *m) {
    if (!m->y_ok) {
        m->arg[0] = m->s.x;
        m->arg[1] = m->s.theta;
        m->res[0] = m->y;
        heli_out(m->arg, m->res, m->iw, m->w, 0);
        m->y_ok = 1;
    }
}

static void imu_outputs(HeliModel *m) {
    if (!m->imu_ok) {
        /* heli_imu = hw.imu.imu_function: the IMU of the Python simulator, read at the
         * current state with the inputs held now (its accelerations need xdot) */
        call4(m, heli_imu, m->s.x, m->s.u, m->s.theta, m->s.d, NULL, m->y + HELI_NY_ENC);
        m->imu_ok = 1;
    }
}

const double *heli_outputs(HeliModel *m) {
    encoder_outputs(m);
    imu_outputs(m);
    return m->y;
}

double heli_output(HeliModel *m, int i) {
    if (i < HELI_NY_ENC) encoder_outputs(m);
    else imu_outputs(m);
    return m->y[i];
}

const double *heli_derivatives(HeliModel *m) {
    if (!m->xdot_ok) {
        call4(m, heli_rhs, m->s.x, m->s.u, m->s.theta, m->s.d, NULL, m->xdot);
        m->xdot_ok = 1;
    }
    return m->xdot;
}

const double *heli_jacobian(HeliModel *m) {
    call4(m, heli_jac, m->s.x, m->s.u, m->s.theta, m->s.d, NULL, m->jac);
    return m->jac;
}

/* base <= vr < base + n, in unsigned arithmetic (vr - base wraps when vr < base) */
static int in_range(unsigned int vr, unsigned int base, unsigned int n) {
    return vr - base < n;
}

int heli_vr_kind(unsigned int vr, int *index) {
    if (in_range(vr, HELI_VR_Y, HELI_NY_ENC)) {
        *index = (int)(vr - HELI_VR_Y);
        return HELI_KIND_OUTPUT;
    }
    if (in_range(vr, HELI_VR_IMU, HELI_NY_IMU)) {
        *index = HELI_NY_ENC + (int)(vr - HELI_VR_IMU);
        return HELI_KIND_OUTPUT;
    }
    if (in_range(vr, HELI_VR_U, HELI_NU)) {
        *index = (int)(vr - HELI_VR_U);
        return HELI_KIND_INPUT;
    }
    if (in_range(vr, HELI_VR_D, HELI_ND)) {
        *index = (int)(vr - HELI_VR_D);
        return HELI_KIND_DIST;
    }
    if (in_range(vr, HELI_VR_THETA, HELI_NTHETA)) {
        *index = (int)(vr - HELI_VR_THETA);
        return HELI_KIND_PARAM;
    }
    if (vr == HELI_VR_HMAX) {
        *index = 0;
        return HELI_KIND_HMAX;
    }
    if (in_range(vr, HELI_VR_X, HELI_NX)) {
        *index = (int)(vr - HELI_VR_X);
        return HELI_KIND_STATE;
    }
    if (in_range(vr, HELI_VR_DX, HELI_NX)) {
        *index = (int)(vr - HELI_VR_DX);
        return HELI_KIND_DERIV;
    }
    *index = -1;
    return -1;
}

int heli_get_real(HeliModel *m, unsigned int vr, double *value) {
    int i;
    switch (heli_vr_kind(vr, &i)) {
    case HELI_KIND_OUTPUT: *value = heli_output(m, i); return 0;
    case HELI_KIND_INPUT: *value = m->s.u[i]; return 0;
    case HELI_KIND_DIST: *value = m->s.d[i]; return 0;
    case HELI_KIND_PARAM: *value = m->s.theta[i]; return 0;
    case HELI_KIND_HMAX: *value = m->s.h_max; return 0;
    case HELI_KIND_STATE: *value = m->s.x[i]; return 0;
    case HELI_KIND_DERIV: *value = heli_derivatives(m)[i]; return 0;
    default: return 1;
    }
}

int heli_set_real(HeliModel *m, unsigned int vr, double value, char *why, size_t n) {
    int i;
    int kind = heli_vr_kind(vr, &i);
    if (!isfinite(value)) {
        snprintf(why, n, "value reference %u: value must be finite, got %g", vr, value);
        return 1;
    }
    switch (kind) {
    case HELI_KIND_INPUT: m->s.u[i] = value; break;
    case HELI_KIND_DIST: m->s.d[i] = value; break;
    case HELI_KIND_PARAM:
        if (heli_check_param(i, value, why, n)) return 1;
        m->s.theta[i] = value;
        break;
    case HELI_KIND_HMAX:
        if (!(value > 0.0)) {
            snprintf(why, n, "parameter h_max must be > 0 s, got %g", value);
            return 1;
        }
        m->s.h_max = value;
        break;
    case HELI_KIND_STATE: m->s.x[i] = value; break;
    case HELI_KIND_OUTPUT:
    case HELI_KIND_DERIV:
        snprintf(why, n, "value reference %u is computed by the model and cannot be set", vr);
        return 1;
    default:
        snprintf(why, n, "unknown value reference %u", vr);
        return 1;
    }
    heli_touch(m);
    return 0;
}

int heli_set_batch(HeliModel *m, const unsigned int *vr, const double *value, size_t nvr,
                   int running, const char *exit_fn, char *why, size_t n) {
    double theta[HELI_NTHETA];
    memcpy(theta, m->s.theta, sizeof(theta));
    for (size_t i = 0; i < nvr; i++) {
        int idx;
        int kind = heli_vr_kind(vr[i], &idx);
        int err = 0;
        if (running && (kind == HELI_KIND_STATE || kind == HELI_KIND_HMAX)) {
            snprintf(why, n, "value reference %u can only be set before %s", vr[i], exit_fn);
            err = 1;
        } else {
            err = heli_set_real(m, vr[i], value[i], why, n);
        }
        if (err) {
            memcpy(m->s.theta, theta, sizeof(theta));
            heli_touch(m);
            return 1;
        }
    }
    /* at run time the parameters must keep every rule of hw.params once the batch is
     * in (a batch is one change); before that they are checked when initialization ends */
    if (running && heli_check_params(m, why, n)) {
        memcpy(m->s.theta, theta, sizeof(theta));
        heli_touch(m);
        return 1;
    }
    return 0;
}

#if defined(__GNUC__)
#pragma GCC visibility pop
#endif
