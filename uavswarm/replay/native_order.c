/* The Reward-TD sampler's order engine in C: bit for bit uavswarm/replay/_order.py's PyTorch code.
 *
 * An order is the stored items sorted by descending priority, ties by ascending slot. It is held
 * as two int32 arrays, vkey (desc_key of the float32 value: ascending vkey = descending value)
 * and slot, ascending in the composite key vkey * 2^32 + slot. The TD order carries one float32
 * per position, base = rho * rank_r (or -inf once the item is forgotten). The distribution pass
 * computes, per position i, the competition TD rank t (1 + the position of the first item with
 * the same vkey), rank_C = base + t * (1 - rho) (eq. 23), P_C (eq. 24) and the float64 sum of
 * P_C over each block of 32 positions (a fixed pairwise tree: j and j + 16, then j and j + 8,
 * ...), then the blocks' CDF; a draw is an inverse CDF over the blocks, then over the block's
 * running sum (added in position order). Every float operation is the one the PyTorch code does,
 * in the same order (compiled with -ffp-contract=off: no fused multiply-adds).
 */
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>
#if defined(__AVX2__)
#include <immintrin.h>
#elif defined(__SSE2__)
#include <emmintrin.h>
#endif

#if defined(__GNUC__) || defined(__clang__)
#define PREFETCH(a) __builtin_prefetch(a)
#else
#define PREFETCH(a) ((void)0)
#endif

#define BLOCK 32
#define CHUNK (8 * BLOCK) /* positions per step of the distribution pass */
#define TWO32 4294967296LL

static inline int32_t desc_key(float v) {
    v = v + 0.0f; /* -0.0 -> 0.0: equal values, equal keys */
    int32_t bits;
    memcpy(&bits, &v, sizeof bits);
    int32_t ascending = bits < 0 ? bits ^ 0x7FFFFFFF : bits;
    return ~ascending;
}

static inline int64_t composite(int32_t vkey, int64_t slot) { return (int64_t)vkey * TWO32 + slot; }
static inline int32_t vkey_of(int64_t c) { return (int32_t)(uint32_t)((uint64_t)c >> 32); }
static inline int32_t slot_of(int64_t c) { return (int32_t)(c & 0xFFFFFFFFLL); }

/* ---------------------------------------------------------------------------------------------
 * Sorting the changed keys: LSD radix sort of int64 keys over the bits [from, 64) that are not
 * the same in every key, 8 bits per pass (11 for many keys). Values rarely tie, so the keys are
 * sorted by their value half first; only if two of them then share it are the slot bits sorted
 * too (a second, full sort). */
static int radix_sort(int64_t *key, float *carry, int64_t k, int from) {
    static const uint64_t sign = 0x8000000000000000ULL;
    uint64_t all_and = ~0ULL, all_or = 0;
    for (int64_t i = 0; i < k; i++) {
        uint64_t x = (uint64_t)key[i] ^ sign;
        all_and &= x;
        all_or |= x;
    }
    uint64_t varying = (all_and ^ all_or) & (~0ULL << from);
    if (!varying) return 0; /* nothing to sort on */
    int low = 0, high = 63;
    while (!((varying >> low) & 1)) low++;
    while (!((varying >> high) & 1)) high--;
    const int bits = k < 8192 ? 8 : 11; /* the histogram's clearing and prefix cost 2^bits */
    const uint64_t mask = ((uint64_t)1 << bits) - 1;
    const int buckets = 1 << bits;
    int64_t *tk = malloc((size_t)k * sizeof *tk);
    float *tc = carry ? malloc((size_t)k * sizeof *tc) : NULL;
    uint32_t *count = malloc((size_t)buckets * sizeof *count);
    if (!tk || (carry && !tc) || !count) {
        free(tk);
        free(tc);
        free(count);
        return -1;
    }
    int64_t *ak = key, *bk = tk;
    float *ac = carry, *bc = tc;
    for (int shift = low; shift <= high; shift += bits) {
        memset(count, 0, (size_t)buckets * sizeof *count);
        for (int64_t i = 0; i < k; i++) count[(((uint64_t)ak[i] ^ sign) >> shift) & mask]++;
        uint32_t start = 0;
        for (int v = 0; v < buckets; v++) {
            uint32_t here = count[v];
            count[v] = start;
            start += here;
        }
        if (carry) {
            for (int64_t i = 0; i < k; i++) {
                uint32_t at = count[(((uint64_t)ak[i] ^ sign) >> shift) & mask]++;
                bk[at] = ak[i];
                bc[at] = ac[i];
            }
        } else {
            for (int64_t i = 0; i < k; i++) bk[count[(((uint64_t)ak[i] ^ sign) >> shift) & mask]++] = ak[i];
        }
        int64_t *sk = ak;
        ak = bk;
        bk = sk;
        float *sc = ac;
        ac = bc;
        bc = sc;
    }
    if (ak != key) {
        memcpy(key, ak, (size_t)k * sizeof *key);
        if (carry) memcpy(carry, ac, (size_t)k * sizeof *carry);
    }
    free(tk);
    free(tc);
    free(count);
    return 0;
}

static int sort_keys(int64_t *key, float *carry, int64_t k) {
    if (k < 2) return 0;
    if (radix_sort(key, carry, k, 32)) return -1;
    for (int64_t i = 1; i < k; i++) {
        if (vkey_of(key[i]) == vkey_of(key[i - 1])) return radix_sort(key, carry, k, 0);
    }
    return 0;
}

/* ---------------------------------------------------------------------------------------------
 * The distribution pass. */

