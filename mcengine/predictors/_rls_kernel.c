/* k RLS frames per filter with the filter's bordered state held in the L1 cache.
 *
 * The same recursion as mcengine.predictors.rls._frame_update (paper Eqs. 10-12 on the bordered
 * state S = [[P_s, a], [a^T, .]], P = scale P_s), filter after filter: a filter's S is copied
 * into a row-padded local buffer, all k frames are applied there, and it is copied back. So S
 * crosses memory once per k frames instead of twice per frame, and each frame's update of S
 * (S -= g g^T) is fused with the product that gives the next frame's g = [w^T P_s, w^T a].
 *
 * Compiled per (regressor count, precision) by mcengine/predictors/ckernel.py with
 *   -DNREG=n -DREAL=float|double -DSQRT=sqrtf|sqrt
 * so that rows are a compile-time number of 64-byte vectors the compiler keeps in registers.
 * Strides are in elements; the last axis of w_update / w_predict is contiguous.
 *
 * The same library carries mce_regressors, the point-major regressor block gathered straight
 * from the padded frames (a copy, no arithmetic), for regressors.regressor_block; the frame
 * kernels of predictors/framekernels.py (the batch kinds' and the ideal's); and mce_gemm /
 * mce_gemm_complex, the spectral screens' fixed-order float32 products (at the end).
 */
#include <math.h>
#include <stdlib.h>
#include <string.h>

#if !defined(NREG) || !defined(REAL) || !defined(SQRT)
#error "compile with -DNREG=n -DREAL=float|double -DSQRT=sqrtf|sqrt"
#endif

typedef REAL real;
typedef real vec __attribute__((vector_size(64)));

enum {
    M = NREG + 1,                       /* bordered row length */
    VLEN = 64 / sizeof(real),           /* elements per vector */
    NV = (M + VLEN - 1) / VLEN,         /* vectors per padded row */
    MP = NV * VLEN,                     /* padded row length */
};

/* Rows are NV vectors: unrolled, the per-row vectors (g and the accumulators) live in registers. */
#define ROW _Pragma("GCC unroll 16") for (int v = 0; v < NV; v++)

/* A tree sum: a serial one is a 16-deep chain of dependent adds on every frame's critical path. */
static inline real hsum(vec x)
{
    real t[VLEN];
    memcpy(t, &x, sizeof t);
    for (int w = VLEN / 2; w >= 1; w /= 2)
        for (int q = 0; q < w; q++)
            t[q] += t[q + w];
    return t[0];
}

/* Returns 0, or -1 if the work buffer could not be allocated (nothing is changed then).
 * w_predict may be NULL (updates only; out is not written). */
