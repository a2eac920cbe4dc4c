/* The float32 bounds of the cone kernel's search (pipeline/geometry/_cone.pyx), CONE_G sources at a
   time: 4 lanes per SSE instruction through the GCC / clang vector extension (with SSE2's min, max
   and movemask on x86), lane by lane in plain C elsewhere or with -DCONE_PLAIN_C (the same IEEE
   operations, so the same floats; -DCONE_NO_SSE keeps the vector extension without the SSE2 calls).

   Why float32: the search spends its time on bounds of blocks that are then dropped (a branch and
   bound proves far more than it finds), and float32 packs 4 sources per instruction where float64
   took one. Bounds only steer and prune the search: the ratios come from the exact float64 test of
   each side (_cone.pyx's _leaf), so every map is the float64 kernel's to the bit
   (tests/test_cone_kernel.py). What makes that hold is that every float32 bound below errs on the
   side of keeping a block (docs/CONE.md, "The float32 bounds"):

   - a key (a lower bound on a block's squared ratio) is at most the float64 key: each float32
     operation rounds once, relative error u = 2^-24; a part is at most 3 roundings from the exact
     value, a key at most 9 (the parts, their sum, the difference of depths twice through the
     square, the square, the quotient), and (1 + u)^9 < 1 + 5.4e-7 is covered by CONE_KEY_SAFE =
     1 - 2^-20 (1 - 9.5e-7);
   - a limit (the squared best ratio times the slack) is rounded up to float32;
   - squares of depth differences are held at 2^-40 or more (a larger square, a smaller key), so
     no product below underflows: a nonzero squared distance is at least (0.5 / W)^2 > 2^-46, and
     so is a nonzero limit (a ratio is at least min(max_ratio, half a texel per unit depth), and
     cone.py takes max_ratio >= 2^-20);
   - texel coordinates are exact in float32 (cone.py takes maps under 2^22 texels a side);
   - ds > m holds in float32 exactly where it does in float64 (both are float32 values). */
#ifndef CONE_SIMD_H
#define CONE_SIMD_H

#include <float.h>
#include <math.h>
#include <string.h>

#define CONE_G 4 /* sources (texels of a row) searched together: a multiple of 4 */
#define CONE_KEY_SAFE 0.99999904632568359375f  /* 1 - 2^-20 */
#define CONE_LEAF_LOW 0.999996185302734375f    /* 1 - 2^-18 */
#define CONE_SQUARE_MIN 9.094947017729282e-13f /* 2^-40 */

/* float32 bounds of a float64 value: at or below x (keys), at or above x (limits) */
static inline float cone_down_f(double x) {
    float f = (float) (x * (1.0 - 1.0 / 8388608.0));
    if ((double) f > x) /* (a subnormal rounded up, or past FLT_MAX to inf) */
        f = x > FLT_MAX ? FLT_MAX : 0.0f;
    return f;
}
static inline float cone_up_f(double x) {
    float f = (float) (x * (1.0 + 1.0 / 8388608.0));
    return (double) f < x ? INFINITY : f;
}

#if (defined(__GNUC__) || defined(__clang__)) && !defined(CONE_PLAIN_C)
typedef float cone_v4f __attribute__((vector_size(16)));
typedef int cone_v4i __attribute__((vector_size(16)));
#define CONE_LANE(v, l) ((v)[l])
static inline cone_v4f cone_v4_load(const float *p) { cone_v4f v; memcpy(&v, p, sizeof v); return v; }
static inline cone_v4i cone_v4_loadi(const int *p) { cone_v4i v; memcpy(&v, p, sizeof v); return v; }
static inline cone_v4f cone_v4_all(float x) { cone_v4f v = {x, x, x, x}; return v; }
static inline cone_v4i cone_v4_mask(int on) { cone_v4i v = {0, 0, 0, 0}; return v - (on != 0); }
/* mask ? a : b, lane by lane (mask lanes are 0 or all ones) */
static inline cone_v4f cone_v4_pick(cone_v4i mask, cone_v4f a, cone_v4f b) {
    return (cone_v4f) (((cone_v4i) a & mask) | ((cone_v4i) b & ~mask));
}
#define CONE_LT(a, b) ((a) < (b))
#define CONE_GT(a, b) ((a) > (b))
#define CONE_LE(a, b) ((a) <= (b))
#define CONE_GE(a, b) ((a) >= (b))
#define CONE_AND(a, b) ((a) & (b))
#define CONE_OR(a, b) ((a) | (b))
#define CONE_ADD(a, b) ((a) + (b))
#define CONE_SUB(a, b) ((a) - (b))
#define CONE_MUL(a, b) ((a) * (b))
#define CONE_DIV(a, b) ((a) / (b))
#define CONE_NEG(a) (-(a))
#else
/* plain C: a 4-lane struct and the same operations lane by lane */
typedef struct { float v[4]; } cone_v4f;
typedef struct { int v[4]; } cone_v4i;
#define CONE_LANE(x, l) ((x).v[l])
static inline cone_v4f cone_v4_load(const float *p) { cone_v4f r; memcpy(r.v, p, sizeof r.v); return r; }
static inline cone_v4i cone_v4_loadi(const int *p) { cone_v4i r; memcpy(r.v, p, sizeof r.v); return r; }
static inline cone_v4f cone_v4_all(float x) { cone_v4f r = {{x, x, x, x}}; return r; }
static inline cone_v4i cone_v4_mask(int on) { cone_v4i r = {{-(on != 0), -(on != 0), -(on != 0), -(on != 0)}}; return r; }
static inline cone_v4f cone_v4_pick(cone_v4i m, cone_v4f a, cone_v4f b) {
    cone_v4f r; for (int l = 0; l < 4; l++) r.v[l] = m.v[l] ? a.v[l] : b.v[l]; return r;
}
#define CONE_BIN(name, T, R, op) \
    static inline R name(T a, T b) { R r; for (int l = 0; l < 4; l++) r.v[l] = op; return r; }