typedef struct {
    const int32_t *vkey; /* the TD order being processed */
    const int32_t *slot;
    int64_t *coarse;     /* if not NULL: the composite key of every 64th position is written here */
    const float *base;
    float omr;          /* 1 - rho, as a float32 */
    int mode;           /* 1: eta = 1 (P = 1 / rank_C); 0: eta = 0 (P = 1 where rank_C > -inf);
                           2: leave rank_C in p (the caller applies |.|^-eta) */
    float *p;
    double *block_sum;
    int64_t done;       /* positions [0, done) are processed */
    int32_t rank;       /* the TD rank of position done - 1 */
    float top;          /* the largest rank_C so far */
} Dist;

/* The positions i in [lo, hi) whose vkey equals that of position i - 1, as bits (bit i - lo of
 * ties[(i - lo) / 64]); returns how many. hi - lo <= CHUNK. */
static inline int tie_bits(const int32_t *vkey, int64_t lo, int64_t hi, uint64_t *ties) {
    memset(ties, 0, CHUNK / 8);
    int64_t i = lo;
#if defined(__AVX2__)
    for (; i + 8 <= hi; i += 8) {
        __m256i eq = _mm256_cmpeq_epi32(_mm256_loadu_si256((const __m256i *)(vkey + i)),
                                        _mm256_loadu_si256((const __m256i *)(vkey + i - 1)));
        uint64_t bits = (uint64_t)(uint32_t)_mm256_movemask_ps(_mm256_castsi256_ps(eq));
        ties[(i - lo) >> 6] |= bits << ((i - lo) & 63);
    }
#elif defined(__SSE2__)
    for (; i + 4 <= hi; i += 4) {
        __m128i eq = _mm_cmpeq_epi32(_mm_loadu_si128((const __m128i *)(vkey + i)),
                                     _mm_loadu_si128((const __m128i *)(vkey + i - 1)));
        uint64_t bits = (uint64_t)(uint32_t)_mm_movemask_ps(_mm_castsi128_ps(eq));
        ties[(i - lo) >> 6] |= bits << ((i - lo) & 63);
    }
#endif
    for (; i < hi; i++) ties[(i - lo) >> 6] |= (uint64_t)(vkey[i] == vkey[i - 1]) << ((i - lo) & 63);
    int count = 0;
    for (int w = 0; w < CHUNK / 64; w++) {
#if defined(__GNUC__) || defined(__clang__)
        count += __builtin_popcountll(ties[w]);
#else
        for (uint64_t x = ties[w]; x; x &= x - 1) count++;
#endif
    }
    return count;
}

static inline int lowest_bit(uint64_t x) {
#if defined(__GNUC__) || defined(__clang__)
    return __builtin_ctzll(x);
#else
    int b = 0;
    while (!(x & 1)) {
        x >>= 1;
        b++;
    }
    return b;
#endif
}

/* Competition TD ranks of [lo, hi) into t (mixed ranges: a branch-free chain of conditional moves). */
static inline void tied_ranks(const int32_t *vkey, int64_t lo, int64_t hi, int32_t *rank, int32_t *t) {
    int32_t r = *rank;
    for (int64_t i = lo; i < hi; i++) {
        int32_t change = -(int32_t)(i == 0 || vkey[i] != vkey[i - 1]); /* all ones at a group's start */
        r = (r & ~change) | ((int32_t)(i + 1) & change);
        t[i - lo] = r;
    }
    *rank = r;
}

/* q[i] = P_C of rank_C = base[i] + tf * omr, tf = (float)t (t == NULL: tf = first + i, the ranks
 * of a range without ties; exact, as every rank is below 2^24). Returns max(top, every rank_C). */
static inline float rank_c(const float *base, const int32_t *t, int64_t first, int64_t m, float omr, int mode,
                           float *q, float top) {
    int64_t i = 0;
#if defined(__AVX2__)
    const __m256 vomr = _mm256_set1_ps(omr), one = _mm256_set1_ps(1.0f), ninf = _mm256_set1_ps(-INFINITY);
    const __m256 eight = _mm256_set1_ps(8.0f);
    __m256 top0 = _mm256_set1_ps(top);
    __m256 tf = _mm256_add_ps(_mm256_set1_ps((float)first), _mm256_setr_ps(0, 1, 2, 3, 4, 5, 6, 7));
    for (; i + 8 <= m; i += 8) {
        __m256 ti = t ? _mm256_cvtepi32_ps(_mm256_loadu_si256((const __m256i *)(t + i))) : tf;
        __m256 r = _mm256_add_ps(_mm256_loadu_ps(base + i), _mm256_mul_ps(ti, vomr));
        top0 = _mm256_max_ps(r, top0); /* r > top ? r : top (no NaN here) */
        if (mode == 1) r = _mm256_div_ps(one, r);
        else if (mode == 0) r = _mm256_and_ps(_mm256_cmp_ps(r, ninf, _CMP_GT_OQ), one);
        _mm256_storeu_ps(q + i, r);
        tf = _mm256_add_ps(tf, eight);
    }
    float lanes[8];
    _mm256_storeu_ps(lanes, top0);
    for (int l = 0; l < 8; l++) top = lanes[l] > top ? lanes[l] : top;
#elif defined(__SSE2__)
    const __m128 vomr = _mm_set1_ps(omr), one = _mm_set1_ps(1.0f), ninf = _mm_set1_ps(-INFINITY);
    const __m128 four = _mm_set1_ps(4.0f);
    __m128 top0 = _mm_set1_ps(top);
    __m128 tf = _mm_add_ps(_mm_set1_ps((float)first), _mm_setr_ps(0.0f, 1.0f, 2.0f, 3.0f));
    for (; i + 4 <= m; i += 4) {
        __m128 ti = t ? _mm_cvtepi32_ps(_mm_loadu_si128((const __m128i *)(t + i))) : tf;
        __m128 r = _mm_add_ps(_mm_loadu_ps(base + i), _mm_mul_ps(ti, vomr));
        top0 = _mm_max_ps(r, top0); /* r > top ? r : top (no NaN here) */
        if (mode == 1) r = _mm_div_ps(one, r);
        else if (mode == 0) r = _mm_and_ps(_mm_cmpgt_ps(r, ninf), one);
        _mm_storeu_ps(q + i, r);
        tf = _mm_add_ps(tf, four);
    }
    float lanes[4];
    _mm_storeu_ps(lanes, top0);
    for (int l = 0; l < 4; l++) top = lanes[l] > top ? lanes[l] : top;
#endif
    for (; i < m; i++) {
        float tt = t ? (float)t[i] : (float)(first + i);
        float scaled = tt * omr, r = base[i] + scaled;
        top = r > top ? r : top;
        q[i] = mode == 1 ? 1.0f / r : mode == 0 ? (r > -INFINITY ? 1.0f : 0.0f) : r;
    }
    return top;
}

