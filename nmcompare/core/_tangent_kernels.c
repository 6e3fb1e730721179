/*
 * Compiled kernels of nmcompare.tangents: MikkTSpace's per-corner tangents and the
 * per-vertex split of per-corner frames. Written for nmcompare (mmikk/MikkTSpace's C code
 * is not copied); the numpy functions of the same names in tangents.py are the reference
 * and this file follows them operation by operation, so that the same IEEE operations in
 * the same order give the same bits:
 *
 *  - float64 everywhere the numpy code is float64, float32 where it is float32 (C float
 *    arithmetic on IEEE targets with FLT_EVAL_METHOD 0);
 *  - dot products summed x, y, z left to right (tangents._dot), sums accumulated in
 *    corner order (numpy's bincount), no fused multiply-add (built with
 *    -ffp-contract=off: a fused a*b+c rounds once where numpy rounds twice);
 *  - the one libm call is acos; numpy's arccos may come from another library (SVML on
 *    AVX-512 machines), so corner angles can differ in the last bit.
 *
 * Where numpy sorts (np.unique, argsort, lexsort) this file hashes or buckets, which gives
 * the same partitions in linear time, and it walks corners in order so that memory is
 * read mostly in sequence. Inputs are plain buffers (the buffer protocol; no numpy C
 * API), checked for format, size and contiguity; the GIL is released while the kernels
 * run. Indices are 32-bit inside (meshes up to 2^31 - 1 corners).
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>

#include <float.h>
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>
#ifdef __linux__
#include <sys/mman.h>
#endif

#if !defined(FLT_EVAL_METHOD) || FLT_EVAL_METHOD != 0
#error "float arithmetic must be evaluated in its own precision (FLT_EVAL_METHOD 0)"
#endif

#define REL_EPS 1e-9 /* tangents._REL_EPS */
#define ADOPT_LAYERS 32 /* tangents._ADOPT_LAYERS */

typedef int32_t ix; /* vertex, face, corner and group indices */

/* Large arrays ask Linux for transparent huge pages: a 1M-triangle mesh allocates some
 * 200 MB, and faulting that in 4 KiB pages costs more than the hash table. */
static void *big_alloc(size_t bytes)
{
#ifdef MADV_HUGEPAGE
    if (bytes >= ((size_t)4 << 20)) {
        void *ptr = NULL;
        if (posix_memalign(&ptr, (size_t)2 << 20, bytes) != 0)
            return NULL;
        madvise(ptr, bytes, MADV_HUGEPAGE);
        return ptr;
    }
#endif
    return malloc(bytes);
}

#define ALLOC(ptr, count)                                                                  \
    do {                                                                                   \
        (ptr) = big_alloc((size_t)((count) > 0 ? (count) : 1) * sizeof(*(ptr)));           \
        if (!(ptr))                                                                        \
            goto oom;                                                                      \
    } while (0)

/* ----------------------------------------------------------------- float64 helpers */

static inline double dot3(const double *a, const double *b)
{
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
}

static inline double norm3(const double *a) { return sqrt(dot3(a, a)); }

static inline double norm2(const double *a) { return sqrt(a[0] * a[0] + a[1] * a[1]); }

/* tangents._project_unit: v projected on the plane of unit n and normalised; 0 if not ok. */
static inline int project_unit(const double *v, const double *n, double *out)
{
    double d = dot3(v, n);
    double vp[3] = {v[0] - d * n[0], v[1] - d * n[1], v[2] - d * n[2]};
    double lv = norm3(v), lp = norm3(vp);
    int ok = (lp > REL_EPS * lv) && (lv > 0);
    for (int k = 0; k < 3; k++)
        out[k] = ok ? vp[k] / lp : 0.0;
    return ok;
}

/* tangents._fallback: the axis least aligned with n (first on ties), orthogonal to n. */
static inline void fallback(const double *n, double *out)
{
    int k = 0;
    if (fabs(n[1]) < fabs(n[k]))
        k = 1;
    if (fabs(n[2]) < fabs(n[k]))
        k = 2;
    double a[3] = {0.0, 0.0, 0.0};
    a[k] = 1.0;
    double d = dot3(a, n);
    double t[3] = {a[0] - d * n[0], a[1] - d * n[1], a[2] - d * n[2]};
    double len = norm3(t);
    for (int j = 0; j < 3; j++)
        out[j] = t[j] / len;
}

/* tangents._finalize for one corner: (T.xyz, w) as float32. */
static inline void finalize(const double *t, const double *n, double w, int valid, float *out)
{
    double x[3];
    int ok = project_unit(t, n, x) && valid;
    if (!ok)
        fallback(n, x);
    for (int k = 0; k < 3; k++)
        out[k] = (float)(x[k] + 0.0);
    out[3] = (ok && w < 0) ? -1.0f : 1.0f;
}

/* tangents._pow2_rescale: a times the power of two that brings max |a| into [0.5, 1). */
static void pow2_rescale(const double *a, size_t count, double *out)
{
    double m = 0.0;
    for (size_t i = 0; i < count; i++)
        if (fabs(a[i]) > m)
            m = fabs(a[i]);
    int e = 0;
    if (m != 0.0)
        frexp(m, &e);
    for (size_t i = 0; i < count; i++)
        out[i] = m == 0.0 ? a[i] : ldexp(a[i], -e);
}

/* tangents._unit_rows for one row: unit length, zero stays zero. */
static inline void unit_row(const double *a, double *out)
{
    double m = fabs(a[0]);
    if (fabs(a[1]) > m)
        m = fabs(a[1]);
    if (fabs(a[2]) > m)
        m = fabs(a[2]);
    double safe = m > 0 ? m : 1.0;
    double s[3] = {a[0] / safe, a[1] / safe, a[2] / safe};
    double length = norm3(s);
    for (int k = 0; k < 3; k++)
        out[k] = length > 0 ? s[k] / length : 0.0;
}

/* ----------------------------------------------------------------- float32 helpers */

static inline float fdot3(const float *a, const float *b)
{
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
}

/* tangents._f32_project: mikktspace.c's projection of v on the plane of n, normalised. */
static inline void f32_project(const float *v, const float *n, float *out)
{
    float d = fdot3(n, v);
    float w[3] = {v[0] - d * n[0], v[1] - d * n[1], v[2] - d * n[2]};
    int nz = fabsf(w[0]) > FLT_MIN || fabsf(w[1]) > FLT_MIN || fabsf(w[2]) > FLT_MIN;
    float length = sqrtf(fdot3(w, w));
    float inv = 1.0f / ((nz && length > 0) ? length : 1.0f);
    for (int k = 0; k < 3; k++)
        out[k] = nz ? inv * w[k] : w[k];
}

