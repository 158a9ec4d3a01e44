/*
 * heli_ctrl_fuzz: bad input never crashes the exported controller and never
 * leaves the voltage limits.
 *
 *   heli_ctrl_fuzz STEPS SEED
 *
 * Calls before init and after release, then STEPS steps with random encoder
 * angles, raw IMU samples (or none), references far outside the envelope,
 * NaN / inf / huge entries, random resets and random tuning (valid and not:
 * lowering v_max under a rate-limited MPC's last input makes its QP
 * infeasible). Every command is checked against the clamp in force. Prints
 * the counts by source and cause; exit 1 on any violation.
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>

#include "heli_ctrl.h"

static heli_ctrl_t ctx; /* static storage: zero before init, as the API asks */
static unsigned long long rs;

static double urand(void) /* xorshift64*, uniform in [0, 1) */
{
    rs ^= rs >> 12;
    rs ^= rs << 25;
    rs ^= rs >> 27;
    return (double)((rs * 2685821657736338717ULL) >> 11) * (1.0 / 9007199254740992.0);
}

static double wild(double scale) /* mostly plausible, sometimes anything */
{
    double r = urand();
    if (r < 0.01)
        return NAN;
    if (r < 0.015)
        return r < 0.0125 ? INFINITY : -INFINITY;
    if (r < 0.02)
        return (urand() - 0.5) * 1e300;
    if (r < 0.05)
        return (urand() - 0.5) * 1e3;
    return (urand() - 0.5) * 2.0 * scale;
}

static int check(const double u[2], double lo, double hi, long k, const char *what)
{
    if (!(isfinite(u[0]) && isfinite(u[1]) && u[0] >= lo && u[0] <= hi && u[1] >= lo
          && u[1] <= hi)) {
        fprintf(stderr, "step %ld (%s): command [%g, %g] outside [%g, %g]\n", k, what, u[0],
                u[1], lo, hi);
        return 1;
    }
    return 0;
}

int main(int argc, char **argv)
{
    long steps = argc > 1 ? atol(argv[1]) : 100000;
    rs = argc > 2 ? strtoull(argv[2], NULL, 10) * 2654435761ULL + 1 : 1;
    int bad = 0;
    double enc[3] = {0, 0, 0}, imu[6] = {0, 0, 0, 0, 0, -9.81}, ref[4] = {0, 0, 0, 0}, u[2];
    heli_status_t st;
    const double vmin0 = heli_ctrl_data.v_min, vmax0 = heli_ctrl_data.v_max;
    /* before init: the hover command of the data, flagged */
    if (heli_ctrl_step(&ctx, 0.0, enc, imu, ref, u, &st) != -1 || st.cause != HELI_CAUSE_NOT_INIT)
        bad |= 1, fprintf(stderr, "a step before init was not refused\n");
    bad |= check(u, vmin0, vmax0, -1, "before init");
    if (heli_ctrl_set_param(&ctx, HELI_PARAM_V_MAX, 1.0) != -1)
        bad |= 1, fprintf(stderr, "set_param before init accepted\n");
    if (heli_ctrl_init(&ctx, &heli_ctrl_data) != 0) {
        fprintf(stderr, "init failed\n");
        return 1;
    }
    long by_cause[HELI_N_CAUSES] = {0}, by_source[5] = {0};
    for (long k = 0; k < steps; k++) {
        double t = k * heli_ctrl_data.dt;
        double r = urand();
        if (r < 1e-3) {
            heli_ctrl_reset(&ctx);
        } else if (r < 1.5e-3) {
            heli_ctrl_release(&ctx); /* then a refused step, then init again */
            heli_ctrl_step(&ctx, t, enc, imu, ref, u, &st);
            bad |= check(u, vmin0, vmax0, k, "after release");
            heli_ctrl_init(&ctx, &heli_ctrl_data);
        } else if (r < 2e-3) {
            /* the clamp lowered under the last command, as a tuning while flying: a
             * rate-limited MPC cannot get there within one step (infeasible QP) */
            double top = u[0] > u[1] ? u[0] : u[1];
            heli_ctrl_set_param(&ctx, HELI_PARAM_V_MAX, top - 1.0);
        } else if (r < 3e-3) {
            int id = (int)(urand() * (HELI_N_PARAMS + 2)) - 1; /* includes invalid ids */
            double v = id == HELI_PARAM_V_MIN ? -5.0 + wild(2.0)
                     : id == HELI_PARAM_V_MAX ? 5.0 + wild(4.0) : wild(1.0);
            heli_ctrl_set_param(&ctx, id, v);
        }
        for (int i = 0; i < 3; i++)
            enc[i] = wild(i == 2 ? 10.0 : 1.0);
        for (int i = 0; i < 6; i++)
            imu[i] = wild(i < 3 ? 2.0 : 12.0);
        for (int i = 0; i < 4; i++)
            ref[i] = wild(i == 2 ? 20.0 : 1.5);
        const double *imu_p = urand() < 0.3 ? NULL : imu;
        double tt = urand() < 1e-3 ? NAN : t;
        heli_ctrl_step(&ctx, tt, enc, imu_p, ref, u, &st);
        bad |= check(u, heli_ctrl_get_param(&ctx, HELI_PARAM_V_MIN),
                     heli_ctrl_get_param(&ctx, HELI_PARAM_V_MAX), k, "step");
        if (st.cause >= 0 && st.cause < HELI_N_CAUSES)
            by_cause[st.cause]++;
        if (st.source >= 0 && st.source < 5)
            by_source[st.source]++;
        if (bad)
            break;
    }
    printf("steps %ld; source qp %ld plan %ld lqr %ld hover %ld law %ld; cause none %ld "
           "max_iter %ld status %ld nonfinite %ld bad_input %ld diverged %ld not_init %ld\n",
           steps, by_source[0], by_source[1], by_source[2], by_source[3], by_source[4],
           by_cause[0], by_cause[1], by_cause[2], by_cause[3], by_cause[5], by_cause[6],
           by_cause[7]);
    heli_ctrl_release(&ctx);
    return bad ? 1 : 0;
}
