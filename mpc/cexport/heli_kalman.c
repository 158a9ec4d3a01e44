/*
 * heli_kalman: the Kalman filter of an exported controller (see heli_ctrl.h).
 *
 * Mirrors estimation.estimators.KalmanEstimator with the filters of
 * estimation.kalman (fixed gains by gap or by phase, and the time-varying
 * filter) and the IMU conversion of estimation.convert.
 */
#include "heli_kalman.h"

#include <math.h>
#include <string.h>

#define NX 6
#define NY 5

static inline double clampd(double v, double lo, double hi)
{
    /* min(max(v, lo), hi) as Python's scalar clamp (NaN passes through) */
    double a = v < lo ? lo : v;
    return a > hi ? hi : a;
}

static inline int finite_n(const double *v, int n)
{
    double s = 0.0;
    for (int i = 0; i < n; i++)
        s += v[i] * 0.0; /* 0 for finite, NaN for NaN or inf */
    return s == 0.0;
}

#if HELI_KF_G > 0 || HELI_KF_HAS_TV
/* estimation.estimators.model_input: [Vs_tilde, Vd] from the clamped command. */
static void model_input(const heli_ctrl_t *ctx, const double u[2], double w[2])
{
    double lo = ctx->par[HELI_PARAM_V_MIN], hi = ctx->par[HELI_PARAM_V_MAX];
    double vf = clampd(u[0], lo, hi), vb = clampd(u[1], lo, hi);
    if (!isfinite(vf) || !isfinite(vb))
        vf = vb = ctx->d->Vs0 / 2.0;
    w[0] = vf + vb - ctx->d->Vs0;
    w[1] = vb - vf;
}

/* hw.imu.body_acceleration with only e_ddot and lambda_ddot of xdot (the
 * estimator's kinematic force): _head_terms, then _rotate with g = 0. */
static void kinematic_force(const double *x, double edd, double ldd, double l_h, double k[3])
{
    double se = sin(x[2]), ce = cos(x[2]), sp = sin(x[0]), cp = cos(x[0]);
    double ed = x[3], ld = x[5];
    double a0 = l_h * (-ce * ed * ed - se * edd - ld * ld * ce);
    double a1 = l_h * (ldd * ce - 2.0 * ld * ed * se);
    double a2 = l_h * (se * ed * ed - ce * edd) - 0.0;
    double fx = ce * a0 - se * a2, fz = se * a0 + ce * a2;
    k[0] = fx;
    k[1] = cp * a1 + sp * fz;
    k[2] = -sp * a1 + cp * fz;
}

/* estimation.convert.measurement: raw IMU (6) -> y = [p_dot, e_dot, lambda_dot, p, e]
 * with the bias removed, the head's own acceleration kin removed, eq. (25, 26)
 * for the accelerometer angles and eq. (22) at the angles (p, e). */
static void imu_measurement(const heli_ctrl_t *ctx, const double raw[6], double p, double e,
                            const double kin[3], double y[5])
{
    const double *b = ctx->par + HELI_PARAM_BIAS0;
    double ax = raw[3] - b[3], ay = raw[4] - b[4], az = raw[5] - b[5];
    ax -= kin[0];
    ay -= kin[1];
    az -= kin[2];
    double yp = NAN, ye = NAN;
    if (!(isnan(ax) || isnan(ay) || isnan(az))) {
        yp = atan2(-ay, -az);            /* eq. (25) */
        ye = atan2(ax, hypot(ay, az));   /* eq. (26) */
    }
    y[3] = yp;
    y[4] = ye;
    if (isnan(raw[0]) || isnan(raw[1]) || isnan(raw[2])) {
        y[0] = y[1] = y[2] = NAN;
        return;
    }
    double pp = p, ee = e;
    if (isnan(pp) || isnan(ee))
        pp = ee = 0.0;
    double gx = raw[0] - b[0], gy = raw[1] - b[1], gz = raw[2] - b[2];
    double sp = sin(pp), cp = cos(pp), te = tan(ee), ce = cos(ee);
    y[0] = gx + sp * te * gy + cp * te * gz; /* eq. (22) */
    y[1] = cp * gy - sp * gz;
    y[2] = (sp * gy + cp * gz) / ce;
}

static void kf_predict_x(const heli_ctrl_data_t *d, const double x[6], const double w[2],
                         double xp[6])
{
    for (int i = 0; i < NX; i++) {
        double s = 0.0;
        for (int j = 0; j < NX; j++)
            s += d->kf_A[i * NX + j] * x[j];
        xp[i] = s + (d->kf_B[i * 2] * w[0] + d->kf_B[i * 2 + 1] * w[1]);
    }
}
#endif

#if HELI_KF_G > 0
/* estimation.kalman.FixedGainFilter.step: the fused product [M A, M B, K] [x; u; y]
 * when every entry of y arrived; the gain columns of the rows present otherwise. */