/* ----------------------------------------------------------------------- welding */

static inline uint64_t mix64(uint64_t h)
{
    h ^= h >> 33;
    h *= 0xff51afd7ed558ccdULL;
    h ^= h >> 33;
    h *= 0xc4ceb9fe1a85ec53ULL;
    h ^= h >> 33;
    return h;
}

static inline int same_vertex(const double *p, const double *n, const double *uv, ix a, ix b)
{
    /* == on finite doubles is bit equality with -0.0 taken as 0.0 */
    return p[3 * a] == p[3 * b] && p[3 * a + 1] == p[3 * b + 1] && p[3 * a + 2] == p[3 * b + 2] &&
           n[3 * a] == n[3 * b] && n[3 * a + 1] == n[3 * b + 1] && n[3 * a + 2] == n[3 * b + 2] &&
           uv[2 * a] == uv[2 * b] && uv[2 * a + 1] == uv[2 * b + 1];
}

/* Welded id per vertex (dense, in order of first appearance): equal exactly when
 * position, normal and UV are bit-identical with -0.0 taken as 0.0 (tangents._weld; the
 * inputs are finite). Open addressing; each slot holds 32 bits of the hash beside the
 * vertex, so that most probes need no second read. Returns the number of ids, or -1
 * when out of memory. */
static ix weld(ix nv, const double *p, const double *n, const double *uv, ix *wv)
{
    size_t size = 16;
    while (size < 2 * (size_t)nv)
        size <<= 1;
    size_t mask = size - 1;
    uint64_t *slot = big_alloc(size * sizeof(uint64_t)); /* (tag << 32) | (vertex + 1) */
    uint64_t *hash = big_alloc((size_t)(nv > 0 ? nv : 1) * sizeof(uint64_t));
    if (!slot || !hash) {
        free(slot);
        free(hash);
        return -1;
    }
    memset(slot, 0, size * sizeof(uint64_t)); /* 0: empty */
    for (ix v = 0; v < nv; v++) {
        double vals[8] = {p[3 * v] + 0.0,  p[3 * v + 1] + 0.0,  p[3 * v + 2] + 0.0,
                          n[3 * v] + 0.0,  n[3 * v + 1] + 0.0,  n[3 * v + 2] + 0.0,
                          uv[2 * v] + 0.0, uv[2 * v + 1] + 0.0};
        uint64_t h = 0x9e3779b97f4a7c15ULL, word;
        for (int k = 0; k < 8; k++) {
            memcpy(&word, &vals[k], sizeof(word));
            h = mix64(h ^ word);
        }
        hash[v] = h;
    }
    ix count = 0;
    for (ix v = 0; v < nv; v++) {
#if defined(__GNUC__)
        if (v + 16 < nv) /* the table is random access: fetch ahead */
            __builtin_prefetch(&slot[(size_t)hash[v + 16] & mask]);
#endif
        uint64_t h = hash[v], tag = h >> 32;
        size_t s = (size_t)h & mask;
        for (;;) {
            uint64_t e = slot[s];
            if (e == 0) {
                slot[s] = (tag << 32) | (uint64_t)(v + 1);
                wv[v] = count++;
                break;
            }
            ix other = (ix)((e & 0xffffffffULL) - 1);
            if ((e >> 32) == tag && same_vertex(p, n, uv, other, v)) {
                wv[v] = wv[other];
                break;
            }
            s = (s + 1) & mask;
        }
    }
    free(slot);
    free(hash);
    return count;
}

/* ------------------------------------------------------------------- union-find */

static inline ix uf_find(ix *parent, ix x)
{
    while (parent[x] != x) {
        parent[x] = parent[parent[x]];
        x = parent[x];
    }
    return x;
}

static inline void uf_union(ix *parent, ix a, ix b)
{
    a = uf_find(parent, a);
    b = uf_find(parent, b);
    if (a < b)
        parent[b] = a;
    else if (b < a)
        parent[a] = b;
}

/* ------------------------------------------------------------------ small sorts */

typedef struct {
    uint32_t key; /* 2 * other end + direction */
    ix h;         /* half-edge (= corner) */
} edge_t;

static inline int edge_less(const edge_t *a, const edge_t *b)
{
    return a->key < b->key || (a->key == b->key && a->h < b->h);
}

static int cmp_edge(const void *x, const void *y)
{
    const edge_t *a = x, *b = y;
    return edge_less(a, b) ? -1 : (edge_less(b, a) ? 1 : 0);
}

/* Sort by (key, h); buckets are a vertex's valence, so insertion sort unless large. */
static void sort_edges(edge_t *a, ix n)
{
    if (n > 24) {
        qsort(a, (size_t)n, sizeof(edge_t), cmp_edge);
        return;
    }
    for (ix i = 1; i < n; i++) {
        edge_t x = a[i];
        ix j = i - 1;
        while (j >= 0 && edge_less(&x, &a[j])) {
            a[j + 1] = a[j];
            j--;
        }
        a[j + 1] = x;
    }
}

/* A good corner as the group step sees it. */
typedef struct {
    int32_t bits[6]; /* float32 bits of a and b, the order of numpy's representatives */
    float a[3], b[3]; /* float32 projected, normalised vOs and vOt */
    double contrib[3]; /* float64 unit projected vOs */
    double wgt;        /* corner angle */
    ix corner;
} gcorner_t;

static int cmp_gcorner(const void *x, const void *y)
{
    const gcorner_t *a = x, *b = y;
    for (int k = 0; k < 6; k++)
        if (a->bits[k] != b->bits[k])
            return a->bits[k] < b->bits[k] ? -1 : 1;
    return (a->corner > b->corner) - (a->corner < b->corner);
}

typedef struct {
    float v;
    ix rep;
} coord_t;

static int cmp_coord(const void *x, const void *y)
{
    const coord_t *a = x, *b = y;
    if (a->v != b->v)
        return a->v < b->v ? -1 : 1;
    return (a->rep > b->rep) - (a->rep < b->rep);
}

static int cmp_ix(const void *x, const void *y)
{
    ix a = *(const ix *)x, b = *(const ix *)y;
    return (a > b) - (a < b);
}

/* First index in sorted coords with v >= x. */
static ix lower_bound(const coord_t *c, ix n, float x)
{
    ix lo = 0, hi = n;
    while (lo < hi) {
        ix mid = lo + (hi - lo) / 2;
        if (c[mid].v < x)
            lo = mid + 1;
        else
            hi = mid;
    }
    return lo;
}