/* The float64 sum of each of nblk blocks of 32 floats at q: (double)q[j] + (double)q[j + 16] for
 * j < 16, then pairs j, j + 8 of those, then j, j + 4, then j, j + 2, then the last two. */
static inline void block_sums(const float *q, int64_t nblk, double *out) {
    for (int64_t b = 0; b < nblk; b++) {
        const float *r = q + b * BLOCK;
#if defined(__AVX2__)
        __m256 a0 = _mm256_loadu_ps(r), a1 = _mm256_loadu_ps(r + 8), a2 = _mm256_loadu_ps(r + 16),
               a3 = _mm256_loadu_ps(r + 24);
        /* s[j] = q[j] + q[j + 16]: four vectors of four */
        __m256d v0 = _mm256_add_pd(_mm256_cvtps_pd(_mm256_castps256_ps128(a0)), _mm256_cvtps_pd(_mm256_castps256_ps128(a2)));
        __m256d v1 = _mm256_add_pd(_mm256_cvtps_pd(_mm256_extractf128_ps(a0, 1)), _mm256_cvtps_pd(_mm256_extractf128_ps(a2, 1)));
        __m256d v2 = _mm256_add_pd(_mm256_cvtps_pd(_mm256_castps256_ps128(a1)), _mm256_cvtps_pd(_mm256_castps256_ps128(a3)));
        __m256d v3 = _mm256_add_pd(_mm256_cvtps_pd(_mm256_extractf128_ps(a1, 1)), _mm256_cvtps_pd(_mm256_extractf128_ps(a3, 1)));
        v0 = _mm256_add_pd(v0, v2); /* s[j] + s[j + 8] */
        v1 = _mm256_add_pd(v1, v3);
        v0 = _mm256_add_pd(v0, v1); /* s[j] + s[j + 4] */
        __m128d w = _mm_add_pd(_mm256_castpd256_pd128(v0), _mm256_extractf128_pd(v0, 1)); /* s[j] + s[j + 2] */
        out[b] = _mm_cvtsd_f64(_mm_add_sd(w, _mm_unpackhi_pd(w, w)));
#elif defined(__SSE2__)
        __m128d v[8];
        for (int g = 0; g < 4; g++) { /* floats 4g..4g+3 with 4g+16..4g+19 */
            __m128 lo = _mm_loadu_ps(r + 4 * g), hi = _mm_loadu_ps(r + 4 * g + 16);
            v[2 * g] = _mm_add_pd(_mm_cvtps_pd(lo), _mm_cvtps_pd(hi));
            v[2 * g + 1] = _mm_add_pd(_mm_cvtps_pd(_mm_movehl_ps(lo, lo)), _mm_cvtps_pd(_mm_movehl_ps(hi, hi)));
        }
        for (int g = 0; g < 4; g++) v[g] = _mm_add_pd(v[g], v[g + 4]); /* s[j] + s[j + 8] */
        for (int g = 0; g < 2; g++) v[g] = _mm_add_pd(v[g], v[g + 2]); /* s[j] + s[j + 4] */
        v[0] = _mm_add_pd(v[0], v[1]);                                  /* s[j] + s[j + 2] */
        out[b] = _mm_cvtsd_f64(_mm_add_sd(v[0], _mm_unpackhi_pd(v[0], v[0])));
#else
        double s[16];
        for (int j = 0; j < 16; j++) s[j] = (double)r[j] + (double)r[j + 16];
        for (int j = 0; j < 8; j++) s[j] = s[j] + s[j + 8];
        for (int j = 0; j < 4; j++) s[j] = s[j] + s[j + 4];
        for (int j = 0; j < 2; j++) s[j] = s[j] + s[j + 2];
        out[b] = s[0] + s[1];
#endif
    }
}

/* The block CDF cum[b + 1] = cum[b] + block_sum[b] from block first on; returns cum[nb]. */
static inline double cdf_from(const double *block_sum, int64_t nb, int64_t first, double *cum) {
    if (first == 0) cum[0] = 0.0;
    double c = cum[first];
    for (int64_t b = first; b < nb; b++) {
        c += block_sum[b];
        cum[b + 1] = c;
    }
    return cum[nb];
}

