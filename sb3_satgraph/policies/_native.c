/* Fused CPU kernels of the policy's layer 2 GCN and layer 3 readouts, and of PPO's
 * minibatch assembly (sb3_satgraph/policies/native.py registers them as torch.library
 * ops: satgraph::readouts, satgraph::gcn_tail, satgraph::assemble).
 *
 * The place-sized tensors of a minibatch do not stay in cache from one PyTorch operator to
 * the next. These kernels handle one sample's places at a time while they are in cache:
 * the readouts' forward is one pass per sample after the keys' matrix product, its
 * backward two; the GCN aggregations apply the ReLU masks inside passes they make anyway;
 * the tall, narrow matrix products (N, K) @ (K, M) run in a register-blocked kernel.
 *
 * Preconditions, checked by native.py (native.unusable_reason and the ops' checks), not
 * here: float32 and int64 arrays, contiguous; every width (C, D, M) a multiple of 8; each
 * sample's places one contiguous run [ptr[b], ptr[b + 1]); A symmetric, block-diagonal
 * by sample, in CSR form (crow, col, values).
 *
 * Each exported function states its argument types in SIGNATURES below, one character per
 * argument: F float *, L int64_t *, B uint8_t *, I int64_t, i int, f float; before the
 * colon the return type (v void, i int). native.py builds its ctypes declarations from
 * named Python declarations and refuses the library when any string differs from its own.
 *
 * Samples are split over OpenMP threads and every sum runs in a fixed order within one
 * sample, so the results do not depend on the number of threads. The library links the
 * libgomp that torch has already loaded (same soname), so both share one thread pool.
 *
 * It is also a CPython extension module with no functions, so that setuptools builds and
 * installs it like any other (setup.py; optional: without it the PyTorch path runs).
 */
#include <Python.h>
#include <immintrin.h>
#include <math.h>
#include <stdint.h>
#include <string.h>

static inline float sum8(__m256 v)
{
    __m128 s = _mm_add_ps(_mm256_castps256_ps128(v), _mm256_extractf128_ps(v, 1));
    s = _mm_add_ps(s, _mm_movehl_ps(s, s));
    s = _mm_add_ss(s, _mm_movehdup_ps(s));
    return _mm_cvtss_f32(s);
}

/* leaky_relu(v) = v > 0 ? v : slope * v, as torch computes it. */
static inline __m256 leaky(__m256 v, __m256 slope)
{
    const __m256 positive = _mm256_cmp_ps(v, _mm256_setzero_ps(), _CMP_GT_OQ);
    return _mm256_blendv_ps(_mm256_mul_ps(v, slope), v, positive);
}

/* Bumped whenever a function's arguments or meaning change: native.py refuses a stale build. */
int satgraph_native_version(void) { return 6; }

static const struct {
    const char *name, *signature;
} SIGNATURES[] = {
    {"satgraph_readouts_forward", "v:FFFFLLLFLIFFFFFIIIfi"},
    {"satgraph_readouts_backward_scores", "v:FFFFLFFFFFIIIfi"},
    {"satgraph_readouts_backward_places", "v:FFFFLLLFLIFFFFLIIi"},
    {"satgraph_spread", "v:LLFFFFIIii"},
    {"satgraph_matmul", "v:FFFFIIIii"},
    {"satgraph_assemble", "i:LILLLLLLFLBILILLLLLFLIIi"},
    {"satgraph_check_graph", "i:LILLIILI"},
};

/* The signature string of the exported function `name`, or NULL for an unknown name. */
const char *satgraph_native_signature(const char *name)
{
    for (size_t k = 0; k < sizeof SIGNATURES / sizeof SIGNATURES[0]; ++k)
        if (strcmp(SIGNATURES[k].name, name) == 0) return SIGNATURES[k].signature;
    return NULL;
}

/* Whether the samples' runs ptr (B + 1), the N x N CSR matrix (crow (N + 1), col (nnz))
 * and rows (R) are what the readout kernels may index: 0 if so; 1 where ptr does not run
 * from 0 to N without decreasing, 2 where crow does not run from 0 to nnz without
 * decreasing, 3 for a column outside [0, N), 4 for a row outside [0, N). */
