/* Goldfarb-Idnani dual active-set QP; see tr_qp.h. Notation follows Goldfarb & Idnani,
 * "A numerically stable dual method for solving strictly convex quadratic programs",
 * Math. Programming 27 (1983): J = L^-T Q with the first q columns spanning the active
 * normals N (J^T N = [R; 0]), primal step direction z = J2 J2' n+, dual direction r = R^-1 J1' n+. */
#include <math.h>
#include "tr_qp.h"

#define IDX(i, j, ld) ((i) + (ld) * (j))

typedef struct {
    double *L, *J, *R;   /* Cholesky factor of H (lower); L^-T Q; upper triangular R */
    double *u;           /* multipliers of the active constraints (>= 0) */
    double *d, *z, *r, *np;
    double *inv_norm;    /* 1 / |C_i| of every row once needed, -|C_i|^2 before; 0: zero row */
    double *v;           /* C x of every row */
    double *aside;       /* 1: a row set aside as implied by the active rows (until x moves) */
    int *active;         /* 2 * row + side (side 0: lower bound, 1: upper) */
} tr_qp_work;

/* Whether a row misses its bound by raw (> 0: violated) beyond the tolerance, in its own
 * units: TR_QP_FEAS_TOL (1 + |bound|). */
static int beyond(double raw, double bound) { return raw > TR_QP_FEAS_TOL * (1.0 + fabs(bound)); }

/* 1 / |C_i| of a nonzero row i, computed at its first use in a solve. */
static double row_scale(tr_qp_work *w, int i) {
    if (w->inv_norm[i] < 0.0) w->inv_norm[i] = 1.0 / sqrt(-w->inv_norm[i]);
    return w->inv_norm[i];
}

/* Columns a, b of J (n x n) rotated by (c, s): a' = c a + s b, b' = -s a + c b. */
static void rotate_columns(double *J, int n, int a, int b, double c, double s) {
    for (int i = 0; i < n; ++i) {
        double ja = J[IDX(i, a, n)], jb = J[IDX(i, b, n)];
        J[IDX(i, a, n)] = c * ja + s * jb;
        J[IDX(i, b, n)] = -s * ja + c * jb;
    }
}

/* Add the normal whose d = J' n+ is given: rotate d[q+1..n-1] into d[q], R gains column q. */
static void add_constraint(tr_qp_work *w, int n, int q) {
    for (int k = n - 1; k > q; --k) {
        double a = w->d[k - 1], b = w->d[k];
        if (b == 0.0) continue;
        double h = hypot(a, b), c = a / h, s = b / h;
        w->d[k - 1] = h;
        w->d[k] = 0.0;
        rotate_columns(w->J, n, k - 1, k, c, s);
    }
    for (int i = 0; i <= q; ++i) w->R[IDX(i, q, n)] = w->d[i];
    for (int i = q + 1; i < n; ++i) w->R[IDX(i, q, n)] = 0.0;
}

/* Remove active constraint l of q: shift the columns of R, restore its triangle by rotations
 * of rows l..q-1 (the same rotations act on the columns of J). */
static void drop_constraint(tr_qp_work *w, int n, int q, int l) {
    for (int j = l; j < q - 1; ++j) {
        for (int i = 0; i < n; ++i) w->R[IDX(i, j, n)] = w->R[IDX(i, j + 1, n)];
        w->u[j] = w->u[j + 1];
        w->active[j] = w->active[j + 1];
    }
    for (int k = l; k < q - 1; ++k) {
        double a = w->R[IDX(k, k, n)], b = w->R[IDX(k + 1, k, n)];
        if (b == 0.0) continue;
        double h = hypot(a, b), c = a / h, s = b / h;
        for (int j = k; j < q - 1; ++j) {
            double ra = w->R[IDX(k, j, n)], rb = w->R[IDX(k + 1, j, n)];
            w->R[IDX(k, j, n)] = c * ra + s * rb;
            w->R[IDX(k + 1, j, n)] = -s * ra + c * rb;
        }
        rotate_columns(w->J, n, k, k + 1, c, s);
    }
    for (int i = 0; i < n; ++i) w->R[IDX(i, q - 1, n)] = 0.0;
}