/* The distribution of positions [lo, hi) (lo a multiple of CHUNK, hi - lo <= CHUNK). */
static void dist_chunk(Dist *d, int64_t lo, int64_t hi) {
    int32_t t[CHUNK];
    uint64_t ties[CHUNK / 64];
    int64_t m = hi - lo;
    float *q = d->p + lo;
    if (d->coarse) {
        for (int64_t j = (lo + 63) & ~(int64_t)63; j < hi; j += 64) d->coarse[j >> 6] = composite(d->vkey[j], d->slot[j]);
    }
    int first_tie = lo > 0 && d->vkey[lo] == d->vkey[lo - 1]; /* position 0 never ties */
    int n_ties = first_tie + (m > 1 ? tie_bits(d->vkey, lo + 1, hi, ties) : 0);
    if (n_ties == 0) { /* rank = position + 1 */
        d->top = rank_c(d->base + lo, NULL, lo + 1, m, d->omr, d->mode, q, d->top);
        d->rank = (int32_t)hi;
    } else {
        if (n_ties == m) {
            for (int64_t i = 0; i < m; i++) t[i] = d->rank; /* one tie group goes on */
        } else if (n_ties * 8 > m) {
            tied_ranks(d->vkey, lo, hi, &d->rank, t);
        } else { /* a few ties: position + 1, then each tied position takes its predecessor's rank */
            for (int64_t i = 0; i < m; i++) t[i] = (int32_t)(lo + i + 1);
            if (first_tie) t[0] = d->rank;
            for (int w = 0; w < CHUNK / 64; w++) {
                for (uint64_t x = ties[w]; x; x &= x - 1) {
                    int64_t j = 1 + w * 64 + lowest_bit(x); /* bit b stands for position lo + 1 + b */
                    t[j] = t[j - 1];
                }
            }
            d->rank = t[m - 1];
        }
        d->top = rank_c(d->base + lo, t, 0, m, d->omr, d->mode, q, d->top);
    }
    if (d->mode != 2) {
        int64_t nblk = (m + BLOCK - 1) / BLOCK;
        memset(q + m, 0, (size_t)(nblk * BLOCK - m) * sizeof *q);
        block_sums(q, nblk, d->block_sum + lo / BLOCK);
    }
    d->done = hi;
}

static inline void dist_upto(Dist *d, int64_t o) {
    while (d->done + CHUNK <= o) dist_chunk(d, d->done, d->done + CHUNK);
}

/* The last partial chunk, the zeros up to the end of the sentinel block, the CDF. */
static double dist_finish(Dist *d, int64_t n, double *cum, float *rc_max) {
    dist_upto(d, n);
    if (d->done < n) dist_chunk(d, d->done, n);
    int64_t nb = (n + BLOCK - 1) / BLOCK;
    memset(d->p + n, 0, (size_t)((nb + 1) * BLOCK - n) * sizeof *d->p);
    *rc_max = d->top;
    if (d->mode == 2) return 0.0;
    return cdf_from(d->block_sum, nb, 0, cum);
}

/* ---------------------------------------------------------------------------------------------
 * Merging changes into an order. */

typedef struct {
    int32_t *vkey, *slot;
    float *carry; /* NULL for an order without carry */
} Order;

/* Copy the items of src from a.. that lie before position stop and are below e (a composite)
 * to dst at b..: eight at a time while the eighth qualifies (one comparison per eight), then one
 * by one. */
static inline void copy_until(const Order *src, int64_t stop, int64_t e, int64_t *i, const Order *dst, int64_t *o,
                              const int with_carry) {
    const int32_t *restrict sv = src->vkey, *restrict ss = src->slot;
    const float *restrict sc = src->carry;
    int32_t *restrict dv = dst->vkey, *restrict ds = dst->slot;
    float *restrict dc = dst->carry;
    int64_t a = *i, b = *o;
    while (a + 8 <= stop && composite(sv[a + 7], ss[a + 7]) < e) {
        memcpy(dv + b, sv + a, 8 * sizeof(int32_t));
        memcpy(ds + b, ss + a, 8 * sizeof(int32_t));
        if (with_carry) memcpy(dc + b, sc + a, 8 * sizeof(float));
        a += 8;
        b += 8;
    }
    while (a < stop && composite(sv[a], ss[a]) < e) {
        dv[b] = sv[a];
        ds[b] = ss[a];
        if (with_carry) dc[b] = sc[a];
        a++;
        b++;
    }
    *i = a;
    *o = b;
}

static inline void copy_below(const Order *src, int64_t n, int64_t e, int64_t *i, const Order *dst, int64_t *o,
                              const int with_carry) {
    copy_until(src, n, e, i, dst, o, with_carry);
}

/* Remove the keys rm (ascending composites, all present in src) and insert ins (ascending, with
 * carry ic) into src (n items) -> dst, running the distribution pass d (if not NULL) over dst as
 * it is written. Returns the new length, -1 if a key of rm is missing. */
static inline int64_t merge(const Order *src, int64_t n, const int64_t *rm, int64_t n_rm, const int64_t *ins,
                            const float *ic, int64_t n_ins, const Order *dst, const int with_carry, Dist *d) {
    int64_t i = 0, r = 0, w = 0, o = 0;
    while (r < n_rm || w < n_ins) {
        int removal = w >= n_ins || (r < n_rm && rm[r] <= ins[w]);
        int64_t e = removal ? rm[r] : ins[w];
        copy_below(src, n, e, &i, dst, &o, with_carry);
        if (removal) {
            if (i >= n || composite(src->vkey[i], src->slot[i]) != e) return -1;
            i++;
            r++;
        } else {
            dst->vkey[o] = vkey_of(e);
            dst->slot[o] = slot_of(e);
            if (with_carry) dst->carry[o] = ic[w];
            o++;
            w++;
        }
        if (d) dist_upto(d, o);
    }
    while (i < n) { /* the rest, a stretch at a time so that the pass follows in the cache */
        int64_t m = n - i < 4096 ? n - i : 4096;
        memcpy(dst->vkey + o, src->vkey + i, (size_t)m * sizeof(int32_t));
        memcpy(dst->slot + o, src->slot + i, (size_t)m * sizeof(int32_t));
        if (with_carry) memcpy(dst->carry + o, src->carry + i, (size_t)m * sizeof(float));
        o += m;
        i += m;
        if (d) dist_upto(d, o);
    }
    return o;
}

