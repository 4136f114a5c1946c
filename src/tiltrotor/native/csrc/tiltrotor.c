/* The cascade's glue: the QP with its rate rows, the fallbacks, the memory between steps, the
 * smooth-step shaper; the symbolic parts are the generated tr_outer_pre, tr_outer_post and
 * tr_inner (tr_gen_outer.c, tr_gen_inner.c). See tiltrotor.h. */
#include <math.h>
#include <string.h>
#include "tiltrotor.h"
#include "tr_gen_outer.h"
#include "tr_gen_inner.h"
#if TR_PRED > 0
#include "tr_gen_plant.h"
#endif

#if defined(__GNUC__)
#define TR_NOINLINE __attribute__((noinline))
#else
#define TR_NOINLINE
#endif

static int all_finite(const double *v, int n) {
    for (int i = 0; i < n; ++i)
        if (!isfinite(v[i])) return 0;
    return 1;
}

static void shaper_reset(tiltrotor_shaper *sh, const double att[2]) {
    for (int i = 0; i < 2; ++i) {
        sh->base[i] = sh->target[i] = att[i];
        for (int d = 0; d < 5; ++d) sh->state[i][d] = d == 0 ? att[i] : 0.0;
    }
    sh->t = 0.0;
    sh->n = 0;
}

unsigned long tiltrotor_ctx_size(void) { return (unsigned long)sizeof(tiltrotor_ctx); }

const tiltrotor_counters *tiltrotor_get_counters(const tiltrotor_ctx *c) { return &c->counters; }

int tiltrotor_reset(tiltrotor_ctx *c, const double u_trim[4], const double att_trim[2]) {
    memset(c, 0, sizeof *c);
    c->hard_ok = 1;
    for (int i = 0; i < 2; ++i) c->cmd[i] = att_trim[i];
    /* the inner state at rest on the trim input, s = B + A u (the inner loop's initial_state):
     * its thrust states and the input it holds (the servo angles at the trim for position
     * servos) */
    for (int i = 0; i < 12; ++i) {
        double v = TR_INNER_S0_B[i];
        for (int j = 0; j < 4; ++j) v += TR_INNER_S0_A[12 * j + i] * u_trim[j];
        c->s[i] = v;
    }
    for (int j = 0; j < TR_PRED; ++j)
        for (int i = 0; i < 4; ++i) c->u_hist[4 * j + i] = c->s[8 + i];
    shaper_reset(&c->sh, att_trim);
    return 0;
}

int tiltrotor_predict(const tiltrotor_ctx *c, const double x_meas[20], double x_hat[20]) {
#if TR_PRED > 0
    /* TR_PRED inner steps of TR_PRED_SUB RK4 steps of the nominal model, the inputs held */
    const double *arg[TR_SZ_ARG + 4];
    double *res[TR_SZ_RES + 1];
    long long iw[TR_SZ_IW + 1];
    double w[TR_SZ_W + 1], xa[20], xb[20], d[6] = {0.0}, h = TR_PRED_H;
    if (!all_finite(x_meas, 20)) return TR_ERR_NONFINITE_INPUT;
    memcpy(xa, x_meas, sizeof xa);
    for (int j = 0; j < TR_PRED; ++j)
        for (int k = 0; k < TR_PRED_SUB; ++k) {
            arg[0] = xa;
            arg[1] = c->u_hist + 4 * j;
            arg[2] = d; /* no external force: the controller does not know it */
            arg[3] = TR_PRED_P;
            arg[4] = &h;
            res[0] = xb;
            if (tr_plant_rk4(arg, res, iw, w, 0)) return TR_ERR_EVALUATION;
            memcpy(xa, xb, sizeof xa);
        }
    memcpy(x_hat, xa, sizeof xa);
#else
    (void)c;
    memcpy(x_hat, x_meas, sizeof(double) * 20);
#endif
    return 0;
}

int tiltrotor_init(tiltrotor_ctx *c) { return tiltrotor_reset(c, TR_U_TRIM, TR_ATT_TRIM); }

void tiltrotor_held_input(const tiltrotor_ctx *c, double u[4]) {
    for (int i = 0; i < 4; ++i) u[i] = c->s[8 + i];
}