CONE_BIN(cone_lt, cone_v4f, cone_v4i, -(a.v[l] < b.v[l]))
CONE_BIN(cone_gt, cone_v4f, cone_v4i, -(a.v[l] > b.v[l]))
CONE_BIN(cone_le, cone_v4f, cone_v4i, -(a.v[l] <= b.v[l]))
CONE_BIN(cone_ge, cone_v4f, cone_v4i, -(a.v[l] >= b.v[l]))
CONE_BIN(cone_and, cone_v4i, cone_v4i, a.v[l] & b.v[l])
CONE_BIN(cone_or, cone_v4i, cone_v4i, a.v[l] | b.v[l])
CONE_BIN(cone_add, cone_v4f, cone_v4f, a.v[l] + b.v[l])
CONE_BIN(cone_sub, cone_v4f, cone_v4f, a.v[l] - b.v[l])
CONE_BIN(cone_mul, cone_v4f, cone_v4f, a.v[l] * b.v[l])
CONE_BIN(cone_div, cone_v4f, cone_v4f, a.v[l] / b.v[l])
static inline cone_v4f cone_neg(cone_v4f a) { cone_v4f r; for (int l = 0; l < 4; l++) r.v[l] = -a.v[l]; return r; }
#define CONE_LT(a, b) cone_lt(a, b)
#define CONE_GT(a, b) cone_gt(a, b)
#define CONE_LE(a, b) cone_le(a, b)
#define CONE_GE(a, b) cone_ge(a, b)
#define CONE_AND(a, b) cone_and(a, b)
#define CONE_OR(a, b) cone_or(a, b)
#define CONE_ADD(a, b) cone_add(a, b)
#define CONE_SUB(a, b) cone_sub(a, b)
#define CONE_MUL(a, b) cone_mul(a, b)
#define CONE_DIV(a, b) cone_div(a, b)
#define CONE_NEG(a) cone_neg(a)
#endif

/* a < b ? a : b, a > b ? a : b (minps / maxps on x86), and the lanes of a mask as 4 bits */
#if defined(__SSE2__) && !defined(CONE_PLAIN_C) && !defined(CONE_NO_SSE)
#include <emmintrin.h>
static inline cone_v4f cone_v4_lesser(cone_v4f a, cone_v4f b) { return (cone_v4f) _mm_min_ps((__m128) a, (__m128) b); }
static inline cone_v4f cone_v4_greater(cone_v4f a, cone_v4f b) { return (cone_v4f) _mm_max_ps((__m128) a, (__m128) b); }
static inline unsigned cone_v4_bits(cone_v4i m) { return (unsigned) _mm_movemask_ps(_mm_castsi128_ps((__m128i) m)); }
#else
static inline cone_v4f cone_v4_lesser(cone_v4f a, cone_v4f b) { return cone_v4_pick(CONE_LT(a, b), a, b); }
static inline cone_v4f cone_v4_greater(cone_v4f a, cone_v4f b) { return cone_v4_pick(CONE_GT(a, b), a, b); }
static inline unsigned cone_v4_bits(cone_v4i m) {
    unsigned r = 0;
    for (int l = 0; l < 4; l++) r |= (unsigned) (CONE_LANE(m, l) != 0) << l;
    return r;
}
#endif
static inline cone_v4f cone_v4_min(cone_v4f a, cone_v4f b) { return cone_v4_lesser(b, a); }

