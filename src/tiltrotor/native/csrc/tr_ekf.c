/* The extended Kalman filter of tiltrotor.sim.estimator, step for step, in C: the readings of
 * tiltrotor.sim.instruments evaluated from the true state (their draws come in the tables of
 * tr_ekf), the buffer of the last steps with each reading fused at the step at or after its
 * sample (tiltrotor.native.ekf.fused_step) and the filter run again from there to now, the chi-square gate decided once per reading and counted (a
 * reading of a kind that measures state entries resets them after reset_timeout of rejections:
 * tiltrotor.sim.estimator, reset_state). The
 * filter's mathematics are the generated functions of tiltrotor.model.estimation (the same
 * CasADi source as the Python filter): tr_ekf_predict, tr_ekf_update_<kind>,
 * tr_ekf_predict_mean, tr_imu (tr_imu_act on a vehicle with actuator dynamics,
 * TR_EKF_ACTUATED; the sizes of the augmented state come from the generated tr_ekf_size.h);
 * each slot keeps the acceleration's Jacobian its last full prediction formed, which its
 * updates linearise with, and the steps its covariance has not been predicted over (LAG: the
 * covariance is predicted over cov_steps steps at once, the mean every step). Every array is
 * the caller's (no allocation). */
#include <math.h>
#include <string.h>
#include "tr_ekf.h"
#include "tr_ekf_conf.h"

#define NE TR_EKF_NE /* tr_ekf_size.h: the filter's or the actuated filter's */
#define JAC (TR_EKF_NE + TR_EKF_NE * TR_EKF_NE) /* where a slot's J starts */
#define LAG (JAC + TR_EKF_NJ) /* where a slot's lag starts */
#define SLOT TR_EKF_SLOT /* one state, its covariance, its acceleration's Jacobian, its lag */

/* The physical slot of buffer entry i (0: the oldest). */
static int slot(const tr_ekf *e, int i) { return (e->head + i) % e->depth; }

/* The true state (20) at time t <= t_k, Hermite-interpolated between the steps around it
 * (SensorSuite._state_at, operation for operation). */
static void state_at(const tr_ekf *e, double t, int k, double *out) {
    if (t <= 0.0) {
        memcpy(out, e->x0, sizeof(double) * 20);
        return;
    }
    int j = (int)floor(t / e->Ts + 1e-9);
    if (j > k) j = k;
    const double *a = e->hist + 20 * (j % e->hist_depth);
    if (j == k) {
        memcpy(out, a, sizeof(double) * 20);
        return;
    }
    const double *b = e->hist + 20 * ((j + 1) % e->hist_depth);
    const double s = t / e->Ts - j, h = e->Ts;
    const double s2 = pow(s, 2.0), s3 = pow(s, 3.0);
    const double h00 = 2 * s3 - 3 * s2 + 1, h10 = s3 - 2 * s2 + s;
    const double h01 = -2 * s3 + 3 * s2, h11 = s3 - s2;
    const double g00 = 6 * s2 - 6 * s, g10 = 3 * s2 - 4 * s + 1;
    const double g01 = -6 * s2 + 6 * s, g11 = 3 * s2 - 2 * s;
    for (int i = 0; i < 10; ++i) {
        const double q0 = a[i], d0 = a[10 + i], q1 = b[i], d1 = b[10 + i];
        out[i] = h00 * q0 + h10 * h * d0 + h01 * q1 + h11 * h * d1;
        out[10 + i] = (g00 * q0 + g10 * h * d0 + g01 * q1 + g11 * h * d1) / h;
    }
}