int satgraph_check_graph(const int64_t *ptr, int64_t B, const int64_t *crow, const int64_t *col,
                         int64_t N, int64_t nnz, const int64_t *rows, int64_t R)
{
    if (ptr[0] != 0 || ptr[B] != N) return 1;
    for (int64_t b = 0; b < B; ++b)
        if (ptr[b + 1] < ptr[b]) return 1;
    if (crow[0] != 0 || crow[N] != nnz) return 2;
    for (int64_t j = 0; j < N; ++j)
        if (crow[j + 1] < crow[j]) return 2;
    int64_t bad = 0; /* signed compares without branches: the loop vectorises */
    for (int64_t e = 0; e < nnz; ++e) bad |= (col[e] < 0) | (col[e] >= N);
    if (bad) return 3;
    for (int64_t r = 0; r < R; ++r) bad |= (rows[r] < 0) | (rows[r] >= N);
    return bad ? 4 : 0;
}

int satgraph_native_cpu_ok(void)
{
    __builtin_cpu_init();
    return __builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma");
}

/* Sum of each listed row of the CSR matrix (crow, col, values) times h: out[r] = (A h)[rows[r]]. */
static void csr_rows(const int64_t *crow, const int64_t *col, const float *values,
                     const int64_t *rows, int64_t num_rows, const float *h, float *out, int64_t C,
                     int threads)
{
#pragma omp parallel for schedule(static) num_threads(threads)
    for (int64_t r = 0; r < num_rows; ++r) {
        float *o = out + r * C;
        for (int64_t c = 0; c < C; c += 8) {
            __m256 acc = _mm256_setzero_ps();
            for (int64_t k = crow[rows[r]]; k < crow[rows[r] + 1]; ++k)
                acc = _mm256_fmadd_ps(_mm256_set1_ps(values[k]), _mm256_loadu_ps(h + col[k] * C + c), acc);
            _mm256_storeu_ps(o + c, acc);
        }
    }
}

/* Forward. In: act (N, D) holding h W^T, q (B, D) = W_r q_b + b_r + b_l, h (N, C), att (D),
 * ptr (B + 1), the CSR A, rows (R). Out: act = leaky(h W^T + q_b) in place, alpha (N) the
 * softmax weights, mean_weights (N) = rowsum(A)_j / n_b, pooled (B, C) = sum_j alpha_j h_j,
 * mean (B, C) = sum_j mean_weights_j h_j, row_values (R, C) = (A h)[rows]. */