/* The next set bit of bits (n_words 64-bit words) at or after position from, or limit if none. */
static inline int64_t next_bit(const uint64_t *bits, int64_t n_words, int64_t from, int64_t limit) {
    int64_t w = from >> 6;
    if (w >= n_words) return limit;
    uint64_t word = bits[w] & (~0ULL << (from & 63));
    while (!word) {
        if (++w >= n_words) return limit;
        word = bits[w];
    }
#if defined(__GNUC__) || defined(__clang__)
    int64_t at = (w << 6) + __builtin_ctzll(word);
#else
    int64_t at = w << 6;
    while (!(word & 1)) {
        word >>= 1;
        at++;
    }
#endif
    return at < limit ? at : limit;
}

/* Copy len items of src from position i to dst at o, eight at a time; the last few as eight
 * too where both arrays have room (cap entries): what lands past o + len is written again
 * before it is read. */
static inline void copy_run(const Order *src, int64_t i, int64_t len, const Order *dst, int64_t o, int64_t cap) {
    const int32_t *restrict sv = src->vkey + i, *restrict ss = src->slot + i;
    const float *restrict sc = src->carry + i;
    int32_t *restrict dv = dst->vkey + o, *restrict ds = dst->slot + o;
    float *restrict dc = dst->carry + o;
    int64_t j = 0;
    for (; j + 8 <= len; j += 8) {
        memcpy(dv + j, sv + j, 8 * sizeof(int32_t));
        memcpy(ds + j, ss + j, 8 * sizeof(int32_t));
        memcpy(dc + j, sc + j, 8 * sizeof(float));
    }
    if (j < len) {
        if (i + j + 8 <= cap && o + j + 8 <= cap) {
            memcpy(dv + j, sv + j, 8 * sizeof(int32_t));
            memcpy(ds + j, ss + j, 8 * sizeof(int32_t));
            memcpy(dc + j, sc + j, 8 * sizeof(float));
        } else {
            for (; j < len; j++) {
                dv[j] = sv[j];
                ds[j] = ss[j];
                dc[j] = sc[j];
            }
        }
    }
}

/* The number of src items (n, ascending) below each of the m ascending keys ins, into at:
 * eight branch-free binary searches in lockstep, first over coarse (the composite of every 64th
 * position, as the last distribution pass wrote it), then inside one stretch of 64. A result
 * that does not bound its key (coarse out of date) is searched again over all of src. */
static inline int64_t key_at(const Order *src, int64_t i) { return composite(src->vkey[i], src->slot[i]); }

static void lower_bounds(const Order *src, int64_t n, const int64_t *coarse, const int64_t *ins, int64_t m,
                         int64_t *at) {
    enum { LANES = 8 };
    int64_t nc = (n + 63) >> 6;
    for (int64_t w0 = 0; w0 < m; w0 += LANES) {
        int lanes = m - w0 < LANES ? (int)(m - w0) : LANES;
        int64_t c[LANES], b[LANES], x[LANES];
        for (int l = 0; l < LANES; l++) {
            c[l] = 0;
            x[l] = ins[w0 + (l < lanes ? l : 0)];
        }
        int64_t len = nc;
        while (len > 1) { /* c = the number of coarse keys below x */
            int64_t half = len / 2;
            for (int l = 0; l < LANES; l++) c[l] += half * (int64_t)(coarse[c[l] + half - 1] < x[l]);
            len -= half;
        }
        for (int l = 0; l < LANES; l++) {
            c[l] = nc ? c[l] + (int64_t)(coarse[c[l]] < x[l]) : 0;
            b[l] = c[l] ? ((c[l] - 1) << 6) + 1 : 0; /* the answer lies in [b, b + 63] */
        }
        len = 63;
        while (len > 1) {
            int64_t half = len / 2;
            for (int l = 0; l < LANES; l++) {
                int64_t k = b[l] + half - 1;
                b[l] += half * (int64_t)(k < n && key_at(src, k) < x[l]);
            }
            len -= half;
        }
        for (int l = 0; l < lanes; l++) {
            int64_t a = b[l] + (int64_t)(b[l] < n && key_at(src, b[l]) < x[l]);
            int ok = a <= n && (a == 0 || key_at(src, a - 1) < x[l]) && (a == n || key_at(src, a) >= x[l]);
            if (!ok) { /* coarse is out of date: a plain binary search */
                int64_t lo = 0, hi = n;
                while (lo < hi) {
                    int64_t mid = lo + (hi - lo) / 2;
                    if (key_at(src, mid) < x[l]) lo = mid + 1; else hi = mid;
                }
                a = lo;
            }
            at[w0 + l] = a;
        }
    }
}

/* merge, with the items to remove given as set bits (positions of src) instead of keys: every
 * event's position is known up front (the insertions' by lower_bounds), so the merge is runs of
 * copies. cap: the arrays' size. */