int mce_rls_block(real *restrict S, const real *restrict w_update, const real *restrict y,
                  const real *restrict w_predict, real *restrict out, long B, long k,
                  long wu_sb, long wu_sf, long y_sb, long wp_sb, long wp_sf,
                  const double *restrict scales, double lam)
{
    if (B <= 0 || k <= 0)
        return 0;
    vec *s = aligned_alloc(64, sizeof(vec) * (size_t)(M * NV + NV));
    if (!s)
        return -1;
    /* regressor rows padded with zeros: the dots below run over whole vectors */
    real *wrow = (real *)(s + M * NV);
    memset(s, 0, sizeof(vec) * (size_t)(M * NV + NV));
    const long lines = ((long)sizeof(real) * M * M + 63) / 64, per = (lines + k - 1) / k;

    for (long b = 0; b < B; b++) {
        real *restrict Sb = S + b * M * M;
        const real *W = w_update + b * wu_sb, *yb = y + b * y_sb;
        for (int i = 0; i < M; i++)
            memcpy(s + i * NV, Sb + (long)i * M, sizeof(real) * M);

        /* g = w_0^T [P_s | a] over the first n rows; two accumulators halve the add chain */
        vec g[NV], h[NV];
        ROW { g[v] = (vec){0}; h[v] = (vec){0}; }
        for (int i = 0; i + 1 < NREG; i += 2)
            ROW {
                g[v] += W[i] * s[i * NV + v];
                h[v] += W[i + 1] * s[(i + 1) * NV + v];
            }
        if (NREG % 2)
            ROW g[v] += W[NREG - 1] * s[(NREG - 1) * NV + v];
        ROW g[v] += h[v];

        for (long j = 0; j < k; j++) {
            /* the next filter's state is fetched while this one computes */
            if (b + 1 < B) {
                const char *next = (const char *)(Sb + M * M);
                for (long q = j * per; q < (j + 1) * per && q < lines; q++)
                    __builtin_prefetch(next + 64 * q, 1, 3);
            }
            const real sc = (real)scales[j];
            memcpy(wrow, W + j * wu_sf, sizeof(real) * NREG);
            const real wta = g[NREG / VLEN][NREG % VLEN];          /* w^T a: a priori prediction */
            vec acc = (vec){0};
            ROW acc += ((const vec *)wrow)[v] * g[v];
            /* acc also holds wrow[n] * w^T a, and wrow[n] is the zero padding */
            const real den = (real)lam + sc * hsum(acc);
            const real c = SQRT(sc / den);
            const real err = yb[j] - wta;
            /* g = [h, -err c] with h = c w^T P_s: then S -= g g^T is the whole update */
            ROW g[v] *= c;
            g[NREG / VLEN][NREG % VLEN] = -err * c;
            real gs[MP];
            memcpy(gs, g, sizeof gs);
            /* the update, fused with the next frame's g (the last frame computes a spare one) */
            const real *wn = W + (j + 1 < k ? j + 1 : j) * wu_sf;
            vec a0[NV], a1[NV];
            ROW { a0[v] = (vec){0}; a1[v] = (vec){0}; }
            for (int i = 0; i + 1 < NREG; i += 2)
                ROW {
                    const vec r0 = s[i * NV + v] - gs[i] * g[v];
                    const vec r1 = s[(i + 1) * NV + v] - gs[i + 1] * g[v];
                    s[i * NV + v] = r0;
                    s[(i + 1) * NV + v] = r1;
                    a0[v] += wn[i] * r0;
                    a1[v] += wn[i + 1] * r1;
                }
            if (NREG % 2)
                ROW {
                    const vec r0 = s[(NREG - 1) * NV + v] - gs[NREG - 1] * g[v];
                    s[(NREG - 1) * NV + v] = r0;
                    a0[v] += wn[NREG - 1] * r0;
                }
            ROW s[NREG * NV + v] -= gs[NREG] * g[v];   /* the a row */
            if (w_predict) {
                memcpy(wrow, w_predict + b * wp_sb + j * wp_sf, sizeof(real) * NREG);
                vec p = (vec){0};
                ROW p += s[NREG * NV + v] * ((const vec *)wrow)[v];
                out[b * k + j] = hsum(p);
            }
            ROW g[v] = a0[v] + a1[v];
        }
        for (int i = 0; i < M; i++)
            memcpy(Sb + (long)i * M, s + i * NV, sizeof(real) * M);
    }
    free(s);
    return 0;
}

/* One grid row's regressors (see mce_regressors); inlined with s a constant, so the s-long
 * runs become a few moves instead of loops of unknown length. */
static inline __attribute__((always_inline)) void
regressor_row(const real *restrict F, real *restrict o, long T, long n, long m, long s, long Q)
{
    const long K = T - Q + 1, mm = m * m;
    (void)T;
    for (long j = 0; j < n; j++)
        for (long kk = 0; kk < K; kk++)
            for (long q = 0; q < Q; q++) {
                const real *src = F + (kk + Q - 1 - q) * mm + j;
                for (long a = 0; a < s; a++, o += s)
                    for (long b = 0; b < s; b++)
                        o[b] = src[a * m + b];
            }
}