void satgraph_readouts_forward(float *restrict act, const float *restrict q,
                               const float *restrict h, const float *restrict att,
                               const int64_t *restrict ptr, const int64_t *restrict crow,
                               const int64_t *restrict col, const float *restrict values,
                               const int64_t *restrict rows, int64_t num_rows,
                               float *restrict alpha, float *restrict mean_weights,
                               float *restrict pooled, float *restrict mean,
                               float *restrict row_values, int64_t B, int64_t D, int64_t C,
                               float negative_slope, int threads)
{
    const __m256 slope = _mm256_set1_ps(negative_slope);
#pragma omp parallel for schedule(static) num_threads(threads)
    for (int64_t b = 0; b < B; ++b) {
        const int64_t lo = ptr[b], hi = ptr[b + 1];
        const float *qb = q + b * D;
        float peak = -INFINITY;
        for (int64_t j = lo; j < hi; ++j) {
            float *a = act + j * D;
            __m256 score = _mm256_setzero_ps();
            for (int64_t d = 0; d < D; d += 8) {
                const __m256 v = leaky(_mm256_add_ps(_mm256_loadu_ps(a + d), _mm256_loadu_ps(qb + d)), slope);
                _mm256_storeu_ps(a + d, v);
                score = _mm256_fmadd_ps(v, _mm256_loadu_ps(att + d), score);
            }
            alpha[j] = sum8(score);
            if (alpha[j] > peak) peak = alpha[j];
            float row_sum = 0.f;
            for (int64_t k = crow[j]; k < crow[j + 1]; ++k) row_sum += values[k];
            mean_weights[j] = row_sum / (float)(hi - lo);
        }
        float total = 0.f;
        for (int64_t j = lo; j < hi; ++j) {
            alpha[j] = expf(alpha[j] - peak);
            total += alpha[j];
        }
        for (int64_t j = lo; j < hi; ++j) alpha[j] /= total;
        /* 32 columns at a time: 8 accumulators stay in registers over the sample. */
        for (int64_t c = 0; c < C; c += 32) {
            const int blocks = (int)((C - c < 32 ? C - c : 32) / 8);
            __m256 p[4], m[4];
            for (int k = 0; k < 4; ++k) p[k] = m[k] = _mm256_setzero_ps();
            for (int64_t j = lo; j < hi; ++j) {
                const float *x = h + j * C + c;
                const __m256 weight = _mm256_set1_ps(alpha[j]), mean_weight = _mm256_set1_ps(mean_weights[j]);
                for (int k = 0; k < blocks; ++k) {
                    const __m256 v = _mm256_loadu_ps(x + 8 * k);
                    p[k] = _mm256_fmadd_ps(weight, v, p[k]);
                    m[k] = _mm256_fmadd_ps(mean_weight, v, m[k]);
                }
            }
            for (int k = 0; k < blocks; ++k) {
                _mm256_storeu_ps(pooled + b * C + c + 8 * k, p[k]);
                _mm256_storeu_ps(mean + b * C + c + 8 * k, m[k]);
            }
        }
    }
    csr_rows(crow, col, values, rows, num_rows, h, row_values, C, threads);
}

/* Backward, first pass (before the keys' transform's gradient). In: the forward's h, act,
 * alpha, att, ptr and the gradient of pooled (B, C). Out: grad_act (N, D) = d loss / d
 * (h W^T + q_b), grad_query (B, D) = sum_j grad_act_j, grad_att_parts (B, D), sample b's
 * share of att's gradient. scratch: (N). */
void satgraph_readouts_backward_scores(const float *restrict h, const float *restrict act,
                                       const float *restrict alpha, const float *restrict att,
                                       const int64_t *restrict ptr,
                                       const float *restrict grad_pooled,
                                       float *restrict grad_act, float *restrict grad_query,
                                       float *restrict grad_att_parts, float *restrict scratch,
                                       int64_t B, int64_t D, int64_t C, float negative_slope,
                                       int threads)
{
    const __m256 slope = _mm256_set1_ps(negative_slope);
#pragma omp parallel for schedule(static) num_threads(threads)
    for (int64_t b = 0; b < B; ++b) {
        const int64_t lo = ptr[b], hi = ptr[b + 1];
        const float *gp = grad_pooled + b * C;
        float expected = 0.f; /* sum_k alpha_k grad_alpha_k */
        for (int64_t j = lo; j < hi; ++j) {
            const float *x = h + j * C;
            __m256 dot = _mm256_setzero_ps();
            for (int64_t c = 0; c < C; c += 8)
                dot = _mm256_fmadd_ps(_mm256_loadu_ps(x + c), _mm256_loadu_ps(gp + c), dot);
            scratch[j] = sum8(dot); /* d pooled / d alpha_j */
            expected += alpha[j] * scratch[j];
        }
        float *gq = grad_query + b * D, *ga = grad_att_parts + b * D;
        memset(gq, 0, sizeof(float) * D);
        memset(ga, 0, sizeof(float) * D);
        for (int64_t j = lo; j < hi; ++j) {
            const float score_grad = alpha[j] * (scratch[j] - expected); /* softmax backward */
            const __m256 s = _mm256_set1_ps(score_grad);
            const float *a = act + j * D;
            float *g = grad_act + j * D;
            for (int64_t d = 0; d < D; d += 8) {
                const __m256 activated = _mm256_loadu_ps(a + d);
                const __m256 v = _mm256_mul_ps(s, _mm256_loadu_ps(att + d));
                /* leaky_relu's backward from its output: the output's sign is the input's. */
                const __m256 positive = _mm256_cmp_ps(activated, _mm256_setzero_ps(), _CMP_GT_OQ);
                const __m256 pre = _mm256_blendv_ps(_mm256_mul_ps(v, slope), v, positive);
                _mm256_storeu_ps(g + d, pre);
                _mm256_storeu_ps(gq + d, _mm256_add_ps(_mm256_loadu_ps(gq + d), pre));
                _mm256_storeu_ps(ga + d, _mm256_fmadd_ps(s, activated, _mm256_loadu_ps(ga + d)));
            }
        }
    }
}