/* Step 1: the most violated row (its violation over its norm), not active and not set aside;
 * -1 when every row holds (to TR_QP_FEAS_TOL). *side: 0 its lower bound, 1 its upper. */
static int most_violated(tr_qp_work *w, int n, int nc, int q, const double *C, const double *lo,
                         const double *up, const double *x, int *side) {
    int p = -1, i, j, k;
    double worst = 0.0;
    /* C x, column by column (contiguous in column-major C) */
    for (i = 0; i < nc; ++i) w->v[i] = 0.0;
    for (j = 0; j < n; ++j) {
        const double xj = x[j], *col = C + (long)nc * j;
        for (i = 0; i < nc; ++i) w->v[i] += col[i] * xj;
    }
    /* most iterates violate nothing: one branch-free pass over the tests below says so */
    int any = 0;
    for (i = 0; i < nc; ++i) {
        const double v = w->v[i];
        any |= (lo[i] > -TR_QP_INF) & beyond(lo[i] - v, lo[i]);
        any |= (up[i] < TR_QP_INF) & beyond(v - up[i], up[i]);
    }
    if (!any) return -1;
    for (i = 0; i < nc; ++i) {
        int is_active = 0;
        for (k = 0; k < q; ++k)
            if (w->active[k] / 2 == i) is_active = 1;
        if (is_active || w->aside[i] != 0.0) continue;
        /* a row is violated beyond TR_QP_FEAS_TOL (1 + |bound|) in its own units; the most
         * violated one, measured as a distance (over the row norm), enters first */
        if (w->inv_norm[i] == 0.0) continue; /* a zero row: checked before the iterations */
        double v = w->v[i];
        if (lo[i] > -TR_QP_INF) {
            double raw = lo[i] - v;
            if (beyond(raw, lo[i])) {
                const double s = row_scale(w, i);
                if (raw * s > worst) {
                    worst = raw * s; p = i; *side = 0;
                }
            }
        }
        if (up[i] < TR_QP_INF) {
            double raw = v - up[i];
            if (beyond(raw, up[i])) {
                const double s = row_scale(w, i);
                if (raw * s > worst) {
                    worst = raw * s; p = i; *side = 1;
                }
            }
        }
    }
    return p;
}

/* How far the violated half-space n+' x >= b+, dependent on the q active ones n_k' x >= b_k
 * (n+ = N r + rho, rho the residual), is from being implied by them: the gap G = b+ - sum r_k
 * b_k less what the rows' tolerances T = tol(b+) + sum |r_k| tol(b_k) and the residual over
 * the iterate's norm account for. On the face n_k' x = b_k, n+' x = b+ - G + rho' x: <= 0, the
 * row holds there to within the tolerances; > 0 with r <= 0, y = (1, -r) proves the rows
 * infeasible. */
static double excess(const tr_qp_work *w, int n, int nc, int q, const double *C,
                     const double *lo, const double *up, double b, const double *x) {
    double G = b, T = TR_QP_FEAS_TOL * (1.0 + fabs(b)), rho2 = 0.0, x2 = 0.0;
    for (int k = 0; k < q; ++k) {
        const int row = w->active[k] / 2, upper = w->active[k] % 2;
        const double bk = upper ? -up[row] : lo[row];
        G -= w->r[k] * bk;
        T += fabs(w->r[k]) * TR_QP_FEAS_TOL * (1.0 + fabs(bk));
    }
    for (int j = 0; j < n; ++j) {
        double rho = w->np[j];
        for (int k = 0; k < q; ++k) {
            const int row = w->active[k] / 2;
            const double nk = (w->active[k] % 2 ? -1.0 : 1.0) * C[IDX(row, j, nc)];
            rho -= w->r[k] * nk;
        }
        rho2 += rho * rho;
        x2 += x[j] * x[j];
    }
    return G - T - sqrt(rho2 * x2);
}