/* Point-major regressors of rows row0 .. row1 - 1 of the (R n) grid rows, from zero-padded
 * frames (R, T, m, m), m = n + s - 1, into out (R, n n, K, NREG), K = T - Q + 1: entry
 * [r, i n + j, kk, (q s + a) s + b] = padded[r, kk + Q - 1 - q, i + a, j + b]. Writing the
 * output in order while the s rows of T frames a grid row needs stay in cache is what the
 * torch path (tap-major copies, then a strided transpose) cannot do. Returns 0, or -1 if
 * Q s^2 is not NREG. */
int mce_regressors(const real *restrict padded, real *restrict out, long R, long T, long n,
                   long s, long Q, long row0, long row1)
{
    const long m = n + s - 1, K = T - Q + 1;
    if (Q * s * s != NREG || row1 > R * n)
        return -1;
    for (long ri = row0; ri < row1; ri++) {
        const real *F = padded + (ri / n) * T * m * m + (ri % n) * m;
        real *o = out + ri * n * K * NREG;
        switch (s) {
        case 1: regressor_row(F, o, T, n, m, 1, Q); break;
        case 3: regressor_row(F, o, T, n, m, 3, Q); break;
        case 5: regressor_row(F, o, T, n, m, 5, Q); break;
        default: regressor_row(F, o, T, n, m, s, Q);
        }
    }
    return 0;
}

/* Batched matrix-vector products that round as torch.bmm does here (MKL_CBWR=COMPATIBLE):
 * each sum in index order, each product rounded before its add, so no FMA contraction (the
 * rest of the file is compiled with -ffp-contract=fast). torch.bmm spends microseconds per
 * filter on these 16 x 45 products; here they run at the speed of reading the regressors. */
#if defined(__clang__)
#define NO_CONTRACT _Pragma("clang fp contract(off)")
#define NO_CONTRACT_ATTR
#else
#define NO_CONTRACT
#define NO_CONTRACT_ATTR __attribute__((optimize("fp-contract=off")))
#endif

/* out[b, r] = sum_i A[b, r, i] x[b, i], i = 0 .. cols - 1 in order (A's last axis contiguous). */
NO_CONTRACT_ATTR int mce_matvec(const real *restrict A, const real *restrict x,
                                real *restrict out, long B, long rows, long cols, long a_sb,
                                long a_sr, long x_sb, long o_sb)
{
    NO_CONTRACT
    enum { CHUNK = 32 };
    for (long b = 0; b < B; b++) {
        const real *Ab = A + b * a_sb, *xb = x + b * x_sb;
        for (long r0 = 0; r0 < rows; r0 += CHUNK) {
            const long nr = rows - r0 < CHUNK ? rows - r0 : CHUNK;
            real acc[CHUNK];
            for (long r = 0; r < nr; r++)
                acc[r] = Ab[(r0 + r) * a_sr] * xb[0];
            for (long i = 1; i < cols; i++)
                for (long r = 0; r < nr; r++) {
                    const real p = Ab[(r0 + r) * a_sr + i] * xb[i];
                    acc[r] = acc[r] + p;
                }
            for (long r = 0; r < nr; r++)
                out[b * o_sb + r0 + r] = acc[r];
        }
    }
    return 0;
}

/* out[b, i] = sum_t A[b, t, i] x[b, t], t = 0 .. rows - 1 in order: the transposed product
 * (the moments' c = W^T y), vectorised along i (A's last axis contiguous, out contiguous). */
NO_CONTRACT_ATTR int mce_matvec_t(const real *restrict A, const real *restrict x,
                                  real *restrict out, long B, long rows, long cols, long a_sb,
                                  long a_sr, long x_sb, long o_sb)
{
    NO_CONTRACT
    for (long b = 0; b < B; b++) {
        const real *Ab = A + b * a_sb, *xb = x + b * x_sb;
        real *restrict ob = out + b * o_sb;
        for (long i = 0; i < cols; i++)
            ob[i] = Ab[i] * xb[0];
        for (long t = 1; t < rows; t++)
            for (long i = 0; i < cols; i++) {
                const real p = Ab[t * a_sr + i] * xb[t];
                ob[i] = ob[i] + p;
            }
    }
    return 0;
}