/* -------------------------------------------------------------------- MikkTSpace */

/* Two float32 unit vectors whose float32 dot product is <= -1 are within 1.1e-3 of
 * exactly opposite, so each coordinate of their sum is at most that: candidates are
 * searched within this window on one coordinate and then tested exactly. */
#define OPPOSITE_WINDOW 4e-3f
/* Groups with up to this many distinct directions test every pair directly. */
#define ALL_PAIRS_REPS 48

/* The subgroup step of one group (tangents._subgroup_corrections): for each good corner,
 * what its average leaves out (sum of contrib * wgt and of wgt over the good corners of
 * the group whose float32 a or b is exactly opposite to its own: dot <= -1.0f). g[] is
 * sorted here by (bits, corner); left[] (4 doubles per entry: sum xyz, weight) receives
 * the corrections in that order. Returns 0, or -1 when out of memory. */
static int subgroup_corrections(gcorner_t *g, ix m, const double *nunit, double *left)
{
    for (size_t i = 0; i < 4 * (size_t)m; i++)
        left[i] = 0.0;
    /* A second safe filter: when every direction has a dot product > 0.01 with the
     * group's summed direction, no two are opposite. */
    int search = 0;
    for (int which = 0; which < 2 && !search; which++) {
        double tot[3] = {0.0, 0.0, 0.0};
        for (ix i = 0; i < m; i++) {
            const float *v = which ? g[i].b : g[i].a;
            for (int k = 0; k < 3; k++)
                tot[k] += v[k];
        }
        double len = norm3(tot);
        for (ix i = 0; i < m; i++) {
            const float *v = which ? g[i].b : g[i].a;
            double along = v[0] * tot[0] + v[1] * tot[1] + v[2] * tot[2];
            if (!(along > 0.01 * len) || !(len > 0)) {
                search = 1;
                break;
            }
        }
    }
    if (!search)
        return 0;

    /* Representatives: runs of equal (a, b) bits, ordered as numpy's np.unique orders
     * them; each one's sums are taken in corner order. */
    qsort(g, (size_t)m, sizeof(gcorner_t), cmp_gcorner);
    ix *rep_start = malloc((size_t)(m + 1) * sizeof(ix));
    double *rep_sum = malloc((size_t)m * 4 * sizeof(double));
    ix *cand = malloc((2 * (size_t)m + 1) * sizeof(ix));
    coord_t *coords = malloc((2 * (size_t)m + 1) * sizeof(coord_t));
    if (!rep_start || !rep_sum || !cand || !coords) {
        free(rep_start);
        free(rep_sum);
        free(cand);
        free(coords);
        return -1;
    }
    ix nr = 0;
    for (ix i = 0; i < m; i++) {
        if (i == 0 || memcmp(g[i].bits, g[i - 1].bits, sizeof(g[i].bits)) != 0) {
            rep_start[nr] = i;
            double *s = rep_sum + 4 * nr;
            s[0] = s[1] = s[2] = s[3] = 0.0;
            nr++;
        }
        double *s = rep_sum + 4 * (nr - 1);
        for (int k = 0; k < 3; k++)
            s[k] += g[i].contrib[k] * g[i].wgt;
        s[3] += g[i].wgt;
    }
    rep_start[nr] = m;

    /* Candidates by one coordinate, the one least aligned with the group's normal (the
     * directions lie near its tangent plane, so that coordinate spreads them out). */
    int axis = 0;
    if (fabs(nunit[1]) < fabs(nunit[axis]))
        axis = 1;
    if (fabs(nunit[2]) < fabs(nunit[axis]))
        axis = 2;
    coord_t *ca = coords, *cb = coords + nr;
    if (nr > ALL_PAIRS_REPS) {
        for (ix r = 0; r < nr; r++) {
            ca[r].v = g[rep_start[r]].a[axis];
            ca[r].rep = r;
            cb[r].v = g[rep_start[r]].b[axis];
            cb[r].rep = r;
        }
        qsort(ca, (size_t)nr, sizeof(coord_t), cmp_coord);
        qsort(cb, (size_t)nr, sizeof(coord_t), cmp_coord);
    }
    for (ix i = 0; i < nr; i++) {
        const gcorner_t *gi = &g[rep_start[i]];
        ix nc = 0;
        if (nr <= ALL_PAIRS_REPS) {
            for (ix j = 0; j < nr; j++)
                cand[nc++] = j;
        } else {
            for (int which = 0; which < 2; which++) {
                const coord_t *c = which ? cb : ca;
                float x = -(which ? gi->b[axis] : gi->a[axis]);
                for (ix q = lower_bound(c, nr, x - OPPOSITE_WINDOW);
                     q < nr && c[q].v <= x + OPPOSITE_WINDOW; q++)
                    cand[nc++] = c[q].rep;
            }
            qsort(cand, (size_t)nc, sizeof(ix), cmp_ix);
        }
        /* numpy sums the left-out representatives in their order: ascending j */
        double acc[4] = {0.0, 0.0, 0.0, 0.0};
        for (ix q = 0; q < nc; q++) {
            ix j = cand[q];
            if (j == i || (q > 0 && cand[q - 1] == j))
                continue;
            const gcorner_t *gj = &g[rep_start[j]];
            if (fdot3(gi->a, gj->a) <= -1.0f || fdot3(gi->b, gj->b) <= -1.0f)
                for (int k = 0; k < 4; k++)
                    acc[k] += rep_sum[4 * j + k];
        }
        for (ix e = rep_start[i]; e < rep_start[i + 1]; e++)
            memcpy(left + 4 * e, acc, sizeof(acc));
    }
    free(rep_start);
    free(rep_sum);
    free(cand);
    free(coords);
    return 0;
}

/* Per-mesh arrays the corner terms read. */
typedef struct {
    const double *p, *uv, *n; /* rescaled positions and UVs, unit normals */
    const ix *fc;             /* faces */
    const float *n32;         /* per vertex: float32 normal as mikktspace.c sees it */
} mesh_t;

/* A face's float64 UV derivative terms (tangents._face_terms): e1, e2, d1, d2, the
 * doubled signed UV area, vos and vot. */
typedef struct {
    double e1[3], e2[3], d1[2], d2[2], area, vos[3], vot[3];
} face_t;

