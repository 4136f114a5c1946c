/* tiltrotor flight computer: the extended Kalman filter of tiltrotor.sim.estimator (the plant's
 * own model predicts, each sensor reading updates, delayed readings fused at their own time,
 * a chi-square gate) in front of the cascade controller of tiltrotor.h, over fixed arrays: no
 * dynamic memory, no global state (one context per vehicle), libm only.
 *
 * Units SI, frames and the state x[20], the reference ref[20] and the input u[4] as in
 * tiltrotor.h. Times t [s] since the start: t = 0 at the first tiltrotor_fc_step, which is
 * t_k = k TR_FC_TS for the k-th (TR_FC_TS = T_si, the inner period).
 *
 * Once:  tiltrotor_fc_init(&fc, launch)  with launch = [x, y, z, psi] of where the vehicle
 *        rests at the start (a surveyed pad, or the fixes averaged before take-off).
 * Every inner period, at t_k:
 *   1. tiltrotor_fc_reading(&fc, kind, t, value) for each reading that arrived since the last
 *      step, in the order they arrived, t the time the sensor sampled it (t <= t_k; a reading
 *      delayed by its transport is fused against the filter's state of its own time, up to
 *      TR_FC_DEPTH - 1 inner periods back; one sampled before the start, at the first step);
 *      at most one reading of each sensor per step (the newest: a faster sensor is decimated).
 *   2. tiltrotor_fc_step(&fc, ref, u_applied, u, x_hat): the filter fuses them and predicts to
 *      t_k with the input applied over the period before; the cascade steps on the estimate
 *      (its outer step every TR_RATIO steps, the first at k = 0) and writes the command u.
 *
 * Reading kinds (TR_FC_<KIND>, value of TR_FC_SIZE[kind] numbers; TR_FC_MEASURED[kind] says
 * which the exported configuration's sensors report, the others are refused):
 *   TR_FC_IMU       [gyro (3) rad/s, specific force (3) m/s^2] in the body frame at the body
 *                   origin, the mean over the inner period ending at t_k (give it t = t_k)
 *   TR_FC_POSITION  [x, y, z] m          TR_FC_VELOCITY  [dx, dy, dz] m/s (inertial)
 *   TR_FC_ATTITUDE  [phi, theta, psi]    TR_FC_HEADING   [psi]
 *   TR_FC_TILT      [alpha_R, alpha_L]   TR_FC_LOAD      [gamma_1, gamma_2]   (rad)
 * Each kind's noise variances are the sensors' tables (TR_FC_VARIANCE), its gate TR_FC_GATE.
 *
 * Return codes: >= 0 success (tiltrotor_fc_step: the inner step's event bits of tiltrotor.h,
 * the outer step's in fc.outer_events); < 0 a fault: TR_ERR_* of tr_abi.h or TR_FC_ERR_*
 * below. A refused reading changes nothing. After a fault of tiltrotor_fc_step hold the
 * previous command; a fault of the filter (TR_ERR_EVALUATION) may leave it half-way: call
 * tiltrotor_fc_init again before flying on it.
 */
#ifndef TILTROTOR_FC_H
#define TILTROTOR_FC_H

#include "tiltrotor.h"
#include "tr_ekf.h"
#include "tr_fc_config.h"

#define TR_FC_ERR_KIND (-11)  /* a kind the configuration's sensors do not report */
#define TR_FC_ERR_FULL (-12)  /* more readings in one step than the filter holds */
#define TR_FC_ERR_TIME (-13)  /* a reading sampled after the step it is given to */

#define TR_FC_SLOT TR_EKF_SLOT /* a state, P, J, lag (tr_ekf_size.h) */
#define TR_FC_READINGS ((TR_FC_DEPTH + 1) * TR_FC_STEP_READINGS) /* the readings kept */