/* Lagged cross-products of whole frames, the batch fits' training moments
 * (mcengine/predictors/lagmoments.py): for every plane rk = r * K + c of acc (R, K, n, n)
 * contiguous, and u = u0 .. u1 - 1 in order,
 *     acc[r, c, y, x] += F[r, u, pad + y, pad + x] * F[r, u - lag[c], pad + y + dy[c], pad + x + dx[c]]
 * with F (R, T, m, m) contiguous, m = n + 2 pad; each product rounded before its add (no FMA
 * contraction), so the torch path in lagmoments.py gives the same bits. Planes rk0 .. rk1 - 1
 * only (the caller shares planes out to threads); an element's sums do not depend on that. */
NO_CONTRACT_ATTR int mce_lag_sums(const real *restrict F, real *restrict acc, long T, long n,
                                  long pad, long u0, long u1, long K, const long *restrict dy,
                                  const long *restrict dx, const long *restrict lag, long rk0,
                                  long rk1)
{
    NO_CONTRACT
    const long m = n + 2 * pad;
    for (long rk = rk0; rk < rk1; rk++) {
        const long r = rk / K, c = rk % K;
        if (u0 - lag[c] < 0 || u1 > T || pad + dy[c] < 0 || pad + dx[c] < 0
                || dy[c] > pad || dx[c] > pad)
            return -1;
        real *restrict A = acc + rk * n * n;
        const real *Fr = F + r * T * m * m;
        const long shift = -lag[c] * m * m + dy[c] * m + dx[c];
        /* row by row: a row of sums stays in registers / L1 across the frames */
        for (long y = 0; y < n; y++) {
            real *restrict Ay = A + y * n;
            for (long u = u0; u < u1; u++) {
                const real *ay = Fr + u * m * m + (pad + y) * m + pad, *by = ay + shift;
                for (long x = 0; x < n; x++) {
                    const real p = ay[x] * by[x];
                    Ay[x] = Ay[x] + p;
                }
            }
        }
    }
    return 0;
}

/* Certified LDL^T solves of S symmetric n x n systems (the batch fits' least squares;
 * mcengine/predictors/lagmoments.py has the argument and the torch path with the same bits).
 * Per filter, with A = C on the active taps (act 0/1) and the identity on the others:
 *   A = L D L^T right-looking (unit L; each entry's updates in column order), X = L^-1 by
 *   forward substitution, tr = sum over active (k, q) of X_kq^2 / D_k (rows accumulated per
 *   column, then the columns in order) = trace of C_act^-1, t = trace of C_act; if every
 *   D_k > 0 and 1 / tr > rcond * t, every eigenvalue of C_act is above the cut: a = X^T D^-1 X c
 *   on the active taps, ok = 1; otherwise ok = 0, a = 0, for the caller's eigen-pseudo-inverse.
 *   Only + - * / (no square root: torch's is not correctly rounded), each product rounded
 *   before its add (no FMA). Always double.
 * Layout: tap-major, C (n, n, S), c, act and a (n, S): DV consecutive filters fill the lanes
 * of one vector, so every step is a whole-vector operation whatever n (lanes are independent:
 * a filter's bits do not depend on its neighbours, on S or on the groups g0 .. g1 - 1 given). */
enum { DV = 8 };
typedef double dvec __attribute__((vector_size(DV * sizeof(double))));
typedef long lvec __attribute__((vector_size(DV * sizeof(long))));