static inline void face_terms(const mesh_t *M, ix f, face_t *F)
{
    const ix *fv = M->fc + 3 * (size_t)f;
    const double *a0 = M->p + 3 * (size_t)fv[0], *a1 = M->p + 3 * (size_t)fv[1],
                 *a2 = M->p + 3 * (size_t)fv[2];
    const double *t0 = M->uv + 2 * (size_t)fv[0], *t1 = M->uv + 2 * (size_t)fv[1],
                 *t2 = M->uv + 2 * (size_t)fv[2];
    for (int k = 0; k < 3; k++) {
        F->e1[k] = a1[k] - a0[k];
        F->e2[k] = a2[k] - a0[k];
    }
    for (int k = 0; k < 2; k++) {
        F->d1[k] = t1[k] - t0[k];
        F->d2[k] = t2[k] - t0[k];
    }
    F->area = F->d1[0] * F->d2[1] - F->d2[0] * F->d1[1];
    for (int k = 0; k < 3; k++) {
        F->vos[k] = F->d2[1] * F->e1[k] - F->d1[1] * F->e2[k];
        F->vot[k] = F->d1[0] * F->e2[k] - F->d2[0] * F->e1[k];
    }
}

/* Per good face what its corners need: tdir (vos with the sign of the UV area folded in)
 * and the float32 unit vOs, vOt of mikktspace.c's InitTriInfo (tangents._f32_face_dirs). */
typedef struct {
    double tdir[3];
    float dirs[6];
} facedir_t;

static inline void face_dirs(const mesh_t *M, ix f, facedir_t *D)
{
    face_t F;
    face_terms(M, f, &F);
    double sign = F.area > 0 ? 1.0 : -1.0;
    for (int k = 0; k < 3; k++)
        D->tdir[k] = F.vos[k] * sign;

    const ix *fv = M->fc + 3 * (size_t)f;
    float v1[3], v2[3], v3[3], w1[2], w2[2], w3[2];
    for (int k = 0; k < 3; k++) {
        v1[k] = (float)M->p[3 * (size_t)fv[0] + k];
        v2[k] = (float)M->p[3 * (size_t)fv[1] + k];
        v3[k] = (float)M->p[3 * (size_t)fv[2] + k];
    }
    for (int k = 0; k < 2; k++) {
        w1[k] = (float)M->uv[2 * (size_t)fv[0] + k];
        w2[k] = (float)M->uv[2 * (size_t)fv[1] + k];
        w3[k] = (float)M->uv[2 * (size_t)fv[2] + k];
    }
    float t21x = w2[0] - w1[0], t21y = w2[1] - w1[1];
    float t31x = w3[0] - w1[0], t31y = w3[1] - w1[1];
    float fd1[3], fd2[3], fos[3], fot[3];
    for (int k = 0; k < 3; k++) {
        fd1[k] = v2[k] - v1[k];
        fd2[k] = v3[k] - v1[k];
    }
    float farea = t21x * t31y - t21y * t31x;
    float fs = farea > 0 ? 1.0f : -1.0f;
    for (int k = 0; k < 3; k++) {
        fos[k] = t31y * fd1[k] - t21y * fd2[k];
        fot[k] = (-t31x) * fd1[k] + t21x * fd2[k];
    }
    for (int which = 0; which < 2; which++) {
        const float *v = which ? fot : fos;
        float length = sqrtf(fdot3(v, v));
        int nz = length > FLT_MIN;
        float scale = fs / (nz ? length : 1.0f);
        for (int k = 0; k < 3; k++)
            D->dirs[3 * which + k] = nz ? scale * v[k] : 0.0f;
    }
}

/* What a good corner adds to its group: projected tangent, corner angle, float32 dirs. */
static inline void corner_terms(const mesh_t *M, ix c, const facedir_t *D, gcorner_t *e)
{
    ix f = c / 3, j = c % 3, v = M->fc[c];
    const double *nc = M->n + 3 * (size_t)v;
    const double *cur = M->p + 3 * (size_t)v;
    const double *prev = M->p + 3 * (size_t)M->fc[3 * f + (j + 2) % 3];
    const double *nxt = M->p + 3 * (size_t)M->fc[3 * f + (j + 1) % 3];
    double dp[3], dn[3], u1[3], u2[3];
    for (int k = 0; k < 3; k++) {
        dp[k] = prev[k] - cur[k];
        dn[k] = nxt[k] - cur[k];
    }
    project_unit(D->tdir, nc, e->contrib);
    project_unit(dp, nc, u1);
    project_unit(dn, nc, u2);
    double cosine = dot3(u1, u2);
    cosine = cosine < -1.0 ? -1.0 : (cosine > 1.0 ? 1.0 : cosine);
    e->wgt = acos(cosine);
    const float *nn = M->n32 + 3 * (size_t)v;
    f32_project(D->dirs, nn, e->a);
    f32_project(D->dirs + 3, nn, e->b);
    memcpy(e->bits, e->a, 3 * sizeof(float));
    memcpy(e->bits + 3, e->b, 3 * sizeof(float));
    e->corner = c;
}

/* A group's running sums (one cache line): angle-weighted projected tangents (xyz,
 * weight), the float32 directions a and b summed in float32, its number of good corners. */
typedef struct {
    double s[4];
    float ab[6];
    ix count;
} group_t;

/* No two of m float32 unit vectors whose float32 sum is s can be opposite (float32 dot
 * <= -1, so that pair sums to at most 1.1e-3 in length) when |s| exceeds what m - 2 of
 * them and such a pair could reach, plus the rounding of the float32 sum (at most
 * m * m * 2^-24 per coordinate): the cheap test that spares almost every group the
 * search. */
static inline int none_opposite(const float *s, ix m)
{
    double v[3] = {s[0], s[1], s[2]};
    double mm = (double)m * (double)m;
    return norm3(v) > (m - 2) * (1.0 + 1e-6) + 2e-3 + 1.1e-7 * mm;
}

