/*
 * heli_kkt: dense linear algebra for the condensed QP inside OSQP's
 * generated solver (see heli_kkt.h).
 */
#include "heli_kkt.h"

#include <math.h>
#include <string.h>

#include "heli_ctrl_dims.h"
#include "types.h"        /* OSQP's workspace and linear-system solver (private headers) */
#include "algebra_impl.h" /* OSQPVectorf, OSQPMatrix */
#include "csc_math.h"     /* OSQP's own kernels: every other matrix */

#define N HELI_MPC_N
#define M HELI_MPC_M

/* With GCC on x86-64 glibc targets the range loops are also compiled for AVX2 and the
 * loader picks the version the CPU runs (the build stays for any x86-64, with no
 * -march). The loops are elementwise, a*b + c unfused (-ffp-contract=off): both
 * versions give the same bits. -DHELI_KKT_NO_CLONES builds the generic one alone. */
#if defined(__GNUC__) && !defined(__clang__) && __GNUC__ >= 6 && defined(__x86_64__) \
    && defined(__GLIBC__) && !defined(HELI_KKT_NO_CLONES)
#define HELI_KKT_CLONES __attribute__((target_clones("avx2", "default")))
#else
#define HELI_KKT_CLONES
#endif

/* the dense copies below hold OSQP's numbers as they are */
typedef char heli_kkt_float_is_double[sizeof(OSQPFloat) == sizeof(double) ? 1 : -1];

static struct {
    const OSQPCscMatrix *P, *A; /* the workspace's matrices the copies are of (NULL: none) */
    const OSQPFloat *rho;       /* the workspace's rho vector (m) */
    double Pd[N * N];           /* P, both triangles, column-major */
    int p0[N], p1[N];           /* rows [p0, p1) of column j of P hold its nonzeros */
    /* A and the reduced KKT inverse in permuted order: row l of the copies is row pr[l]
     * of A, column k is column pc[k] (chosen so each row's and each column's nonzeros
     * are close together: see choose_order) */
    int pr[M], pc[N];
    double Ac[M * N];           /* A(pr, pc) column-major, for A x */
    int c0[N], c1[N];           /* rows [c0, c1) of its column k hold the nonzeros */
    double Ar[M * N];           /* A(pr, pc) row-major, for A' y */
    int r0[M], r1[M];           /* columns [r0, r1) of its row l */
    double Kinv[N * N];         /* (P + sigma I + A' diag(rho) A)^-1 (pc, pc) */
    int k0[N], k1[N];           /* its ranges: all rows */
    double work[(M > N ? M : N) * N]; /* A, then the Cholesky factor, while they are formed */
    double xp[N], vp[N], wp[M], tp[M];
    OSQPInt (*sparse_solve)(LinSysSolver *, OSQPVectorf *, OSQPInt); /* OSQP's, put back on failure */
} kk;

/* y = beta y with csc_math.c's special cases (beta 0 sets y to zero, whatever it held) */
static void scale(OSQPFloat *y, OSQPInt len, OSQPFloat beta)
{
    if (beta == 0.0) {
        for (OSQPInt i = 0; i < len; i++)
            y[i] = 0.0;
    } else if (beta == -1.0) {
        for (OSQPInt i = 0; i < len; i++)
            y[i] = -y[i];
    } else if (beta != 1.0) {
        for (OSQPInt i = 0; i < len; i++)
            y[i] *= beta;
    }
}

/* y += alpha a x over the columns j < ncol of the column-major a (leading dimension ld),
 * column j over its rows [lo_j, hi_j) (zeros outside). Four columns at a time, so that y
 * is loaded and stored once per four: the row loop vectorizes. */