/* The value of reading r arriving at step k (SensorSuite.read). */
static int evaluate(tr_ekf *e, int r, int k, const double *x, const double *thrust,
                    const double *a_plant, const double *u, const double *d,
                    const double *p_plant, const double **arg, double **res, long long *iw,
                    double *w) {
    const int kind = e->r_kind[r];
    double *value = e->r_value + 6 * r;
    if (kind == TR_EKF_IMU) {
        double v[6];
#if TR_EKF_ACTUATED
        double xa[22]; /* the actuated state: without a rotor lag the thrusts are unused */
        memcpy(xa, x, sizeof(double) * 20);
        xa[20] = thrust ? thrust[0] : u[0];
        xa[21] = thrust ? thrust[1] : u[1];
        arg[0] = xa;
        arg[4] = a_plant;
#else
        (void)thrust;
        (void)a_plant;
        arg[0] = x;
#endif
        arg[1] = u;
        arg[2] = d;
        arg[3] = p_plant;
        res[0] = v;
        res[1] = v + 3;
#if TR_EKF_ACTUATED
        if (tr_imu_act(arg, res, iw, w, 0)) return 1;
#else
        if (tr_imu(arg, res, iw, w, 0)) return 1;
#endif
        int clipped = 0;
        for (int c = 0; c < 6; ++c) {
            const double raw = v[c] + e->imu_bias[6 * k + c] + e->imu_noise[6 * k + c];
            const double lim = e->imu_limit[c];
            value[c] = raw < -lim ? -lim : (raw > lim ? lim : raw);
            clipped |= value[c] != raw;
        }
        e->imu_saturated += clipped;
        return 0;
    }
    double xt[20];
    state_at(e, e->r_time[r], k, xt);
    const double res_q = e->r_res[r];
    for (int c = 0; c < TR_EKF_M[kind]; ++c) {
        double v = xt[TR_EKF_SRC[6 * kind + c]] + e->r_offset[6 * r + c] + e->r_glitch[6 * r + c];
        value[c] = res_q > 0.0 ? nearbyint(v / res_q) * res_q : v;
    }
    return 0;
}

/* Whether reading a sorts after reading b (by time, the IMU last: the Python filter's key). */
static int after(const tr_ekf *e, int a, int b) {
    const double ta = e->r_time[a], tb = e->r_time[b];
    return ta > tb || (ta == tb && (e->r_kind[a] == TR_EKF_IMU) > (e->r_kind[b] == TR_EKF_IMU));
}

/* Reading r into buffer entry i, after every reading that does not sort after it; the
 * entry's states after its readings hold up to there. */
static int insert(tr_ekf *e, int i, int r) {
    const int sl = slot(e, i);
    int *ids = e->read_id + e->max_readings * sl;
    int n = e->n_read[sl];
    if (n == e->max_readings) return 1;
    while (n > 0 && after(e, ids[n - 1], r)) {
        ids[n] = ids[n - 1];
        --n;
    }
    ids[n] = r;
    e->n_read[sl] += 1;
    if (n < e->valid[sl]) e->valid[sl] = n;
    return 0;
}

/* The decision on reading r of kind (tiltrotor.sim.estimator's codes: 0 rejected, 1 accepted,
 * 2 reset) from its normalised innovation squared, counted. */
static int decide(tr_ekf *e, int r, int kind, double nis) {
    int d = 0;
    if (nis <= e->gate[kind]) d = 1;
    else if (kind != TR_EKF_IMU && e->r_time[r] - e->last_good[kind] >= e->reset_timeout) d = 2;
    if (d == 1) e->accepted[kind] += 1;
    else if (d == 2) e->resets[kind] += 1;
    else e->rejected[kind] += 1;
    if (d) e->last_good[kind] = e->r_time[r];
    return d;
}

/* The state and covariance at next (SLOT) reset by reading r of kind, from cur (SLOT) and its
 * innovation nu: the entries it measures moved by nu, their covariance its variance with no
 * correlation to the others (CasADi's column-major P). */
static void reset_to(const tr_ekf *e, int r, int kind, const double *cur, const double *nu,
                     double *next) {
    memcpy(next, cur, sizeof(double) * SLOT);
    double *P = next + NE;
    for (int c = 0; c < TR_EKF_M[kind]; ++c) {
        const int a = TR_EKF_SRC[6 * kind + c];
        next[a] = cur[a] + nu[c];
        for (int j = 0; j < NE; ++j) {
            P[a + NE * j] = 0.0;
            P[j + NE * a] = 0.0;
        }
    }
    for (int c = 0; c < TR_EKF_M[kind]; ++c) {
        const int a = TR_EKF_SRC[6 * kind + c];
        P[a + NE * a] = e->r_var[6 * r + c];
    }
}