#if TR_NV > 0
/* Solve the condensed QP, with the rate rows |g_0 - dups_prev| <= rate appended if rate. */
static int solve(tiltrotor_ctx *c, int rate, int *n_active) {
    const int nc = TR_NCON, nv = TR_NV, nr = nc + (rate ? 2 : 0);
    for (int j = 0; j < nv; ++j) {
        for (int i = 0; i < nc; ++i) c->qC[i + nr * j] = c->pre.C[i + nc * j];
        if (rate)
            for (int i = 0; i < 2; ++i) c->qC[nc + i + nr * j] = (i == j) ? 1.0 : 0.0;
    }
    for (int i = 0; i < nc; ++i) {
        c->qlo[i] = c->pre.lower[i];
        c->qup[i] = c->pre.upper[i];
    }
    if (rate)
        for (int i = 0; i < 2; ++i) {
            c->qlo[nc + i] = c->rate_ref[i] - TR_RATE_LIMIT;
            c->qup[nc + i] = c->rate_ref[i] + TR_RATE_LIMIT;
        }
    int st = tr_qp_solve(nv, nr, c->pre.H, c->pre.f, c->qC, c->qlo, c->qup, c->g, c->lam,
                         n_active, c->qp_dwork, c->qp_iwork);
    if (st == TR_QP_OPTIMAL && !all_finite(c->g, nv)) st = TR_QP_NONFINITE;
    return st;
}

#if TR_SOFT
/* The soft problem in [g; sigma] (tiltrotor.control.mpc.TubeMPC.soft_problem): every
 * condensed row relaxed by sigma times its scale TR_SOFT_S (a two-sided row split into two
 * one-sided ones), sigma >= 0, cost + TR_SOFT_RHO sigma + TR_SOFT_Q sigma^2, the rate rows hard;
 * *slack receives sigma. */
static int solve_soft(tiltrotor_ctx *c, int rate, int *n_active, double *slack) {
    const int nc = TR_NCON, nv = TR_NV, n = TR_NV + 1;
    int nr = 0, row[2 * TR_NCON + 1], side[2 * TR_NCON + 1];
    for (int i = 0; i < nc; ++i) {
        row[nr] = i, side[nr++] = 1;
        if (c->pre.lower[i] > -TR_QP_INF) row[nr] = i, side[nr++] = -1;
    }
    const int nt = nr + 1 + (rate ? 2 : 0);
    for (int k = 0; k < nt * n; ++k) c->qC[k] = 0.0;
    for (int r = 0; r < nr; ++r) {
        const int i = row[r];
        for (int j = 0; j < nv; ++j) c->qC[r + nt * j] = c->pre.C[i + nc * j];
        c->qC[r + nt * nv] = -side[r] * TR_SOFT_S[i];
        c->qlo[r] = side[r] > 0 ? -2 * TR_QP_INF : c->pre.lower[i];
        c->qup[r] = side[r] > 0 ? c->pre.upper[i] : 2 * TR_QP_INF;
    }
    c->qC[nr + nt * nv] = 1.0; /* sigma >= 0 */
    c->qlo[nr] = 0.0;
    c->qup[nr] = 2 * TR_QP_INF;
    if (rate)
        for (int i = 0; i < 2; ++i) {
            c->qC[nr + 1 + i + nt * i] = 1.0;
            c->qlo[nr + 1 + i] = c->rate_ref[i] - TR_RATE_LIMIT;
            c->qup[nr + 1 + i] = c->rate_ref[i] + TR_RATE_LIMIT;
        }
    for (int k = 0; k < n * n; ++k) c->qH[k] = 0.0;
    for (int j = 0; j < nv; ++j) {
        for (int i = 0; i < nv; ++i) c->qH[i + n * j] = c->pre.H[i + nv * j];
        c->qf[j] = c->pre.f[j];
    }
    c->qH[nv + n * nv] = 2.0 * TR_SOFT_Q * TR_SOFT_RHO;
    c->qf[nv] = TR_SOFT_RHO;
    int st = tr_qp_solve(n, nt, c->qH, c->qf, c->qC, c->qlo, c->qup, c->g, c->lam, n_active,
                         c->qp_dwork, c->qp_iwork);
    if (st == TR_QP_OPTIMAL && !all_finite(c->g, n)) st = TR_QP_NONFINITE;
    *slack = st == TR_QP_OPTIMAL ? fmax(c->g[nv], 0.0) : 0.0;
    return st;
}
#endif
#endif

