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

/* The machine's own vector, for kernels whose lanes never mix (each output element its own
 * sum in a stated order, so the width changes no bit): a generic vector wider than the
 * registers (vec on AVX2) is split by the compiler through the stack, several times slower. */
#if defined(__AVX512F__)
#define NATIVE_BYTES 64
#else
#define NATIVE_BYTES 32
#endif
typedef real nvec __attribute__((vector_size(NATIVE_BYTES)));
enum { NL = NATIVE_BYTES / sizeof(real), NB = 4 };  /* lanes per vector; vectors per block */
#define EACH _Pragma("GCC unroll 4") for (int b = 0; b < NB; b++)

/* Rows are NV vectors: unrolled, the per-row vectors (g and the accumulators) live in registers
 * where there are 32 of 64 bytes (AVX-512); elsewhere the recursion runs a column of vectors at
 * a time, the same operations on every element in the same order (so the same bits). */
#if defined(__AVX512F__)
#define ROWS_IN_REGISTERS 1
#else
#define ROWS_IN_REGISTERS 0
#endif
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

/* Where a filter's regressors are read from when they are not handed over as a block: the
 * zero-padded masked frames F (R, T, m, m) contiguous, m = nside + s - 1, T = Q - 1 + d + k,
 * filter b of the call being point b0 + b of the (R nside^2) realisation-major points. */
struct frames {
    const real *F;
    long b0, T, m, nside, s, Q, d;
};

/* Filter b's d + k regressor rows into w, row kk at w + kk MP: entry (q s + a) s + c is
 * F[r, kk + Q - 1 - q, i + a, x + c] for point (i, x) of realisation r, the entries of
 * mce_regressors' block (a copy: the same values, so the same bits downstream). Inlined with
 * s a constant (see gather), so that an s-long run is a few moves, not a call of memcpy (which
 * GCC makes of a copy loop of unknown length: 510 calls per filter and block at s3t5). */
static inline __attribute__((always_inline)) void
gather_rows(const real *restrict base, long rows, long m, long s, long Q, real *restrict w)
{
    for (long kk = 0; kk < rows; kk++)
        for (long q = 0; q < Q; q++) {
            const real *f = base + (kk + Q - 1 - q) * m * m;
            real *o = w + kk * MP + q * s * s;
            for (long a = 0; a < s; a++)
                for (long c = 0; c < s; c++)
                    o[a * s + c] = f[a * m + c];
        }
}

static void gather(const struct frames *fr, long b, long k, real *restrict w)
{
    const long nn = fr->nside * fr->nside, g = fr->b0 + b, r = g / nn, p = g % nn;
    const long i = p / fr->nside, x = p % fr->nside, m = fr->m;
    const real *base = fr->F + (r * fr->T * m + i) * m + x;
    switch (fr->s) {
    case 1: gather_rows(base, fr->d + k, m, 1, fr->Q, w); break;
    case 3: gather_rows(base, fr->d + k, m, 3, fr->Q, w); break;
    case 5: gather_rows(base, fr->d + k, m, 5, fr->Q, w); break;
    default: gather_rows(base, fr->d + k, m, fr->s, fr->Q, w);
    }
}

/* The buffer gather fills for k frames: rows MP long and zero-padded, so a dot over whole
 * vectors reads them in place. NULL if it could not be allocated. */
static real *gather_buffer(const struct frames *fr, long k)
{
    const size_t bytes = sizeof(real) * (size_t)((fr->d + k) * MP);
    real *w = aligned_alloc(64, (bytes + 63) / 64 * 64);
    if (w)
        memset(w, 0, bytes);
    return w;
}

/* Filter b's update rows *W and prediction rows *WP (NULL: no predictions): gathered into
 * wloc from the frames with fr, else read from the caller's blocks. */
static void filter_rows(const struct frames *fr, long b, long k, real *wloc,
                        const real *w_update, long wu_sb, const real *w_predict, long wp_sb,
                        const real **W, const real **WP)
{
    if (fr) {
        gather(fr, b, k, wloc);
        *W = wloc;
        *WP = wloc + fr->d * MP;
    } else {
        *W = w_update + b * wu_sb;
        *WP = w_predict ? w_predict + b * wp_sb : NULL;
    }
}

static inline nvec nload(const real *p)
{
    nvec v;
    memcpy(&v, p, sizeof v);
    return v;
}

static inline void nstore(real *p, nvec v)
{
    memcpy(p, &v, sizeof v);
}

/* len (a compile-time constant: M for a state row, NREG for a regressor row) entries as
 * native vectors and the last len mod NL one by one: a call of memcpy (what GCC makes of a
 * copy of a few hundred bytes) cost more than the copy, twice per frame and 92 times per
 * filter and block. */
static inline __attribute__((always_inline)) void copy_vals(real *restrict dst,
                                                            const real *restrict src, int len)
{
    int e = 0;
    _Pragma("GCC unroll 16") for (; e + NL <= len; e += NL)
        nstore(dst + e, nload(src + e));
    for (; e < len; e++)
        dst[e] = src[e];
}

