/*
 * heli_ctrl_replay: time an exported controller on recorded inputs, C side.
 *
 *   heli_ctrl_replay control  IN OUT   IN: n x [t, x_hat (6), r (4)] doubles
 *   heli_ctrl_replay estimate IN OUT   IN: n x [u (2), encoders (3), imu (6)] doubles
 *                                      (an IMU row of NaN: no sample that step)
 * OUT: n x [wall ns, thread CPU ns, out (2 or 6), iterations] doubles.
 * Each step is timed alone with clock_gettime (CLOCK_MONOTONIC and
 * CLOCK_THREAD_CPUTIME_ID); the inputs are read before and the outputs
 * written after the timed loop.
 */
#define _POSIX_C_SOURCE 199309L
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "heli_ctrl.h"

static heli_ctrl_t ctx;

static double ns(const struct timespec *a, const struct timespec *b)
{
    return (double)(b->tv_sec - a->tv_sec) * 1e9 + (double)(b->tv_nsec - a->tv_nsec);
}

int main(int argc, char **argv)
{
    if (argc != 4 || (strcmp(argv[1], "control") && strcmp(argv[1], "estimate"))) {
        fprintf(stderr, "usage: %s control|estimate IN OUT\n", argv[0]);
        return 2;
    }
    int est = strcmp(argv[1], "estimate") == 0;
    int w_in = 11, w_out = est ? 9 : 5;
    FILE *f = fopen(argv[2], "rb");
    if (!f) {
        fprintf(stderr, "heli_ctrl_replay: cannot read %s\n", argv[2]);
        return 2;
    }
    fseek(f, 0, SEEK_END);
    long bytes = ftell(f);
    fseek(f, 0, SEEK_SET);
    long n = bytes / (long)(w_in * sizeof(double));
    double *in = malloc((size_t)n * w_in * sizeof(double));
    double *out = malloc((size_t)n * w_out * sizeof(double));
    if (!in || !out || fread(in, sizeof(double), (size_t)n * w_in, f) != (size_t)n * w_in) {
        fprintf(stderr, "heli_ctrl_replay: %s: short read\n", argv[2]);
        return 2;
    }
    fclose(f);
    if (heli_ctrl_init(&ctx, &heli_ctrl_data) != 0) {
        fprintf(stderr, "heli_ctrl_replay: init failed\n");
        return 1;
    }
    for (long k = 0; k < n; k++) {
        const double *row = in + k * w_in;
        double *o = out + k * w_out;
        heli_status_t st;
        struct timespec w0, w1, c0, c1;
        clock_gettime(CLOCK_THREAD_CPUTIME_ID, &c0);
        clock_gettime(CLOCK_MONOTONIC, &w0);
        if (est) {
            const double *imu = isnan(row[5]) && isnan(row[8]) ? NULL : row + 5;
            heli_ctrl_estimate(&ctx, row, row + 2, imu, o + 2, &st);
        } else {
            heli_ctrl_control(&ctx, row[0], row + 1, row + 7, o + 2, &st);
        }
        clock_gettime(CLOCK_MONOTONIC, &w1);
        clock_gettime(CLOCK_THREAD_CPUTIME_ID, &c1);
        o[0] = ns(&w0, &w1);
        o[1] = ns(&c0, &c1);
        o[w_out - 1] = est ? st.corrected : st.iterations;
    }
    f = fopen(argv[3], "wb");
    if (!f || fwrite(out, sizeof(double), (size_t)n * w_out, f) != (size_t)n * w_out) {
        fprintf(stderr, "heli_ctrl_replay: cannot write %s\n", argv[3]);
        return 1;
    }
    fclose(f);
    free(in);
    free(out);
    return 0;
}