/* tangents._tangents_mikktspace. Returns 0, or -1 when out of memory. */
static int mikktspace(ix nv, ix nf, const double *p0, const double *n0, const double *uv0,
                      const int64_t *faces, float *out)
{
    const ix nc3 = 3 * nf;
    int status = -1;

    double *p = NULL, *uv = NULL, *n = NULL, *left = NULL, *corr = NULL;
    float *n32 = NULL;
    group_t *grp = NULL;
    ix *fc = NULL, *wv = NULL, *wid = NULL, *offs = NULL, *cnt = NULL, *h1 = NULL, *h2 = NULL;
    ix *foffs = NULL, *fadj = NULL, *cand = NULL, *parent = NULL;
    ix *gid = NULL, *fgoffs = NULL, *fgmem = NULL, *fgof = NULL;
    ix *corr_slot = NULL, *first_live = NULL, *fill = NULL;
    int64_t *rsum = NULL;
    edge_t *he = NULL;
    signed char *orient = NULL, *newo = NULL;
    unsigned char *degen = NULL, *good = NULL, *mark = NULL;
    gcorner_t *gbuf = NULL;
    ix npairs = 0, ng = 0;

    /* Rescaled positions and UVs, unit normals (tangents.compute_tangents). */
    ALLOC(p, 3 * (size_t)nv);
    ALLOC(uv, 2 * (size_t)nv);
    ALLOC(n, 3 * (size_t)nv);
    pow2_rescale(p0, 3 * (size_t)nv, p);
    pow2_rescale(uv0, 2 * (size_t)nv, uv);
    for (ix v = 0; v < nv; v++)
        unit_row(n0 + 3 * (size_t)v, n + 3 * (size_t)v);
    ALLOC(fc, nc3);
    for (ix c = 0; c < nc3; c++)
        fc[c] = (ix)faces[c];

    /* Welded vertex per corner. */
    ALLOC(wv, nv);
    ix nw = weld(nv, p0, n0, uv0, wv);
    if (nw < 0)
        goto oom;
    ALLOC(wid, nc3);
    for (ix c = 0; c < nc3; c++)
        wid[c] = wv[fc[c]];
    free(wv);
    wv = NULL;

    /* Per face: degeneracy and, from the float64 terms (tangents._face_terms), whether
     * it is good and its orientation. */
    mesh_t M = {p, uv, n, fc, NULL};
    ALLOC(degen, nf);
    ALLOC(good, nf);
    ALLOC(orient, nf);
    for (ix f = 0; f < nf; f++) {
        const ix *fv = fc + 3 * (size_t)f;
        const double *q0 = p0 + 3 * (size_t)fv[0], *q1 = p0 + 3 * (size_t)fv[1],
                     *q2 = p0 + 3 * (size_t)fv[2];
        int d01 = q0[0] == q1[0] && q0[1] == q1[1] && q0[2] == q1[2];
        int d02 = q0[0] == q2[0] && q0[1] == q2[1] && q0[2] == q2[2];
        int d12 = q1[0] == q2[0] && q1[1] == q2[1] && q1[2] == q2[2];
        degen[f] = d01 || d02 || d12;
        face_t F;
        face_terms(&M, f, &F);
        int area_ok = fabs(F.area) > REL_EPS * norm2(F.d1) * norm2(F.d2);
        double le1 = norm3(F.e1), le2 = norm3(F.e2);
        int vos_ok = norm3(F.vos) > REL_EPS * (fabs(F.d2[1]) * le1 + fabs(F.d1[1]) * le2);
        int vot_ok = norm3(F.vot) > REL_EPS * (fabs(F.d1[0]) * le2 + fabs(F.d2[0]) * le1);
        good[f] = area_ok && vos_ok && vot_ok && !degen[f];
        orient[f] = good[f] ? (F.area > 0 ? 1 : -1) : 0;
    }

    /* Float32 normals as mikktspace.c sees them (tangents._f32_inputs). */
    ALLOC(n32, 3 * (size_t)nv);
    for (ix v = 0; v < nv; v++) {
        const double *g = n0 + 3 * (size_t)v;
        const double *src = fabs(norm3(g) - 1.0) < 1e-3 ? g : n + 3 * (size_t)v;
        for (int k = 0; k < 3; k++)
            n32[3 * (size_t)v + k] = (float)src[k];
    }
    M.n32 = n32;

    /* Pair half-edges a->b with b->a across welded edges, non-degenerate faces only
     * (tangents._pair_half_edges): bucket by the smaller welded end, sort each bucket by
     * (other end, direction, half-edge), pair the k-th of each direction. Half-edge h is
     * corner h's edge to the next corner of its face. */
    ALLOC(cnt, (size_t)nw + 1);
    memset(cnt, 0, ((size_t)nw + 1) * sizeof(ix));
    for (ix f = 0; f < nf; f++) {
        if (degen[f])
            continue;
        for (int i = 0; i < 3; i++) {
            ix a = wid[3 * f + i], b = wid[3 * f + (i + 1) % 3];
            cnt[a < b ? a : b]++;
        }
    }
    ALLOC(offs, (size_t)nw + 1);
    offs[0] = 0;
    for (ix w = 0; w < nw; w++)
        offs[w + 1] = offs[w] + cnt[w];
    ALLOC(he, offs[nw]);
    memset(cnt, 0, ((size_t)nw + 1) * sizeof(ix));
    for (ix f = 0; f < nf; f++) {
        if (degen[f])
            continue;
        for (int i = 0; i < 3; i++) {
            ix a = wid[3 * f + i], b = wid[3 * f + (i + 1) % 3];
            ix lo = a < b ? a : b, hi = a < b ? b : a;
            edge_t *e = he + offs[lo] + cnt[lo]++;
            e->key = 2u * (uint32_t)hi + (a < b);
            e->h = 3 * f + i;
        }
    }
    free(cnt);
    cnt = NULL;
    ALLOC(h1, offs[nw]);
    ALLOC(h2, offs[nw]);
    for (ix w = 0; w < nw; w++) {
        edge_t *b = he + offs[w];
        ix m = offs[w + 1] - offs[w];
        sort_edges(b, m);
        for (ix s = 0; s < m;) {
            ix e = s;
            while (e < m && (b[e].key >> 1) == (b[s].key >> 1))
                e++;
            ix r = s; /* the b->a half-edges (key even) come first */
            while (r < e && (b[r].key & 1) == 0)
                r++;
            for (ix k = 0; k < r - s && k < e - r; k++) {
                h1[npairs] = b[r + k].h;
                h2[npairs] = b[s + k].h;
                npairs++;
            }
            s = e;
        }
    }
    free(he);
    he = NULL;
    free(offs);
    offs = NULL;

    /* tangents._adopt_orientation: breadth first from the oriented faces, each reached
     * face takes the majority of its oriented neighbours (+1 on ties), layer by layer;
     * only the unoriented (non-degenerate) faces and their neighbours take part. */
    ix nun = 0;
    for (ix f = 0; f < nf; f++)
        nun += orient[f] == 0 && !degen[f];
    if (nun > 0) {
        ALLOC(foffs, (size_t)nf + 1);
        memset(foffs, 0, ((size_t)nf + 1) * sizeof(ix));
        for (ix k = 0; k < npairs; k++) {
            ix fa = h1[k] / 3, fb = h2[k] / 3;
            foffs[fa + 1] += orient[fa] == 0;
            foffs[fb + 1] += orient[fb] == 0;
        }
        for (ix f = 0; f < nf; f++)
            foffs[f + 1] += foffs[f];
        ALLOC(fadj, foffs[nf]);
        ALLOC(fill, nf);
        memcpy(fill, foffs, (size_t)nf * sizeof(ix));
        for (ix k = 0; k < npairs; k++) {
            ix fa = h1[k] / 3, fb = h2[k] / 3;
            if (orient[fa] == 0)
                fadj[fill[fa]++] = fb;
            if (orient[fb] == 0)
                fadj[fill[fb]++] = fa;
        }
        free(fill);
        fill = NULL;
        ALLOC(cand, nun); /* the faces still unoriented */
        ALLOC(newo, nun);
        ix ncand = 0;
        for (ix f = 0; f < nf; f++)
            if (orient[f] == 0 && !degen[f])
                cand[ncand++] = f;
        int exhausted = 0;
        for (int layer = 0; layer < ADOPT_LAYERS && !exhausted; layer++) {
            int reached_any = 0;
            for (ix i = 0; i < ncand; i++) {
                ix g = cand[i];
                int64_t s = 0;
                int reached = 0;
                for (ix e = foffs[g]; e < foffs[g + 1]; e++) {
                    s += orient[fadj[e]];
                    reached |= orient[fadj[e]] != 0;
                }
                newo[i] = reached ? (s >= 0 ? 1 : -1) : 0;
                reached_any |= reached;
            }
            if (!reached_any) {
                exhausted = 1;
                break;
            }
            ix kept = 0;
            for (ix i = 0; i < ncand; i++) {
                orient[cand[i]] = newo[i];
                if (newo[i] == 0)
                    cand[kept++] = cand[i];
            }
            ncand = kept;
        }
        if (!exhausted && ncand > 0) {
            /* Past the layers, each remaining connected region of unoriented faces takes
             * the majority of the oriented faces around it, in one step. */
            ALLOC(parent, nf);
            ALLOC(rsum, nf);
            ALLOC(mark, nf);
            for (ix i = 0; i < ncand; i++) {
                parent[cand[i]] = cand[i];
                rsum[cand[i]] = 0;
                mark[cand[i]] = 0;
            }
            for (ix i = 0; i < ncand; i++)
                for (ix e = foffs[cand[i]]; e < foffs[cand[i] + 1]; e++)
                    if (orient[fadj[e]] == 0)
                        uf_union(parent, cand[i], fadj[e]);
            for (ix i = 0; i < ncand; i++)
                for (ix e = foffs[cand[i]]; e < foffs[cand[i] + 1]; e++)
                    if (orient[fadj[e]] != 0) {
                        ix r = uf_find(parent, cand[i]);
                        rsum[r] += orient[fadj[e]];
                        mark[r] = 1;
                    }
            for (ix i = 0; i < ncand; i++) {
                ix r = uf_find(parent, cand[i]);
                newo[i] = mark[r] ? (rsum[r] >= 0 ? 1 : -1) : 0;
            }
            for (ix i = 0; i < ncand; i++)
                orient[cand[i]] = newo[i];
            free(rsum);
            rsum = NULL;
            free(parent);
            parent = NULL;
        }
        free(cand);
        cand = NULL;
        free(fadj);
        fadj = NULL;
        free(foffs);
        foffs = NULL;
    }

    /* Corners round one welded vertex whose faces share an edge there and have the same
     * orientation form one group (connected components); dense group ids. */
    ALLOC(parent, nc3);
    for (ix c = 0; c < nc3; c++)
        parent[c] = c;
    for (ix k = 0; k < npairs; k++) {
        ix fa = h1[k] / 3, ia = h1[k] % 3, fb = h2[k] / 3, ib = h2[k] % 3;
        if (orient[fa] != orient[fb])
            continue;
        uf_union(parent, 3 * fa + ia, 3 * fb + (ib + 1) % 3);
        uf_union(parent, 3 * fa + (ia + 1) % 3, 3 * fb + ib);
    }
    free(h1);
    h1 = NULL;
    free(h2);
    h2 = NULL;
    /* Dense group ids in place: union-find links a larger root under a smaller one, so
     * each corner's parent is itself (a new group) or an earlier corner of its group,
     * whose id is already known; ids are stored as -(id + 1) until decoded. */
    gid = parent;
    parent = NULL;
    for (ix c = 0; c < nc3; c++) {
        ix y = gid[c];
        gid[c] = y == c ? -(ng++) - 1 : gid[y];
    }
    for (ix c = 0; c < nc3; c++)
        gid[c] = -gid[c] - 1;

    /* Pass over good corners in order: each group's angle-weighted sum of projected
     * tangents (as numpy's bincount sums: corner order) and the sums of its float32
     * directions for the cheap test. */
    ALLOC(grp, ng);
    memset(grp, 0, (size_t)ng * sizeof(group_t));
    for (ix f = 0; f < nf; f++) {
        if (!good[f])
            continue;
        facedir_t D;
        face_dirs(&M, f, &D);
        for (ix c = 3 * f; c < 3 * f + 3; c++) {
            gcorner_t e;
            corner_terms(&M, c, &D, &e);
            group_t *G = grp + gid[c];
            for (int k = 0; k < 3; k++)
                G->s[k] += e.contrib[k] * e.wgt;
            G->s[3] += e.wgt;
            for (int k = 0; k < 3; k++) {
                G->ab[k] += e.a[k];
                G->ab[3 + k] += e.b[k];
            }
            G->count++;
        }
    }

    /* Groups where two directions could be opposite: their good corners, group by
     * group, through the subgroup step; corr holds what each such corner leaves out. */
    ix nflag = 0, nfc = 0, maxm = 0;
    ALLOC(fgof, ng); /* flagged group number, or -1 */
    for (ix g = 0; g < ng; g++) {
        fgof[g] = -1;
        ix m = grp[g].count;
        if (m >= 2 && !(none_opposite(grp[g].ab, m) && none_opposite(grp[g].ab + 3, m))) {
            fgof[g] = nflag++;
            nfc += m;
            if (m > maxm)
                maxm = m;
        }
    }
    if (nflag > 0) {
        ALLOC(fgoffs, (size_t)nflag + 1);
        ALLOC(fgmem, nfc);
        ALLOC(corr_slot, nc3);
        ALLOC(corr, 4 * (size_t)nfc);
        ALLOC(gbuf, maxm);
        ALLOC(left, 4 * (size_t)maxm);
        fgoffs[0] = 0;
        for (ix g = 0, k = 0; g < ng; g++)
            if (fgof[g] >= 0) {
                fgoffs[k + 1] = fgoffs[k] + grp[g].count;
                k++;
            }
        ALLOC(fill, nflag);
        memcpy(fill, fgoffs, (size_t)nflag * sizeof(ix));
        for (ix c = 0; c < nc3; c++) {
            corr_slot[c] = -1;
            if (good[c / 3] && fgof[gid[c]] >= 0)
                fgmem[fill[fgof[gid[c]]]++] = c;
        }
        free(fill);
        fill = NULL;
        for (ix k = 0; k < nflag; k++) {
            ix m = fgoffs[k + 1] - fgoffs[k];
            const ix *members = fgmem + fgoffs[k];
            for (ix i = 0; i < m; i++) {
                facedir_t D;
                face_dirs(&M, members[i] / 3, &D);
                corner_terms(&M, members[i], &D, &gbuf[i]);
            }
            if (subgroup_corrections(gbuf, m, n + 3 * (size_t)fc[members[0]], left) < 0)
                goto oom;
            for (ix i = 0; i < m; i++) {
                ix slot = fgoffs[k] + i;
                corr_slot[gbuf[i].corner] = slot;
                memcpy(corr + 4 * (size_t)slot, left + 4 * (size_t)i, 4 * sizeof(double));
            }
        }
    }

    /* Each corner's frame from its group's sum, less what its subgroup leaves out
     * (no good corner in the group, or nothing left: fallback). */
    static const double none[4] = {0.0, 0.0, 0.0, 0.0};
    for (ix c = 0; c < nc3; c++) {
        if (degen[c / 3])
            continue;
        const group_t *G = grp + gid[c];
        const double *L = corr_slot && corr_slot[c] >= 0 ? corr + 4 * (size_t)corr_slot[c] : none;
        double t[3] = {G->s[0] - L[0], G->s[1] - L[1], G->s[2] - L[2]};
        double weight = G->s[3] - L[3];
        int valid = G->count > 0 && norm3(t) > REL_EPS * weight;
        finalize(t, n + 3 * (size_t)fc[c], (double)orient[c / 3], valid, out + 4 * (size_t)c);
    }

    /* Degenerate triangles copy the frame of the first corner (in face order) of a
     * non-degenerate triangle at the same welded vertex; fallback if there is none. */
    ALLOC(first_live, nw);
    for (ix w = 0; w < nw; w++)
        first_live[w] = -1;
    for (ix c = 0; c < nc3; c++)
        if (!degen[c / 3] && first_live[wid[c]] < 0)
            first_live[wid[c]] = c;
    for (ix c = 0; c < nc3; c++) {
        if (!degen[c / 3])
            continue;
        ix src = first_live[wid[c]];
        if (src >= 0) {
            memcpy(out + 4 * (size_t)c, out + 4 * (size_t)src, 4 * sizeof(float));
        } else {
            finalize(none, n + 3 * (size_t)fc[c], 1.0, 0, out + 4 * (size_t)c);
        }
    }
    status = 0;

oom:
    free(p);
    free(uv);
    free(n);
    free(left);
    free(corr);
    free(n32);
    free(grp);
    free(fc);
    free(wv);
    free(wid);
    free(offs);
    free(cnt);
    free(h1);
    free(h2);
    free(foffs);
    free(fadj);
    free(cand);
    free(parent);
    free(gid);
    free(fgoffs);
    free(fgmem);
    free(fgof);
    free(corr_slot);
    free(first_live);
    free(fill);
    free(rsum);
    free(he);
    free(orient);
    free(newo);
    free(degen);
    free(good);
    free(mark);
    free(gbuf);
    return status;
}