#if ROWS_IN_REGISTERS
/* mce_rls_block's recursion; with fr, each filter's rows gathered from the frames instead
 * (mce_rls_frames). */
static int rls_run(real *restrict S, const real *restrict w_update, const real *restrict y,
                   const real *restrict w_predict, real *restrict out, long B, long k,
                   long wu_sb, long wu_sf, long y_sb, long wp_sb, long wp_sf,
                   const double *restrict scales, double lam, const struct frames *fr)
{
    if (B <= 0 || k <= 0)
        return 0;
    real *wloc = NULL;
    if (fr) {
        if (!(wloc = gather_buffer(fr, k)))
            return -1;
        wu_sf = wp_sf = MP;
    }
    vec *s = aligned_alloc(64, sizeof(vec) * (size_t)(M * NV + NV));
    if (!s) {
        free(wloc);
        return -1;
    }
    /* regressor rows padded with zeros: the dots below run over whole vectors */
    real *wrow = (real *)(s + M * NV);
    memset(s, 0, sizeof(vec) * (size_t)(M * NV + NV));
    const long lines = ((long)sizeof(real) * M * M + 63) / 64, per = (lines + k - 1) / k;

    for (long b = 0; b < B; b++) {
        real *restrict Sb = S + b * M * M;
        const real *W, *WP, *yb = y + b * y_sb;
        filter_rows(fr, b, k, wloc, w_update, wu_sb, w_predict, wp_sb, &W, &WP);
        for (int i = 0; i < M; i++)
            copy_vals((real *)(s + i * NV), Sb + (long)i * M, M);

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
            copy_vals(wrow, W + j * wu_sf, NREG);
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
            if (WP) {
                copy_vals(wrow, WP + j * wp_sf, NREG);
                vec p = (vec){0};
                ROW p += s[NREG * NV + v] * ((const vec *)wrow)[v];
                out[b * k + j] = hsum(p);
            }
            ROW g[v] = a0[v] + a1[v];
        }
        for (int i = 0; i < M; i++)
            copy_vals(Sb + (long)i * M, (const real *)(s + i * NV), M);
    }
    free(s);
    free(wloc);
    return 0;
}
#else
/* The same recursion, operation for operation, on machines without 32 registers of 64 bytes:
 * the compiler splits a 64-byte vector into narrower ones through the stack, so here every
 * lane-wise step runs on the machine's own vectors (NH of them per 64-byte vector, the state's
 * layout unchanged) a column at a time (g's column and its two sums stay in registers; a
 * column's next g needs only that column), and the two lane-mixing steps (the dots' 64-byte
 * lanes summed by hsum) gather the halves back into the 64-byte vector first. Same bits. */
enum { NH = 64 / NATIVE_BYTES, NVN = NV * NH };

/* hsum of the 64-byte lanes of sum_v x[v] * y[v], the products added in v order per lane */
static inline real ndot(const real *restrict x, const real *restrict y)
{
    nvec acc[NH];
    for (int h = 0; h < NH; h++) {
        acc[h] = (nvec){0};
        for (int v = 0; v < NV; v++)
            acc[h] += nload(x + (v * NH + h) * NL) * nload(y + (v * NH + h) * NL);
    }
    /* hsum's tree, kept in registers: its levels with w >= NL add whole native vectors (lane q
     * of half h + m onto lane q of half h), the rest run within the first; the 64-byte vector
     * went through the stack on every frame's critical path */
    for (int m = NH / 2; m >= 1; m /= 2)
        for (int h = 0; h < m; h++)
            acc[h] += acc[h + m];
    real t[NL];
    memcpy(t, &acc[0], sizeof t);
    for (int w = NL / 2; w >= 1; w /= 2)
        for (int q = 0; q < w; q++)
            t[q] += t[q + w];
    return t[0];
}

