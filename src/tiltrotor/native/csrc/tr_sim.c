/* The closed loop of tiltrotor.sim.closed_loop.run_closed_loop in C, for the built-in components:
 * the cascade of tiltrotor.c every T_si (outer step every TR_RATIO steps), measurement noise
 * and delay, the flown plant's actuator limits, state-independent forces plus wind drag, the
 * RK4 plant (generated tr_plant_rk4, one step of h seconds) and the safety envelope. */
#include <math.h>
#include <string.h>
#include <time.h>
#include "tiltrotor.h"
#include "tr_gen_plant.h"
#include "tr_gen_actuated.h"
#include "tr_gen_sensor.h"
#include "tr_sim_ekf.h" /* generated: TR_SIM_EKF 1 when the library has the estimator */

/* tr_sim (the call's inputs, logs and stop), TR_SIM_MAX_DELAY and the TR_SIM_* stop codes are
 * declared in tr_abi.h, generated from tiltrotor.native.abi with the ctypes side. */

static int stop(tr_sim *s, int k, int code, int fault) {
    s->stop_k = k;
    s->stop_code = code;
    s->stop_fault = fault;
    return code;
}

static double now(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

/* Where the state x (20) is relative to the safety envelope of s at the reference r (20):
 * TR_SAFE inside, else the first condition it breaks (TR_UNSAFE_*, in the order the Python
 * monitor checks them; exported for the parity test against SafetyMonitor). */
int tr_sim_unsafe(const tr_sim *s, const double *x, const double *r) {
    for (int i = 0; i < 20; ++i)
        if (!isfinite(x[i])) return TR_UNSAFE_NONFINITE;
    double cp = cos(x[3]), ct = cos(x[4]);
    double c = cp * ct;
    double tilt = acos(c < -1.0 ? -1.0 : (c > 1.0 ? 1.0 : c));
    if (tilt > s->tilt_max) return TR_UNSAFE_TILT;
    double c1 = cos(x[8]);
    double cr = ct * cp * c1 * cos(x[9]) - sin(x[4]) * sin(x[9]) * c1;
    cr -= ct * sin(x[3]) * sin(x[8]);
    double rope = acos(cr < -1.0 ? -1.0 : (cr > 1.0 ? 1.0 : cr));
    if (rope > s->load_max) return TR_UNSAFE_LOAD;
    double e[3] = {x[0] - r[0], x[1] - r[5], x[2] - r[10]};
    for (int i = 0; i < 3; ++i)
        if (fabs(e[i]) > s->pos_max[i]) return TR_UNSAFE_X + i;
    return TR_SAFE;
}

/* One plant step of the sensor chain: the true state x (20) filtered into the history. */
static int chain_push(tr_sim *s, const double *x, const double **arg, double **res, long long *iw,
                      double *w) {
    double zf[40];
    s->head = (s->head + 1) % s->depth;
    arg[0] = s->fz;
    arg[1] = x;
    arg[2] = s->fcoef;
    res[0] = zf;
    res[1] = s->hist + 20 * s->head;
    if (tr_sensor_filter(arg, res, iw, w, 0)) return 1;
    memcpy(s->fz, zf, sizeof zf);
    return 0;
}

/* What the chain delivers at step i of the call (20): each entry's history back[j] rows
 * before the newest, frac[j] of the way to the row before that. */
static void chain_read(const tr_sim *s, int i, double *meas) {
    const int *back = s->back + 20 * i;
    const double *frac = s->frac + 20 * i;
    for (int j = 0; j < 20; ++j) {
        int r0 = ((s->head - back[j]) % s->depth + s->depth) % s->depth;
        int r1 = (r0 - 1 + s->depth) % s->depth;
        meas[j] = (1.0 - frac[j]) * s->hist[20 * r0 + j] + frac[j] * s->hist[20 * r1 + j];
    }
}

int tr_sim_run(tiltrotor_ctx *c, tr_sim *s) {
    tiltrotor_outer_out out;
    /* generated functions use arg and res beyond their own arguments as scratch */
    const double *arg[TR_SZ_ARG + 8];
    double *res[TR_SZ_RES + 3], d[6], meas[20], u[4], ua[4], xn[20], att[2];
    long long iw[TR_SZ_IW + 1];
    double w[TR_SZ_W + 1];
    s->stop_code = TR_SIM_FLOWN;
    s->stop_fault = 0;
    for (int k = s->k0; k < s->k0 + s->n_steps; ++k) {
        const int i = k - s->k0;
        const double *r = s->ref + 20 * i;
        if (s->chain) chain_read(s, i, meas);
        else memcpy(meas, s->x, sizeof meas);
        for (int j = 0; j < 20; ++j) meas[j] += s->noise ? s->noise[20 * i + j] : 0.0;
        if (s->delay) {
            /* the controller sees the measurement of step max(k0', k - delay): keep the last
             * delay + 1 measurements, oldest first, and hand out the oldest */
            if (s->n_held == s->delay + 1) {
                memmove(s->held, s->held + 20, sizeof(double) * 20 * (size_t)s->delay);
                s->n_held -= 1;
            }
            memcpy(s->held + 20 * s->n_held, meas, sizeof meas);
            s->n_held += 1;
            memcpy(meas, s->held, sizeof meas);
        }
        double t0 = now(), t_est = 0.0; /* the estimator's time counts as the inner loop's */
#if TR_SIM_EKF
        if (s->ekf) { /* the controller reads the estimate from the sensors' readings */
            static const double at_rest[6] = {0.0};
            const double *u_prev = k > 0 ? s->log_u + 4 * (k - 1) : ((tr_ekf *)s->ekf)->u0;
            const double *d_prev = k > 0 ? s->log_d + 6 * (k - 1) : at_rest;
            double x_hat[20];
            const double *thrust = s->lagged ? s->xa : 0; /* an actuated IMU's (tr_ekf.h) */
            if (tr_ekf_read(s->ekf, k, s->x, thrust, s->a, u_prev, d_prev, s->p, arg, res, iw,
                            w) ||
                tr_ekf_fuse(s->ekf, k, meas, u_prev, x_hat, arg, res, iw, w))
                return stop(s, k, TR_SIM_CONTROLLER_FAULT, TR_ERR_EVALUATION);
            memcpy(meas, x_hat, sizeof meas);
            t_est = now() - t0;
            t0 += t_est;
        }
#endif
        {
            double x_hat[20]; /* the delay the controller knows of, compensated */
            int pv = tiltrotor_predict(c, meas, x_hat);
            if (pv < 0) return stop(s, k, TR_SIM_CONTROLLER_FAULT, pv);
            memcpy(meas, x_hat, sizeof meas);
        }
        if (k % TR_RATIO == 0) {
            int ev = tiltrotor_outer_step(c, meas, r, &out);
            double t1 = now();
            if (ev < 0) return stop(s, k, TR_SIM_CONTROLLER_FAULT, ev);
            const int j = k / TR_RATIO;
            memcpy(s->o_err + TR_N * j, out.error, sizeof out.error);
            memcpy(s->o_xnom + TR_NXNOM * j, out.x_nom, sizeof out.x_nom);
            memcpy(s->o_tE + TR_NTE * j, out.tight_E, sizeof out.tight_E);
            memcpy(s->o_tV + TR_NTV * j, out.tight_V, sizeof out.tight_V);
            memcpy(s->o_ups + 2 * j, out.upsilon, sizeof out.upsilon);
            memcpy(s->o_dups + 2 * j, out.delta_upsilon, sizeof out.delta_upsilon);
            memcpy(s->o_cmd + 2 * j, out.attitude, sizeof out.attitude);
            memcpy(s->o_emeas + TR_N * j, out.error_measured, sizeof out.error_measured);
            memcpy(s->o_pred + TR_N * j, out.prediction, sizeof out.prediction);
            memcpy(s->o_dem + 2 * j, out.demand, sizeof out.demand);
            memcpy(s->o_dist + 2 * j, out.disturbance, sizeof out.disturbance);
            s->o_status[j] = out.qp_status;
            s->o_fallback[j] = out.fallback;
            s->o_active[j] = out.n_active;
            s->o_slack[j] = out.slack;
            s->o_recov[j] = out.recovery;
            s->o_sec[j] = t1 - t0;
            s->t_outer += t1 - t0;
            t0 = t1;
        }
        int ev = tiltrotor_inner_step(c, meas, r, u, att);
        double t1 = now();
        s->t_inner += t1 - t0 + t_est;
        s->log_ti[k] = t1 - t0 + t_est;
        if (ev < 0) return stop(s, k, TR_SIM_CONTROLLER_FAULT, ev);
        int sat = (ev & (TR_EV_THRUST_SATURATED | TR_EV_TORQUE_SATURATED)) != 0;
        for (int j = 0; j < 4; ++j) {
            ua[j] = u[j] < s->u_lo[j] ? s->u_lo[j] : (u[j] > s->u_hi[j] ? s->u_hi[j] : u[j]);
            if (ua[j] != u[j]) sat |= 2;
        }
        for (int j = 0; j < 6; ++j) d[j] = s->dext[6 * i + j];
        if (s->wind) {
            double rel[3], nrm = 0.0, vl[3];
            for (int j = 0; j < 3; ++j) {
                rel[j] = s->wind[3 * i + j] - s->x[10 + j];
                nrm += rel[j] * rel[j];
            }
            nrm = sqrt(nrm);
            for (int j = 0; j < 3; ++j) d[j] += s->k_body * nrm * rel[j];
            arg[0] = s->x;
            arg[1] = s->x + 10;
            arg[2] = s->p;
            res[0] = vl;
            if (tr_load_velocity(arg, res, iw, w, 0))
                return stop(s, k, TR_SIM_CONTROLLER_FAULT, TR_ERR_EVALUATION);
            nrm = 0.0;
            for (int j = 0; j < 3; ++j) {
                rel[j] = s->wind[3 * i + j] - vl[j];
                nrm += rel[j] * rel[j];
            }
            nrm = sqrt(nrm);
            for (int j = 0; j < 3; ++j) d[3 + j] += s->k_load * nrm * rel[j];
        }
        memcpy(xn, s->x, sizeof xn);
        if (s->actuated) {
            /* x_a = [x, f_R, f_L]: the thrusts are states with a rotor lag, else carried (the
             * commands, never read), as tiltrotor.model.simulate carries them */
            double xa[22], xs[22], eff[4];
            memcpy(xa, xn, sizeof xn);
            xa[20] = s->lagged ? s->xa[0] : ua[0];
            xa[21] = s->lagged ? s->xa[1] : ua[1];
            for (int sub = 0; sub < s->n_sub; ++sub) {
                arg[0] = xa;
                arg[1] = ua;
                arg[2] = d;
                arg[3] = s->p;
                arg[4] = s->a;
                arg[5] = &s->h;
                res[0] = xs;
                res[1] = eff;
                if (tr_plant_act_rk4(arg, res, iw, w, 0))
                    return stop(s, k, TR_SIM_CONTROLLER_FAULT, TR_ERR_EVALUATION);
                if (sub == 0 && s->log_eff) memcpy(s->log_eff + 4 * k, eff, sizeof eff);
                memcpy(xa, xs, sizeof xs);
                if (s->chain && chain_push(s, xa, arg, res, iw, w))
                    return stop(s, k, TR_SIM_CONTROLLER_FAULT, TR_ERR_EVALUATION);
            }
            memcpy(xn, xa, sizeof xn);
            if (s->lagged) {
                s->xa[0] = xa[20];
                s->xa[1] = xa[21];
                if (s->log_act) memcpy(s->log_act + 2 * (k + 1), s->xa, sizeof s->xa);
            }
        } else {
            for (int sub = 0; sub < s->n_sub; ++sub) {
                double xs[20];
                arg[0] = xn;
                arg[1] = ua;
                arg[2] = d;
                arg[3] = s->p;
                arg[4] = &s->h;
                res[0] = xs;
                if (tr_plant_rk4(arg, res, iw, w, 0))
                    return stop(s, k, TR_SIM_CONTROLLER_FAULT, TR_ERR_EVALUATION);
                memcpy(xn, xs, sizeof xs);
                if (s->chain && chain_push(s, xn, arg, res, iw, w))
                    return stop(s, k, TR_SIM_CONTROLLER_FAULT, TR_ERR_EVALUATION);
            }
        }
        double t2 = now();
        s->t_plant += t2 - t1;
        s->log_tp[k] = t2 - t1;
        int finite = 1;
        for (int j = 0; j < 20; ++j) finite &= isfinite(xn[j]) != 0;
        if (!finite) return stop(s, k, TR_SIM_NONFINITE, 0);
        memcpy(s->x, xn, sizeof xn);
        memcpy(s->log_x + 20 * (k + 1), xn, sizeof xn);
        memcpy(s->log_u + 4 * k, ua, sizeof ua);
        memcpy(s->log_d + 6 * k, d, sizeof d);
        s->log_att[2 * k] = att[0];
        s->log_att[2 * k + 1] = att[1];
        s->log_sat[k] = sat;
        if (tr_sim_unsafe(s, xn, r)) return stop(s, k, TR_SIM_UNSAFE, 0);
    }
    return TR_SIM_FLOWN;
}
