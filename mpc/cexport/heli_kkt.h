/*
 * heli_kkt: dense linear algebra for the MPC's condensed QP inside OSQP's
 * generated solver (MPC builds only).
 *
 * OSQP's generated code runs its ADMM unchanged; what this file replaces is
 * how the two operations of every iteration are computed:
 *
 *   - the KKT solve (heli_kkt_install sets the linear-system solver's solve
 *     function of the workspace): the direct solver's sparse LDL' of the
 *     (n + m) quasi-definite KKT system is replaced by its reduced form
 *     (OSQP paper, Stellato et al. 2020, section 3.1)
 *         (P + sigma I + A' diag(rho) A) x~ = bx + A' diag(rho) bz,  z~ = A x~
 *     with the inverse of the (n, n) matrix formed once, at install;
 *   - the products with P and A of the residuals and the infeasibility
 *     checks (osqp/src/matrix.c of the export calls heli_kkt_Axpy,
 *     heli_kkt_Atxpy and heli_kkt_Axpy_sym_triu in place of OSQP's csc_*
 *     functions of the same arguments).
 *
 * The condensed QP is small and dense (a dense (2N, 2N) Hessian, constraint
 * rows that couple most of the moves): dense loops over each column block's
 * nonzero rows (rows and columns reordered so the ranges are tight) vectorize,
 * where compressed-column loops go through an index per entry. The iterates equal the sparse ones up to rounding
 * (sums in another order). Every matrix other than the workspace's P and A
 * goes to OSQP's own csc_* function. Nothing is allocated: the dense copies
 * are static arrays of the build's sizes (heli_ctrl_dims.h).
 *
 * Built with -DHELI_KKT_OFF, every function forwards to OSQP's own sparse code
 * (for a target short of static memory, or to compare the two).
 */
#ifndef HELI_KKT_H
#define HELI_KKT_H

#include "osqp.h"

#ifdef __cplusplus
extern "C" {
#endif

/* Form the dense copies of the (scaled) workspace's P and A and the reduced
 * KKT inverse, and route the solver's KKT solve to them. Call after OSQP's
 * workspace holds its final P, A, rho and sigma (they never change in an
 * embedded-mode-1 build). Returns 0, or -1 (nothing routed) when the
 * workspace does not have this build's sizes, rho is not a vector, or the
 * reduced matrix is not positive definite. */
int heli_kkt_install(OSQPSolver *solver);

/* y = alpha A x + beta y, and y = alpha A' x + beta y, as OSQP's csc_Axpy and
 * csc_Atxpy (the same special cases of alpha and beta). */
void heli_kkt_Axpy(const OSQPCscMatrix *A, const OSQPFloat *x, OSQPFloat *y,
                   OSQPFloat alpha, OSQPFloat beta);
void heli_kkt_Atxpy(const OSQPCscMatrix *A, const OSQPFloat *x, OSQPFloat *y,
                    OSQPFloat alpha, OSQPFloat beta);
/* y = alpha P x + beta y with P symmetric, its upper triangle stored (csc_Axpy_sym_triu). */
void heli_kkt_Axpy_sym_triu(const OSQPCscMatrix *P, const OSQPFloat *x, OSQPFloat *y,
                            OSQPFloat alpha, OSQPFloat beta);

#ifdef __cplusplus
}
#endif

#endif /* HELI_KKT_H */
