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

#ifdef HELI_KKT_OFF
/* OSQP's own sparse linear algebra throughout (the same iterates up to rounding,
 * about three times the step time, none of the dense copies' static memory) */
int heli_kkt_install(OSQPSolver *solver) { return solver && solver->work ? 0 : -1; }

void heli_kkt_Axpy(const OSQPCscMatrix *A, const OSQPFloat *x, OSQPFloat *y,
                   OSQPFloat alpha, OSQPFloat beta)
{
    csc_Axpy(A, x, y, alpha, beta);
}

void heli_kkt_Atxpy(const OSQPCscMatrix *A, const OSQPFloat *x, OSQPFloat *y,
                    OSQPFloat alpha, OSQPFloat beta)
{
    csc_Atxpy(A, x, y, alpha, beta);
}

void heli_kkt_Axpy_sym_triu(const OSQPCscMatrix *P, const OSQPFloat *x, OSQPFloat *y,
                            OSQPFloat alpha, OSQPFloat beta)
{
    csc_Axpy_sym_triu(P, x, y, alpha, beta);
}

#else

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

#define NB_MAX ((M > N ? M : N) / 4 + 4) /* blocks of a packed matrix, at most */
#define BIG (M > N ? M : N)

/* A matrix packed by blocks of four columns (the last few alone): block b holds
 * its columns col..col+w-1 over the rows [lo, lo + len) that hold their nonzeros,
 * each column's len values in turn from val + off. Zeros outside the ranges are
 * not stored; the ones inside are (the loops stay dense). */
typedef struct {
    int nb;
    int col[NB_MAX], w[NB_MAX], lo[NB_MAX], len[NB_MAX], off[NB_MAX];
} packed_t;