/* -------------------------------------------------------- split by corner tangents */

typedef struct {
    uint32_t bits[4];
    int64_t corner;
} tcorner_t;

static int cmp_tcorner(const void *x, const void *y)
{
    const tcorner_t *a = x, *b = y;
    for (int k = 0; k < 4; k++)
        if (a->bits[k] != b->bits[k])
            return a->bits[k] < b->bits[k] ? -1 : 1;
    return (a->corner > b->corner) - (a->corner < b->corner);
}

/* tangents.split_by_corner_tangents: new vertex per (vertex, tangent bits), ordered by
 * vertex then bits. Returns the number of new vertices, or -1 when out of memory. */
static int64_t split(int64_t nv, int64_t nc3, const int64_t *vid, const uint32_t *bits,
                   uint32_t *new_index, int64_t *src, uint32_t *tan)
{
    int64_t *offs = NULL, *order = NULL, count = -1;
    tcorner_t *buf = NULL;
    ALLOC(offs, nv + 1);
    memset(offs, 0, (size_t)(nv + 1) * sizeof(int64_t));
    for (int64_t c = 0; c < nc3; c++)
        offs[vid[c] + 1]++;
    int64_t maxc = 0;
    for (int64_t v = 0; v < nv; v++) {
        if (offs[v + 1] > maxc)
            maxc = offs[v + 1];
        offs[v + 1] += offs[v];
    }
    ALLOC(order, nc3);
    {
        int64_t *fill;
        ALLOC(fill, nv);
        memcpy(fill, offs, (size_t)nv * sizeof(int64_t));
        for (int64_t c = 0; c < nc3; c++)
            order[fill[vid[c]]++] = c;
        free(fill);
    }
    ALLOC(buf, maxc);
    count = 0;
    for (int64_t v = 0; v < nv; v++) {
        int64_t m = offs[v + 1] - offs[v];
        for (int64_t i = 0; i < m; i++) {
            int64_t c = order[offs[v] + i];
            memcpy(buf[i].bits, bits + 4 * c, sizeof(buf[i].bits));
            buf[i].corner = c;
        }
        if (m > 24) {
            qsort(buf, (size_t)m, sizeof(tcorner_t), cmp_tcorner);
        } else {
            for (int64_t i = 1; i < m; i++) {
                tcorner_t x = buf[i];
                int64_t j = i - 1;
                while (j >= 0 && cmp_tcorner(&buf[j], &x) > 0) {
                    buf[j + 1] = buf[j];
                    j--;
                }
                buf[j + 1] = x;
            }
        }
        for (int64_t i = 0; i < m; i++) {
            if (i == 0 || memcmp(buf[i].bits, buf[i - 1].bits, sizeof(buf[i].bits)) != 0) {
                src[count] = v;
                memcpy(tan + 4 * count, buf[i].bits, sizeof(buf[i].bits));
                count++;
            }
            new_index[buf[i].corner] = (uint32_t)(count - 1);
        }
    }
oom:
    free(offs);
    free(order);
    free(buf);
    return count;
}