#if TR_NF > 0
/* The terminal rows (31) of the condensed QP before the support of R_Np: row k of C is
 * F_k Gam_Np, its upper bound f_o,k - F_k PhiX_Np (c->term_base, and pre.upper until a support
 * is subtracted), from tr_outer_pre's Gam and PhiX (tr_outer_pre leaves the rows out:
 * unrolled, they were most of its code; the other rows of C come in c->qC,
 * (TR_NCON - TR_NF) x TR_NV column-major). A block of TR_FB facets at a time (TR_OMEGA_F is
 * padded for the last): a block's sums stay in registers over every column. Each F_k v sums
 * over the state index in ascending order, as CasADi's product does, so every value is the
 * generated one to the bit (a zero of F adds an exact zero; CasADi skips it). Out of line:
 * inlined into the outer step, gcc (-fPIC) spilled the sums and it ran 4 x slower. */
TR_NOINLINE static void terminal_rows(tiltrotor_ctx *c) {
    enum { HEAD = TR_NCON - TR_NF, LAST = TR_NP * TR_NXI, NT = TR_NV + 1 };
    double v[TR_NXI * NT]; /* the columns of Gam_Np, then PhiX_Np */
    for (int i = 0; i < TR_NXI; ++i) {
        for (int j = 0; j < TR_NV; ++j) v[i + TR_NXI * j] = c->pre.Gam[LAST + i + TR_NXINOM * j];
        v[i + TR_NXI * TR_NV] = c->pre.PhiX[LAST + i];
    }
    for (int j = 0; j < TR_NV; ++j)
        for (int i = 0; i < HEAD; ++i) c->pre.C[i + TR_NCON * j] = c->qC[i + HEAD * j];
    for (int k0 = 0; k0 < TR_NF; k0 += TR_FB) {
        const int nr = TR_NF - k0 < TR_FB ? TR_NF - k0 : TR_FB;
        for (int j = 0; j < NT; ++j) {
            double g[TR_FB];
            for (int r = 0; r < TR_FB; ++r) g[r] = 0.0;
            for (int i = 0; i < TR_NXI; ++i) {
                const double a = v[i + TR_NXI * j], *col = TR_OMEGA_F + TR_NF * i + k0;
                for (int r = 0; r < TR_FB; ++r) g[r] += col[r] * a;
            }
            if (j < TR_NV)
                for (int r = 0; r < nr; ++r) c->pre.C[HEAD + k0 + r + TR_NCON * j] = g[r];
            else
                for (int r = 0; r < nr; ++r) c->term_base[k0 + r] = TR_OMEGA_FO[k0 + r] - g[r];
        }
    }
    memcpy(c->pre.upper + HEAD, c->term_base, sizeof(double) * TR_NF);
}

/* The terminal rows' upper bounds with the support of R_Np, h_k = sum_j |F_k AfW_j|, summed in
 * ascending j over the structural nonzeros of AfW only (TR_AFW_START, TR_AFW_ROW: a product
 * with an exact zero changes no sum), each F_k AfW_j over the state index in ascending order:
 * pre.upper = term_base - h (and the stochastic tube's upper_z - h). */
TR_NOINLINE static void terminal_support(tiltrotor_ctx *c) {
    enum { HEAD = TR_NCON - TR_NF };
    for (int k0 = 0; k0 < TR_NF; k0 += TR_FB) {
        const int nr = TR_NF - k0 < TR_FB ? TR_NF - k0 : TR_FB;
        double h[TR_FB];
        for (int r = 0; r < TR_FB; ++r) h[r] = 0.0;
        for (int j = 0; j < TR_NAFW; ++j) {
            double g[TR_FB];
            for (int r = 0; r < TR_FB; ++r) g[r] = 0.0;
            for (int e = TR_AFW_START[j]; e < TR_AFW_START[j + 1]; ++e) {
                const int i = TR_AFW_ROW[e];
                const double a = c->pre.AfW[i + TR_NXI * j], *col = TR_OMEGA_F + TR_NF * i + k0;
                for (int r = 0; r < TR_FB; ++r) g[r] += col[r] * a;
            }
            for (int r = 0; r < TR_FB; ++r) h[r] += fabs(g[r]);
        }
        for (int r = 0; r < nr; ++r) {
            c->pre.upper[HEAD + k0 + r] = c->term_base[k0 + r] - h[r];
#if TR_STOCH
            c->pre.upper_z[HEAD + k0 + r] -= h[r];
#endif
        }
    }
}