static inline int64_t merge_at(const Order *src, int64_t n, const uint64_t *gone, const int64_t *ins, const float *ic,
                               int64_t n_ins, const int64_t *ins_at, const Order *dst, int64_t cap, Dist *d) {
    int64_t n_words = (n + 63) >> 6, i = 0, w = 0, o = 0;
    int64_t r = next_bit(gone, n_words, 0, n);
    for (;;) {
        int64_t stop = w < n_ins && ins_at[w] < r ? ins_at[w] : r; /* the next event (n: none) */
        while (i < stop) { /* pieces, so that the distribution pass follows in the cache */
            int64_t len = stop - i < 4096 ? stop - i : 4096;
            copy_run(src, i, len, dst, o, cap);
            i += len;
            o += len;
            if (d) dist_upto(d, o);
        }
        if (w < n_ins && ins_at[w] <= r) { /* a new item goes before src[i] */
            dst->vkey[o] = vkey_of(ins[w]);
            dst->slot[o] = slot_of(ins[w]);
            dst->carry[o] = ic[w];
            o++;
            w++;
        } else if (r < n) { /* src[i] leaves */
            i++;
            r = next_bit(gone, n_words, i, n);
        } else {
            break;
        }
        if (d) dist_upto(d, o);
    }
    return o;
}

static inline float base_of(int64_t slot, const int32_t *rank_r, const int32_t *count, int64_t limit, float rho) {
    return (int64_t)count[slot] > limit ? -INFINITY : (float)rank_r[slot] * rho;
}

/* Set values[slots[j]] = new_values[j] for k unique slots and move them in the order src (n
 * items) -> dst, running the distribution pass d over dst if d != NULL. Slots with occupied[s]
 * leave their old place first. With a carry, an item's carry is base_of(slot). Returns the new
 * length; -1: order inconsistent; -2: out of memory. */
static int64_t replace(const Order *src, int64_t n, int64_t k, const int64_t *slots, const float *new_values,
                       float *values, const uint8_t *occupied, const int32_t *rank_r, const int32_t *count,
                       int64_t limit, float rho, const Order *dst, Dist *d) {
    int with_carry = src->carry != NULL;
    int64_t *rm = malloc((size_t)(k > 0 ? k : 1) * sizeof *rm);
    int64_t *ins = malloc((size_t)(k > 0 ? k : 1) * sizeof *ins);
    float *ic = with_carry ? malloc((size_t)(k > 0 ? k : 1) * sizeof *ic) : NULL;
    int64_t out = -2;
    if (!rm || !ins || (with_carry && !ic)) goto done;
    int64_t n_rm = 0;
    for (int64_t j = 0; j < k; j++) {
        int64_t s = slots[j];
        if (occupied[s]) rm[n_rm++] = composite(desc_key(values[s]), s);
        ins[j] = composite(desc_key(new_values[j]), s);
        if (with_carry) ic[j] = base_of(s, rank_r, count, limit, rho);
        values[s] = new_values[j];
    }
    if (sort_keys(rm, NULL, n_rm) || sort_keys(ins, ic, k)) goto done;
    out = with_carry ? merge(src, n, rm, n_rm, ins, ic, k, dst, 1, d) : merge(src, n, rm, n_rm, ins, NULL, k, dst, 0, d);
done:
    free(rm);
    free(ins);
    free(ic);
    return out;
}

/* ---------------------------------------------------------------------------------------------
 * Entry points (see _order.py for each one's PyTorch twin). */

/* Move k unique slots to new values in the order (vkey, slot, carry; n items) -> (dst_*). */
int64_t rtd_replace(int64_t n, int32_t *vkey, int32_t *slot, float *carry, int64_t k, const int64_t *slots,
                    const float *new_values, float *values, const uint8_t *occupied, const int32_t *rank_r,
                    const int32_t *count, int64_t limit, float rho, int32_t *dst_vkey, int32_t *dst_slot,
                    float *dst_carry) {
    Order src = {vkey, slot, carry}, dst = {dst_vkey, dst_slot, carry ? dst_carry : NULL};
    return replace(&src, n, k, slots, new_values, values, occupied, rank_r, count, limit, rho, &dst, NULL);
}

/* Keep the last occurrence of each slot of index (m entries) in out_slots / out_values; returns
 * the count. mark: int32 scratch of one entry per slot (no initial contents needed). */
static int64_t last_unique(const int64_t *index, const float *value, int64_t m, int32_t *mark, int64_t *out_slots,
                           float *out_values) {
    for (int64_t j = 0; j < m; j++) mark[index[j]] = (int32_t)j;
    int64_t o = 0;
    for (int64_t j = 0; j < m; j++) {
        if (mark[index[j]] == (int32_t)j) {
            out_slots[o] = index[j];
            out_values[o] = value[j];
            o++;
        }
    }
    return o;
}

/* The TD order's update when every changed item's position is known (pos[j] of slots[j]; all
 * stored): the removals as a bitmap of positions, then merge_at. */
static int64_t replace_at(const Order *src, int64_t n, int64_t k, const int64_t *slots, const float *new_values,
                          const int64_t *pos, float *values, const int32_t *rank_r, const int32_t *count,
                          int64_t limit, float rho, const Order *dst, int64_t cap, const int64_t *coarse, Dist *d) {
    int64_t n_words = (n + 63) >> 6;
    uint64_t *gone = calloc((size_t)(n_words > 0 ? n_words : 1), sizeof *gone);
    int64_t *ins = malloc((size_t)(k > 0 ? k : 1) * sizeof *ins);
    int64_t *ins_at = malloc((size_t)(k > 0 ? k : 1) * sizeof *ins_at);
    float *ic = malloc((size_t)(k > 0 ? k : 1) * sizeof *ic);
    int64_t out = -2;
    if (!gone || !ins || !ins_at || !ic) goto done;
    for (int64_t j = 0; j < k; j++) { /* the per-slot reads below are scattered: start them all first */
        PREFETCH(values + slots[j]);
        PREFETCH(rank_r + slots[j]);
        PREFETCH(count + slots[j]);
    }
    for (int64_t j = 0; j < k; j++) {
        int64_t s = slots[j];
        gone[pos[j] >> 6] |= 1ULL << (pos[j] & 63);
        ins[j] = composite(desc_key(new_values[j]), s);
        ic[j] = base_of(s, rank_r, count, limit, rho);
        values[s] = new_values[j];
    }
    if (sort_keys(ins, ic, k)) goto done;
    lower_bounds(src, n, coarse, ins, k, ins_at);
    out = merge_at(src, n, gone, ins, ic, k, ins_at, dst, cap, d);
done:
    free(gone);
    free(ins);
    free(ins_at);
    free(ic);
    return out;
}