/* Backward, second pass. In: grad_h (N, C) holding grad_act W (the keys' transform's part
 * of h's gradient), the forward's h = relu(z), alpha, mean_weights, ptr, the CSR A, rows
 * (R) and the gradients of pooled, row_values and mean. Out: grad_h = the gradient of z,
 * relu's mask applied to the sum of every part; bias_parts (B, C), sample b's column sums
 * of it (a bias's gradient, when z = s W^T + b). row_owner: (R) scratch. */
void satgraph_readouts_backward_places(float *restrict grad_h, const float *restrict h,
                                       const float *restrict alpha,
                                       const float *restrict mean_weights,
                                       const int64_t *restrict ptr, const int64_t *restrict crow,
                                       const int64_t *restrict col, const float *restrict values,
                                       const int64_t *restrict rows, int64_t num_rows,
                                       const float *restrict grad_pooled,
                                       const float *restrict grad_rows,
                                       const float *restrict grad_mean,
                                       float *restrict bias_parts, int64_t *restrict row_owner,
                                       int64_t B, int64_t C, int threads)
{
    /* The sample whose places a row's entries reach (A is block-diagonal): a padded row
     * may point into another sample, so rows are scattered by their owner's thread. */
    for (int64_t r = 0; r < num_rows; ++r) {
        int64_t lo = 0, hi = B; /* the b with ptr[b] <= rows[r] < ptr[b + 1] */
        while (hi - lo > 1) {
            const int64_t mid = (lo + hi) / 2;
            if (ptr[mid] <= rows[r]) lo = mid; else hi = mid;
        }
        row_owner[r] = lo;
    }
#pragma omp parallel for schedule(static) num_threads(threads)
    for (int64_t b = 0; b < B; ++b) {
        const int64_t lo = ptr[b], hi = ptr[b + 1];
        for (int64_t r = 0; r < num_rows; ++r) {
            if (row_owner[r] != b) continue;
            for (int64_t k = crow[rows[r]]; k < crow[rows[r] + 1]; ++k) {
                const __m256 v = _mm256_set1_ps(values[k]);
                float *g = grad_h + col[k] * C;
                for (int64_t c = 0; c < C; c += 8)
                    _mm256_storeu_ps(g + c, _mm256_fmadd_ps(v, _mm256_loadu_ps(grad_rows + r * C + c),
                                                            _mm256_loadu_ps(g + c)));
            }
        }
        const float *gp = grad_pooled + b * C, *gm = grad_mean + b * C;
        float *bias = bias_parts + b * C;
        memset(bias, 0, sizeof(float) * C);
        for (int64_t j = lo; j < hi; ++j) {
            const __m256 weight = _mm256_set1_ps(alpha[j]), mean_weight = _mm256_set1_ps(mean_weights[j]);
            float *g = grad_h + j * C;
            const float *x = h + j * C;
            for (int64_t c = 0; c < C; c += 8) {
                __m256 total = _mm256_fmadd_ps(weight, _mm256_loadu_ps(gp + c), _mm256_loadu_ps(g + c));
                total = _mm256_fmadd_ps(mean_weight, _mm256_loadu_ps(gm + c), total);
                /* relu's backward: the gradient where the output is positive. */
                const __m256 positive = _mm256_cmp_ps(_mm256_loadu_ps(x + c), _mm256_setzero_ps(), _CMP_GT_OQ);
                total = _mm256_and_ps(total, positive);
                _mm256_storeu_ps(g + c, total);
                _mm256_storeu_ps(bias + c, _mm256_add_ps(_mm256_loadu_ps(bias + c), total));
            }
        }
    }
}