NO_CONTRACT_ATTR int mce_psd_solve(const double *restrict C, const double *restrict c,
                                   const double *restrict act, double *restrict a,
                                   unsigned char *restrict ok, long n, long S, double rcond,
                                   long g0, long g1)
{
    NO_CONTRACT
    dvec *L = aligned_alloc(64, sizeof(dvec) * (size_t)(2 * n * n + 6 * n));
    if (!L)
        return -1;
    dvec *X = L + n * n, *z = X + n * n, *acc = z + n, *cv = acc + n, *w = cv + n,
         *D = w + n, *ab = D + n;
    const dvec zero = {0}, one = zero + 1.0;
    for (long g = g0; g < g1; g++) {
        const long b = g * DV, nb = S - b < DV ? S - b : DV;
        for (long i = 0; i < n; i++) {                   /* lanes past S: A = I, c = 0 */
            dvec v = one;
            memcpy(&v, act + i * S + b, sizeof(double) * nb);
            ab[i] = v;
            v = zero;
            memcpy(&v, c + i * S + b, sizeof(double) * nb);
            cv[i] = ab[i] * v;
        }
        dvec t = zero;
        for (long i = 0; i < n; i++) {
            for (long j = 0; j < n; j++) {
                dvec v = i == j ? one : zero;
                memcpy(&v, C + (i * n + j) * S + b, sizeof(double) * nb);
                L[i * n + j] = ab[i] * ab[j] * v;
            }
            t = t + L[i * n + i];
            L[i * n + i] = L[i * n + i] + (one - ab[i]);
        }
        lvec good = (lvec)(zero == zero);
        for (long j = 0; j < n; j++) {                  /* right-looking L D L^T */
            const dvec d = L[j * n + j];
            good = good & (lvec)(d > zero);
            D[j] = d;
            for (long i = j + 1; i < n; i++) {
                w[i] = L[i * n + j];
                L[i * n + j] = w[i] / d;
            }
            for (long i = j + 1; i < n; i++) {
                const dvec lij = L[i * n + j];
                dvec *Li = L + i * n;
                for (long k = j + 1; k <= i; k++) {
                    const dvec p = lij * w[k];
                    Li[k] = Li[k] - p;
                }
            }
        }
        for (long i = 0; i < n * n; i++)                 /* X = L^-1 (unit lower) */
            X[i] = zero;
        for (long i = 0; i < n; i++)
            X[i * n + i] = one;
        for (long j = 0; j < n; j++) {
            const dvec *Xj = X + j * n;
            for (long i = j + 1; i < n; i++) {
                const dvec lij = L[i * n + j];
                dvec *Xi = X + i * n;
                for (long q = 0; q <= j; q++) {
                    const dvec p = lij * Xj[q];
                    Xi[q] = Xi[q] - p;
                }
            }
        }
        for (long q = 0; q < n; q++)
            acc[q] = zero;
        for (long k = 0; k < n; k++)
            for (long q = 0; q < n; q++) {
                const dvec x = ab[k] * ab[q] * X[k * n + q];
                const dvec p = x * x / D[k];
                acc[q] = acc[q] + p;
            }
        dvec tr = zero;
        for (long q = 0; q < n; q++)
            tr = tr + acc[q];
        good = good & (lvec)(one / tr > rcond * t);
        for (long i = 0; i < n; i++)
            z[i] = zero;
        for (long j = 0; j < n; j++)                    /* z = X c, column after column */
            for (long i = 0; i < n; i++) {
                const dvec p = X[i * n + j] * cv[j];
                z[i] = z[i] + p;
            }
        for (long i = 0; i < n; i++)
            z[i] = z[i] / D[i];
        for (long q = 0; q < n; q++)
            acc[q] = zero;
        for (long i = 0; i < n; i++)                    /* a = X^T z, row after row */
            for (long q = 0; q < n; q++) {
                const dvec p = X[i * n + q] * z[i];
                acc[q] = acc[q] + p;
            }
        for (long q = 0; q < n; q++) {
            const dvec out = (dvec)((lvec)(ab[q] * acc[q]) & good);   /* 0 where not ok */
            memcpy(a + q * S + b, &out, sizeof(double) * nb);
        }
        for (long l = 0; l < nb; l++)
            ok[b + l] = good[l] != 0;
    }
    free(L);
    return 0;
}

/* Predictions a^T w(t) of every point straight from the padded frames, without the regressor
 * block: out[r, j, y, x] = sum_i A[r, i, y, x] * F[r, j0 + j - q_i, pad + y + a_i - h,
 * pad + x + b_i - h] for taps i = q s^2 + a s + b in index order, the first product the
 * start of the sum, each product rounded before its add: the bits of mce_matvec on the
 * gathered regressors. F (R, T, m, m), m = n + 2 pad; A tap-major (R, s^2 Q, n, n);
 * out (R, k, n, n); all contiguous. Rows rk0 .. rk1 - 1 of the R * n (realisation, row) pairs. */