HELI_KKT_CLONES static void gaxpy(const double *a, int ld, int ncol, const int *lo, const int *hi,
                  const double *restrict x, double alpha, double *restrict y)
{
    int j = 0;
    for (; j + 4 <= ncol; j += 4) {
        int l = lo[j], h = hi[j];
        for (int k = 1; k < 4; k++) {
            l = lo[j + k] < l ? lo[j + k] : l;
            h = hi[j + k] > h ? hi[j + k] : h;
        }
        const double *restrict a0 = a + (size_t)j * ld, *restrict a1 = a0 + ld;
        const double *restrict a2 = a1 + ld, *restrict a3 = a2 + ld;
        const double x0 = alpha * x[j], x1 = alpha * x[j + 1];
        const double x2 = alpha * x[j + 2], x3 = alpha * x[j + 3];
        for (int i = l; i < h; i++)
            y[i] += a0[i] * x0 + a1[i] * x1 + a2[i] * x2 + a3[i] * x3;
    }
    for (; j < ncol; j++) {
        const double *restrict a0 = a + (size_t)j * ld;
        const double x0 = alpha * x[j];
        for (int i = lo[j]; i < hi[j]; i++)
            y[i] += a0[i] * x0;
    }
}

/* t = A x in the permuted order (x of the original order); t: M entries */
static void perm_ax(const double *x, double *t)
{
    for (int k = 0; k < N; k++)
        kk.xp[k] = x[kk.pc[k]];
    memset(t, 0, M * sizeof(double));
    gaxpy(kk.Ac, M, N, kk.c0, kk.c1, kk.xp, 1.0, t);
}

void heli_kkt_Axpy(const OSQPCscMatrix *A, const OSQPFloat *x, OSQPFloat *y,
                   OSQPFloat alpha, OSQPFloat beta)
{
    if (A != kk.A || A == NULL) {
        csc_Axpy(A, x, y, alpha, beta);
        return;
    }
    scale(y, M, beta);
    if (alpha == 0.0)
        return;
    perm_ax(x, kk.tp);
    for (int l = 0; l < M; l++)
        y[kk.pr[l]] += alpha * kk.tp[l];
}

void heli_kkt_Atxpy(const OSQPCscMatrix *A, const OSQPFloat *x, OSQPFloat *y,
                    OSQPFloat alpha, OSQPFloat beta)
{
    if (A != kk.A || A == NULL) {
        csc_Atxpy(A, x, y, alpha, beta);
        return;
    }
    scale(y, N, beta);
    if (alpha == 0.0)
        return;
    for (int l = 0; l < M; l++)
        kk.wp[l] = x[kk.pr[l]];
    memset(kk.vp, 0, sizeof(kk.vp));
    gaxpy(kk.Ar, N, M, kk.r0, kk.r1, kk.wp, 1.0, kk.vp);
    for (int k = 0; k < N; k++)
        y[kk.pc[k]] += alpha * kk.vp[k];
}

void heli_kkt_Axpy_sym_triu(const OSQPCscMatrix *P, const OSQPFloat *x, OSQPFloat *y,
                            OSQPFloat alpha, OSQPFloat beta)
{
    if (P != kk.P || P == NULL) {
        csc_Axpy_sym_triu(P, x, y, alpha, beta);
        return;
    }
    scale(y, N, beta);
    if (alpha != 0.0)
        gaxpy(kk.Pd, N, N, kk.p0, kk.p1, x, alpha, y);
}

/* The KKT solve of one ADMM iteration (auxil.c update_xz_tilde): b = [bx; bz] in,
 * [x~; z~] out, as solve_linsys_qdldl returns them (z~ = bz + nu / rho = A x~). */
static OSQPInt kkt_solve(LinSysSolver *self, OSQPVectorf *b, OSQPInt admm_iter)
{
    (void)self;
    (void)admm_iter;
    double *bv = b->values, *bz = bv + N;
    for (int l = 0; l < M; l++) {
        const int i = kk.pr[l];
        kk.wp[l] = kk.rho[i] * bz[i];
    }
    for (int k = 0; k < N; k++)
        kk.vp[k] = bv[kk.pc[k]];
    gaxpy(kk.Ar, N, M, kk.r0, kk.r1, kk.wp, 1.0, kk.vp); /* v = bx + A' diag(rho) bz */
    memset(kk.xp, 0, sizeof(kk.xp));
    gaxpy(kk.Kinv, N, N, kk.k0, kk.k1, kk.vp, 1.0, kk.xp); /* x~ = Kinv v */
    memset(kk.tp, 0, sizeof(kk.tp));
    gaxpy(kk.Ac, M, N, kk.c0, kk.c1, kk.xp, 1.0, kk.tp); /* z~ = A x~ */
    for (int k = 0; k < N; k++)
        bv[kk.pc[k]] = kk.xp[k];
    for (int l = 0; l < M; l++)
        bz[kk.pr[l]] = kk.tp[l];
    return 0;
}

