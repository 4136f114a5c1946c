/* Dense strictly convex QP by the dual active-set method of Goldfarb and Idnani (1983).
 *
 *   minimise 0.5 x' H x + f' x   subject to   lo <= C x <= up
 *
 * n variables, nc two-sided rows; a bound beyond +-TR_QP_INF is absent. All matrices are
 * column-major. The solver keeps its factors in caller-owned workspaces: no dynamic memory,
 * no global state, libm only. */
#ifndef TR_QP_H
#define TR_QP_H

#define TR_QP_INF 1e20
/* A row is satisfied when it misses its bound by at most TR_QP_FEAS_TOL (1 + |bound|) */
#define TR_QP_FEAS_TOL 1e-12
/* A violated row is numerically dependent on the active ones when its part outside their span
 * is at most TR_QP_DEP_TOL of its length, in the metric of H^-1 (an exact duplicate leaves up to
 * 1e-10; the soft problem's nearly dependent rows go down to 1e-12, so the test alone cannot tell
 * them apart): such a row that the active rows imply to within their tolerances is set aside
 * until the iterate moves; any other one is stepped to as the method does (the primal step
 * whenever |z|^2 > 1e-24 |J' n+|^2). */
#define TR_QP_DEP_TOL 1e-10
/* An optimum is returned only when H x + f + C' lam = 0 to TR_QP_KKT_TOL of its largest term */
#define TR_QP_KKT_TOL 1e-6

/* Workspace sizes for n variables and nc rows: doubles and ints (the caller owns both). */
#define TR_QP_DWORK(n, nc) (3 * (n) * (n) + 5 * (n) + 3 * (nc))
#define TR_QP_IWORK(n) (2 * (n))

/* Exit status */
#define TR_QP_OPTIMAL 1
#define TR_QP_INFEASIBLE -1     /* no x satisfies the constraints: lo > up somewhere, a zero row
                                 * outside its bounds, or a Farkas certificate whose gap exceeds
                                 * the rows' tolerances */
#define TR_QP_ITERATIONS -2     /* iteration limit (3 (n + nc) + 10 active-set changes) */
#define TR_QP_NONFINITE -3      /* a non-finite number in the data */
#define TR_QP_NOT_CONVEX -4     /* H is not positive definite (Cholesky failed) */
#define TR_QP_BAD_SIZE -5       /* n < 1 */
#define TR_QP_INACCURATE -6     /* unsettled: the final point fails its stationarity check
                                 * (TR_QP_KKT_TOL), or rows too nearly dependent for a certificate */

/* Solve. x (n) receives the solution, lam (nc) the row multipliers (> 0: upper bound active,
 * < 0: lower bound active, 0: inactive; H x + f + C' lam = 0), *n_active the size of the final
 * active set. dwork and iwork hold TR_QP_DWORK(n, nc) doubles and TR_QP_IWORK(n) ints.
 * Returns one of the TR_QP_* codes; on failure x holds the last iterate. */
int tr_qp_solve(int n, int nc, const double *H, const double *f, const double *C,
                const double *lo, const double *up, double *x, double *lam, int *n_active,
                double *dwork, int *iwork);

#endif