static struct {
    const OSQPCscMatrix *P, *A; /* the workspace's matrices the copies are of (NULL: none) */
    const OSQPFloat *rho;       /* the workspace's rho vector (m) */
    packed_t Pl;                /* P, both triangles */
    double Pv[N * N];
    /* A and the reduced KKT inverse in permuted order: row l of the copies is row pr[l]
     * of A, column k is column pc[k] (chosen so each row's and each column's nonzeros
     * are close together: see choose_order) */
    int pr[M], pc[N];
    packed_t Acl, Arl, Kl;      /* A(pr, pc), A(pr, pc)', Kinv(pc, pc) */
    double Acv[M * N], Arv[M * N], Kv[N * N];
    double s1[BIG * N], s2[BIG * N], s3[N * N]; /* dense scratch while the copies are formed */
    double xp[N], vp[N], wp[M], tp[M];
    /* OSQP's own KKT solve, put back when an install fails */
    OSQPInt (*sparse_solve)(LinSysSolver *, OSQPVectorf *, OSQPInt);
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

/* Pack the column-major dense (leading dimension ld, ncol columns) into p, val. */
static void pack(packed_t *p, double *val, const double *dense, int ld, int ncol)
{
    int off = 0, nb = 0;
    for (int j = 0; j < ncol; nb++) {
        const int w = ncol - j >= 4 ? 4 : 1;
        int lo = ld, hi = 0;
        for (int k = 0; k < w; k++) {
            int l, h;
            nz_range(dense + (size_t)(j + k) * ld, ld, &l, &h);
            if (h > l) {
                lo = l < lo ? l : lo;
                hi = h > hi ? h : hi;
            }
        }
        if (hi <= lo)
            lo = hi = 0;
        p->col[nb] = j;
        p->w[nb] = w;
        p->lo[nb] = lo;
        p->len[nb] = hi - lo;
        p->off[nb] = off;
        for (int k = 0; k < w; k++)
            memcpy(val + off + k * (hi - lo), dense + (size_t)(j + k) * ld + lo,
                   (size_t)(hi - lo) * sizeof(double));
        off += w * (hi - lo);
        j += w;
    }
    p->nb = nb;
}

/* y += alpha a x for the packed a. Four columns at a time, so that y is loaded and
 * stored once per four: the row loop vectorizes. */
HELI_KKT_CLONES static void gaxpy(const packed_t *p, const double *val,
                                  const double *restrict x, double alpha, double *restrict y)
{
    for (int b = 0; b < p->nb; b++) {
        const int j = p->col[b], n = p->len[b];
        const double *restrict a0 = val + p->off[b];
        double *restrict yb = y + p->lo[b];
        if (p->w[b] == 4) {
            const double *restrict a1 = a0 + n, *restrict a2 = a1 + n, *restrict a3 = a2 + n;
            const double x0 = alpha * x[j], x1 = alpha * x[j + 1];
            const double x2 = alpha * x[j + 2], x3 = alpha * x[j + 3];
            for (int i = 0; i < n; i++)
                yb[i] += a0[i] * x0 + a1[i] * x1 + a2[i] * x2 + a3[i] * x3;
        } else {
            const double x0 = alpha * x[j];
            for (int i = 0; i < n; i++)
                yb[i] += a0[i] * x0;
        }
    }
}

/* t = A x in the permuted order (x of the original order); t: M entries */
static void perm_ax(const double *x, double *t)
{
    for (int k = 0; k < N; k++)
        kk.xp[k] = x[kk.pc[k]];
    memset(t, 0, M * sizeof(double));
    gaxpy(&kk.Acl, kk.Acv, kk.xp, 1.0, t);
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
    gaxpy(&kk.Arl, kk.Arv, kk.wp, 1.0, kk.vp);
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
        gaxpy(&kk.Pl, kk.Pv, x, alpha, y);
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
    gaxpy(&kk.Arl, kk.Arv, kk.wp, 1.0, kk.vp); /* v = bx + A' diag(rho) bz */
    memset(kk.xp, 0, sizeof(kk.xp));
    gaxpy(&kk.Kl, kk.Kv, kk.vp, 1.0, kk.xp); /* x~ = Kinv v */
    memset(kk.tp, 0, sizeof(kk.tp));
    gaxpy(&kk.Acl, kk.Acv, kk.xp, 1.0, kk.tp); /* z~ = A x~ */
    for (int k = 0; k < N; k++)
        bv[kk.pc[k]] = kk.xp[k];
    for (int l = 0; l < M; l++)
        bz[kk.pr[l]] = kk.tp[l];
    return 0;
}

/* Row order for the column order pc: rows by the position of their last, then
 * their first nonzero (a: A row-major, original order). With
 * the nonzeros of each row contiguous and ending at increasing columns, the
 * rows of each column are then contiguous too. Returns the entries the range
 * loops of Ar and Ac visit (nonzeros and the zeros inside the ranges). */
static long order_rows(const double *a, const int *pc, int *pr)
{
    int first[M], last[M];
    long cost = 0;
    for (int i = 0; i < M; i++) {
        first[i] = N;
        last[i] = -1;
        for (int k = 0; k < N; k++) {
            if (a[(size_t)i * N + pc[k]] != 0.0) {
                first[i] = k < first[i] ? k : first[i];
                last[i] = k;
            }
        }
        cost += last[i] >= first[i] ? last[i] - first[i] + 1 : 0;
        pr[i] = i;
    }
    for (int s = 1; s < M; s++) { /* stable insertion sort by (last, first) */
        int i = pr[s], b = s;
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
            if (a[(size_t)pr[l] * N + pc[k]] != 0.0) {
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
static void choose_order(const double *a)
{
    long best = -1;
    int pc[N], pr[M];
    for (int r = 0; r < N; r++) {
        for (int k = 0; k < N; k++)
            pc[k] = (k + N - r) % N;
        long cost = order_rows(a, pc, pr);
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
    double *a = kk.s1, *d = kk.s2, *K = kk.s3;
    memset(a, 0, (size_t)M * N * sizeof(double)); /* A row-major, original order */
    for (int j = 0; j < N; j++)
        for (OSQPInt p = A->p[j]; p < A->p[j + 1]; p++)
            a[(size_t)A->i[p] * N + j] = A->x[p];
    choose_order(a);
    for (int l = 0; l < M; l++)
        for (int k = 0; k < N; k++)
            d[(size_t)k * M + l] = a[(size_t)kk.pr[l] * N + kk.pc[k]];
    pack(&kk.Acl, kk.Acv, d, M, N);
    for (int l = 0; l < M; l++)
        for (int k = 0; k < N; k++)
            d[(size_t)l * N + k] = a[(size_t)kk.pr[l] * N + kk.pc[k]];
    pack(&kk.Arl, kk.Arv, d, N, M);
    memset(d, 0, (size_t)N * N * sizeof(double)); /* P, both triangles */
    for (int j = 0; j < N; j++)
        for (OSQPInt p = P->p[j]; p < P->p[j + 1]; p++) { /* upper triangle: i <= j */
            d[(size_t)j * N + P->i[p]] = P->x[p];
            d[(size_t)P->i[p] * N + j] = P->x[p];
        }
    pack(&kk.Pl, kk.Pv, d, N, N);
    /* K = P + sigma I + A' diag(rho) A (pc, pc): the matrix of the reduced KKT system */
    const double sigma = solver->settings->sigma;
    for (int k = 0; k < N; k++)
        for (int h = 0; h < N; h++) {
            const int i = kk.pc[h], j = kk.pc[k];
            double s = d[(size_t)j * N + i] + (h == k ? sigma : 0.0);
            for (int r = 0; r < M; r++)
                s += rho[r] * a[(size_t)r * N + i] * a[(size_t)r * N + j];
            K[(size_t)k * N + h] = s;
        }
    if (spd_inverse(K, d) != 0)
        return -1;
    pack(&kk.Kl, kk.Kv, d, N, N);
    kk.rho = rho;
    kk.P = P;
    kk.A = A;
    w->linsys_solver->solve = &kkt_solve;
    return 0;
}

#endif /* HELI_KKT_OFF */