/* The prior of buffer entry i > 0 (at slot sl) from the entry before: its state predicted one
 * step; its covariance (and J) too when the steps it has not been predicted over reach
 * cov_steps (through the transition over all of them at once), else carried by the
 * kinematics alone (tr_ekf_predict_mean; J kept) with one step more of lag. */
static int predict(tr_ekf *e, int i, int sl, const double **arg, double **res, long long *iw,
                   double *w) {
    const double *before = e->post + SLOT * slot(e, i - 1);
    double *prior = e->prior + SLOT * sl;
    const double lag = before[LAG] + 1.0;
    const double T = lag * e->Ts;
    const int full = lag >= e->cov_steps;
    arg[0] = before;
    arg[1] = before + NE;
    arg[2] = e->u_before + 4 * sl;
    arg[3] = e->p;
    arg[4] = &e->h;
    arg[5] = e->q;
    arg[6] = &T;
    res[0] = prior;
    res[1] = prior + NE;
    res[2] = prior + JAC;
    if (full ? tr_ekf_predict(arg, res, iw, w, 0) : tr_ekf_predict_mean(arg, res, iw, w, 0))
        return 1;
    if (!full) memcpy(prior + JAC, before + JAC, sizeof(double) * TR_EKF_NJ); /* J kept */
    prior[LAG] = full ? 0.0 : lag;
    return 0;
}

/* Buffer entry i (step s): predicted from the entry before unless it is the oldest or its
 * prior still holds (predict = 0: the entry before was not run again since), then each of its
 * readings fused in time order; the first decision on a reading is logged at row k. With its
 * prior kept, the readings before the first one inserted since its last run give what they
 * gave then: their states (e->mid) are taken as they are. */
static int run(tr_ekf *e, int i, int s, int k, int again, const double **arg, double **res,
               long long *iw, double *w) {
    const int sl = slot(e, i);
    double *prior = e->prior + SLOT * sl, *ub = e->u_before + 4 * sl;
    double *mid = e->mid + (size_t)SLOT * (size_t)(e->max_readings * sl);
    if (i > 0 && again) {
        if (predict(e, i, sl, arg, res, iw, w)) return 1;
        e->valid[sl] = 0;
    }
    const int from = e->valid[sl];
    const double *cur = from > 0 ? mid + SLOT * (from - 1) : prior;
    double nu[6] = {0.0}, nis = 0.0;
    const int *ids = e->read_id + e->max_readings * sl;
    for (int j = from; j < e->n_read[sl]; ++j) {
        const int r = ids[j], kind = e->r_kind[r];
        double *next = mid + SLOT * j;
        int keep = e->r_decided[r] == 0;
        if (!keep) {
            const double tau = e->r_time[r] - s * e->Ts;
            arg[0] = cur;
            arg[1] = cur + NE;
            arg[2] = e->r_value + 6 * r;
            arg[3] = e->r_var + 6 * r;
            arg[4] = ub; /* held when it was sampled */
            arg[5] = e->p;
            arg[6] = &tau;
            arg[7] = cur + JAC;
            res[0] = next;
            res[1] = next + NE;
            res[2] = nu;
            res[3] = &nis;
            if (TR_EKF_UPDATE[kind](arg, res, iw, w, 0)) return 1;
            memcpy(next + JAC, cur + JAC, sizeof(double) * (SLOT - JAC)); /* J and lag */
        }
        if (e->r_decided[r] < 0) { /* kept for the re-runs */
            e->r_decided[r] = decide(e, r, kind, nis);
            memcpy(e->log_nu + TR_EKF_NNU * k + TR_EKF_NU_AT[kind], nu,
                   sizeof(double) * (size_t)TR_EKF_M[kind]);
            e->log_nis[TR_EKF_KINDS * k + kind] = nis;
            keep = !e->r_decided[r];
        }
        if (keep) memcpy(next, cur, sizeof(double) * SLOT); /* not fused */
        else if (e->r_decided[r] == 2) reset_to(e, r, kind, cur, nu, next);
        cur = next;
    }
    e->valid[sl] = e->n_read[sl];
    memcpy(e->post + SLOT * sl, cur, sizeof(double) * SLOT);
    return 0;
}