typedef struct {
    tiltrotor_ctx cascade;        /* the controller (tiltrotor.h) */
    tiltrotor_outer_out outer;    /* the last outer step's output */
    int outer_events;             /* and its return code */
    tr_ekf ekf;                   /* the filter (tr_ekf.c) over the arrays below; its counters:
                                     ekf.accepted[kind], ekf.rejected[kind], ekf.too_old */
    int k;                        /* steps done */
    int base;                     /* the step the filter's step count starts from */
    int n_new;                    /* readings given since the last step */
    int per_step[TR_FC_DEPTH];    /* readings given to each step of the buffer (step % depth) */
    double launch[20];            /* the launch point's position and yaw, at their places in x */
    /* the buffer: per step its state and covariance before and after its readings, the input
     * of the period before, its readings and the states after each (tr_ekf) */
    double prior[TR_FC_DEPTH * TR_FC_SLOT], post[TR_FC_DEPTH * TR_FC_SLOT];
    double u_before[4 * TR_FC_DEPTH];
    int n_read[TR_FC_DEPTH], valid[TR_FC_DEPTH], read_id[TR_FC_DEPTH * TR_FC_MAX_READINGS];
    double mid[TR_FC_DEPTH * TR_FC_MAX_READINGS * TR_FC_SLOT];
    /* the readings of the last TR_FC_DEPTH + 1 steps, TR_FC_STEP_READINGS per step */
    int r_kind[TR_FC_READINGS], r_decided[TR_FC_READINGS];
    double r_sampled[TR_FC_READINGS]; /* the sample times given; r_time: less the base's */
    double r_time[TR_FC_READINGS], r_var[6 * TR_FC_READINGS], r_value[6 * TR_FC_READINGS];
    /* per step of the window: where its readings start, the estimate, its variances, the
     * biases and force, the innovations and their normalised squares (tr_ekf's logs) */
    int r_first[TR_FC_WINDOW + 2];
    double log_xe[20 * (TR_FC_WINDOW + 1)], log_var[TR_EKF_NLOG * (TR_FC_WINDOW + 1)];
    double log_extra[(TR_EKF_NLOG - 20) * (TR_FC_WINDOW + 1)];
    double log_nu[TR_EKF_NNU * (TR_FC_WINDOW + 1)], log_nis[TR_EKF_KINDS * (TR_FC_WINDOW + 1)];
    /* work of the filter's generated functions */
    const double *arg[TR_FC_SZ_ARG + 8];
    double *res[TR_FC_SZ_RES + 4];
    long long iw[TR_FC_SZ_IW + 1];
    double w[TR_FC_SZ_W + 1];
} tiltrotor_fc;

/* The cascade at the trim (tiltrotor_init) and the filter at its start: the trim state with
 * the launch point's position and yaw, the variances TR_FC_P0, no reading yet. */
int tiltrotor_fc_init(tiltrotor_fc *fc, const double launch[4]);
/* A reading of kind sampled at t [s], for the next tiltrotor_fc_step. */
int tiltrotor_fc_reading(tiltrotor_fc *fc, int kind, double t, const double *value);
/* Step k: the readings given fused, the estimate of now in x_hat (may be NULL), the cascade's
 * command in u. u_applied (4): the input the actuators applied over the period before (NULL:
 * the command of the last step, the trim before the first). */
int tiltrotor_fc_step(tiltrotor_fc *fc, const double ref[20], const double u_applied[4],
                      double u[4], double x_hat[20]);
/* The filter's augmented estimate of now (TR_EKF_NE: the state, the IMU's gyro and
 * accelerometer biases, the force on the vehicle [N], inertial, and on a vehicle with actuator
 * dynamics its rotor thrusts [N]) and its variances. */
void tiltrotor_fc_estimate(const tiltrotor_fc *fc, double xe[TR_EKF_NE], double var[TR_EKF_NE]);
/* Size of the context in bytes (the flight computer's whole state). */
unsigned long tiltrotor_fc_size(void);

#endif