/* out_j = sum_k A_jk relu(z_k) (relu_input) or out_j = [z_j > 0] sum_k A_jk g_k (mask):
 * a GCN aggregation of a relu's output, and its backward through the relu (A symmetric). */
void satgraph_spread(const int64_t *restrict crow, const int64_t *restrict col,
                     const float *restrict values, const float *restrict dense,
                     const float *restrict z, float *restrict out, int64_t N, int64_t C,
                     int relu_input, int threads)
{
#pragma omp parallel for schedule(static) num_threads(threads)
    for (int64_t j = 0; j < N; ++j) {
        float *o = out + j * C;
        for (int64_t c = 0; c < C; c += 32) {
            const int blocks = (int)((C - c < 32 ? C - c : 32) / 8);
            __m256 acc[4];
            for (int k = 0; k < 4; ++k) acc[k] = _mm256_setzero_ps();
            for (int64_t e = crow[j]; e < crow[j + 1]; ++e) {
                const __m256 v = _mm256_set1_ps(values[e]);
                const float *x = dense + col[e] * C + c;
                for (int k = 0; k < blocks; ++k) {
                    __m256 row = _mm256_loadu_ps(x + 8 * k);
                    /* max(0, x) keeps a NaN input, as torch.relu does */
                    if (relu_input) row = _mm256_max_ps(_mm256_setzero_ps(), row);
                    acc[k] = _mm256_fmadd_ps(v, row, acc[k]);
                }
            }
            for (int k = 0; k < blocks; ++k) {
                if (!relu_input) {
                    const __m256 positive = _mm256_cmp_ps(_mm256_loadu_ps(z + j * C + c + 8 * k),
                                                          _mm256_setzero_ps(), _CMP_GT_OQ);
                    acc[k] = _mm256_and_ps(acc[k], positive);
                }
                _mm256_storeu_ps(o + c + 8 * k, acc[k]);
            }
        }
    }
}

/* Matrix products out (N, M) = X (N, K) @ Wt (K, M) [+ bias] [relu], for the tall, narrow
 * products of the place embeddings (N in the thousands, K and M the widths). A block of 6
 * rows by 16 columns keeps its 12 accumulators in registers over the whole k loop; a last
 * block of 8 columns takes a width that is a multiple of 8 but not of 16. Each output is
 * one FMA chain over k in order, so its bits do not depend on the thread count. */
static inline __m256 epilogue(__m256 v, const float *bias, int relu)
{
    if (bias) v = _mm256_add_ps(v, _mm256_loadu_ps(bias));
    return relu ? _mm256_max_ps(_mm256_setzero_ps(), v) : v;
}

#define ROW_FMA(r)                                                            \
    {                                                                         \
        const __m256 s = _mm256_broadcast_ss(X + (r) * K + k);                \
        a##r##0 = _mm256_fmadd_ps(s, w0, a##r##0);                            \
        a##r##1 = _mm256_fmadd_ps(s, w1, a##r##1);                            \
    }