/* 1: the first QP is decided with a bound of the terminal support where that can decide it
 * (terminal_bound, bound_decides); 0: always with the support itself (the same results: the
 * tests compare the two) */
#ifndef TR_SUPPORT_BOUND
#define TR_SUPPORT_BOUND 1
#endif

#if !TR_STOCH && TR_NV > 0 && TR_SUPPORT_BOUND
/* Relative margin of terminal_bound over the rounding of either sum (some 60 ulp). */
#define TR_BOUND_MARGIN 1e-9

/* The terminal rows' upper bounds with a bound of the support instead of it: hbar_k =
 * sum_i |F_ki| sum_j |AfW_ij| (1 + TR_BOUND_MARGIN) >= h_k (the triangle inequality; the
 * margin covers the rounding of both sums), pre.upper = term_base - hbar: at most the true
 * bounds, from a tenth of the products. */
TR_NOINLINE static void terminal_bound(tiltrotor_ctx *c) {
    enum { HEAD = TR_NCON - TR_NF };
    double a[TR_NXI] = {0.0};
    for (int j = 0; j < TR_NAFW; ++j)
        for (int e = TR_AFW_START[j]; e < TR_AFW_START[j + 1]; ++e)
            a[TR_AFW_ROW[e]] += fabs(c->pre.AfW[TR_AFW_ROW[e] + TR_NXI * j]);
    for (int k0 = 0; k0 < TR_NF; k0 += TR_FB) {
        const int nr = TR_NF - k0 < TR_FB ? TR_NF - k0 : TR_FB;
        double g[TR_FB];
        for (int r = 0; r < TR_FB; ++r) g[r] = 0.0;
        for (int i = 0; i < TR_NXI; ++i) {
            const double *col = TR_OMEGA_F + TR_NF * i + k0;
            for (int r = 0; r < TR_FB; ++r) g[r] += fabs(col[r]) * a[i];
        }
        for (int r = 0; r < nr; ++r)
            c->pre.upper[HEAD + k0 + r] = c->term_base[k0 + r] - g[r] * (1.0 + TR_BOUND_MARGIN);
    }
}

/* Whether the solution c->g (status, n_active) of the QP with terminal_bound's bounds is the
 * solution of the QP with the true ones, to the bit: an optimum with no active row whose
 * terminal rows hold with the bounded support (C_k g <= term_base_k - hbar_k, each C_k g summed
 * as tr_qp_solve sums it) holds them with the true support (hbar_k >= h_k) with room, and the
 * unconstrained optimum, the multipliers and the stationarity check do not depend on bounds. */
static int bound_decides(const tiltrotor_ctx *c, int status, int n_active) {
    enum { HEAD = TR_NCON - TR_NF };
    if (status != TR_QP_OPTIMAL || n_active != 0) return 0;
    for (int k = HEAD; k < TR_NCON; ++k) {
        double v = 0.0;
        for (int j = 0; j < TR_NV; ++j) v += c->pre.C[k + TR_NCON * j] * c->g[j];
        if (!(v <= c->pre.upper[k])) return 0;
    }
    return 1;
}
#endif
#endif

