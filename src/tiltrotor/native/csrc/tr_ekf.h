/* The extended Kalman filter of tiltrotor.sim.estimator in the compiled loop (tr_ekf.c). */
#ifndef TR_EKF_H
#define TR_EKF_H

#include "tr_abi.h"
#include "tr_ekf_size.h" /* generated: TR_EKF_NE, TR_EKF_NJ, TR_EKF_NLOG, TR_EKF_ACTUATED */

/* The readings arriving at step k (k = 0, 1, ... in order), evaluated from the true state x
 * (20) at t_k, the input u (4) and the forces d (6) of the period before, with the flown
 * vehicle's parameters p_plant (tiltrotor.sim.instruments: the draws come in e's tables) into
 * e->r_value. With TR_EKF_ACTUATED the IMU is the actuated plant's: thrust (2) its rotor
 * thrusts at t_k (NULL: no rotor lag, the thrusts are u's) and a_plant its actuators
 * (tiltrotor.model.actuators.ACTUATOR_LAYOUT); unused otherwise. arg, res, iw and w: the
 * library's work arrays (TR_SZ_*). Returns 0, or TR_ERR_EVALUATION when a generated function
 * failed. */
int tr_ekf_read(tr_ekf *e, int k, const double *x, const double *thrust, const double *a_plant,
                const double *u, const double *d, const double *p_plant, const double **arg,
                double **res, long long *iw, double *w);

/* Step k of the filter: the readings arriving at k (their values in e->r_value) fused against
 * the buffer, u (4) the input applied over the period before; the estimate of now in x_hat
 * (20). launch (20): what the vehicle knows at k = 0 (its position and yaw: the launch
 * point). Returns 0, or TR_ERR_EVALUATION when a generated function failed or a buffer step
 * is full. */
int tr_ekf_fuse(tr_ekf *e, int k, const double *launch, const double *u, double *x_hat,
                const double **arg, double **res, long long *iw, double *w);

#endif