static int rls_run(real *restrict S, const real *restrict w_update, const real *restrict y,
                   const real *restrict w_predict, real *restrict out, long B, long k,
                   long wu_sb, long wu_sf, long y_sb, long wp_sb, long wp_sf,
                   const double *restrict scales, double lam, const struct frames *fr)
{
    if (B <= 0 || k <= 0)
        return 0;
    real *wloc = NULL;
    if (fr) {
        if (!(wloc = gather_buffer(fr, k)))
            return -1;
        wu_sf = wp_sf = MP;
    }
    vec *sv = aligned_alloc(64, sizeof(vec) * (size_t)(M * NV + 3 * NV));
    if (!sv) {
        free(wloc);
        return -1;
    }
    real *s = (real *)sv;                              /* row i at s + i * MP */
    real *wrow = s + M * MP, *g = wrow + MP, *gs = g + MP;
    memset(sv, 0, sizeof(vec) * (size_t)(M * NV + 3 * NV));
    const long lines = ((long)sizeof(real) * M * M + 63) / 64, per = (lines + k - 1) / k;

    for (long b = 0; b < B; b++) {
        real *restrict Sb = S + b * M * M;
        const real *W, *WP, *yb = y + b * y_sb;
        filter_rows(fr, b, k, wloc, w_update, wu_sb, w_predict, wp_sb, &W, &WP);
        for (int i = 0; i < M; i++)
            copy_vals(s + i * MP, Sb + (long)i * M, M);

        /* g = w_0^T [P_s | a] over the first n rows; two accumulators halve the add chain */
        for (int u = 0; u < NVN; u++) {
            nvec gv = (nvec){0}, hv = (nvec){0};
            for (int i = 0; i + 1 < NREG; i += 2) {
                gv += W[i] * nload(s + i * MP + u * NL);
                hv += W[i + 1] * nload(s + (i + 1) * MP + u * NL);
            }
            if (NREG % 2)
                gv += W[NREG - 1] * nload(s + (NREG - 1) * MP + u * NL);
            nstore(g + u * NL, gv + hv);
        }

        for (long j = 0; j < k; j++) {
            if (b + 1 < B) {
                const char *next = (const char *)(Sb + M * M);
                for (long q = j * per; q < (j + 1) * per && q < lines; q++)
                    __builtin_prefetch(next + 64 * q, 1, 3);
            }
            const real sc = (real)scales[j];
            const real *wr = W + j * wu_sf;
            if (!fr) {                                         /* zero padding for the dot */
                copy_vals(wrow, wr, NREG);
                wr = wrow;
            }
            const real wta = g[NREG];                          /* w^T a: a priori prediction */
            const real den = (real)lam + sc * ndot(wr, g);
            const real c = SQRT(sc / den);
            const real err = yb[j] - wta;
            for (int u = 0; u < NVN; u++)
                nstore(g + u * NL, nload(g + u * NL) * c);
            g[NREG] = -err * c;
            {                          /* this frame's g is read while the next one is written */
                real *t = gs;
                gs = g;
                g = t;
            }
            const real *wn = W + (j + 1 < k ? j + 1 : j) * wu_sf;
            for (int u = 0; u < NVN; u++) {
                const nvec gv = nload(gs + u * NL);
                nvec a0 = (nvec){0}, a1 = (nvec){0};
                for (int i = 0; i + 1 < NREG; i += 2) {
                    real *si = s + i * MP + u * NL;
                    const nvec r0 = nload(si) - gs[i] * gv;
                    const nvec r1 = nload(si + MP) - gs[i + 1] * gv;
                    nstore(si, r0);
                    nstore(si + MP, r1);
                    a0 += wn[i] * r0;
                    a1 += wn[i + 1] * r1;
                }
                if (NREG % 2) {
                    real *si = s + (NREG - 1) * MP + u * NL;
                    const nvec r0 = nload(si) - gs[NREG - 1] * gv;
                    nstore(si, r0);
                    a0 += wn[NREG - 1] * r0;
                }
                real *sa = s + NREG * MP + u * NL;             /* the a row */
                nstore(sa, nload(sa) - gs[NREG] * gv);
                nstore(g + u * NL, a0 + a1);
            }
            if (WP) {
                const real *wp = WP + j * wp_sf;
                if (!fr) {
                    copy_vals(wrow, wp, NREG);
                    wp = wrow;
                }
                out[b * k + j] = ndot(s + NREG * MP, wp);
            }
        }
        for (int i = 0; i < M; i++)
            copy_vals(Sb + (long)i * M, s + i * MP, M);
    }
    free(sv);
    free(wloc);
    return 0;
}
#endif

/* Returns 0, or -1 if the work buffer could not be allocated (nothing is changed then).
 * w_predict may be NULL (updates only; out is not written). */
int mce_rls_block(real *restrict S, const real *restrict w_update, const real *restrict y,
                  const real *restrict w_predict, real *restrict out, long B, long k,
                  long wu_sb, long wu_sf, long y_sb, long wp_sb, long wp_sf,
                  const double *restrict scales, double lam)
{
    return rls_run(S, w_update, y, w_predict, out, B, k, wu_sb, wu_sf, y_sb, wp_sb, wp_sf,
                   scales, lam, NULL);
}

/* The same k frames with each filter's regressors gathered from the padded frames F (see
 * struct frames) into a small buffer that stays in L1, instead of read from a point-major
 * block: that block (B (d + k) NREG values, 2 MB per realisation-frame at 74^2 s3t5) was
 * written and read back through memory every block. Filters b0 .. b0 + B - 1; returns 0 or
 * -1 (allocation failed; nothing changed) or -2 (Q s^2 is not NREG). */