/* Whether H x + f + C' lam = 0 to TR_QP_KKT_TOL of the largest of its terms (inf-norms): the
 * multipliers an active set of nearly dependent rows leaves can be wrong by far more than
 * rounding, and then so is x. w->d holds the residual. */
static int stationary(tr_qp_work *w, int n, int nc, int q, const double *H, const double *f,
                      const double *C, const double *x, const double *lam) {
    double scale = 0.0, worst = 0.0;
    /* the rows with a multiplier (active ones, lam != 0), each once, in ascending order: the
     * sums C' lam skip the others exactly as a loop over every row testing lam would */
    int *rows = w->active + n, nz = 0;
    for (int k = 0; k < q; ++k) {
        const int row = w->active[k] / 2;
        int at = 0;
        while (at < nz && rows[at] < row) ++at;
        if (lam[row] == 0.0 || (at < nz && rows[at] == row)) continue;
        for (int m = nz++; m > at; --m) rows[m] = rows[m - 1];
        rows[at] = row;
    }
    for (int i = 0; i < n; ++i) {
        double hx = 0.0, cl = 0.0;
        for (int j = 0; j < n; ++j) hx += H[IDX(i, j, n)] * x[j];
        for (int k = 0; k < nz; ++k) cl += C[IDX(rows[k], i, nc)] * lam[rows[k]];
        w->d[i] = hx + f[i] + cl;
        scale = fmax(scale, fmax(fabs(hx), fmax(fabs(f[i]), fabs(cl))));
        worst = fmax(worst, fabs(w->d[i]));
    }
    return worst <= TR_QP_KKT_TOL * scale;
}