NO_CONTRACT_ATTR int mce_apply_frames(const real *restrict F, const real *restrict A,
                                      real *restrict out, long T, long n, long pad, long s,
                                      long Q, long j0, long k, long rk0, long rk1)
{
    NO_CONTRACT
    const long m = n + 2 * pad, h = s / 2, N = s * s * Q;
    if (s < 1 || s % 2 != 1 || h > pad || j0 - (Q - 1) < 0 || j0 + k > T || N > 1024)
        return -1;
    long off[1024];                     /* tap i's place relative to the point's newest value */
    for (long i = 0; i < N; i++)
        off[i] = -(i / (s * s)) * m * m + ((i / s) % s - h) * m + (i % s - h);
    for (long rk = rk0; rk < rk1; rk++) {
        const long r = rk / n, y = rk % n;
        const real *Fr = F + r * T * m * m, *Ar = A + r * N * n * n + y * n;
        for (long j = 0; j < k; j++) {
            const real *f0 = Fr + (j0 + j) * m * m + (pad + y) * m + pad;
            real *o = out + ((r * k + j) * n + y) * n;
            long x = 0;
            for (; x + VLEN <= n; x += VLEN) {  /* a vector of points in registers over the taps */
                vec acc, fv, cv;
                memcpy(&fv, f0 + off[0] + x, sizeof fv);
                memcpy(&cv, Ar + x, sizeof cv);
                acc = fv * cv;
                for (long i = 1; i < N; i++) {
                    memcpy(&fv, f0 + off[i] + x, sizeof fv);
                    memcpy(&cv, Ar + i * n * n + x, sizeof cv);
                    const vec p = fv * cv;
                    acc = acc + p;
                }
                memcpy(o + x, &acc, sizeof acc);
            }
            for (; x < n; x++) {
                real acc = f0[off[0] + x] * Ar[x];
                for (long i = 1; i < N; i++) {
                    const real p = f0[off[i] + x] * Ar[i * n * n + x];
                    acc = acc + p;
                }
                o[x] = acc;
            }
        }
    }
    return 0;
}

/* Shift-invariant predictions from the padded frames: out[r, j, y, x] = sum_i a[r, j, i] *
 * F[r, j0 + j - q_i, pad + y + a_i - h, pad + x + b_i - h] (one coefficient vector per
 * realisation and frame, taps i = q s^2 + a s + b in index order, the first product the start
 * of the sum, each product rounded before its add). F (R, T, m, m), m = n + 2 pad; a (R, k, N);
 * out (R, k, n, n); all contiguous. Rows rk0 .. rk1 - 1 of the R * n (realisation, row) pairs. */
NO_CONTRACT_ATTR int mce_stencil(const real *restrict F, const real *restrict coef,
                                 real *restrict out, long T, long n, long pad, long s, long Q,
                                 long j0, long k, long rk0, long rk1)
{
    NO_CONTRACT
    const long m = n + 2 * pad, h = s / 2, N = s * s * Q;
    if (s < 1 || s % 2 != 1 || h > pad || j0 - (Q - 1) < 0 || j0 + k > T || N > 1024)
        return -1;
    long off[1024];
    for (long i = 0; i < N; i++)
        off[i] = -(i / (s * s)) * m * m + ((i / s) % s - h) * m + (i % s - h);
    for (long rk = rk0; rk < rk1; rk++) {
        const long r = rk / n, y = rk % n;
        const real *Fr = F + r * T * m * m;
        for (long j = 0; j < k; j++) {
            const real *cj = coef + (r * k + j) * N;
            const real *f0 = Fr + (j0 + j) * m * m + (pad + y) * m + pad;
            real *o = out + ((r * k + j) * n + y) * n;
            long x = 0;
            for (; x + VLEN <= n; x += VLEN) {
                vec acc, fv;
                memcpy(&fv, f0 + off[0] + x, sizeof fv);
                acc = fv * cj[0];
                for (long i = 1; i < N; i++) {
                    memcpy(&fv, f0 + off[i] + x, sizeof fv);
                    const vec p = fv * cj[i];
                    acc = acc + p;
                }
                memcpy(o + x, &acc, sizeof acc);
            }
            for (; x < n; x++) {
                real acc = f0[off[0] + x] * cj[0];
                for (long i = 1; i < N; i++) {
                    const real p = f0[off[i] + x] * cj[i];
                    acc = acc + p;
                }
                o[x] = acc;
            }
        }
    }
    return 0;
}