/* The parts of the squared distance from the sources' centres (column s + 1/2) to a block's column
   span [lo, hi) that _cone.pyx's keys add up (cone_kernel._parts), for the CONE_G sources at
   once: part[0 .. G) across (to the span), part[G .. 2G) plus (to the columns right of s in it),
   part[2G .. 3G) minus (to those at or left of s), times inv2 = 1 / W^2; valid[0 .. G) = hi > s,
   valid[G .. 2G) = lo <= s (0 or all ones). lo, hi, s: unwrapped columns (exact floats). */
static inline void cone_col_parts(float lo, float hi, const float *srcf, float inv2, float *part, int *valid) {
    const cone_v4f zero = cone_v4_all(0.0f), vlo = cone_v4_all(lo), vhi = cone_v4_all(hi);
    const cone_v4f one = cone_v4_all(1.0f), half = cone_v4_all(0.5f), vinv = cone_v4_all(inv2);
    for (int h = 0; h < CONE_G; h += 4) {
        cone_v4f s = cone_v4_load(srcf + h);
        cone_v4f x = CONE_ADD(s, half);
        cone_v4f below = CONE_SUB(vlo, x), above = CONE_SUB(x, vhi);
        /* across: the gap from x to [lo, hi] */
        cone_v4f g = cone_v4_greater(cone_v4_greater(above, below), zero);
        cone_v4f across = CONE_MUL(CONE_MUL(g, g), vinv);
        /* plus: to [max(lo, s) + 1, hi] */
        cone_v4f bp = CONE_SUB(CONE_ADD(cone_v4_greater(s, vlo), one), x);
        g = cone_v4_greater(cone_v4_greater(above, bp), zero);
        cone_v4f plus = CONE_MUL(CONE_MUL(g, g), vinv);
        /* minus: to [lo, min(hi - 1, s)] */
        cone_v4f am = CONE_SUB(x, cone_v4_lesser(s, CONE_SUB(vhi, one)));
        g = cone_v4_greater(cone_v4_greater(am, below), zero);
        cone_v4f minus = CONE_MUL(CONE_MUL(g, g), vinv);
        cone_v4i vp = CONE_GT(vhi, s), vm = CONE_LE(vlo, s);
        memcpy(part + h, &across, 16);
        memcpy(part + CONE_G + h, &plus, 16);
        memcpy(part + 2 * CONE_G + h, &minus, 16);
        memcpy(valid + h, &vp, 16);  /* (masks: 0 or all ones) */
        memcpy(valid + CONE_G + h, &vm, 16);
    }
}

/* A child block's 4 direction terms for 4 sources: the squared distance n (its part sums), the
   depth difference d = ds - m and whether the direction counts (ok) */
typedef struct { cone_v4f n[4], q[4]; cone_v4i ok[4]; } cone_terms;

static inline void cone_child_terms(const float *cp, const int *cv, const float *rp, const int *rv,
                                    const float *m, const float *ds, int h, cone_terms *t) {
    const cone_v4f zero = cone_v4_all(0.0f), tiny = cone_v4_all(CONE_SQUARE_MIN);
    cone_v4f ac = cone_v4_load(cp + h), plus = cone_v4_load(cp + CONE_G + h);
    cone_v4f minus = cone_v4_load(cp + 2 * CONE_G + h), s = cone_v4_load(ds + h);
    t->n[0] = CONE_ADD(plus, cone_v4_all(rp[0]));
    t->n[1] = CONE_ADD(minus, cone_v4_all(rp[0]));
    t->n[2] = CONE_ADD(cone_v4_all(rp[1]), ac);
    t->n[3] = CONE_ADD(cone_v4_all(rp[2]), ac);
    cone_v4i ok[4] = {cone_v4_loadi(cv + h), cone_v4_loadi(cv + CONE_G + h), cone_v4_mask(rv[0]),
                      cone_v4_mask(rv[1])};
    for (int d = 0; d < 4; d++) {
        cone_v4f diff = CONE_SUB(s, cone_v4_all(m[d]));
        cone_v4f q = CONE_MUL(diff, diff);
        t->q[d] = cone_v4_greater(q, tiny);
        t->ok[d] = CONE_AND(ok[d], CONE_GT(diff, zero));
    }
}

/* One child block for the CONE_G sources: whether it can hold a side below some source's limit
   (lim: the limits rounded up), decided as n * CONE_KEY_SAFE < lim * q in some direction, with no
   division (most children are dropped here); where it can, its key per source (a lower bound on
   the squared ratio any side in it puts on the source; inf where none can) into key[0 .. G) and
   their minimum (the search's order) into *least, from the same terms. Returns 1 when kept.
   cp, cv: the child's column span parts and validity (cone_col_parts), rp, rv: its row span's
   (across, plus, minus) and (plus, minus) validity, m: its shallowest side depth per direction
   (+c, -c, +r, -r), ds: the sources' depths. */