int tiltrotor_outer_step(tiltrotor_ctx *c, const double x[20], const double ref[20],
                         tiltrotor_outer_out *out) {
    double planar[6], mem[TR_MEM], u[4], x_now[TR_NXI], g0[2] = {0.0, 0.0};
    double att[2], ups[2], dups[2], integral[2], sat, rate_clip = 0.0;
    double prediction[TR_N], demand[2], nominal[TR_N];
    double x_nom[TR_NXINOM];
    int status = TR_QP_OPTIMAL, fallback = 0, n_active = 0, events = 0, rate_dropped = 0;
    int lost = 0, recovery = 0;
    double slack = 0.0;
    if (!all_finite(x, 20)) return TR_ERR_NONFINITE_INPUT;
    for (int k = 0; k < 3; ++k) {
        planar[k] = ref[k];
        planar[3 + k] = ref[5 + k];
    }
    if (!all_finite(planar, 6)) return TR_ERR_NONFINITE_INPUT;
    tiltrotor_held_input(c, u);
    mem[0] = c->integral[0];
    mem[1] = c->integral[1];
    mem[2] = c->ups_prev[0];
    mem[3] = c->ups_prev[1];
    mem[4] = c->have_ups_prev ? 1.0 : 0.0;
    mem[5] = c->dups_prev[0];
    mem[6] = c->dups_prev[1];
    memcpy(mem + 7, c->pred_prev, sizeof c->pred_prev);
    mem[7 + TR_N] = c->dhat[0];
    mem[8 + TR_N] = c->dhat[1];
    memcpy(mem + 9 + TR_N, c->nominal, sizeof c->nominal);
    memcpy(mem + 9 + 2 * TR_N, c->hist, sizeof c->hist);
    c->arg[0] = x;
    c->arg[1] = planar;
    c->arg[2] = mem;
    {
        /* in the order of tiltrotor.control.outer_step.PRE_OUTPUTS (a planner without a QP
         * has the first 10) */
        double *outs[18] = {c->pre.err,   c->pre.x0,    &c->pre.clipped, c->pre.K,
                            c->pre.tE,    c->pre.tV,    c->pre.err_meas, c->pre.A,
                            c->pre.B,     c->pre.dhat,  c->pre.H,        c->pre.f,
                            c->pre.C,     c->pre.lower, c->pre.upper,    c->pre.PhiX,
                            c->pre.Gam,   c->pre.AfW};
        for (int i = 0; i < (TR_NV > 0 ? 18 : 10); ++i) c->res[i] = outs[i];
#if TR_STOCH
        c->res[18] = c->pre.x0_z;
        c->res[19] = c->pre.f_z;
        c->res[20] = c->pre.lower_z;
        c->res[21] = c->pre.upper_z;
        c->res[22] = c->pre.PhiX_z;
#endif
    }
#if TR_NF > 0
    c->res[12] = c->qC; /* the rows before the terminal ones, spread into pre.C below */
#endif
    if (tr_outer_pre(c->arg, c->res, c->iw, c->w, 0)) return TR_ERR_EVALUATION;
#if TR_NF > 0
    terminal_rows(c);
#if TR_STOCH || TR_NV == 0 || !TR_SUPPORT_BOUND
    terminal_support(c);
#endif
#endif
    memset(x_now, 0, sizeof x_now);
    memset(x_nom, 0, sizeof x_nom);
    for (int i = 0; i < 2; ++i) c->rate_ref[i] = c->dups_prev[i];
#if TR_NV > 0
    {
        int ok = 0;
#if TR_STOCH
        /* recovery initialisation (OuterController._solve_stochastic): the QP from the
         * measured error with its rate rows; when infeasible, the one from the nominal state z
         * with the usual rate drop and soft problem below */
        status = solve(c, TR_RATE_LIMIT > 0, &n_active);
        ok = status == TR_QP_OPTIMAL;
        if (ok) {
            c->hard_ok = 1;
        } else {
            recovery = 1;
            memcpy(c->pre.x0, c->pre.x0_z, sizeof c->pre.x0_z);
            memcpy(c->pre.f, c->pre.f_z, sizeof c->pre.f_z);
            memcpy(c->pre.lower, c->pre.lower_z, sizeof c->pre.lower_z);
            memcpy(c->pre.upper, c->pre.upper_z, sizeof c->pre.upper_z);
            memcpy(c->pre.PhiX, c->pre.PhiX_z, sizeof c->pre.PhiX_z);
            /* the applied K (err - z) + g_0 is what the rate limit bounds */
            for (int i = 0; i < 2; ++i)
                for (int j = 0; j < TR_NXI; ++j)
                    c->rate_ref[i] -= c->pre.K[i + 2 * j] * (c->pre.err[j] - c->pre.x0[j]);
        }
        if (!ok && TR_RATE_LIMIT > 0) {
#else
#if TR_NF > 0 && TR_SUPPORT_BOUND
        /* the first QP with a bound of the terminal support (terminal_bound): where that
         * decides the QP (bound_decides, every step of the paper flight), the support itself
         * is never needed; otherwise it is computed and the QP solved again */
        terminal_bound(c);
        status = solve(c, TR_RATE_LIMIT > 0, &n_active);
        ok = bound_decides(c, status, n_active);
        if (!ok) terminal_support(c);
#endif
        if (!ok && TR_RATE_LIMIT > 0) {
#endif
            status = solve(c, 1, &n_active);
            ok = status == TR_QP_OPTIMAL;
            rate_dropped = !ok;
        }
        if (!ok) {
            status = solve(c, 0, &n_active);
            ok = status == TR_QP_OPTIMAL;
            lost = !ok && c->hard_ok; /* recursive feasibility broken */
            c->hard_ok = ok;
        } else {
            c->hard_ok = 1;
        }
#if TR_SOFT
        if (!ok) {
            status = solve_soft(c, TR_RATE_LIMIT > 0, &n_active, &slack);
            ok = status == TR_QP_OPTIMAL;
        }
#endif
        if (ok) {
            for (int i = 0; i < TR_NXI; ++i) x_now[i] = c->pre.x0[i];
            /* x_nom[i][r] = PhiX[i n + r] + Gam[i n + r, :] g */
            for (int row = 0; row < TR_NXINOM; ++row) {
                double s = c->pre.PhiX[row];
                for (int j = 0; j < TR_NV; ++j) s += c->pre.Gam[row + TR_NXINOM * j] * c->g[j];
                x_nom[row] = s;
            }
            g0[0] = c->g[0];
            g0[1] = c->g[1];
        } else if (c->have_plan) {
            /* the previous plan shifted; the mismatch refers to the state it predicted now */
            fallback = 1;
            const int off = TR_NV > 2 ? 2 : 0; /* g_1 of the old plan (g_0 if Nc = 1) */
            g0[0] = c->g_prev[off];
            g0[1] = c->g_prev[off + 1];
            for (int i = 0; i < TR_NXI; ++i) x_now[i] = c->xnom_prev[TR_NXI + i];
            for (int row = 0; row < TR_NXINOM - TR_NXI; ++row)
                x_nom[row] = c->xnom_prev[TR_NXI + row];
            for (int i = 0; i < TR_NXI; ++i)
                x_nom[TR_NXINOM - TR_NXI + i] = c->xnom_prev[TR_NXINOM - TR_NXI + i];
        } else {
            fallback = 2;
        }
    }
#endif
    c->arg[0] = x;
    c->arg[1] = planar;
    c->arg[2] = u;
    c->arg[3] = c->pre.err;
    c->arg[4] = x_now;
    c->arg[5] = g0;
    c->arg[6] = c->pre.K;
    c->arg[7] = c->dups_prev;
    rate_clip = (TR_RATE_LIMIT > 0 && (fallback || rate_dropped)) ? 1.0 : 0.0;
    c->arg[8] = &rate_clip;
    c->arg[9] = c->integral;
    c->arg[10] = c->pre.A;
    c->arg[11] = c->pre.B;
    c->arg[12] = c->pre.dhat;
    c->res[0] = att;
    c->res[1] = ups;
    c->res[2] = dups;
    c->res[3] = integral;
    c->res[4] = &sat;
    c->res[5] = prediction;
    c->res[6] = demand;
    c->res[7] = nominal;
    if (tr_outer_post(c->arg, c->res, c->iw, c->w, 0)) return TR_ERR_EVALUATION;
    if (!all_finite(att, 2) || !all_finite(ups, 2) || !all_finite(dups, 2) ||
        !all_finite(integral, 2) || !all_finite(c->pre.dhat, 2))
        return TR_ERR_NONFINITE_OUTPUT;
    /* commit the step */
#if TR_NV > 0
    if (!fallback && status == TR_QP_OPTIMAL) {
        for (int j = 0; j < TR_NV; ++j) c->g_prev[j] = c->g[j];
        memcpy(c->xnom_prev, x_nom, sizeof x_nom);
        c->have_plan = 1;
    } else {
        c->have_plan = 0; /* a second failure in a row falls back to K e alone */
    }
#endif
    /* the Upsilon in flight becomes the newest of the history (0, the hover trim's, before) */
    memmove(c->hist + 2, c->hist, sizeof c->hist - 2 * sizeof c->hist[0]);
    for (int i = 0; i < 2; ++i) c->hist[i] = c->have_ups_prev ? c->ups_prev[i] : 0.0;
    for (int i = 0; i < 2; ++i) {
        c->dups_prev[i] = dups[i];
        c->ups_prev[i] = ups[i];
        c->integral[i] = integral[i];
        c->cmd[i] = att[i];
        c->dhat[i] = c->pre.dhat[i];
    }
    memcpy(c->pred_prev, prediction, sizeof c->pred_prev);
    memcpy(c->nominal, nominal, sizeof c->nominal);
    c->have_ups_prev = 1;
    if (fallback == 1) events |= TR_EV_FALLBACK_SHIFTED;
    if (fallback == 2) events |= TR_EV_FALLBACK_FEEDBACK;
    if (rate_dropped) events |= TR_EV_RATE_DROPPED;
    if (sat != 0.0) events |= TR_EV_ATTITUDE_SATURATED;
    if (c->pre.clipped != 0.0) events |= TR_EV_ZETA_CLIPPED;
    if (slack > 0.0) events |= TR_EV_SOFT;
    if (lost) events |= TR_EV_FEASIBILITY_LOST;
    c->counters.outer_steps++;
    c->counters.soft_steps += slack > 0.0;
    c->counters.feasibility_lost += lost;
    c->counters.fallbacks += fallback != 0;
    c->counters.rate_dropped += rate_dropped;
    c->counters.attitude_saturated += sat != 0.0;
    c->counters.zeta_clipped += c->pre.clipped != 0.0;
    if (out) {
        for (int i = 0; i < 2; ++i) {
            out->attitude[i] = att[i];
            out->upsilon[i] = ups[i];
            out->delta_upsilon[i] = dups[i];
        }
        memcpy(out->error, c->pre.err, sizeof out->error);
        memcpy(out->error_measured, c->pre.err_meas, sizeof out->error_measured);
        memcpy(out->prediction, prediction, sizeof out->prediction);
        memcpy(out->demand, demand, sizeof out->demand);
        memcpy(out->disturbance, c->pre.dhat, sizeof out->disturbance);
        /* the error states of each planned step (the first TR_N of each TR_NXI) */
        for (int k = 0; k <= TR_NP; ++k)
            memcpy(out->x_nom + TR_N * k, x_nom + TR_NXI * k, TR_N * sizeof x_nom[0]);
        memcpy(out->tight_E, c->pre.tE, sizeof out->tight_E);
        memcpy(out->tight_V, c->pre.tV, sizeof out->tight_V);
        out->qp_status = status;
        out->fallback = fallback;
        out->n_active = fallback ? 0 : n_active;
        out->slack = slack;
        out->recovery = recovery;
    }
    return events;
}

/* Advance the shaper one T_si towards the command u (SmoothStepShaper / ReferenceFilter). */
static int shaper_step(tiltrotor_shaper *sh, const double u[2]) {
#if TR_SH_KIND == 1
    if (u[0] != sh->target[0] || u[1] != sh->target[1]) {
        if (sh->n + TR_SH_BOX > TR_SH_CAP) return TR_ERR_SHAPER_FULL;
        for (int b = 0; b < TR_SH_BOX; ++b) {
            sh->t0[sh->n] = sh->t + b * TR_TS_INNER;
            for (int i = 0; i < 2; ++i) sh->d[sh->n][i] = (u[i] - sh->target[i]) / TR_SH_BOX;
            sh->n++;
        }
        sh->target[0] = u[0];
        sh->target[1] = u[1];
    }
    sh->t += TR_TS_INNER;
    int keep = 0;
    for (int k = 0; k < sh->n; ++k) {
        if (sh->t >= sh->t0[k] + TR_SH_DURATION) { /* finished: into the base, oldest first */
            for (int i = 0; i < 2; ++i) sh->base[i] = sh->base[i] + sh->d[k][i];
        } else {
            sh->t0[keep] = sh->t0[k];
            sh->d[keep][0] = sh->d[k][0];
            sh->d[keep][1] = sh->d[k][1];
            ++keep;
        }
    }
    sh->n = keep;
    double st[2][5] = {{0.0}};
    for (int k = 0; k < sh->n; ++k) {
        double tau = (sh->t - sh->t0[k]) / TR_SH_DURATION;
        if (!(tau > 0.0)) continue; /* the later steps of a box have not started */
        double pw[10], S[5], scale = 1.0;
        pw[0] = 1.0; /* pow(tau, 0) and pow(tau, 1) exactly, without the library calls */
        pw[1] = tau;
        for (int e = 2; e < 10; ++e) pw[e] = pow(tau, (double)e);
        for (int d = 0; d < 5; ++d) {
            double s = 0.0;
            for (int e = 0; e < 10; ++e) s += pw[e] * TR_SH_POLY[e + 10 * d];
            S[d] = s / scale;
            scale *= TR_SH_DURATION;
        }
        for (int i = 0; i < 2; ++i)
            for (int d = 0; d < 5; ++d) st[i][d] += sh->d[k][i] * S[d];
    }
    for (int i = 0; i < 2; ++i) {
        st[i][0] += sh->base[i];
        for (int d = 0; d < 5; ++d) sh->state[i][d] = st[i][d];
    }
#else
    double st[2][5];
    for (int i = 0; i < 2; ++i)
        for (int d = 0; d < 5; ++d) {
            double s = 0.0;
            for (int e = 0; e < 5; ++e) s += sh->state[i][e] * TR_SH_AD[e + 5 * d];
            st[i][d] = s + u[i] * TR_SH_BD[d];
        }
    for (int i = 0; i < 2; ++i)
        for (int d = 0; d < 5; ++d) sh->state[i][d] = st[i][d];
#endif
    return 0;
}

int tiltrotor_inner_step(tiltrotor_ctx *c, const double x[20], const double ref[20],
                         double u[4], double att_ref[2]) {
    double r[20], s_next[12], flags[4], u_new[4];
    if (!all_finite(x, 20) || !all_finite(ref + 10, 10)) return TR_ERR_NONFINITE_INPUT;
    /* references at t_k: z, the shaped phi and theta, psi; the shaper then advances */
    for (int d = 0; d < 5; ++d) {
        r[d] = ref[10 + d];
        r[5 + d] = c->sh.state[0][d];
        r[10 + d] = c->sh.state[1][d];
        r[15 + d] = ref[15 + d];
    }
    /* the shaper advances on a copy, committed with the rest: a fault changes nothing */
    tiltrotor_shaper next = c->sh;
    int sh = shaper_step(&next, c->cmd);
    if (sh) return sh;
    c->arg[0] = x;
    c->arg[1] = r;
    c->arg[2] = c->s;
    c->arg[3] = TR_INNER_K;
    c->arg[4] = TR_INNER_C;
    c->res[0] = u_new;
    c->res[1] = s_next;
    c->res[2] = flags;
    if (tr_inner(c->arg, c->res, c->iw, c->w, 0)) return TR_ERR_EVALUATION;
    if (!all_finite(u_new, 4) || !all_finite(s_next, 12)) return TR_ERR_NONFINITE_OUTPUT;
    memcpy(c->s, s_next, sizeof s_next);
    c->sh = next;
#if TR_PRED > 0
    /* the input just computed joins the history, the oldest leaves */
    memmove(c->u_hist, c->u_hist + 4, sizeof(double) * 4 * (size_t)(TR_PRED - 1));
    for (int i = 0; i < 4; ++i) c->u_hist[4 * (TR_PRED - 1) + i] = u_new[i];
#endif
    if (att_ref) {
        att_ref[0] = r[5];
        att_ref[1] = r[10];
    }
    for (int i = 0; i < 4; ++i) u[i] = u_new[i];
    int events = 0;
    if (flags[0] != 0.0) events |= TR_EV_SINGULAR_DELTA;
    if (flags[1] != 0.0) events |= TR_EV_NONFINITE_LAW;
    if (flags[2] != 0.0) events |= TR_EV_THRUST_SATURATED;
    if (flags[3] != 0.0) events |= TR_EV_TORQUE_SATURATED;
    c->counters.inner_steps++;
    c->counters.singular_delta += flags[0] != 0.0;
    c->counters.nonfinite += flags[1] != 0.0;
    c->counters.thrust_saturated += flags[2] != 0.0;
    c->counters.torque_saturated += flags[3] != 0.0;
    return events;
}