/* Batched float32 products C = A B of row-major matrices, A (M, P), B (P, N), C (M, N) per
 * batch entry (entry strides sA, sB, sC in elements): every entry summed over p = 0 .. P - 1
 * in order, the first product the start of the sum, each product rounded before its add. So
 * the bits depend on neither the CPU nor the vector width nor how the rows are shared out
 * (MKL's products change with its code path and version). Used by the spectral screens
 * (mcengine/turbulence/spectral.py), independent of REAL. Rows rw0 .. rw1 - 1 of the batch *
 * M (entry, row) pairs; four rows by 32 columns at a time, eight vector sums. */
typedef float f16v __attribute__((vector_size(64)));

/* One block of ROWS rows by W columns (W a multiple of 16): B row p at BP + p * LDB, the A
 * entry of row r and inner index p AV(r, p); the sums go to C row r at CP + r * N, their
 * first WIDTH columns (W, or fewer for the last columns). */
#define GEMM_COLS(W, ROWS, AV, BP, LDB, CP, WIDTH)                                             \
    do {                                                                                       \
        f16v acc[ROWS][W / 16], bv[W / 16];                                                    \
        for (int q = 0; q < W / 16; q++)                                                       \
            memcpy(&bv[q], (BP) + 16 * q, sizeof bv[q]);                                       \
        for (int r = 0; r < ROWS; r++)                                                         \
            for (int q = 0; q < W / 16; q++)                                                   \
                acc[r][q] = AV(r, 0) * bv[q];                                                  \
        for (long p = 1; p < P; p++) {                                                         \
            for (int q = 0; q < W / 16; q++)                                                   \
                memcpy(&bv[q], (BP) + p * (LDB) + 16 * q, sizeof bv[q]);                       \
            for (int r = 0; r < ROWS; r++)                                                     \
                for (int q = 0; q < W / 16; q++) {                                             \
                    const f16v t = AV(r, p) * bv[q];                                           \
                    acc[r][q] = acc[r][q] + t;                                                 \
                }                                                                              \
        }                                                                                      \
        for (int r = 0; r < ROWS; r++) {                                                       \
            float row_[W];                                                                     \
            memcpy(row_, acc[r], sizeof row_);                                                 \
            memcpy((CP) + r * N, row_, sizeof(float) * (WIDTH));                               \
        }                                                                                      \
    } while (0)

/* The rows rw0 .. rw1 - 1 of the batch * M (entry, row) pairs, four at a time, with the A
 * entries of row r at inner index p given by AV(r, p) after SETUP(r, row) has run for each of
 * the block's rows (row = the row's index in its entry); fewer than four rows one by one
 * (ONE_ROW(0, p): row r0's entries). The last N mod 16 columns are copied once per entry into
 * zero-padded rows of 16 (tail, P x 16) and summed the same way: the same sums. */