/* New TD priorities value[j] of the stored items index[j] (m entries; the last one of a repeated
 * slot wins): rtd_replace of the TD order (carry = base) and rtd_distribution of the result in
 * one pass, each chunk of the merged order processed while it is in the cache. mark: int32
 * scratch of one entry per slot (cap slots, the size of every array). hint (may be NULL): m
 * guessed positions (those of a draw whose slots these are); when each kept one holds its slot,
 * the removals need no search or sort. coarse: every 64th composite key of the order, read (for
 * the insertions' places; checked) and rewritten for the new order.
 * Returns the total mass (modes 0, 1); *n_out: the new length (< 0: as rtd_replace). */
double rtd_update(int64_t cap, int64_t n, int32_t *vkey, int32_t *slot, float *base, int64_t m, const int64_t *index,
                  const float *value, const int64_t *hint, int32_t *mark, float *values, const uint8_t *occupied,
                  const int32_t *rank_r, const int32_t *count, int64_t limit, float rho, int32_t *dst_vkey,
                  int32_t *dst_slot, float *dst_base, float omr, int mode, float *p, double *block_sum, double *cum,
                  float *rc_max, int64_t *coarse, int64_t *n_out) {
    int64_t *slots = malloc((size_t)(m > 0 ? m : 1) * sizeof *slots);
    int64_t *pos = malloc((size_t)(m > 0 ? m : 1) * sizeof *pos);
    float *new_values = malloc((size_t)(m > 0 ? m : 1) * sizeof *new_values);
    if (!slots || !pos || !new_values) {
        free(slots);
        free(pos);
        free(new_values);
        *n_out = -2;
        return 0.0;
    }
    for (int64_t j = 0; j < m; j++) mark[index[j]] = (int32_t)j;
    int64_t k = 0;
    int known = hint != NULL;
    for (int64_t j = 0; j < m; j++) {
        if (mark[index[j]] == (int32_t)j) {
            slots[k] = index[j];
            new_values[k] = value[j];
            if (known) {
                int64_t at = hint[j];
                known = at >= 0 && at < n && (int64_t)slot[at] == index[j];
                pos[k] = at;
            }
            k++;
        }
    }
    Order src = {vkey, slot, base}, dst = {dst_vkey, dst_slot, dst_base};
    Dist d = {dst_vkey, dst_slot, coarse, dst_base, omr, mode, p, block_sum, 0, 0, -INFINITY};
    int64_t out = known ? replace_at(&src, n, k, slots, new_values, pos, values, rank_r, count, limit, rho, &dst, cap,
                                     coarse, &d)
                        : replace(&src, n, k, slots, new_values, values, occupied, rank_r, count, limit, rho, &dst, &d);
    free(slots);
    free(pos);
    free(new_values);
    *n_out = out;
    if (out < 0) return 0.0;
    return dist_finish(&d, out, cum, rc_max);
}

/* TD priorities |priority| + eps of m entries (float32 ops) into value, and what the caller checks:
 * info[0], info[1] = the smallest and largest index; info[2] = 1 if a priority is not finite;
 * info[3] = the first index in [0, capacity) whose slot holds no item (-1 if none; only looked
 * for when check_occupied). */
void rtd_prepare(const int64_t *index, const float *priority, int64_t m, float eps, const uint8_t *occupied,
                 int64_t capacity, int check_occupied, float *value, int64_t *info) {
    int64_t low = m ? index[0] : 0, high = low, empty = -1;
    int bad = 0;
    for (int64_t j = 0; j < m; j++) {
        int64_t i = index[j];
        low = i < low ? i : low;
        high = i > high ? i : high;
        float x = priority[j];
        bad |= !isfinite(x);
        value[j] = fabsf(x) + eps;
        if (check_occupied && empty < 0 && i >= 0 && i < capacity && !occupied[i]) empty = i;
    }
    info[0] = low;
    info[1] = high;
    info[2] = bad;
    info[3] = empty;
}

/* The distribution of the n items of the TD order: p (P_C, or rank_C in mode 2), zeros up to the
 * end of the sentinel block, the block sums and CDF (modes 0, 1). *rc_max: the largest rank_C
 * (-inf if none). Returns the total mass (modes 0, 1). */
double rtd_distribution(const int32_t *vkey, const int32_t *slot, const float *base, int64_t n, float omr, int mode,
                        float *p, double *block_sum, double *cum, float *rc_max, int64_t *coarse) {
    Dist d = {vkey, slot, coarse, base, omr, mode, p, block_sum, 0, 0, -INFINITY};
    return dist_finish(&d, n, cum, rc_max);
}

/* Block sums of blocks [first, nb) of p and the CDF from block first on; returns the total. */
double rtd_blocks(const float *p, int64_t nb, int64_t first, double *block_sum, double *cum) {
    block_sums(p + first * BLOCK, nb - first, block_sum + first);
    return cdf_from(block_sum, nb, first, cum);
}

/* The largest rank_C over the n positions (-inf if none). */
float rtd_rc_max(const int32_t *vkey, const float *base, int64_t n, float omr) {
    int32_t rank = 0, t[CHUNK];
    float top = -INFINITY, q[CHUNK];
    for (int64_t lo = 0; lo < n; lo += CHUNK) {
        int64_t hi = lo + CHUNK < n ? lo + CHUNK : n;
        tied_ranks(vkey, lo, hi, &rank, t);
        top = rank_c(base + lo, t, 0, hi - lo, omr, 2, q, top);
    }
    return top;
}