static int kf_fixed_step(heli_ctrl_t *ctx, const double w[2], const double *y)
{
    const heli_ctrl_data_t *d = ctx->d;
    double xn[6];
    int j;
    if (d->kf_kind == HELI_KF_PERIODIC) {
        j = (int)(ctx->kcount % HELI_KF_G);
        ctx->kcount++;
    } else {
        ctx->kcount++;
        j = ctx->kcount < HELI_KF_G - 1 ? (int)ctx->kcount : HELI_KF_G - 1;
    }
    if (y == NULL) {
        kf_predict_x(d, ctx->kx, w, xn);
        memcpy(ctx->kx, xn, sizeof(xn));
        return 0;
    }
    if (finite_n(y, NY)) {
        double z[13];
        memcpy(z, ctx->kx, 6 * sizeof(double));
        z[6] = w[0];
        z[7] = w[1];
        memcpy(z + 8, y, 5 * sizeof(double));
        const double *H = d->kf_H + (size_t)j * NX * 13;
        for (int i = 0; i < NX; i++) {
            double s = 0.0;
            for (int k = 0; k < 13; k++)
                s += H[i * 13 + k] * z[k];
            xn[i] = s;
        }
    } else {
        double xp[6], nu[5];
        const double *K = d->kf_gains + (size_t)j * NX * NY;
        kf_predict_x(d, ctx->kx, w, xp);
        for (int r = 0; r < NY; r++) {
            nu[r] = 0.0;
            if (isfinite(y[r])) {
                double cx = 0.0;
                for (int k = 0; k < NX; k++)
                    cx += d->kf_C[r * NX + k] * xp[k];
                nu[r] = y[r] - cx;
            }
        }
        for (int i = 0; i < NX; i++) {
            double s = 0.0;
            for (int r = 0; r < NY; r++)
                if (isfinite(y[r]))
                    s += K[i * NY + r] * nu[r];
            xn[i] = xp[i] + s;
        }
    }
    memcpy(ctx->kx, xn, sizeof(xn));
    if (d->kf_kind != HELI_KF_PERIODIC)
        ctx->kcount = 0;
    return 1;
}
#endif

#if HELI_KF_HAS_TV
/* estimation.kalman.KalmanFilter.predict: eq. (29), (30). */
static void kf_tv_predict(heli_ctrl_t *ctx, const double w[2])
{
    const heli_ctrl_data_t *d = ctx->d;
    double xn[6], T[36];
    kf_predict_x(d, ctx->kx, w, xn);
    memcpy(ctx->kx, xn, sizeof(xn));
    for (int i = 0; i < NX; i++)
        for (int j = 0; j < NX; j++) {
            double s = 0.0;
            for (int k = 0; k < NX; k++)
                s += d->kf_A[i * NX + k] * ctx->kP[k * NX + j];
            T[i * NX + j] = s;
        }
    for (int i = 0; i < NX; i++)
        for (int j = 0; j < NX; j++) {
            double s = 0.0;
            for (int k = 0; k < NX; k++)
                s += T[i * NX + k] * d->kf_A[j * NX + k];
            ctx->kP[i * NX + j] = s + d->kf_Q[i * NX + j];
        }
}

/* estimation.kalman.KalmanFilter.correct on the rows of y that arrived (rows, nr of
 * them): K^T = S^-1 C P by Cholesky (eq. 36), x += K nu (eq. 31), Joseph form (eq. 33).
 * S not positive definite: no correction (never raises). Returns 1 if corrected. */
