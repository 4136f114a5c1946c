/* Dense strictly convex QP by the dual active-set method of Goldfarb and Idnani (1983).
 *
 *   minimise 0.5 x' H x + f' x   subject to   lo <= C x <= up
 *
 * n variables (n <= TR_QP_NMAX), nc two-sided rows; a bound beyond +-TR_QP_INF is absent.
 * All matrices are column-major. The solver keeps its factors in a caller-owned workspace:
 * no dynamic memory, no global state, libm only. */
#ifndef TR_QP_H
#define TR_QP_H

#ifndef TR_QP_NMAX
#define TR_QP_NMAX 32
#endif
#define TR_QP_INF 1e20

/* Exit status */
#define TR_QP_OPTIMAL 1
#define TR_QP_INFEASIBLE -1     /* no x satisfies the constraints (or lo > up somewhere) */
#define TR_QP_ITERATIONS -2     /* iteration limit (3 (n + nc) active-set changes) */
#define TR_QP_NONFINITE -3      /* a non-finite number in the data */
#define TR_QP_NOT_CONVEX -4     /* H is not positive definite (Cholesky failed) */
#define TR_QP_TOO_LARGE -5      /* n > TR_QP_NMAX */

typedef struct {
    double L[TR_QP_NMAX * TR_QP_NMAX];  /* Cholesky factor of H (lower) */
    double J[TR_QP_NMAX * TR_QP_NMAX];  /* L^-T Q: columns span the active normals, then the rest */
    double R[TR_QP_NMAX * TR_QP_NMAX];  /* upper triangular, active normals = J^-T R */
    double u[TR_QP_NMAX];               /* multipliers of the active constraints (>= 0) */
    double d[TR_QP_NMAX], z[TR_QP_NMAX], r[TR_QP_NMAX], np[TR_QP_NMAX];
    int active[TR_QP_NMAX];             /* 2 * row + side (side 0: lower bound, 1: upper) */
} tr_qp_work;

/* Solve. x (n) receives the solution, lam (nc) the row multipliers (> 0: upper bound active,
 * < 0: lower bound active, 0: inactive), *n_active the size of the final active set.
 * Returns one of the TR_QP_* codes; on failure x holds the last iterate. */
int tr_qp_solve(int n, int nc, const double *H, const double *f, const double *C,
                const double *lo, const double *up, double *x, double *lam, int *n_active,
                tr_qp_work *w);

#endif
