/* tiltrotor flight computer (tiltrotor_fc.h): the filter of tr_ekf.c over the fixed arrays of
 * the context, then the cascade of tiltrotor.c on its estimate, as the compiled closed loop of
 * the tiltrotor repository runs them (tr_sim.c).
 *
 * tr_ekf_fuse counts steps and indexes its per-step arrays (the readings arriving at step k,
 * its logs) by that count; the context holds TR_FC_WINDOW + 1 rows of them. When the count
 * reaches TR_FC_WINDOW it moves back to TR_FC_DEPTH (the buffer holds steps by their offset
 * from now, not by number), and the readings' times with it, by the same whole number of
 * periods: the filter flies on for ever on the same memory. Every reading's time is its sample
 * time less the same base time, computed alike: readings of one time keep one time (and
 * their order, the IMU's last); the times in the buffer lie within a factor 2 of the base's,
 * where the difference is exact (Sterbenz), so none changes its order either. */
#include <math.h>
#include <string.h>
#include "tiltrotor_fc.h"
#include "tr_ekf_conf.h" /* TR_EKF_POSITION, TR_EKF_PSI: where they are in x */

unsigned long tiltrotor_fc_size(void) { return (unsigned long)sizeof(tiltrotor_fc); }

int tiltrotor_fc_init(tiltrotor_fc *fc, const double launch[4]) {
    memset(fc, 0, sizeof *fc);
    int rc = tiltrotor_init(&fc->cascade);
    if (rc < 0) return rc;
    for (int i = 0; i < 4; ++i)
        if (!isfinite(launch[i])) return TR_ERR_NONFINITE_INPUT;
    memcpy(fc->launch + TR_EKF_POSITION, launch, sizeof(double) * 3);
    fc->launch[TR_EKF_PSI] = launch[3];
    tr_ekf *e = &fc->ekf;
    e->depth = TR_FC_DEPTH;
    e->len = 1;
    e->max_readings = TR_FC_MAX_READINGS;
    e->Ts = TR_FC_TS;
    e->h = TR_FC_RK4_STEP;
    e->cov_steps = TR_FC_COV_STEPS;
    e->q = TR_FC_Q;
    memcpy(e->gate, TR_FC_GATE, sizeof e->gate);
    e->reset_timeout = TR_FC_RESET_TIMEOUT;
    e->p = TR_FC_PARAMETERS;
    memcpy(fc->prior, TR_FC_X0, sizeof TR_FC_X0); /* the oldest entry: the start */
    for (int j = 0; j < TR_EKF_NE; ++j) fc->prior[TR_EKF_NE + j * (TR_EKF_NE + 1)] = TR_FC_P0[j];
    memcpy(fc->u_before, TR_FC_U0, sizeof TR_FC_U0);
    memcpy(e->u0, TR_FC_U0, sizeof e->u0);
    e->prior = fc->prior;
    e->post = fc->post;
    e->u_before = fc->u_before;
    e->n_read = fc->n_read;
    e->read_id = fc->read_id;
    e->mid = fc->mid;
    e->valid = fc->valid;
    e->r_first = fc->r_first;
    e->r_kind = fc->r_kind;
    e->r_time = fc->r_time;
    e->r_var = fc->r_var;
    e->r_value = fc->r_value;
    e->r_decided = fc->r_decided;
    e->log_xe = fc->log_xe;
    e->log_var = fc->log_var;
    e->log_extra = fc->log_extra;
    e->log_nu = fc->log_nu;
    e->log_nis = fc->log_nis;
    return rc;
}