/* Nonzero range [lo, hi) of a vector (lo = hi = 0 when all zero). */
static void nz_range(const double *a, int len, int *lo, int *hi)
{
    int l = 0, h = 0;
    for (int i = 0; i < len; i++) {
        if (a[i] != 0.0) {
            if (h == 0)
                l = i;
            h = i + 1;
        }
    }
    *lo = l;
    *hi = h;
}

/* Row order for the column order pc: rows by the position of their last, then
 * their first nonzero (nz: the pattern of A, row-major, original order). With
 * the nonzeros of each row contiguous and ending at increasing columns, the
 * rows of each column are then contiguous too. Returns the entries the range
 * loops of Ar and Ac visit (nonzeros and the zeros inside the ranges). */
static long order_rows(const unsigned char *nz, const int *pc, int *pr)
{
    int first[M], last[M];
    long cost = 0;
    for (int i = 0; i < M; i++) {
        first[i] = N;
        last[i] = -1;
        for (int k = 0; k < N; k++) {
            if (nz[(size_t)i * N + pc[k]]) {
                first[i] = k < first[i] ? k : first[i];
                last[i] = k;
            }
        }
        cost += last[i] >= first[i] ? last[i] - first[i] + 1 : 0;
        pr[i] = i;
    }
    for (int a = 1; a < M; a++) { /* stable insertion sort by (last, first) */
        int i = pr[a], b = a;
        while (b > 0 && (last[pr[b - 1]] > last[i]
                         || (last[pr[b - 1]] == last[i] && first[pr[b - 1]] > first[i]))) {
            pr[b] = pr[b - 1];
            b--;
        }
        pr[b] = i;
    }
    for (int k = 0; k < N; k++) {
        int lo = -1, hi = -1;
        for (int l = 0; l < M; l++) {
            if (nz[(size_t)pr[l] * N + pc[k]]) {
                lo = lo < 0 ? l : lo;
                hi = l;
            }
        }
        cost += lo >= 0 ? hi - lo + 1 : 0;
    }
    return cost;
}

/* The column order (a rotation: the QP's slack variables, its last columns, can
 * move in front of the moves) and the row order with the fewest entries in the
 * range loops. Any order gives the same products; the order only saves work. */
static void choose_order(const unsigned char *nz)
{
    long best = -1;
    int pc[N], pr[M];
    for (int r = 0; r < N; r++) {
        for (int k = 0; k < N; k++)
            pc[k] = (k + N - r) % N;
        long cost = order_rows(nz, pc, pr);
        if (best < 0 || cost < best) {
            best = cost;
            memcpy(kk.pc, pc, sizeof(pc));
            memcpy(kk.pr, pr, sizeof(pr));
        }
    }
}

/* Kinv = K^-1 for symmetric positive definite K (column-major, overwritten by its
 * Cholesky factor L, K = L L'); returns -1 when a pivot is not positive. */
static int spd_inverse(double *K, double *Kinv)
{
    for (int j = 0; j < N; j++) { /* left-looking Cholesky, lower triangle */
        double *lj = K + (size_t)j * N;
        for (int k = 0; k < j; k++) {
            const double *lk = K + (size_t)k * N;
            const double f = lk[j];
            for (int i = j; i < N; i++)
                lj[i] -= lk[i] * f;
        }
        if (!(lj[j] > 0.0))
            return -1;
        const double d = sqrt(lj[j]);
        for (int i = j; i < N; i++)
            lj[i] /= d;
    }
    for (int c = 0; c < N; c++) { /* column c of the inverse: L L' x = e_c */
        double *x = Kinv + (size_t)c * N;
        for (int i = 0; i < N; i++)
            x[i] = i == c ? 1.0 : 0.0;
        for (int j = 0; j < N; j++) { /* L y = e_c */
            const double *lj = K + (size_t)j * N;
            x[j] /= lj[j];
            for (int i = j + 1; i < N; i++)
                x[i] -= lj[i] * x[j];
        }
        for (int j = N - 1; j >= 0; j--) { /* L' x = y */
            const double *lj = K + (size_t)j * N;
            double s = x[j];
            for (int i = j + 1; i < N; i++)
                s -= lj[i] * x[i];
            x[j] = s / lj[j];
        }
    }
    return 0;
}