/* ------------------------------------------------------------------ Python glue */

/* A C-contiguous buffer of `count` items of one of the formats in `formats` (struct
 * codes) with the item size given. */
static int get_buffer(PyObject *obj, Py_buffer *view, const char *name, const char *formats,
                      Py_ssize_t itemsize, Py_ssize_t count, int writable)
{
    int flags = PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0);
    if (PyObject_GetBuffer(obj, view, flags) < 0)
        return -1;
    const char *fmt = view->format ? view->format : "B";
    if (fmt[0] == '<' || fmt[0] == '=' || fmt[0] == '@')
        fmt++;
    if (view->itemsize != itemsize || strlen(fmt) != 1 || !strchr(formats, fmt[0]) ||
        view->len != count * itemsize) {
        PyErr_Format(PyExc_ValueError,
                     "%s: expected %zd contiguous items of format '%s' and size %zd, got "
                     "format '%s', item size %zd, %zd bytes",
                     name, count, formats, itemsize, view->format ? view->format : "B",
                     view->itemsize, view->len);
        PyBuffer_Release(view);
        return -1;
    }
    return 0;
}

static PyObject *py_mikktspace(PyObject *self, PyObject *args)
{
    (void)self;
    PyObject *objs[5];
    Py_ssize_t nv, nf;
    if (!PyArg_ParseTuple(args, "nnOOOOO", &nv, &nf, &objs[0], &objs[1], &objs[2], &objs[3],
                          &objs[4]))
        return NULL;
    if (nv < 0 || nf < 0 || nv > INT32_MAX || nf > INT32_MAX / 3) {
        PyErr_Format(PyExc_ValueError,
                     "%zd vertices and %zd faces: the compiled kernels take at most 2^31 - 1 "
                     "vertices and corners",
                     nv, nf);
        return NULL;
    }
    static const char *names[5] = {"positions", "normals", "uvs", "faces", "out"};
    Py_ssize_t counts[5] = {3 * nv, 3 * nv, 2 * nv, 3 * nf, 12 * nf};
    Py_buffer views[5];
    int got = 0;
    for (; got < 5; got++) {
        int is_faces = got == 3, is_out = got == 4;
        if (get_buffer(objs[got], &views[got], names[got], is_faces ? "lq" : is_out ? "f" : "d",
                       is_out ? 4 : 8, counts[got], is_out) < 0)
            break;
    }
    int status = 0;
    if (got == 5) {
        const int64_t *faces = views[3].buf;
        for (Py_ssize_t i = 0; i < 3 * nf; i++)
            if (faces[i] < 0 || faces[i] >= nv) {
                PyErr_Format(PyExc_ValueError, "faces[%zd] indexes outside the %zd vertices",
                             i / 3, nv);
                status = -2;
                break;
            }
        if (status == 0) {
            Py_BEGIN_ALLOW_THREADS
            status = mikktspace((ix)nv, (ix)nf, views[0].buf, views[1].buf, views[2].buf, faces,
                                views[4].buf);
            Py_END_ALLOW_THREADS
            if (status == -1)
                PyErr_NoMemory();
        }
    }
    for (int i = 0; i < got; i++)
        PyBuffer_Release(&views[i]);
    if (got < 5 || status != 0)
        return NULL;
    Py_RETURN_NONE;
}