int tiltrotor_fc_reading(tiltrotor_fc *fc, int kind, double t, const double *value) {
    if (kind < 0 || kind >= TR_EKF_KINDS || !TR_FC_MEASURED[kind]) return TR_FC_ERR_KIND;
    const int m = TR_FC_SIZE[kind];
    int finite = isfinite(t) != 0;
    for (int c = 0; c < m; ++c) finite &= isfinite(value[c]) != 0;
    if (!finite) return TR_ERR_NONFINITE_INPUT;
    if (fc->n_new == TR_FC_STEP_READINGS) return TR_FC_ERR_FULL;
    int j = (int)ceil(t / TR_FC_TS - 1e-9); /* the step it is fused at (tr_ekf_fuse's rule) */
    if (j < 0) j = 0;
    if (j > fc->k) return TR_FC_ERR_TIME;
    /* the oldest step the buffer holds once this step is in it; older readings are counted
     * too old by the filter and hold no place in it */
    const int oldest = fc->k - (fc->k < TR_FC_DEPTH - 1 ? fc->k : TR_FC_DEPTH - 1);
    if (j >= oldest) {
        if (fc->per_step[j % TR_FC_DEPTH] == TR_FC_MAX_READINGS) return TR_FC_ERR_FULL;
        fc->per_step[j % TR_FC_DEPTH] += 1;
    }
    const int r = (fc->k % (TR_FC_DEPTH + 1)) * TR_FC_STEP_READINGS + fc->n_new;
    fc->r_kind[r] = kind;
    fc->r_sampled[r] = t;
    fc->r_time[r] = t - fc->base * TR_FC_TS;
    fc->r_decided[r] = -1;
    for (int c = 0; c < 6; ++c) {
        fc->r_value[6 * r + c] = c < m ? value[c] : 0.0;
        fc->r_var[6 * r + c] = TR_FC_VARIANCE[6 * kind + c];
    }
    fc->n_new += 1;
    return 0;
}

/* After step k: the next step's count of readings, and the window moved on when it is full. */
static void next_step(tiltrotor_fc *fc) {
    fc->k += 1;
    fc->n_new = 0;
    fc->per_step[fc->k % TR_FC_DEPTH] = 0;
    if (fc->k - fc->base == TR_FC_WINDOW) {
        fc->base += TR_FC_WINDOW - TR_FC_DEPTH;
        for (int r = 0; r < TR_FC_READINGS; ++r)
            fc->r_time[r] = fc->r_sampled[r] - fc->base * TR_FC_TS;
    }
}

void tiltrotor_fc_estimate(const tiltrotor_fc *fc, double xe[TR_EKF_NE], double var[TR_EKF_NE]) {
    const tr_ekf *e = &fc->ekf;
    const double *now = fc->post + TR_FC_SLOT * ((e->head + e->len - 1) % e->depth);
    if (fc->k == 0) now = fc->prior; /* before the first step: the start */
    memcpy(xe, now, sizeof(double) * TR_EKF_NE);
    for (int j = 0; j < TR_EKF_NE; ++j) var[j] = now[TR_EKF_NE + j * (TR_EKF_NE + 1)];
}

int tiltrotor_fc_step(tiltrotor_fc *fc, const double ref[20], const double u_applied[4],
                      double u[4], double x_hat[20]) {
    double u_prev[4], est[20], x[20];
    if (u_applied) memcpy(u_prev, u_applied, sizeof u_prev);
    else tiltrotor_held_input(&fc->cascade, u_prev);
    const int kl = fc->k - fc->base;
    const int first = (fc->k % (TR_FC_DEPTH + 1)) * TR_FC_STEP_READINGS;
    fc->r_first[kl] = first;
    fc->r_first[kl + 1] = first + fc->n_new;
    if (tr_ekf_fuse(&fc->ekf, kl, fc->launch, u_prev, est, fc->arg, fc->res, fc->iw, fc->w))
        return TR_ERR_EVALUATION;
    if (x_hat) memcpy(x_hat, est, sizeof est);
    int rc = tiltrotor_predict(&fc->cascade, est, x); /* the delay the controller knows of */
    if (rc >= 0 && fc->k % TR_RATIO == 0) {
        rc = tiltrotor_outer_step(&fc->cascade, x, ref, &fc->outer);
        fc->outer_events = rc;
    }
    if (rc >= 0) rc = tiltrotor_inner_step(&fc->cascade, x, ref, u, NULL);
    next_step(fc); /* the filter has fused this step, whatever the cascade did */
    return rc;
}