int tr_ekf_read(tr_ekf *e, int k, const double *x, const double *thrust, const double *a_plant,
                const double *u, const double *d, const double *p_plant, const double **arg,
                double **res, long long *iw, double *w) {
    memcpy(e->hist + 20 * (k % e->hist_depth), x, sizeof(double) * 20);
    for (int r = e->r_first[k]; r < e->r_first[k + 1]; ++r)
        if (e->r_kind[r] != TR_EKF_IMU &&
            evaluate(e, r, k, x, thrust, a_plant, u, d, p_plant, arg, res, iw, w))
            return TR_ERR_EVALUATION;
    const int a = k + e->imu_delay; /* the IMU reading sampled now arrives at step a */
    for (int r = e->r_first[a]; r < e->r_first[a + 1]; ++r)
        if (e->r_kind[r] == TR_EKF_IMU &&
            evaluate(e, r, k, x, thrust, a_plant, u, d, p_plant, arg, res, iw, w))
            return TR_ERR_EVALUATION;
    return 0;
}

int tr_ekf_fuse(tr_ekf *e, int k, const double *launch, const double *u, double *x_hat,
                const double **arg, double **res, long long *iw, double *w) {
    if (k == 0) { /* the launch point: its position and yaw, and J there */
        double *x0 = e->prior + SLOT * slot(e, 0);
        const double none = 0.0; /* the prediction over no time: only its J (lag 0) */
        memcpy(x0 + TR_EKF_POSITION, launch + TR_EKF_POSITION, sizeof(double) * 3);
        x0[TR_EKF_PSI] = launch[TR_EKF_PSI];
        arg[0] = x0;
        arg[1] = x0 + NE;
        arg[2] = e->u_before + 4 * slot(e, 0);
        arg[3] = e->p;
        arg[4] = &none;
        arg[5] = e->q;
        arg[6] = &none;
        res[0] = 0;
        res[1] = 0;
        res[2] = x0 + JAC;
        if (tr_ekf_predict(arg, res, iw, w, 0)) return TR_ERR_EVALUATION;
    }
    if (k > 0) {
        if (e->len == e->depth) { /* the oldest leaves */
            e->head = (e->head + 1) % e->depth;
            e->len -= 1;
        }
        const int sl = slot(e, e->len);
        memcpy(e->u_before + 4 * sl, u, sizeof(double) * 4);
        e->n_read[sl] = 0;
        e->valid[sl] = 0;
        e->len += 1;
    }
    const int first = k - e->len + 1; /* the step of the oldest entry */
    int start = k;
    for (int r = e->r_first[k]; r < e->r_first[k + 1]; ++r) {
        int j = (int)ceil(e->r_time[r] / e->Ts - 1e-9); /* fused_step */
        if (j < 0) j = 0;
        if (j < first) {
            e->too_old += 1;
            continue;
        }
        if (insert(e, j - first, r)) return TR_ERR_EVALUATION;
        if (j < start) start = j;
    }
    for (int s = start; s <= k; ++s) /* the entry at start keeps its prior unless it is new */
        if (run(e, s - first, s, k, s > start || s == k, arg, res, iw, w))
            return TR_ERR_EVALUATION;
    const double *now = e->post + SLOT * slot(e, e->len - 1);
    memcpy(x_hat, now, sizeof(double) * 20);
    memcpy(e->log_xe + 20 * k, now, sizeof(double) * 20);
    /* the entries logged: the state, the biases and the force (not the rotor thrusts) */
    for (int j = 0; j < TR_EKF_NLOG; ++j)
        e->log_var[TR_EKF_NLOG * k + j] = now[NE + j * (NE + 1)];
    memcpy(e->log_extra + (TR_EKF_NLOG - 20) * k, now + 20,
           sizeof(double) * (TR_EKF_NLOG - 20));
#if TR_EKF_NEES
    if (e->log_nees && k % e->nees_every == 0) { /* against the true state of step k */
        arg[0] = now;
        arg[1] = now + NE;
        arg[2] = e->hist + 20 * (k % e->hist_depth);
        res[0] = e->log_nees + k;
        if (tr_ekf_nees(arg, res, iw, w, 0)) return TR_ERR_EVALUATION;
    }
#endif
    return 0;
}