static inline int cone_child(const float *cp, const int *cv, const float *rp, const int *rv, const float *m,
                             const float *ds, const float *lim, float *key, float *least) {
    const cone_v4f safe = cone_v4_all(CONE_KEY_SAFE), inf = cone_v4_all(INFINITY);
    cone_terms t[CONE_G / 4];
    cone_v4i any = cone_v4_mask(0);
    for (int h = 0; h < CONE_G; h += 4) {
        cone_terms *th = &t[h / 4];
        cone_child_terms(cp, cv, rp, rv, m, ds, h, th);
        cone_v4f l = cone_v4_load(lim + h);
        for (int d = 0; d < 4; d++)
            any = CONE_OR(any, CONE_AND(th->ok[d], CONE_LT(CONE_MUL(th->n[d], safe), CONE_MUL(l, th->q[d]))));
    }
    if (cone_v4_bits(any) == 0)
        return 0;
    cone_v4f low = inf;
    for (int h = 0; h < CONE_G; h += 4) {
        const cone_terms *th = &t[h / 4];
        cone_v4f k = inf;
        for (int d = 0; d < 4; d++)
            k = cone_v4_min(k, cone_v4_pick(th->ok[d], CONE_MUL(CONE_DIV(th->n[d], th->q[d]), safe), inf));
        memcpy(key + h, &k, 16);
        low = cone_v4_min(low, k);
    }
    float a0 = CONE_LANE(low, 1) < CONE_LANE(low, 0) ? CONE_LANE(low, 1) : CONE_LANE(low, 0);
    float b0 = CONE_LANE(low, 3) < CONE_LANE(low, 2) ? CONE_LANE(low, 3) : CONE_LANE(low, 2);
    *least = b0 < a0 ? b0 : a0;
    return 1;
}

/* Which sources a side of texel a could give a ratio below its limit: bit g clear only where
   float32 proves that source's exact float64 test (dist2 < limit * gap^2, _cone.pyx's _leaf)
   fails. da: a's depth; bits: its descending sides; cdc: its unwrapped column; by_row: whether a
   row side of a faces the sources; cl, rx: its row offset's column-side along and row-side across
   squared distances; srcf, ds, lim: the sources' columns, depths and limits (rounded up); invw:
   1 / W. The float32 distance and product are within 8 roundings (under 5e-7) of float64's, so
   scaling the distance by CONE_LEAF_LOW = 1 - 2^-18 keeps every source whose test can pass. */
static inline unsigned cone_leaf_pass(float da, unsigned bits, float cdc, int by_row, float cl, float rx,
                                      const float *srcf, const float *ds, const float *lim, float invw) {
    const cone_v4f inf = cone_v4_all(INFINITY), zero = cone_v4_all(0.0f), half = cone_v4_all(0.5f);
    const cone_v4f low = cone_v4_all(CONE_LEAF_LOW), vinv = cone_v4_all(invw);
    cone_v4i plus = cone_v4_mask(bits & 1u), minus = cone_v4_mask(bits & 2u), row = cone_v4_mask(by_row);
    unsigned pass = 0;
    for (int h = 0; h < CONE_G; h += 4) {
        cone_v4f dc = CONE_SUB(cone_v4_all(cdc), cone_v4_load(srcf + h));
        cone_v4f adc = cone_v4_pick(CONE_LT(dc, zero), CONE_NEG(dc), dc);
        cone_v4f across = CONE_MUL(CONE_ADD(adc, half), vinv);
        cone_v4f along = CONE_MUL(cone_v4_greater(CONE_SUB(adc, half), zero), vinv);
        cone_v4i col = CONE_OR(CONE_AND(plus, CONE_GE(dc, zero)), CONE_AND(minus, CONE_LE(dc, zero)));
        cone_v4f d2 = cone_v4_min(cone_v4_pick(col, CONE_ADD(CONE_MUL(across, across), cone_v4_all(cl)), inf),
                                  cone_v4_pick(row, CONE_ADD(CONE_MUL(along, along), cone_v4_all(rx)), inf));
        cone_v4f gap = CONE_SUB(cone_v4_load(ds + h), cone_v4_all(da));
        cone_v4i ok = CONE_AND(CONE_GT(gap, zero),
                               CONE_LT(CONE_MUL(d2, low), CONE_MUL(cone_v4_load(lim + h), CONE_MUL(gap, gap))));
        pass |= cone_v4_bits(ok) << h;
    }
    return pass;
}

#endif