static PyObject *py_split(PyObject *self, PyObject *args)
{
    (void)self;
    PyObject *o_vid, *o_bits, *o_new, *o_src, *o_tan;
    Py_ssize_t nv, nc3;
    if (!PyArg_ParseTuple(args, "nnOOOOO", &nv, &nc3, &o_vid, &o_bits, &o_new, &o_src, &o_tan))
        return NULL;
    Py_buffer v[5];
    PyObject *objs[5] = {o_vid, o_bits, o_new, o_src, o_tan};
    static const char *names[5] = {"vertex ids", "tangent bits", "new index", "source", "tangents"};
    const char *fmts[5] = {"lq", "I", "I", "lq", "I"};
    Py_ssize_t sizes[5] = {8, 4, 4, 8, 4};
    Py_ssize_t counts[5] = {nc3, 4 * nc3, nc3, nc3, 4 * nc3};
    int got = 0;
    for (; got < 5; got++)
        if (get_buffer(objs[got], &v[got], names[got], fmts[got], sizes[got], counts[got],
                       got >= 2) < 0)
            break;
    int64_t count = -2;
    if (got == 5) {
        const int64_t *vid = v[0].buf;
        int bad = 0;
        for (Py_ssize_t i = 0; i < nc3; i++)
            if (vid[i] < 0 || vid[i] >= nv) {
                bad = 1;
                break;
            }
        if (bad) {
            PyErr_SetString(PyExc_ValueError, "vertex ids out of range");
        } else {
            Py_BEGIN_ALLOW_THREADS
            count = split(nv, nc3, vid, v[1].buf, v[2].buf, v[3].buf, v[4].buf);
            Py_END_ALLOW_THREADS
            if (count < 0)
                PyErr_NoMemory();
        }
    }
    for (int i = 0; i < got; i++)
        PyBuffer_Release(&v[i]);
    if (count < 0)
        return NULL;
    return PyLong_FromSsize_t((Py_ssize_t)count);
}

static PyMethodDef methods[] = {
    {"mikktspace", py_mikktspace, METH_VARARGS,
     "mikktspace(V, F, positions, normals, uvs, faces, out): MikkTSpace's per-corner frames "
     "of checked, finite float64 arrays and int64 faces into out (F*3*4 float32); see "
     "nmcompare.tangents."},
    {"split", py_split, METH_VARARGS,
     "split(V, 3F, vertex_ids, tangent_bits, new_index, source, tangents) -> count: new "
     "vertex per (vertex, tangent bits); see nmcompare.tangents.split_by_corner_tangents."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "_tangent_kernels",
    "Compiled kernels of nmcompare.tangents (MikkTSpace tangents, per-vertex split).", -1,
    methods, NULL, NULL, NULL, NULL,
};

PyMODINIT_FUNC PyInit__tangent_kernels(void) { return PyModule_Create(&module); }