int tr_qp_solve(int n, int nc, const double *H, const double *f, const double *C,
                const double *lo, const double *up, double *x, double *lam, int *n_active,
                double *dwork, int *iwork) {
    int q = 0, i, j, k;
    tr_qp_work ws, *w = &ws;
    *n_active = 0;
    for (i = 0; i < nc; ++i) lam[i] = 0.0;
    if (n < 1) return TR_QP_BAD_SIZE;
    w->L = dwork;
    w->J = w->L + n * n;
    w->R = w->J + n * n;
    w->u = w->R + n * n;
    w->d = w->u + n;
    w->z = w->d + n;
    w->r = w->z + n;
    w->np = w->r + n;
    w->inv_norm = w->np + n;
    w->v = w->inv_norm + nc;
    w->aside = w->v + nc;
    w->active = iwork;
    for (i = 0; i < n * n; ++i)
        if (!isfinite(H[i])) return TR_QP_NONFINITE;
    for (i = 0; i < n; ++i)
        if (!isfinite(f[i])) return TR_QP_NONFINITE;
    for (i = 0; i < nc * n; ++i)
        if (!isfinite(C[i])) return TR_QP_NONFINITE;
    /* the squared row norms, column by column (contiguous): each sums over j in ascending
     * order, as a row's own loop would */
    for (i = 0; i < nc; ++i) w->v[i] = 0.0;
    for (j = 0; j < n; ++j) {
        const double *col = C + (long)nc * j;
        for (i = 0; i < nc; ++i) w->v[i] += col[i] * col[i];
    }
    for (i = 0; i < nc; ++i) {
        if (isnan(lo[i]) || isnan(up[i])) return TR_QP_NONFINITE;
        if (lo[i] > up[i] || lo[i] == INFINITY || up[i] == -INFINITY) return TR_QP_INFEASIBLE;
        const double nrm = w->v[i];
        /* a zero row holds when 0 is in [lo, up] to the tolerance every other row has: its
         * bounds are differences of the data (a plan's active row shifted to a row free of the
         * variables is 0 +- 1e-17) */
        if (nrm == 0.0 && (beyond(lo[i], lo[i]) || beyond(-up[i], up[i]))) return TR_QP_INFEASIBLE;
        /* the square root and division wait for the first violation of the row: most rows
         * of a condensed tube-MPC problem are never violated in a solve */
        w->inv_norm[i] = -nrm;
        w->aside[i] = 0.0;
    }
    /* H = L L' */
    for (j = 0; j < n; ++j) {
        double s = H[IDX(j, j, n)];
        for (k = 0; k < j; ++k) s -= w->L[IDX(j, k, n)] * w->L[IDX(j, k, n)];
        if (!(s > 0.0)) return TR_QP_NOT_CONVEX;
        double ljj = sqrt(s);
        w->L[IDX(j, j, n)] = ljj;
        for (i = j + 1; i < n; ++i) {
            double t = H[IDX(i, j, n)];
            for (k = 0; k < j; ++k) t -= w->L[IDX(i, k, n)] * w->L[IDX(j, k, n)];
            w->L[IDX(i, j, n)] = t / ljj;
        }
        for (i = 0; i < j; ++i) w->L[IDX(i, j, n)] = 0.0;
    }
    /* J = L^-T (upper triangular): solve L' J = I column by column */
    for (j = 0; j < n; ++j) {
        for (i = n - 1; i >= 0; --i) {
            double s = (i == j) ? 1.0 : 0.0;
            for (k = i + 1; k < n; ++k) s -= w->L[IDX(k, i, n)] * w->J[IDX(k, j, n)];
            w->J[IDX(i, j, n)] = s / w->L[IDX(i, i, n)];
        }
    }
    for (i = 0; i < n * n; ++i) w->R[i] = 0.0;
    /* unconstrained minimiser x = -H^-1 f = -J J' f */
    for (k = 0; k < n; ++k) {
        double s = 0.0;
        for (i = 0; i < n; ++i) s += w->J[IDX(i, k, n)] * f[i];
        w->d[k] = s;
    }
    for (i = 0; i < n; ++i) {
        double s = 0.0;
        for (k = 0; k < n; ++k) s += w->J[IDX(i, k, n)] * w->d[k];
        x[i] = -s;
    }
    const int max_iter = 3 * (n + nc) + 10;
    int n_aside = 0;
    for (int iter = 0; iter < max_iter; ++iter) {
        /* Step 1: the most violated constraint (violation over the row norm) */
        int side = 0;
        const int p = most_violated(w, n, nc, q, C, lo, up, x, &side);
        if (p < 0) {
            for (j = 0; j < n; ++j)
                if (!isfinite(x[j])) return TR_QP_NONFINITE; /* overflow in H^-1 f */
            for (k = 0; k < q; ++k) {
                int row = w->active[k] / 2;
                lam[row] = (w->active[k] % 2) ? w->u[k] : -w->u[k];
            }
            *n_active = q;
            return stationary(w, n, nc, q, H, f, C, x, lam) ? TR_QP_OPTIMAL : TR_QP_INACCURATE;
        }
        /* the violated half-space n+' x >= b */
        double sg = side ? -1.0 : 1.0, b = side ? -up[p] : lo[p];
        for (j = 0; j < n; ++j) w->np[j] = sg * C[IDX(p, j, nc)];
        double u_plus = 0.0;
        for (;;) {
            /* Step 2(a): primal and dual directions */
            for (k = 0; k < n; ++k) {
                double s = 0.0;
                for (i = 0; i < n; ++i) s += w->J[IDX(i, k, n)] * w->np[i];
                w->d[k] = s;
            }
            double znorm = 0.0;
            for (i = 0; i < n; ++i) {
                double s = 0.0;
                for (k = q; k < n; ++k) s += w->J[IDX(i, k, n)] * w->d[k];
                w->z[i] = s;
                znorm += s * s;
            }
            for (i = q - 1; i >= 0; --i) {
                double s = w->d[i];
                for (k = i + 1; k < q; ++k) s -= w->R[IDX(i, k, n)] * w->r[k];
                w->r[i] = s / w->R[IDX(i, i, n)];
            }
            /* Step 2(b): the largest dual step keeping the multipliers >= 0 */
            double t1 = INFINITY;
            int l = -1;
            for (k = 0; k < q; ++k)
                if (w->r[k] > 0.0 && w->u[k] / w->r[k] < t1) {
                    t1 = w->u[k] / w->r[k];
                    l = k;
                }
            /* the full step to the violated constraint */
            double t2 = INFINITY, slack = 0.0, zn = 0.0;
            for (j = 0; j < n; ++j) {
                slack += w->np[j] * x[j];
                zn += w->z[j] * w->np[j];
            }
            slack -= b;
            double dnorm = 0.0, d2 = 0.0;
            for (k = 0; k < n; ++k) dnorm += w->d[k] * w->d[k];
            for (k = q; k < n; ++k) d2 += w->d[k] * w->d[k];
            /* n+ is (numerically) dependent on the active normals when its part outside
             * their span, in the metric of H^-1, is within the rounding of J: |J2' n+| <=
             * TR_QP_DEP_TOL |J' n+| */
            const int dependent = !(d2 > TR_QP_DEP_TOL * TR_QP_DEP_TOL * dnorm);
            if (dependent && u_plus == 0.0 && excess(w, n, nc, q, C, lo, up, b, x) <= 0.0) {
                /* n+ = N r and b+ = sum r_k b_k to within the rows' tolerances (a duplicated
                 * or combined row): on the active face it holds to within them, so it is set
                 * aside (as satisfied) until the iterate moves */
                w->aside[p] = 1.0;
                ++n_aside;
                break;
            }
            /* otherwise a primal step whenever z is not negligible: a nearly dependent row of
             * the soft problem (|J2' n+| down to 1e-12 |J' n+|) is still a step */
            if (znorm > 1e-24 * dnorm && zn > 0.0) t2 = -slack / zn;
            if (slack >= 0.0) t2 = 0.0; /* satisfied meanwhile: add it without a step */
            if (!isfinite(t1) && !isfinite(t2)) {
                /* n+ = N r with r <= 0: y = (1, -r) >= 0 is a Farkas certificate when its gap
                 * exceeds the tolerances; otherwise the rows are too nearly dependent for it
                 * (after dual steps: u_plus > 0) to settle */
                return excess(w, n, nc, q, C, lo, up, b, x) > 0.0 ? TR_QP_INFEASIBLE
                                                                  : TR_QP_INACCURATE;
            }
            if (!isfinite(t2)) {
                /* Step 2(c) partial step in the dual space only, then drop */
                for (k = 0; k < q; ++k) w->u[k] -= t1 * w->r[k];
                u_plus += t1;
                drop_constraint(w, n, q, l);
                --q;
                continue;
            }
            double t = t1 < t2 ? t1 : t2;
            for (j = 0; j < n; ++j) x[j] += t * w->z[j];
            for (k = 0; k < q; ++k) w->u[k] -= t * w->r[k];
            u_plus += t;
            if (n_aside > 0 && t > 0.0) { /* the iterate moved: every row is checked again */
                for (i = 0; i < nc; ++i) w->aside[i] = 0.0;
                n_aside = 0;
            }
            if (t2 <= t1) {
                /* full step: the constraint becomes active */
                add_constraint(w, n, q);
                w->u[q] = u_plus;
                w->active[q] = 2 * p + side;
                ++q;
                break;
            }
            drop_constraint(w, n, q, l);
            --q;
        }
    }
    return TR_QP_ITERATIONS;
}