int heli_kkt_install(OSQPSolver *solver)
{
    OSQPWorkspace *w = solver ? solver->work : NULL;
    kk.P = kk.A = NULL; /* the kernels use OSQP's own until the copies are complete */
    if (w == NULL || w->data == NULL || w->linsys_solver == NULL)
        return -1;
    if (w->linsys_solver->solve != &kkt_solve)
        kk.sparse_solve = w->linsys_solver->solve;
    w->linsys_solver->solve = kk.sparse_solve;
    if (w->data->n != N || w->data->m != M || !solver->settings->rho_is_vec
        || w->rho_vec == NULL)
        return -1;
    const OSQPCscMatrix *P = w->data->P->csc, *A = w->data->A->csc;
    const OSQPFloat *rho = w->rho_vec->values;
    static unsigned char nz[M * N];
    double *a = kk.work; /* A row-major, original order, while the order is chosen */
    memset(kk.Pd, 0, sizeof(kk.Pd));
    memset(nz, 0, sizeof(nz));
    memset(a, 0, M * N * sizeof(double));
    for (int j = 0; j < N; j++) {
        for (OSQPInt p = P->p[j]; p < P->p[j + 1]; p++) { /* upper triangle: i <= j */
            OSQPInt i = P->i[p];
            kk.Pd[(size_t)j * N + i] = P->x[p];
            kk.Pd[(size_t)i * N + j] = P->x[p];
        }
        for (OSQPInt p = A->p[j]; p < A->p[j + 1]; p++) {
            a[(size_t)A->i[p] * N + j] = A->x[p];
            nz[(size_t)A->i[p] * N + j] = A->x[p] != 0.0;
        }
    }
    choose_order(nz);
    for (int l = 0; l < M; l++) {
        for (int k = 0; k < N; k++) {
            const double v = a[(size_t)kk.pr[l] * N + kk.pc[k]];
            kk.Ac[(size_t)k * M + l] = v;
            kk.Ar[(size_t)l * N + k] = v;
        }
    }
    for (int j = 0; j < N; j++) {
        nz_range(kk.Pd + (size_t)j * N, N, &kk.p0[j], &kk.p1[j]);
        nz_range(kk.Ac + (size_t)j * M, M, &kk.c0[j], &kk.c1[j]);
    }
    for (int l = 0; l < M; l++)
        nz_range(kk.Ar + (size_t)l * N, N, &kk.r0[l], &kk.r1[l]);
    /* K = P + sigma I + A' diag(rho) A: the matrix of the reduced KKT system */
    const double sigma = solver->settings->sigma;
    for (int k = 0; k < N; k++) {
        for (int h = 0; h < N; h++) {
            double s = kk.Pd[(size_t)kk.pc[k] * N + kk.pc[h]] + (h == k ? sigma : 0.0);
            for (int l = 0; l < M; l++)
                s += rho[kk.pr[l]] * kk.Ar[(size_t)l * N + h] * kk.Ar[(size_t)l * N + k];
            kk.work[(size_t)k * N + h] = s;
        }
    }
    if (spd_inverse(kk.work, kk.Kinv) != 0)
        return -1;
    for (int k = 0; k < N; k++) {
        kk.k0[k] = 0;
        kk.k1[k] = N;
    }
    kk.rho = rho;
    kk.P = P;
    kk.A = A;
    w->linsys_solver->solve = &kkt_solve;
    return 0;
}
