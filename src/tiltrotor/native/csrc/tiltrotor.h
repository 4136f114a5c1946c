/* tiltrotor: the cascade controller of one design (tube MPC outer loop every T_so, attitude
 * shaping and the IOFL inner loop every T_si) as a dependency-free C99 library.
 *
 * Units SI (m, rad, N, N m, s). Frames as in the paper: inertial I with z up, Euler angles
 * roll-pitch-yaw of the body B, servo angles alpha_R, alpha_L, load angles gamma_1, gamma_2 of
 * the rope in B.
 *
 * State x[20] = [q, dq], q = [x, y, z, phi, theta, psi, alpha_R, alpha_L, gamma_1, gamma_2].
 * Reference ref[20] row-major (4 x 5): rows x, y, z, psi, each [value, d/dt, ..., d^4/dt^4].
 * Input u[4] = [f_R, f_L, tau_alpha_R, tau_alpha_L].
 *
 * Call tiltrotor_outer_step every TR_RATIO inner steps, before the inner step of that instant;
 * tiltrotor_inner_step every T_si. No dynamic memory, no global state (one context per vehicle),
 * libm only.
 *
 * Return codes: >= 0 success, a bit mask of the events below; < 0 a fault, after which the
 * context is unchanged and the previous output should be held.
 */
#ifndef TILTROTOR_H
#define TILTROTOR_H

#include "tr_abi.h" /* the codes and the structs shared with Python, generated */
#include "tr_config.h"
#include "tr_qp.h"

/* rows of the largest QP: the soft problem, 2 per condensed row, sigma >= 0 and 2 rate rows */
#define TR_QP_ROWS (2 * TR_NCON + 3)

typedef struct {
    double base[2], target[2], t; /* settled value, last command, time since reset [s] */
    int n;                        /* transitions in flight */
    double t0[TR_SH_CAP], d[TR_SH_CAP][2];
    double state[2][5];           /* phi, theta references and 4 derivatives */
} tiltrotor_shaper;

typedef struct {
    /* outer loop */
    double integral[2];           /* inertial integral of the planar position error [m s] */
    double ups_prev[2];           /* Upsilon in flight (inertial) */
    int have_ups_prev;
    double dups_prev[2];          /* previous effective Delta Upsilon (heading frame) */
    double pred_prev[TR_N];       /* the last prediction of the error measured now */
    double dhat[2];               /* disturbance estimate (inertial) [N] */
    double nominal[TR_N];         /* stochastic tube: nominal state for now (planar inertial) */
    double hist[2 * TR_NHIST];    /* the inertial Upsilon before the one in flight, newest first
                                     (the response model's past commands) */
    double rate_ref[2];           /* the rate rows' reference for g_0 (dups_prev; stochastic:
                                     less K (err - z)) */
    int have_plan;
    double g_prev[TR_NV + 1];
    double xnom_prev[TR_NXINOM];  /* the last plan, (Np + 1) x TR_NXI */
    double cmd[2];                /* attitude command held for the shaper */
    tiltrotor_shaper sh;          /* attitude-reference shaper */
    /* inner loop: f_R, f_L, df_R, df_L, 4 integrals, the input held */
    double s[12];
    /* the inputs of the last TR_PRED inner steps, oldest first (delay compensation) */
    double u_hist[4 * (TR_PRED + 1)];
    tiltrotor_counters counters;
    /* work */
    struct {  /* outputs of tr_outer_pre (dense, column-major); err, x0, K and the plan are of
               * the planning state (TR_NXI: the error, and the response model's history) */
        double err[TR_NXI], x0[TR_NXI], clipped, K[2 * TR_NXI], tE[TR_NTE], tV[TR_NTV];
        double err_meas[TR_N], A[TR_N * TR_N], B[TR_N * 2], dhat[2];
        double H[TR_NV * TR_NV + 1], f[TR_NV + 1], C[TR_NCON * TR_NV + 1];
        double lower[TR_NCON + 1], upper[TR_NCON + 1], PhiX[TR_NXINOM];
        double Gam[TR_NXINOM * TR_NV + 1];
        double AfW[TR_NXI * TR_NAFW + 1];  /* generators of R_Np scaled by W (TR_NXI x TR_NAFW) */
#if TR_STOCH
        /* the stochastic tube's QP from the nominal state z (NOMINAL_OUTPUTS) */
        double x0_z[TR_NXI], f_z[TR_NV + 1], lower_z[TR_NCON + 1], upper_z[TR_NCON + 1];
        double PhiX_z[TR_NXINOM];
#endif
    } pre;
    /* the QP handed to the solver: the condensed rows plus the rate rows, or the soft problem
     * in [g; sigma] (every row relaxed, a two-sided one split, sigma >= 0, the rate rows) */
    double qH[(TR_NV + 1) * (TR_NV + 1)], qf[TR_NV + 1];
    double qC[TR_QP_ROWS * (TR_NV + 1)], qlo[TR_QP_ROWS], qup[TR_QP_ROWS];
    double g[TR_NV + 1], lam[TR_QP_ROWS];
    double qp_dwork[TR_QP_DWORK(TR_NV + 1, TR_QP_ROWS)];
    int qp_iwork[TR_QP_IWORK(TR_NV + 1)];
    int hard_ok;                  /* the previous step's hard problem was feasible */
    double term_base[TR_NF + 1];  /* the terminal rows' f_o - F PhiX_Np, before the support */
    const double *arg[TR_SZ_ARG + 13];
    double *res[TR_SZ_RES + 23];
    long long iw[TR_SZ_IW + 1];
    double w[TR_SZ_W + 1];
} tiltrotor_ctx;

/* Reset to hover at the trim: integrals zero, no plan, thrust states at the trim input. */
int tiltrotor_init(tiltrotor_ctx *ctx);
/* tiltrotor_init, then start at another trim: thrust states and the held input at u_trim, the
 * attitude command and the shaper at att_trim = [phi, theta] (a plant's own hover). */
int tiltrotor_reset(tiltrotor_ctx *ctx, const double u_trim[4], const double att_trim[2]);
/* One outer step (every T_so) at the measured state x and the reference; out may be NULL. */
int tiltrotor_outer_step(tiltrotor_ctx *ctx, const double x[20], const double ref[20],
                         tiltrotor_outer_out *out);
/* One inner step (every T_si): advances the shaper and writes the input to hold in u;
 * att_ref (may be NULL) receives the phi, theta references used. */
int tiltrotor_inner_step(tiltrotor_ctx *ctx, const double x[20], const double ref[20],
                         double u[4], double att_ref[2]);
/* The state the sensor will report TR_PRED inner steps from now: the measurement x_meas
 * (TR_PRED steps old) carried forward with the nominal model and the inputs applied since
 * (a copy when TR_PRED is 0). Call it first every inner step and give x_hat to both steps. */
int tiltrotor_predict(const tiltrotor_ctx *ctx, const double x_meas[20], double x_hat[20]);
/* The input currently held. */
void tiltrotor_held_input(const tiltrotor_ctx *ctx, double u[4]);
/* Event counters since tiltrotor_init. */
const tiltrotor_counters *tiltrotor_get_counters(const tiltrotor_ctx *ctx);
/* Size of the context in bytes (the library's whole state). */
unsigned long tiltrotor_ctx_size(void);

#endif