/* Competition ranks along an order, by slot. */
void rtd_ranks_to_slots(const int32_t *vkey, const int32_t *slot, int64_t n, int32_t *rank_by_slot) {
    int32_t t = 0;
    for (int64_t i = 0; i < n; i++) {
        if (i == 0 || vkey[i] != vkey[i - 1]) t = (int32_t)(i + 1);
        rank_by_slot[slot[i]] = t;
    }
}

/* base of every position of the TD order from the reward ranks and the sample counts. */
void rtd_base(const int32_t *slot, int64_t n, const int32_t *rank_r, const int32_t *count, int64_t limit, float rho,
              float *base) {
    for (int64_t i = 0; i < n; i++) base[i] = base_of(slot[i], rank_r, count, limit, rho);
}

/* The last position with mass in block b. */
static inline int64_t last_positive(const float *p, int64_t b) {
    int j = BLOCK - 1;
    while (j > 0 && !(p[b * BLOCK + j] > 0.0f)) j--;
    return b * BLOCK + j;
}

/* m draws: u in [0, total] -> the position whose mass interval holds u, and its slot. The block
 * is the number of blocks whose CDF is <= u; the item the number of the block's running sums
 * (float64, in position order) <= u - cum[block]. Where rounding puts u at or past the end of the
 * mass (block nb, or past the block's last running sum): the last item with mass of that block
 * (for block nb: of the first block whose CDF reaches the total). Eight draws go in lockstep
 * (branch-free), so that their memory accesses overlap. */
void rtd_draw(const double *u, int64_t m, const float *p, const double *cum, int64_t nb, const int32_t *slot_of_pos,
              int64_t *pos, int64_t *slot) {
    double total = cum[nb];
    int64_t lo = 0, hi = nb; /* the first block whose CDF reaches the total */
    while (lo < hi) {
        int64_t mid = lo + (hi - lo) / 2;
        if (cum[mid + 1] < total) lo = mid + 1; else hi = mid;
    }
    int64_t last_block = lo;
    const double *cdf = cum + 1;
    enum { LANES = 8 };
    for (int64_t d0 = 0; d0 < m; d0 += LANES) {
        int lanes = m - d0 < LANES ? (int)(m - d0) : LANES;
        double x[LANES], r[LANES], s[LANES];
        int64_t b[LANES];
        int below[LANES];
        for (int l = 0; l < LANES; l++) {
            x[l] = u[d0 + (l < lanes ? l : 0)];
            b[l] = 0;
        }
        int64_t len = nb;
        while (len > 1) {
            int64_t half = len / 2;
            for (int l = 0; l < LANES; l++) b[l] += half * (int64_t)(cdf[b[l] + half - 1] <= x[l]);
            len -= half;
        }
        for (int l = 0; l < LANES; l++) {
            b[l] = nb ? b[l] + (int64_t)(cdf[b[l]] <= x[l]) : 0; /* block nb: the all-zero sentinel */
            r[l] = x[l] - cum[b[l]];
            s[l] = 0.0;
            below[l] = 0;
        }
        for (int j = 0; j < BLOCK; j++) {
            for (int l = 0; l < LANES; l++) {
                s[l] += (double)p[b[l] * BLOCK + j];
                below[l] += s[l] <= r[l];
            }
        }
        for (int l = 0; l < lanes; l++) {
            int64_t at = below[l] < BLOCK ? b[l] * BLOCK + below[l] : last_positive(p, b[l] < nb ? b[l] : last_block);
            pos[d0 + l] = at;
            PREFETCH(slot_of_pos + at);
        }
    }
    for (int64_t d = 0; d < m; d++) slot[d] = slot_of_pos[pos[d]];
}

/* After a batch of m draws (positions pos, slots slot): count[slot] += 1 for each; every drawn
 * item whose count now exceeds limit is forgotten (base -inf, p 0), its block re-summed and the
 * CDF redone from the first such block. *total: the new total; *min_p: the smallest p among the
 * newly forgotten (+inf if none). Returns the number of newly forgotten items. */
int64_t rtd_count_and_forget(const int64_t *pos, const int64_t *slot, int64_t m, int32_t *count, int64_t limit,
                             float *base, float *p, int64_t nb, double *block_sum, double *cum, double *total,
                             float *min_p) {
    for (int64_t d = 0; d < m; d++) count[slot[d]] += 1;
    int64_t forgotten = 0, first = nb;
    float low = INFINITY;
    for (int64_t d = 0; d < m; d++) {
        int64_t i = pos[d];
        if ((int64_t)count[slot[d]] > limit && base[i] != -INFINITY) {
            low = p[i] < low ? p[i] : low;
            base[i] = -INFINITY;
            p[i] = 0.0f;
            forgotten++;
            int64_t b = i / BLOCK;
            first = b < first ? b : first;
        }
    }
    *min_p = low;
    if (forgotten) {
        for (int64_t d = 0; d < m; d++) { /* re-sum the blocks of the forgotten items */
            int64_t i = pos[d];
            if (base[i] == -INFINITY) block_sums(p + (i / BLOCK) * BLOCK, 1, block_sum + i / BLOCK);
        }
        cdf_from(block_sum, nb, first, cum);
    }
    *total = cum[nb];
    return forgotten;
}

int64_t rtd_last_unique(const int64_t *index, const float *value, int64_t m, int32_t *mark, int64_t *out_slots,
                        float *out_values) {
    return last_unique(index, value, m, mark, out_slots, out_values);
}