#define ROW_STORE(r)                                                          \
    _mm256_storeu_ps(out + (r) * M + c, epilogue(a##r##0, b0, relu));         \
    _mm256_storeu_ps(out + (r) * M + c + 8, epilogue(a##r##1, b1, relu));
#define ROW_FMA8(r)                                                           \
    a##r##0 = _mm256_fmadd_ps(_mm256_broadcast_ss(X + (r) * K + k), w0, a##r##0);
#define ROW_STORE8(r) _mm256_storeu_ps(out + (r) * M + c, epilogue(a##r##0, b0, relu));

static inline void matmul_block6(const float *restrict X, const float *restrict Wt,
                                 const float *restrict bias, float *restrict out, int64_t K,
                                 int64_t M, int64_t c, int relu)
{
    __m256 a00 = _mm256_setzero_ps(), a01 = a00, a10 = a00, a11 = a00, a20 = a00, a21 = a00;
    __m256 a30 = a00, a31 = a00, a40 = a00, a41 = a00, a50 = a00, a51 = a00;
    for (int64_t k = 0; k < K; ++k) {
        const __m256 w0 = _mm256_loadu_ps(Wt + k * M + c), w1 = _mm256_loadu_ps(Wt + k * M + c + 8);
        ROW_FMA(0) ROW_FMA(1) ROW_FMA(2) ROW_FMA(3) ROW_FMA(4) ROW_FMA(5)
    }
    const float *b0 = bias ? bias + c : NULL, *b1 = bias ? bias + c + 8 : NULL;
    ROW_STORE(0) ROW_STORE(1) ROW_STORE(2) ROW_STORE(3) ROW_STORE(4) ROW_STORE(5)
}

static inline void matmul_block1(const float *restrict X, const float *restrict Wt,
                                 const float *restrict bias, float *restrict out, int64_t K,
                                 int64_t M, int64_t c, int relu)
{
    __m256 a00 = _mm256_setzero_ps(), a01 = a00;
    for (int64_t k = 0; k < K; ++k) {
        const __m256 w0 = _mm256_loadu_ps(Wt + k * M + c), w1 = _mm256_loadu_ps(Wt + k * M + c + 8);
        ROW_FMA(0)
    }
    const float *b0 = bias ? bias + c : NULL, *b1 = bias ? bias + c + 8 : NULL;
    ROW_STORE(0)
}

/* The last 8 columns [c, c + 8) where M is not a multiple of 16. */
static inline void matmul_block6_8(const float *restrict X, const float *restrict Wt,
                                   const float *restrict bias, float *restrict out, int64_t K,
                                   int64_t M, int64_t c, int relu)
{
    __m256 a00 = _mm256_setzero_ps(), a10 = a00, a20 = a00, a30 = a00, a40 = a00, a50 = a00;
    for (int64_t k = 0; k < K; ++k) {
        const __m256 w0 = _mm256_loadu_ps(Wt + k * M + c);
        ROW_FMA8(0) ROW_FMA8(1) ROW_FMA8(2) ROW_FMA8(3) ROW_FMA8(4) ROW_FMA8(5)
    }
    const float *b0 = bias ? bias + c : NULL;
    ROW_STORE8(0) ROW_STORE8(1) ROW_STORE8(2) ROW_STORE8(3) ROW_STORE8(4) ROW_STORE8(5)
}

static inline void matmul_block1_8(const float *restrict X, const float *restrict Wt,
                                   const float *restrict bias, float *restrict out, int64_t K,
                                   int64_t M, int64_t c, int relu)
{
    __m256 a00 = _mm256_setzero_ps();
    for (int64_t k = 0; k < K; ++k) {
        const __m256 w0 = _mm256_loadu_ps(Wt + k * M + c);
        ROW_FMA8(0)
    }
    const float *b0 = bias ? bias + c : NULL;
    ROW_STORE8(0)
}

void satgraph_matmul(const float *restrict X, const float *restrict Wt, const float *restrict bias,
                     float *restrict out, int64_t N, int64_t K, int64_t M, int relu, int threads)
{
    const int64_t blocks = N / 6, wide = M - M % 16; /* columns [wide, M): one 8-block */
#pragma omp parallel for schedule(static) num_threads(threads)
    for (int64_t b = 0; b < blocks; ++b) {
        for (int64_t c = 0; c < wide; c += 16)
            matmul_block6(X + 6 * b * K, Wt, bias, out + 6 * b * M, K, M, c, relu);
        if (wide < M) matmul_block6_8(X + 6 * b * K, Wt, bias, out + 6 * b * M, K, M, wide, relu);
    }
    for (int64_t r = 6 * blocks; r < N; ++r) {
        for (int64_t c = 0; c < wide; c += 16)
            matmul_block1(X + r * K, Wt, bias, out + r * M, K, M, c, relu);
        if (wide < M) matmul_block1_8(X + r * K, Wt, bias, out + r * M, K, M, wide, relu);
    }
}

/* A minibatch's graph from a decoded rollout (decode.py, DecodedRollout.batch): each
 * sample's rows, its graph's CSR rows shifted into the minibatch's numbering, and its
 * neighbours. In: indices (B), per rollout sample its place count, first row and graph,
 * per graph its first place, the graphs' CSR (crow, cols, values), neighbours (S, K) and
 * has_neighbor (S, K), K the move slots; tables: T triples (source, destination, row
 * bytes) of per-place rows to gather. Out: place_batch (N), crow (N + 1), cols and values
 * (nnz), neighbor index (B, K), 0 where there is no neighbour. The caller sizes the outputs for
 * num_places (N) and num_entries (nnz); when the samples hold another number, nothing is
 * written and the function returns -1 (0 on success). */
int satgraph_assemble(const int64_t *restrict indices, int64_t B, const int64_t *restrict counts,
                       const int64_t *restrict place_ptr, const int64_t *restrict graph_of,
                       const int64_t *restrict graph_place_ptr, const int64_t *restrict crow,
                       const int64_t *restrict cols, const float *restrict values,
                       const int64_t *restrict neighbors, const uint8_t *restrict has_neighbor,
                       int64_t K, const int64_t *restrict tables, int64_t num_tables,
                       int64_t *restrict place_offsets, int64_t *restrict entry_offsets,
                       int64_t *restrict out_batch, int64_t *restrict out_crow,
                       int64_t *restrict out_cols, float *restrict out_values,
                       int64_t *restrict out_neighbors, int64_t num_places,
                       int64_t num_entries, int threads)
{
    int64_t places = 0, entries = 0;
    for (int64_t b = 0; b < B; ++b) {
        const int64_t s = indices[b], start = graph_place_ptr[graph_of[s]];
        place_offsets[b] = places;
        entry_offsets[b] = entries;
        places += counts[s];
        entries += crow[start + counts[s]] - crow[start];
    }
    if (places != num_places || entries != num_entries) return -1;
    out_crow[places] = entries;
#pragma omp parallel for schedule(static) num_threads(threads)
    for (int64_t b = 0; b < B; ++b) {
        const int64_t s = indices[b], n = counts[s], start = graph_place_ptr[graph_of[s]];
        const int64_t first = place_offsets[b], shift = start - first;
        const int64_t entry0 = crow[start], num_entries = crow[start + n] - entry0;
        for (int64_t i = 0; i < n; ++i) {
            out_batch[first + i] = b;
            out_crow[first + i] = entry_offsets[b] + crow[start + i] - entry0;
        }
        for (int64_t e = 0; e < num_entries; ++e) {
            out_cols[entry_offsets[b] + e] = cols[entry0 + e] - shift;
            out_values[entry_offsets[b] + e] = values[entry0 + e];
        }
        for (int64_t t = 0; t < num_tables; ++t) {
            const char *source = (const char *)(intptr_t)tables[3 * t];
            char *destination = (char *)(intptr_t)tables[3 * t + 1];
            const int64_t row_bytes = tables[3 * t + 2];
            memcpy(destination + first * row_bytes, source + place_ptr[s] * row_bytes, n * row_bytes);
        }
        for (int64_t k = 0; k < K; ++k)
            out_neighbors[K * b + k] = has_neighbor[K * s + k] ? neighbors[K * s + k] - shift : 0;
    }
    return 0;
}

static struct PyModuleDef native_module = {
    PyModuleDef_HEAD_INIT, "_native",
    "Fused kernels of the policy's GCN tail, readouts and minibatch assembly, called "
    "through ctypes by sb3_satgraph.policies.native.",
    -1, NULL,
};

PyMODINIT_FUNC PyInit__native(void) { return PyModule_Create(&native_module); }
