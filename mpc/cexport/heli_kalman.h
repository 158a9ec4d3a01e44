/* The Kalman filter half of heli_ctrl (heli_kalman.c); internal to the runtime. */
#ifndef HELI_KALMAN_H
#define HELI_KALMAN_H

#include "heli_ctrl.h"

#if HELI_KF_G > 0 || HELI_KF_HAS_TV
/* One estimator step: prediction from the last command u [Vf, Vb], correction
 * with the raw IMU sample imu (6, NaN entries missing) or none (NULL); writes
 * x_hat (encoder elevation) and returns 1 when a sample was used. */
int heli_kalman_step(heli_ctrl_t *ctx, const double u[2], const double *imu, double x[6]);
#endif

#endif