int mce_rls_frames(real *restrict S, const real *restrict F, const real *restrict y,
                   real *restrict out, long B, long k, long y_sb, long b0, long T, long m,
                   long nside, long s, long Q, long d, const double *restrict scales,
                   double lam)
{
    if (Q * s * s != NREG || T != Q - 1 + d + k || m != nside + s - 1)
        return -2;
    const struct frames fr = {F, b0, T, m, nside, s, Q, d};
    return rls_run(S, NULL, y, NULL, out, B, k, 0, 0, y_sb, 0, 0, scales, lam, &fr);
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

/* L planes c .. c + L - 1 that share a shift with lags l, l + 1, ..., l + L - 1, for one
 * grid row: each frame's row is loaded once for all of them and 2 L vector sums stay in
 * registers across the frames (each sum still added to in frame order). */
#define LAG_RUN(L)                                                                             \
    do {                                                                                       \
        long x = 0;                                                                            \
        for (; x + 2 * NL <= n; x += 2 * NL) {                                                 \
            nvec sum[L][2], av[2], bv;                                                         \
            for (int l = 0; l < L; l++)                                                        \
                for (int h = 0; h < 2; h++)                                                    \
                    memcpy(&sum[l][h], A0 + l * n * n + x + h * NL, sizeof bv);                \
            for (long u = u0; u < u1; u++) {                                                   \
                const real *ay = row + u * m * m + x, *by = ay + shift;                        \
                memcpy(&av[0], ay, sizeof bv);                                                 \
                memcpy(&av[1], ay + NL, sizeof bv);                                            \
                for (int l = 0; l < L; l++)                                                    \
                    for (int h = 0; h < 2; h++) {                                              \
                        memcpy(&bv, by - l * m * m + h * NL, sizeof bv);                       \
                        const nvec p = av[h] * bv;                                             \
                        sum[l][h] = sum[l][h] + p;                                             \
                    }                                                                          \
            }                                                                                  \
            for (int l = 0; l < L; l++)                                                        \
                for (int h = 0; h < 2; h++)                                                    \
                    memcpy(A0 + l * n * n + x + h * NL, &sum[l][h], sizeof bv);                \
        }                                                                                      \
        for (int l = 0; l < L; l++) {                                                          \
            real *restrict Ay = A0 + l * n * n;                                                \
            for (long u = u0; u < u1; u++) {                                                   \
                const real *ay = row + u * m * m, *by = ay + shift - l * m * m;                \
                for (long xx = x; xx < n; xx++) {                                              \
                    const real p = ay[xx] * by[xx];                                            \
                    Ay[xx] = Ay[xx] + p;                                                       \
                }                                                                              \
            }                                                                                  \
        }                                                                                      \
    } while (0)

/* Lagged cross-products of whole frames, the batch fits' training moments
 * (mcengine/predictors/lagmoments.py): for every plane c of acc (R, K, n, n) contiguous, and
 * u = u0 .. u1 - 1 in order,
 *     acc[r, c, y, x] += F[r, u, pad + y, pad + x] * F[r, u - lag[c], pad + y + dy[c], pad + x + dx[c]]
 * with F (R, T, m, m) contiguous, m = n + 2 pad; each product rounded before its add (no FMA
 * contraction), so the torch path in lagmoments.py gives the same bits. Rows rk0 .. rk1 - 1 of
 * the R * n (realisation, row y) pairs, every plane of each (the caller shares rows out to
 * threads; an element's sums do not depend on that): a row's frames, a few rows across, stay
 * in the cache while all K planes read them, and planes of one shift with consecutive lags
 * (LagLayout's order) share each frame's loads (LAG_RUN). Nothing is changed if a lag or shift
 * is out of range (-1). */
NO_CONTRACT_ATTR int mce_lag_sums(const real *restrict F, real *restrict acc, long T, long n,
                                  long pad, long u0, long u1, long K, const long *restrict dy,
                                  const long *restrict dx, const long *restrict lag, long rk0,
                                  long rk1)
{
    NO_CONTRACT
    enum { LMAX = 5 };                  /* 2 LMAX sums, two row vectors and a third: 13 registers */
    const long m = n + 2 * pad;
    for (long c = 0; c < K; c++)
        if (u0 - lag[c] < 0 || u1 > T || pad + dy[c] < 0 || pad + dx[c] < 0
                || dy[c] > pad || dx[c] > pad)
            return -1;
    for (long rk = rk0; rk < rk1; rk++) {
        const long r = rk / n, y = rk % n;
        const real *row = F + r * T * m * m + (pad + y) * m + pad;
        for (long c = 0; c < K;) {
            int L = 1;
            while (L < LMAX && c + L < K && dy[c + L] == dy[c] && dx[c + L] == dx[c]
                   && lag[c + L] == lag[c] + L)
                L++;
            real *restrict A0 = acc + ((r * K + c) * n + y) * n;
            const long shift = -lag[c] * m * m + dy[c] * m + dx[c];
            switch (L) {
            case 5: LAG_RUN(5); break;
            case 4: LAG_RUN(4); break;
            case 3: LAG_RUN(3); break;
            case 2: LAG_RUN(2); break;
            default: LAG_RUN(1); break;
            }
            c += L;
        }
    }
    return 0;
}

/* The planes a window's moments are read from (lagmoments.window_planes): for row lag q and
 * sum k of the C part, out[q, k] = (G[k] - T_end) + T_start on the n x n points, zero on the
 * pad-wide border, where T_edge = sum over u in [D - e, D), e = d + q, of
 * E[u, x] E[u - lag_k, x + shift_k] over that edge's D padded frames E (m x m), summed from 0
 * in u order, each product rounded before its add: the bits of mce_lag_sums into a zeroed
 * plane, then the two rounded differences. G (K_C, n, n), start / end (D, m, m), out
 * (Q, K_C, m, m). Rows qk0 .. qk1 - 1 of the Q K_C (lag, sum) pairs. */
NO_CONTRACT_ATTR int mce_edge_planes(const real *restrict G, const real *restrict Fs,
                                     const real *restrict Fe, real *restrict out, long D, long n,
                                     long pad, long KC, long d, const long *restrict dy,
                                     const long *restrict dx, const long *restrict lag,
                                     long qk0, long qk1)
{
    NO_CONTRACT
    enum { XB = 64 };
    const long m = n + 2 * pad;
    for (long qk = qk0; qk < qk1; qk++) {
        const long q = qk / KC, c = qk % KC, e = d + q;
        if (D - e - lag[c] < 0 || e > D || pad + dy[c] < 0 || pad + dx[c] < 0
                || dy[c] > pad || dx[c] > pad)
            return -1;
        const long shift = -lag[c] * m * m + dy[c] * m + dx[c];
        real *restrict o = out + qk * m * m;
        const real *restrict g = G + c * n * n;
        memset(o, 0, sizeof(real) * (size_t)(pad * m));
        memset(o + (pad + n) * m, 0, sizeof(real) * (size_t)(pad * m));
        for (long y = 0; y < n; y++) {
            real *restrict oy = o + (pad + y) * m;
            for (long x = 0; x < pad; x++)
                oy[x] = oy[pad + n + x] = 0;
            for (long x0 = 0; x0 < n; x0 += XB) {
                const long nx = n - x0 < XB ? n - x0 : XB;
                real te[XB], ts[XB];
                for (long x = 0; x < nx; x++)
                    te[x] = ts[x] = 0;
                for (long u = D - e; u < D; u++) {
                    const long at = u * m * m + (pad + y) * m + pad + x0;
                    const real *ae = Fe + at, *be = ae + shift, *as = Fs + at, *bs = as + shift;
                    for (long x = 0; x < nx; x++) {
                        const real pe = ae[x] * be[x], ps = as[x] * bs[x];
                        te[x] = te[x] + pe;
                        ts[x] = ts[x] + ps;
                    }
                }
                for (long x = 0; x < nx; x++) {
                    const real r = g[y * n + x0 + x] - te[x];
                    oy[pad + x0 + x] = r + ts[x];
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
 * a filter's bits do not depend on its neighbours, on S, on DV or on the groups g0 .. g1 - 1
 * of GROUP filters given).
 * mce_psd_solve_planes reads C's lower triangle straight from the planes the moments are
 * gathered from (lagmoments.window_planes): entry (i, j) of point p = y n_side + x is
 * P[off[i n + j] + y m + x], so the (n, n, S) moments, 16 kB per filter, are never written.
 * Both factorise in panels of PB columns: every entry still gets its updates one column
 * after another, in column order (the bits of the column-at-a-time loop), but a trailing
 * entry is loaded and stored once per panel instead of once per column. */
/* GROUP filters per call unit (framekernels.SOLVE_LANES); each group runs as vectors of DV
 * lanes, the machine's widest (a wider generic vector than the registers is split by the
 * compiler through the stack): lanes never mix, so DV changes no bit. */
#if defined(__AVX512F__)
enum { DV = 8 };
#else
enum { DV = 4 };
#endif
enum { GROUP = 8, PB = 4 };
typedef double dvec __attribute__((vector_size(DV * sizeof(double))));
typedef long lvec __attribute__((vector_size(DV * sizeof(long))));

static inline __attribute__((always_inline)) dvec
gather_lanes(const double *restrict C, const double *restrict P, long at, long S, long b,
             long nb, const long *restrict lane, int contiguous, dvec v, long next)
{
    /* the next vector's entry, into L2: n^2 / 2 scattered lines a group, too many streams
     * for the hardware prefetcher */
    if (next >= 0)
        __builtin_prefetch(C ? C + at * S + next : P + at + next, 0, 2);
    if (nb == DV && (C || contiguous))             /* a whole vector: one load */
        memcpy(&v, C ? C + at * S + b : P + at + lane[0], sizeof v);
    else if (C)
        memcpy(&v, C + at * S + b, sizeof(double) * nb);
    else if (contiguous)
        memcpy(&v, P + at + lane[0], sizeof(double) * nb);
    else
        for (long l = 0; l < nb; l++)
            v[l] = P[at + lane[l]];
    return v;
}

/* ((((x - l0 a0) - l1 a1) - l2 a2) - l3 a3), each product rounded: one entry's updates from a
 * whole panel of four columns, in column order (the factorisation's and the inverse's). */
static inline __attribute__((always_inline)) NO_CONTRACT_ATTR dvec
minus_panel(dvec x, dvec l0, dvec l1, dvec l2, dvec l3, dvec a0, dvec a1, dvec a2, dvec a3)
{
    NO_CONTRACT
    const dvec p0 = l0 * a0;
    x = x - p0;
    const dvec p1 = l1 * a1;
    x = x - p1;
    const dvec p2 = l2 * a2;
    x = x - p2;
    const dvec p3 = l3 * a3;
    return x - p3;
}

NO_CONTRACT_ATTR static int psd_groups(const double *restrict C, const double *restrict P,
                                       const long *restrict off, long side, long m,
                                       const double *restrict c, const double *restrict act,
                                       double *restrict a, unsigned char *restrict ok, long n,
                                       long S, double rcond, long g0, long g1)
{
    NO_CONTRACT
    dvec *L = aligned_alloc(64, sizeof(dvec) * (size_t)(2 * n * n + (5 + PB) * n));
    if (!L)
        return -1;
    dvec *X = L + n * n, *z = X + n * n, *acc = z + n, *cv = acc + n, *D = cv + n,
         *ab = D + n, *w = ab + n;                       /* w: the panel's PB columns */
    const dvec zero = {0}, one = zero + 1.0;
    long lane[DV];
    for (long gl = g0 * (GROUP / DV); gl < g1 * (GROUP / DV); gl++) {
        const long b = gl * DV, nb = S - b < DV ? S - b : DV;
        if (nb <= 0)
            break;
        int contiguous = 0;
        long next = b + DV < S ? b + DV : -1;
        if (!C) {                                        /* each lane's place in a plane */
            for (long l = 0; l < nb; l++)
                lane[l] = (b + l) / side * m + (b + l) % side;
            contiguous = b % side + nb <= side;
            next = next < 0 ? -1 : next / side * m + next % side;
        }
        for (long i = 0; i < n; i++) {                   /* lanes past S: A = I, c = 0 */
            dvec v = one, u = zero;
            if (nb == DV) {
                memcpy(&v, act + i * S + b, sizeof v);
                memcpy(&u, c + i * S + b, sizeof u);
            } else {
                memcpy(&v, act + i * S + b, sizeof(double) * nb);
                memcpy(&u, c + i * S + b, sizeof(double) * nb);
            }
            ab[i] = v;
            cv[i] = ab[i] * u;
        }
        dvec t = zero;
        for (long i = 0; i < n; i++) {                   /* the lower triangle (all L D L^T reads) */
            for (long j = 0; j <= i; j++) {
                const dvec v = gather_lanes(C, P, C ? i * n + j : off[i * n + j], S, b, nb,
                                            lane, contiguous, i == j ? one : zero, next);
                L[i * n + j] = ab[i] * ab[j] * v;
            }
            t = t + L[i * n + i];
            L[i * n + i] = L[i * n + i] + (one - ab[i]);
        }
        lvec good = (lvec)(zero == zero);
        for (long j0 = 0; j0 < n; j0 += PB) {           /* right-looking L D L^T, by panels */
            const long j1 = j0 + PB < n ? j0 + PB : n;
            for (long j = j0; j < j1; j++) {             /* the panel, a column at a time */
                const dvec d = L[j * n + j];
                dvec *wj = w + (j - j0) * n;
                good = good & (lvec)(d > zero);
                D[j] = d;
                for (long i = j + 1; i < n; i++) {
                    wj[i] = L[i * n + j];
                    L[i * n + j] = wj[i] / d;
                }
                for (long i = j + 1; i < n; i++) {       /* its updates inside the panel */
                    const dvec lij = L[i * n + j];
                    const long k1 = i < j1 - 1 ? i : j1 - 1;
                    for (long k = j + 1; k <= k1; k++) {
                        const dvec p = lij * wj[k];
                        L[i * n + k] = L[i * n + k] - p;
                    }
                }
            }
            for (long i = j1; i < n; i++) {              /* the trailing entries, its columns in order */
                dvec *Li = L + i * n;
                if (j1 - j0 == PB) {
                    const dvec l0 = Li[j0], l1 = Li[j0 + 1], l2 = Li[j0 + 2], l3 = Li[j0 + 3];
                    const dvec *w0 = w, *w1 = w + n, *w2 = w + 2 * n, *w3 = w + 3 * n;
                    for (long k = j1; k <= i; k++)
                        Li[k] = minus_panel(Li[k], l0, l1, l2, l3, w0[k], w1[k], w2[k], w3[k]);
                } else {
                    for (long j = j0; j < j1; j++) {
                        const dvec lij = Li[j], *wj = w + (j - j0) * n;
                        for (long k = j1; k <= i; k++) {
                            const dvec p = lij * wj[k];
                            Li[k] = Li[k] - p;
                        }
                    }
                }
            }
        }
        for (long i = 0; i < n * n; i++)                 /* X = L^-1 (unit lower), by panels */
            X[i] = zero;
        for (long i = 0; i < n; i++)
            X[i * n + i] = one;
        for (long j0 = 0; j0 < n; j0 += PB) {
            const long j1 = j0 + PB < n ? j0 + PB : n;
            for (long j = j0; j < j1; j++) {             /* the panel's own rows */
                const dvec *Xj = X + j * n;
                for (long i = j + 1; i < j1; i++) {
                    const dvec lij = L[i * n + j];
                    dvec *Xi = X + i * n;
                    for (long q = 0; q <= j; q++) {
                        const dvec p = lij * Xj[q];
                        Xi[q] = Xi[q] - p;
                    }
                }
            }
            for (long i = j1; i < n; i++) {              /* the rows below: row j's term, j in order */
                dvec *Xi = X + i * n;
                const dvec *Li = L + i * n;
                long q = 0;
                if (j1 - j0 == PB) {
                    const dvec l0 = Li[j0], l1 = Li[j0 + 1], l2 = Li[j0 + 2], l3 = Li[j0 + 3];
                    const dvec *x0 = X + j0 * n, *x1 = x0 + n, *x2 = x1 + n, *x3 = x2 + n;
                    for (; q <= j0; q++)                 /* q <= j0: all four terms */
                        Xi[q] = minus_panel(Xi[q], l0, l1, l2, l3, x0[q], x1[q], x2[q], x3[q]);
                }
                for (; q < j1; q++)                      /* the terms j >= q only */
                    for (long j = q > j0 ? q : j0; j < j1; j++) {
                        const dvec p = Li[j] * X[j * n + q];
                        Xi[q] = Xi[q] - p;
                    }
            }
        }
        for (long q = 0; q < n; q++)
            acc[q] = zero;
        /* X_kq = 0 for q > k: x^2 / D_k adds +0 there, which leaves acc (>= +0 wherever
         * D > 0, the only lanes whose a is kept) unchanged, so those terms are skipped. */
        for (long k = 0; k < n; k++)
            for (long q = 0; q <= k; q++) {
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
            if (nb == DV)
                memcpy(a + q * S + b, &out, sizeof out);
            else
                memcpy(a + q * S + b, &out, sizeof(double) * nb);
        }
        for (long l = 0; l < nb; l++)
            ok[b + l] = good[l] != 0;
    }
    free(L);
    return 0;
}

int mce_psd_solve(const double *restrict C, const double *restrict c, const double *restrict act,
                  double *restrict a, unsigned char *restrict ok, long n, long S, double rcond,
                  long g0, long g1)
{
    return psd_groups(C, NULL, NULL, 1, 1, c, act, a, ok, n, S, rcond, g0, g1);
}

/* The same solves with C gathered from the planes P: side x side points (S = side^2), planes
 * of m x m; entry (i, j) of point (y, x) at P[off[i n + j] + y m + x]. */
int mce_psd_solve_planes(const double *restrict P, const long *restrict off,
                         const double *restrict c, const double *restrict act,
                         double *restrict a, unsigned char *restrict ok, long n, long side,
                         long m, double rcond, long g0, long g1)
{
    if (side < 1 || m < side)
        return -2;
    return psd_groups(NULL, P, off, side, m, c, act, a, ok, n, side * side, rcond, g0, g1);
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
            for (; x + NB * NL <= n; x += NB * NL) {    /* NB vectors of points over the taps */
                nvec acc[NB], fv, cv;
                EACH {
                    memcpy(&fv, f0 + off[0] + x + b * NL, sizeof fv);
                    memcpy(&cv, Ar + x + b * NL, sizeof cv);
                    acc[b] = fv * cv;
                }
                for (long i = 1; i < N; i++) {
                    const real *fi = f0 + off[i] + x, *ai = Ar + i * n * n + x;
                    EACH {
                        memcpy(&fv, fi + b * NL, sizeof fv);
                        memcpy(&cv, ai + b * NL, sizeof cv);
                        const nvec p = fv * cv;
                        acc[b] = acc[b] + p;
                    }
                }
                EACH memcpy(o + x + b * NL, &acc[b], sizeof acc[b]);
            }
            for (; x + NL <= n; x += NL) {
                nvec acc, fv, cv;
                memcpy(&fv, f0 + off[0] + x, sizeof fv);
                memcpy(&cv, Ar + x, sizeof cv);
                acc = fv * cv;
                for (long i = 1; i < N; i++) {
                    memcpy(&fv, f0 + off[i] + x, sizeof fv);
                    memcpy(&cv, Ar + i * n * n + x, sizeof cv);
                    const nvec p = fv * cv;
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

/* Predictions of a few points (the ideal's edge classes) straight from the padded frames:
 * out[r, e, j] = sum_i coef[r, j, cls[e], i] * F[r, j0 + j - q_i, pad + y_e + a_i - h,
 * pad + x_e + b_i - h] for taps i = q s^2 + a s + b in index order, point e at
 * pts[e] = y_e n + x_e; the first product the start of the sum, each product rounded before
 * its add: the bits of the einsum over their gathered regressors (torch.bmm's order here).
 * F (R, T, m, m), coef (R, k, P, Q s^2), out (R, E, k); all contiguous. Pairs
 * re0 .. re1 - 1 of the R E (realisation, point) pairs. */
NO_CONTRACT_ATTR int mce_apply_points(const real *restrict F, const real *restrict coef,
                                      const long *restrict pts, const long *restrict cls,
                                      real *restrict out, long T, long n, long pad, long s,
                                      long Q, long j0, long k, long P, long E, long re0,
                                      long re1)
{
    NO_CONTRACT
    const long m = n + 2 * pad, h = s / 2, N = s * s * Q;
    if (s < 1 || s % 2 != 1 || h > pad || j0 - (Q - 1) < 0 || j0 + k > T || N > 1024)
        return -1;
    long off[1024];
    for (long i = 0; i < N; i++)
        off[i] = -(i / (s * s)) * m * m + ((i / s) % s - h) * m + (i % s - h);
    for (long re = re0; re < re1; re++) {
        const long r = re / E, e = re % E, c = cls[e];
        if (pts[e] < 0 || pts[e] >= n * n || c < 0 || c >= P)
            return -2;
        const real *f0 = F + r * T * m * m + (pad + pts[e] / n) * m + pad + pts[e] % n;
        for (long j = 0; j < k; j++) {
            const real *cj = coef + ((r * k + j) * P + c) * N, *fj = f0 + (j0 + j) * m * m;
            real acc = fj[off[0]] * cj[0];
            for (long i = 1; i < N; i++) {
                const real p = fj[off[i]] * cj[i];
                acc = acc + p;
            }
            out[(r * E + e) * k + j] = acc;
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
            for (; x + NB * NL <= n; x += NB * NL) {
                nvec acc[NB], fv;
                EACH {
                    memcpy(&fv, f0 + off[0] + x + b * NL, sizeof fv);
                    acc[b] = fv * cj[0];
                }
                for (long i = 1; i < N; i++) {
                    const real *fi = f0 + off[i] + x;
                    EACH {
                        memcpy(&fv, fi + b * NL, sizeof fv);
                        const nvec p = fv * cj[i];
                        acc[b] = acc[b] + p;
                    }
                }
                EACH memcpy(o + x + b * NL, &acc[b], sizeof acc[b]);
            }
            for (; x + NL <= n; x += NL) {
                nvec acc, fv;
                memcpy(&fv, f0 + off[0] + x, sizeof fv);
                acc = fv * cj[0];
                for (long i = 1; i < N; i++) {
                    memcpy(&fv, f0 + off[i] + x, sizeof fv);
                    const nvec p = fv * cj[i];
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
 * M (entry, row) pairs; four rows by GW columns at a time, eight vector sums. */
/* The machine's own float vectors (FL lanes); a block is four rows by GW columns, eight
 * vector sums: as many as the registers hold beside B's row (16 on AVX2, 32 on AVX-512). */
typedef float fnv __attribute__((vector_size(NATIVE_BYTES)));
enum { FL = NATIVE_BYTES / sizeof(float), GW = 2 * FL };

/* B's vectors are loaded once per inner index and kept in registers: left to itself GCC folds
 * them into every multiply as a memory operand, one load per row, and the loads, not the
 * multiplies, set the pace (three per cycle on Zen 3). An empty asm that names the vector as
 * its register operand stops the fold; it changes no arithmetic. Without AVX a 32-byte vector
 * is two SSE registers, which the constraint cannot name: there it is left out. */
#if defined(__GNUC__) && defined(__AVX__)      /* a native vector is one register there */
#define IN_REGISTER(v) __asm__("" : "+x"(v))
#else
#define IN_REGISTER(v) ((void)0)
#endif

/* One block of ROWS rows by W columns (W a multiple of FL): B row p at BP + p * LDB, the A
 * entry of row r and inner index p AV(r, p); the sums go to C row r at CP + r * N, their
 * first WIDTH columns (W, or fewer for the last columns). */
#define GEMM_COLS(W, ROWS, AV, BP, LDB, CP, WIDTH)                                             \
    do {                                                                                       \
        fnv acc[ROWS][W / FL], bv[W / FL];                                                     \
        for (int q = 0; q < W / FL; q++)                                                       \
            memcpy(&bv[q], (BP) + FL * q, sizeof bv[q]);                                       \
        for (int r = 0; r < ROWS; r++)                                                         \
            for (int q = 0; q < W / FL; q++)                                                   \
                acc[r][q] = AV(r, 0) * bv[q];                                                  \
        for (long p = 1; p < P; p++) {                                                         \
            for (int q = 0; q < W / FL; q++) {                                                 \
                memcpy(&bv[q], (BP) + p * (LDB) + FL * q, sizeof bv[q]);                       \
                IN_REGISTER(bv[q]);                                                            \
            }                                                                                  \
            for (int r = 0; r < ROWS; r++)                                                     \
                for (int q = 0; q < W / FL; q++) {                                             \
                    const fnv t = AV(r, p) * bv[q];                                            \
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
            for (; j + GW <= full_; j += GW)                                                   \
                GEMM_COLS(GW, 4, AV, Bb + j, N, Ce + j, GW);                                   \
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