#define GEMM_ROWS(SETUP, AV)                                                                   \
    const long w_ = N % 16, full_ = N - w_;                                                    \
    float *tail = w_ ? aligned_alloc(64, sizeof(float) * 16 * (size_t)P) : NULL;               \
    if (w_ && !tail)                                                                           \
        return -1;                                                                             \
    if (tail)                                                                                  \
        memset(tail, 0, sizeof(float) * 16 * (size_t)P);                                       \
    long tail_e = -1;                                                                          \
    for (long rw = rw0; rw < rw1;) {                                                           \
        const long e = rw / M, i = rw % M;                                                     \
        const long left = (M - i) < (rw1 - rw) ? (M - i) : (rw1 - rw);                         \
        const long rows = left < 4 ? left : 4;                                                 \
        const float *Bb = B + e * sB;                                                          \
        float *Ce = C + e * sC + i * N;                                                        \
        for (int r = 0; r < rows; r++)                                                         \
            SETUP(r, i + r);                                                                   \
        if (tail && tail_e != e) {                                                             \
            for (long p = 0; p < P; p++)                                                       \
                memcpy(tail + 16 * p, Bb + p * N + full_, sizeof(float) * w_);                 \
            tail_e = e;                                                                        \
        }                                                                                      \
        if (rows == 4) {                                                                       \
            long j = 0;                                                                        \
            for (; j + 32 <= full_; j += 32)                                                   \
                GEMM_COLS(32, 4, AV, Bb + j, N, Ce + j, 32);                                   \
            for (; j < full_; j += 16)                                                         \
                GEMM_COLS(16, 4, AV, Bb + j, N, Ce + j, 16);                                   \
            if (tail)                                                                          \
                GEMM_COLS(16, 4, AV, tail, 16, Ce + full_, w_);                                \
        } else {                                                                               \
            for (int r0 = 0; r0 < rows; r0++) {                                                \
                for (long j = 0; j < full_; j += 16)                                           \
                    GEMM_COLS(16, 1, ONE_ROW, Bb + j, N, Ce + r0 * N + j, 16);                 \
                if (tail)                                                                      \
                    GEMM_COLS(16, 1, ONE_ROW, tail, 16, Ce + r0 * N + full_, w_);              \
            }                                                                                  \
        }                                                                                      \
        rw += rows;                                                                            \
    }                                                                                          \
    free(tail);

/* Real A (M, P) rows. */
#define REAL_SETUP(r, row) (arow[r] = A + e * sA + (row) * P)
#define REAL_AV(r, p) (arow[r][p])

NO_CONTRACT_ATTR int mce_gemm(const float *restrict A, const float *restrict B,
                              float *restrict C, long M, long N, long P, long sA, long sB,
                              long sC, long rw0, long rw1)
{
    NO_CONTRACT
    if (M < 1 || N < 1 || P < 1)
        return -1;
    const float *arow[4];
#define ONE_ROW(r, p) REAL_AV(r0, p)
    GEMM_ROWS(REAL_SETUP, REAL_AV)
#undef ONE_ROW
    return 0;
}

/* The same product with A = [[Re Z, -Im Z], [Im Z, Re Z]] (2K, 2K) read from complex Z (K, K)
 * stored interleaved (re, im), entry stride sA floats, never written out: M = 2K, P = 2K.
 * Row i < K (the real part of row i of Z X) takes Re Z[i, p] for p < K, then -Im Z[i, p - K];
 * row K + i takes Im Z[i, p], then Re Z[i, p - K] (a product with -x is minus the product with
 * x, exactly). */
#define CPLX_SETUP(r, row)                                                                     \
    do {                                                                                       \
        const long part = (row) >= K, b = (row) - part * K;                                    \
        const float *zr = A + e * sA + 2 * b * K;                                              \
        first[r] = zr + part;                                                                  \
        second[r] = zr + 1 - part;                                                             \
        sign[r] = part ? 1.0f : -1.0f;                                                         \
    } while (0)
#define CPLX_AV(r, p) ((p) < K ? first[r][2 * (p)] : sign[r] * second[r][2 * ((p) - K)])

NO_CONTRACT_ATTR int mce_gemm_complex(const float *restrict A, const float *restrict B,
                                      float *restrict C, long K, long N, long sA, long sB,
                                      long sC, long rw0, long rw1)
{
    NO_CONTRACT
    if (K < 1 || N < 1)
        return -1;
    const long M = 2 * K, P = 2 * K;
    const float *first[4], *second[4];
    float sign[4];
#define ONE_ROW(r, p) CPLX_AV(r0, p)
    GEMM_ROWS(CPLX_SETUP, CPLX_AV)
#undef ONE_ROW
    return 0;
}