static inline int kf_tv_correct_rows(heli_ctrl_t *ctx, const double y[5], const int *rows,
                                      const int nr)
{
    const heli_ctrl_data_t *d = ctx->d;
    double CP[NY * NX], S[NY * NY], L[NY * NY], Kt[NY * NX], nu[NY];
    const double *P = ctx->kP;
    for (int a = 0; a < nr; a++)
        for (int j = 0; j < NX; j++) {
            double s = 0.0;
            for (int k = 0; k < NX; k++)
                s += d->kf_C[rows[a] * NX + k] * P[k * NX + j];
            CP[a * NX + j] = s;
        }
    for (int a = 0; a < nr; a++)
        for (int b = 0; b < nr; b++) {
            double s = 0.0;
            for (int k = 0; k < NX; k++)
                s += CP[a * NX + k] * d->kf_C[rows[b] * NX + k];
            S[a * nr + b] = s + d->kf_R[rows[a] * NY + rows[b]];
        }
    /* Cholesky S = L L^T (lower) */
    for (int i = 0; i < nr; i++)
        for (int j = 0; j <= i; j++) {
            double s = S[i * nr + j];
            for (int k = 0; k < j; k++)
                s -= L[i * nr + k] * L[j * nr + k];
            if (i == j) {
                if (!(s > 0.0))
                    return 0;
                L[i * nr + i] = sqrt(s);
            } else {
                L[i * nr + j] = s / L[j * nr + j];
            }
        }
    /* Kt = S^-1 CP: forward then backward substitution, column by column */
    for (int c = 0; c < NX; c++) {
        double v[NY];
        for (int i = 0; i < nr; i++) {
            double s = CP[i * NX + c];
            for (int k = 0; k < i; k++)
                s -= L[i * nr + k] * v[k];
            v[i] = s / L[i * nr + i];
        }
        for (int i = nr - 1; i >= 0; i--) {
            double s = v[i];
            for (int k = i + 1; k < nr; k++)
                s -= L[k * nr + i] * Kt[k * NX + c];
            Kt[i * NX + c] = s / L[i * nr + i];
        }
    }
    for (int a = 0; a < nr; a++) {
        double cx = 0.0;
        for (int k = 0; k < NX; k++)
            cx += d->kf_C[rows[a] * NX + k] * ctx->kx[k];
        nu[a] = y[rows[a]] - cx;
    }
    for (int i = 0; i < NX; i++) {
        double s = 0.0;
        for (int a = 0; a < nr; a++)
            s += Kt[a * NX + i] * nu[a];
        ctx->kx[i] += s;
    }
    /* Joseph form: (I - K C) P (I - K C)^T + K R K^T */
    double ikc[36], T[36], Pn[36];
    for (int i = 0; i < NX; i++)
        for (int j = 0; j < NX; j++) {
            double s = 0.0;
            for (int a = 0; a < nr; a++)
                s += Kt[a * NX + i] * d->kf_C[rows[a] * NX + j];
            ikc[i * NX + j] = (i == j ? 1.0 : 0.0) - s;
        }
    for (int i = 0; i < NX; i++)
        for (int j = 0; j < NX; j++) {
            double s = 0.0;
            for (int k = 0; k < NX; k++)
                s += ikc[i * NX + k] * P[k * NX + j];
            T[i * NX + j] = s;
        }
    double KR[NX * NY]; /* K R, once: K R K^T below is then one product */
    for (int i = 0; i < NX; i++)
        for (int a = 0; a < nr; a++) {
            double ka = 0.0;
            for (int b = 0; b < nr; b++)
                ka += Kt[b * NX + i] * d->kf_R[rows[b] * NY + rows[a]];
            KR[i * NY + a] = ka;
        }
    for (int i = 0; i < NX; i++)
        for (int j = 0; j < NX; j++) {
            double s = 0.0;
            for (int k = 0; k < NX; k++)
                s += T[i * NX + k] * ikc[j * NX + k];
            double kr = 0.0;
            for (int a = 0; a < nr; a++)
                kr += KR[i * NY + a] * Kt[a * NX + j];
            Pn[i * NX + j] = s + kr;
        }
    memcpy(ctx->kP, Pn, sizeof(Pn));
    return 1;
}

static int kf_tv_correct(heli_ctrl_t *ctx, const double y[5])
{
    int rows[NY], nr = 0;
    for (int r = 0; r < NY; r++)
        if (isfinite(y[r]))
            rows[nr++] = r;
    if (nr == 0)
        return 0;
    /* every row present (the usual sample): the same arithmetic with the sizes known
     * at compile time, which lets the compiler unroll the small products */
    static const int all[NY] = {0, 1, 2, 3, 4};
    return nr == NY ? kf_tv_correct_rows(ctx, y, all, NY) : kf_tv_correct_rows(ctx, y, rows, nr);
}
#endif

#if HELI_KF_G > 0 || HELI_KF_HAS_TV
/* estimation.estimators.KalmanEstimator.step: prediction from the clamped
 * command; with an IMU sample, its conversion at the predicted angles, with
 * the predicted motion's accelerations, and the correction. */
int heli_kalman_step(heli_ctrl_t *ctx, const double u[2], const double *imu, double x[6])
{
    const heli_ctrl_data_t *d = ctx->d;
    double w[2], kin[3], y[5];
    int corrected = 0;
    model_input(ctx, u, w);
#if HELI_KF_HAS_TV
    if (d->kf_kind == HELI_KF_TV) {
        double prev3 = ctx->kx[3], prev5 = ctx->kx[5];
        kf_tv_predict(ctx, w);
        if (imu != NULL) {
            const double *xk = ctx->kx;
            kinematic_force(xk, (xk[3] - prev3) / d->dt, (xk[5] - prev5) / d->dt, d->l_h, kin);
            imu_measurement(ctx, imu, xk[0], xk[2], kin, y);
            corrected = kf_tv_correct(ctx, y);
        }
    }
#endif
#if HELI_KF_G > 0
    if (d->kf_kind != HELI_KF_TV) {
        const double *yp = NULL;
        if (imu != NULL) {
            double xp[6]; /* the angles and rates the IMU sample is read at */
            kf_predict_x(d, ctx->kx, w, xp);
            kinematic_force(xp, (xp[3] - ctx->kx[3]) / d->dt, (xp[5] - ctx->kx[5]) / d->dt,
                            d->l_h, kin);
            imu_measurement(ctx, imu, xp[0], xp[2], kin, y);
            yp = y;
        }
        corrected = kf_fixed_step(ctx, w, yp);
    }
#endif
    if (!finite_n(ctx->kx, NX)) { /* never keep a poisoned estimate: back to the prior */
        memset(ctx->kx, 0, sizeof(ctx->kx));
        if (d->kf_P0)
            memcpy(ctx->kP, d->kf_P0, sizeof(ctx->kP));
        corrected = 0;
    }
    memcpy(x, ctx->kx, 6 * sizeof(double));
    x[2] -= d->e_offset;
    return corrected;
}
#endif

