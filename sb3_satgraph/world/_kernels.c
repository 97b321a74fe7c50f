/* C kernels of the observation channels' arithmetic, the batched world's sensing update
 * and hop counts, a CPython extension module (sb3_satgraph/world/kernels.py wraps it;
 * sb3_satgraph/world/model.py, graph.py and sb3_satgraph/envs/observation.py call it
 * through that).
 *
 * They compute exactly what the numpy path computes, operation for operation and in the
 * same order, so that the results are equal bit for bit, not merely close: a greedy
 * planner's ties and a policy's observations must not depend on whether the module is
 * built. Hence no FMA contraction and no fast-math (setup.py compiles this file with
 * -ffp-contract=off), the sums run in the order scipy's CSR product or numpy's pairwise
 * summation runs them, and the logarithm is libm's, as scipy.special.entr's is. What the kernels save is the numpy
 * path's temporaries and calls, the work on target slots with no belief mass in an
 * episode (their sums are +0 everywhere), and, for reach_gain, the products that cannot
 * be the maximum.
 *
 * Arrays come through the buffer protocol (numpy arrays, C-contiguous: float64, int64
 * (indices also int32), uint16 hop counts), checked here; the arithmetic runs without
 * the GIL.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

/* Bumped whenever a function's arguments or meaning change: kernels.py refuses a stale build. */
#define KERNELS_VERSION 8

/* scipy.special.entr for a probability: -x log x, 0 at 0. */
static inline double entr(double x)
{
    if (x == 1.0) return -0.0; /* -1 * log(1), without the call */
    if (x > 0.0) return -x * log(x);
    if (x == 0.0) return 0.0;
    return isnan(x) ? x : -INFINITY;
}

/* The closed form of one viewpoint and belief from its mass and entropy terms in view. */
static inline double expected_after(double mass, double in_view, double entropy, double p_detect,
                                    double log2_miss, double ln2, int miss_term)
{
    double z = 1.0 - p_detect * mass;
    z = z > 0.0 ? z : 0.0; /* numpy.clip: max, then min */
    z = z < 1.0 ? z : 1.0;
    double e = (entropy - p_detect * in_view) - entr(z) / ln2;
    if (miss_term) e -= ((1.0 - p_detect) * mass) * log2_miss;
    return (e >= 0.0 || isnan(e)) ? e : 0.0; /* numpy.maximum(e, 0) */
}

/* Lanes of the sums: the active beliefs are summed four at a time, in registers. */
#define LANES 4

/* model.expected_entropy_after_sensing after its numpy prologue, for one episode: for each
 * of its viewpoints v (rows of the CSR fields of view: indptr, indices, data) and beliefs
 * m (rows of the (M, N) beliefs and of their entropy terms -b log2 b, row stride
 * node_stride, the episode's n nodes from column first_node),
 *   mass = sum over the view of b, in_view = the same of the terms (row order),
 *   z = clip(1 - p mass, 0, 1),
 *   E = (H - p in_view) - entr(z) / ln2 [- ((1 - p) mass) log2(1 - p) where p < 1],
 *   out[v, m] = max(E, 0),
 * with H = entropies[m]; with gains_from (not NULL), out[v, m] = gains_from[m] - max(E, 0)
 * instead (model.information_gains); with only (not NULL), just the beliefs m with
 * only[m] are computed, the others' columns of out left as they are. A belief with no mass in the episode has mass and
 * in_view +0 at every viewpoint, so its value is computed once. Returns 1 where a view
 * holds a node outside the episode (nothing is read through it), else 0. Scratch: b_t,
 * t_t (n * padded A), active (M), fixed (M). */
static int expected_entropy_episode(const int64_t *indptr, const void *indices, int wide,
                                    const double *data, int64_t first_view, int64_t num_views,
                                    int64_t first_node, int64_t n, const double *beliefs,
                                    const double *terms, int64_t M, int64_t node_stride,
                                    const double *entropies, double p_detect, double log2_miss,
                                    double ln2, int miss_term, const double *gains_from,
                                    const unsigned char *only, double *out, double *b_t, double *t_t, int64_t *active,
                                    double *fixed)
{
    int64_t A = 0;
    for (int64_t m = 0; m < M; ++m) {
        if (only && !only[m]) continue; /* neither active nor fixed: left as it is */
        const double *row = beliefs + m * node_stride + first_node;
        int64_t j = 0;
        while (j < n && row[j] == 0.0) ++j;
        if (j < n)
            active[A++] = m;
        else {
            fixed[m] = expected_after(0.0, 0.0, entropies[m], p_detect, log2_miss, ln2, miss_term);
            if (gains_from) fixed[m] = gains_from[m] - fixed[m];
        }
    }
    /* (n, width) copies, so that one node's active beliefs are adjacent; the lanes past A
     * hold zeros (their sums are not read). */
    const int64_t width = (A + LANES - 1) / LANES * LANES;
    for (int64_t a = 0; a < width; ++a) {
        const double *brow = a < A ? beliefs + active[a] * node_stride + first_node : NULL;
        const double *trow = a < A ? terms + active[a] * node_stride + first_node : NULL;
        for (int64_t j = 0; j < n; ++j) {
            b_t[j * width + a] = brow ? brow[j] : 0.0;
            t_t[j * width + a] = trow ? trow[j] : 0.0;
        }
    }
    const int64_t *indices64 = indices;
    const int32_t *indices32 = indices;
    for (int64_t v = first_view; v < first_view + num_views; ++v) {
        double *row = out + v * M;
        for (int64_t m = 0, a = 0; m < M; ++m)
            if (a < A && active[a] == m)
                ++a;
            else if (!only || only[m])
                row[m] = fixed[m];
        for (int64_t a0 = 0; a0 < A; a0 += LANES) {
            /* Each lane's sums run over the view in row order, as scipy's CSR product's
             * do: the same sums, bit for bit. */
            double m0 = 0.0, m1 = 0.0, m2 = 0.0, m3 = 0.0;
            double i0 = 0.0, i1 = 0.0, i2 = 0.0, i3 = 0.0;
            for (int64_t jj = indptr[v]; jj < indptr[v + 1]; ++jj) {
                const int64_t j = (wide ? indices64[jj] : (int64_t)indices32[jj]) - first_node;
                if (j < 0 || j >= n) return 1;
                const double x = data[jj];
                const double *bj = b_t + j * width + a0, *tj = t_t + j * width + a0;
                m0 += x * bj[0], m1 += x * bj[1], m2 += x * bj[2], m3 += x * bj[3];
                i0 += x * tj[0], i1 += x * tj[1], i2 += x * tj[2], i3 += x * tj[3];
            }
            const double mass[LANES] = {m0, m1, m2, m3}, in_view[LANES] = {i0, i1, i2, i3};
            for (int64_t lane = 0; lane < LANES && a0 + lane < A; ++lane) {
                const int64_t m = active[a0 + lane];
                const double expected = expected_after(mass[lane], in_view[lane], entropies[m],
                                                       p_detect, log2_miss, ln2, miss_term);
                row[m] = gains_from ? gains_from[m] - expected : expected;
            }
        }
    }
    return 0;
}

/* out[k] = max over j of table[hops[k, j]] * gains[j], for the n nodes of one graph:
 * the reach_gain channel, with the discount 1 / (1 + hops) looked up in table (the same
 * float64 values as the numpy path's discount matrix) and table decreasing. order[k] lists
 * the nodes by their hops from k, nearest first (k itself, 0 hops, the first), and
 * levels[k] those hop counts (levels[k, t] = hops[k, order[k, t]]), so that a scan reads
 * two rows front to back instead of hops[k] at scattered nodes: a batch's rows do not
 * stay in cache. With gains in [0, G], no node h or more hops away can give more than
 * table[h] G, so k's scan stops at the first such level that cannot beat the best product
 * so far: the maximum is the full scan's (the maximum of the same products does not
 * depend on the order they are compared in), and a state whose large gains lie near
 * every node costs far fewer than n products a node. A negative or NaN gain scans every
 * node. */
static int reach_max(const uint16_t *levels, const uint16_t *order, const double *table,
                     const double *gains, int64_t n, double *out)
{
    double largest = 0.0;
    int bounded = 1;
    for (int64_t j = 0; j < n; ++j) {
        if (!(gains[j] >= 0.0)) bounded = 0;
        else if (gains[j] > largest) largest = gains[j];
    }
    for (int64_t k = 0; k < n; ++k) {
        /* k itself, 0 hops away, first: where no node 1 hop or more away can beat it
         * (a node inside every unseen area, mostly), k's rows are not read at all. */
        if (bounded && table[1] * largest <= table[0] * gains[k]) {
            out[k] = table[0] * gains[k];
            continue;
        }
        const uint16_t *h = levels + k * n, *nearest = order + k * n;
        if (nearest[0] >= n) return 1;
        double best = table[h[0]] * gains[nearest[0]];
        int64_t level = -1;
        for (int64_t t = 1; t < n; ++t) {
            const int64_t j = nearest[t];
            if (j >= n) return 1;
            const double discount = table[h[t]];
            if (h[t] != level) {
                if (bounded && discount * largest <= best) break;
                level = h[t];
            }
            const double value = discount * gains[j];
            best = value > best ? value : best;
        }
        out[k] = best;
    }
    return 0;
}

/* out[s, v] = the fewest edges from s to v along the n x k neighbour table (-1 slots
 * empty), -1 where v cannot be reached: one breadth-first search from every node, the
 * integers scipy's shortest_path(unweighted=True) gives on the same directed edges.
 * queue holds n nodes. Returns 1 if a neighbour lies outside [-1, n). */
static int hop_counts(const int64_t *neighbors, int64_t n, int64_t k, int64_t *queue,
                      int64_t *out)
{
    for (int64_t i = 0; i < n * k; ++i)
        if (neighbors[i] < -1 || neighbors[i] >= n) return 1;
    for (int64_t s = 0; s < n; ++s) {
        int64_t *row = out + s * n;
        for (int64_t v = 0; v < n; ++v) row[v] = -1;
        row[s] = 0;
        queue[0] = s;
        int64_t head = 0, tail = 1;
        while (head < tail) {
            const int64_t u = queue[head++], next = row[u] + 1;
            const int64_t *adjacent = neighbors + u * k;
            for (int64_t i = 0; i < k; ++i) {
                const int64_t v = adjacent[i];
                if (v >= 0 && row[v] < 0) {
                    row[v] = next;
                    queue[tail++] = v;
                }
            }
        }
    }
    return 0;
}

/* numpy's pairwise summation of n doubles (its pairwise_sum for float64: fewer than 8
 * front to back from 0, up to 128 in 8 partial sums, more split in two at a multiple of
 * 8), so that a sum here has numpy's bits. */
static double numpy_pairwise_sum(const double *a, int64_t n)
{
    if (n < 8) {
        double res = 0.0;
        for (int64_t i = 0; i < n; ++i) res += a[i];
        return res;
    }
    if (n <= 128) {
        double r[8];
        for (int j = 0; j < 8; ++j) r[j] = a[j];
        int64_t i;
        for (i = 8; i < n - (n % 8); i += 8)
            for (int j = 0; j < 8; ++j) r[j] += a[i + j];
        double res = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]));
        for (; i < n; ++i) res += a[i];
        return res;
    }
    int64_t n2 = n / 2;
    n2 -= n2 % 8;
    return numpy_pairwise_sum(a, n2) + numpy_pairwise_sum(a + n2, n - n2);
}

/* One segment's sum as numpy.add.reduceat makes it: the first value plus the pairwise
 * sum of the rest. */
static inline double reduceat_sum(const double *a, int64_t n)
{
    return n > 1 ? a[0] + numpy_pairwise_sum(a + 1, n - 1) : a[0];
}

/* The miss part of model.update_segmented_beliefs for B episodes end to end: for each
 * target slot m and episode b that is known, not detected now and has mass in its view
 * (the view's beliefs, summed as reduceat sums them, > 0): missed[m, b] = 1; terms and
 * terms_after = the view's -b log b before and after the miss (the beliefs times keep =
 * 1 - p), each summed and then divided by ln2; the view's beliefs times keep written
 * back; total = the episode's row summed afresh; and, unless total <= 0 (a belief left
 * with nothing), the row divided by it. Pairs not missed are not touched (their missed
 * 0, total and terms left as they are). scratch holds twice the largest view. Returns 1
 * if a view node lies outside its episode. */
static int miss_update(double *beliefs, int64_t M, int64_t N, int64_t B, const uint8_t *known,
                       const uint8_t *detected, const int64_t *view_nodes,
                       const int64_t *view_counts, const int64_t *starts, const int64_t *sizes,
                       double keep, double ln2, int with_after, uint8_t *missed, double *total,
                       double *terms, double *terms_after, double *scratch)
{
    int64_t first_view = 0;
    for (int64_t b = 0; b < B; ++b) {
        const int64_t count = view_counts[b], first = starts[b], size = sizes[b];
        const int64_t *view = view_nodes + first_view;
        first_view += count;
        for (int64_t i = 0; i < count; ++i)
            if (view[i] < first || view[i] >= first + size) return 1;
        for (int64_t m = 0; m < M; ++m) {
            const int64_t pair = m * B + b;
            if (!known[pair] || detected[pair] || count == 0) continue;
            double *row = beliefs + m * N;
            double *values = scratch, *entropy_terms = scratch + count;
            for (int64_t i = 0; i < count; ++i) values[i] = row[view[i]];
            if (!(reduceat_sum(values, count) > 0.0)) continue;
            missed[pair] = 1;
            for (int64_t i = 0; i < count; ++i) entropy_terms[i] = entr(values[i]);
            terms[pair] = reduceat_sum(entropy_terms, count) / ln2;
            if (with_after) {
                for (int64_t i = 0; i < count; ++i) entropy_terms[i] = entr(values[i] * keep);
                terms_after[pair] = reduceat_sum(entropy_terms, count) / ln2;
            }
            for (int64_t i = 0; i < count; ++i) row[view[i]] = values[i] * keep;
            double *episode = row + first;
            const double sum = reduceat_sum(episode, size);
            total[pair] = sum;
            if (!(sum <= 0.0))
                for (int64_t k = 0; k < size; ++k) episode[k] /= sum;
        }
    }
    return 0;
}

/* out[k] = sum over target slots j of entropies[j, b] [beliefs[j, k] > 0], for each node k
 * of episode b (B episodes end to end, (M, B) entropies): model.target_xi's
 * einsum("jk,jk->k", the entropies spread over the nodes, beliefs > 0), added in its
 * order, j after j from 0. */
static void segmented_target_xi(const double *beliefs, const double *entropies, int64_t M,
                                int64_t N, int64_t B, const int64_t *starts,
                                const int64_t *sizes, double *out)
{
    for (int64_t k = 0; k < N; ++k) out[k] = 0.0;
    for (int64_t b = 0; b < B; ++b)
        for (int64_t j = 0; j < M; ++j) {
            const double entropy = entropies[j * B + b];
            const double *row = beliefs + j * N + starts[b];
            double *xi = out + starts[b];
            for (int64_t k = 0; k < sizes[b]; ++k) xi[k] += entropy * (double)(row[k] > 0.0);
        }
}

/* ---- Python bindings --------------------------------------------------------------- */

/* A C-contiguous buffer of float64 (kind 'd'), uint16 ('H') or int64 ('l'; with allow32
 * also int32), or a TypeError naming the argument. */
static int get_array(PyObject *object, Py_buffer *view, char kind, int writable, int allow32,
                     const char *name)
{
    const int flags = PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0);
    if (PyObject_GetBuffer(object, view, flags) != 0) {
        PyErr_Format(PyExc_TypeError, "%s must be a C-contiguous%s array", name,
                     writable ? " writable" : "");
        return -1;
    }
    const char *format = view->format ? view->format : "B";
    if (*format == '@' || *format == '=' || *format == '<') ++format;
    int ok;
    const char *wanted;
    if (kind == 'd')
        ok = strcmp(format, "d") == 0 && view->itemsize == 8, wanted = "float64";
    else if (kind == '?')
        ok = strcmp(format, "?") == 0 && view->itemsize == 1, wanted = "bool";
    else if (kind == 'H')
        ok = strcmp(format, "H") == 0 && view->itemsize == 2, wanted = "uint16";
    else
        ok = ((strcmp(format, "l") == 0 || strcmp(format, "q") == 0) && view->itemsize == 8) ||
             (allow32 && strcmp(format, "i") == 0 && view->itemsize == 4),
        wanted = allow32 ? "int32 or int64" : "int64";
    if (!ok) {
        PyErr_Format(PyExc_TypeError, "%s must be %s", name, wanted);
        PyBuffer_Release(view);
        return -1;
    }
    return 0;
}

#define ITEMS(view) ((int64_t)((view).len / (view).itemsize))

static PyObject *py_expected_entropy(PyObject *self, PyObject *args)
{
    PyObject *o_indptr, *o_indices, *o_data, *o_beliefs, *o_terms, *o_entropies, *o_starts,
        *o_out, *o_gains_from = Py_None, *o_only = Py_None;
    double p_detect, log2_miss, ln2;
    if (!PyArg_ParseTuple(args, "OOOOOOOdddO|OO:expected_entropy", &o_indptr, &o_indices,
                          &o_data, &o_beliefs, &o_terms, &o_entropies, &o_starts, &p_detect,
                          &log2_miss, &ln2, &o_out, &o_gains_from, &o_only))
        return NULL;
    Py_buffer indptr = {0}, indices = {0}, data = {0}, beliefs = {0}, terms = {0},
              entropies = {0}, starts = {0}, out = {0}, gains_from = {0}, only = {0};
    const int has_gains_from = o_gains_from != Py_None, has_only = o_only != Py_None;
    PyObject *result = NULL;
    double *scratch = NULL;
    int64_t *active = NULL;
    if (get_array(o_indptr, &indptr, 'l', 0, 0, "indptr") ||
        get_array(o_indices, &indices, 'l', 0, 1, "indices") ||
        get_array(o_data, &data, 'd', 0, 0, "data") ||
        get_array(o_beliefs, &beliefs, 'd', 0, 0, "beliefs") ||
        get_array(o_terms, &terms, 'd', 0, 0, "terms") ||
        get_array(o_entropies, &entropies, 'd', 0, 0, "entropies") ||
        get_array(o_starts, &starts, 'l', 0, 0, "starts") ||
        get_array(o_out, &out, 'd', 1, 0, "out") ||
        (has_gains_from && get_array(o_gains_from, &gains_from, 'd', 0, 0, "gains_from")) ||
        (has_only && get_array(o_only, &only, '?', 0, 0, "only")))
        goto done;
    const int64_t V = ITEMS(indptr) - 1, B = ITEMS(starts);
    const int64_t M = beliefs.ndim == 2 ? beliefs.shape[0] : 0;
    const int64_t N = beliefs.ndim == 2 ? beliefs.shape[1] : 0;
    const int64_t *first = starts.buf, *ptr = indptr.buf;
    /* One episode: every viewpoint and node. Several: episode b's viewpoints are its nodes,
     * starts[b] .. starts[b + 1] - 1 (the batched world's axis). */
    int ok = V >= 0 && beliefs.ndim == 2 && ITEMS(terms) == M * N && ITEMS(out) == V * M &&
             ITEMS(indices) == ITEMS(data) && B >= 1 && ITEMS(entropies) == B * M &&
             (B == 1 || V == N) && ptr[0] == 0 && ptr[V] == ITEMS(indices) && first[0] == 0 &&
             (!has_gains_from || ITEMS(gains_from) == B * M) && (!has_only || ITEMS(only) == B * M);
    for (int64_t b = 1; ok && b < B; ++b) ok = first[b] >= first[b - 1] && first[b] <= N;
    for (int64_t v = 0; ok && v < V; ++v) ok = ptr[v + 1] >= ptr[v];
    if (!ok) {
        PyErr_SetString(PyExc_ValueError,
                        "expected_entropy: the arrays disagree (indptr V + 1 from 0 to nnz, "
                        "beliefs and terms (M, N), entropies (B, M), B increasing starts from 0 "
                        "with V = N where B > 1, out (V, M), gains_from and only (B, M))");
        goto done;
    }
    int64_t largest = B == 1 ? N : 0;
    for (int64_t b = 0; b < B && B > 1; ++b) {
        const int64_t size = (b + 1 < B ? first[b + 1] : N) - first[b];
        largest = size > largest ? size : largest;
    }
    const int64_t width = (M + LANES - 1) / LANES * LANES;
    scratch = malloc(sizeof(double) * (size_t)(2 * largest * width + M + 1));
    active = malloc(sizeof(int64_t) * (size_t)(M + 1));
    if (!scratch || !active) {
        PyErr_NoMemory();
        goto done;
    }
    int outside = 0;
    const int wide = indices.itemsize == 8;
    Py_BEGIN_ALLOW_THREADS;
    for (int64_t b = 0; b < B && !outside; ++b) {
        const int64_t end = b + 1 < B ? first[b + 1] : N;
        outside = expected_entropy_episode(
            ptr, indices.buf, wide, data.buf, B == 1 ? 0 : first[b], B == 1 ? V : end - first[b],
            first[b], end - first[b], beliefs.buf, terms.buf, M, N,
            (const double *)entropies.buf + b * M, p_detect, log2_miss, ln2, p_detect < 1.0,
            has_gains_from ? (const double *)gains_from.buf + b * M : NULL,
            has_only ? (const unsigned char *)only.buf + b * M : NULL, out.buf, scratch,
            scratch + largest * width, active, scratch + 2 * largest * width);
    }
    Py_END_ALLOW_THREADS;
    if (outside) {
        PyErr_SetString(PyExc_ValueError,
                        "expected_entropy: a field of view holds a node outside its episode");
        goto done;
    }
    Py_INCREF(Py_None);
    result = Py_None;
done:
    free(scratch), free(active);
    PyBuffer_Release(&indptr), PyBuffer_Release(&indices), PyBuffer_Release(&data);
    PyBuffer_Release(&beliefs), PyBuffer_Release(&terms), PyBuffer_Release(&entropies);
    PyBuffer_Release(&starts), PyBuffer_Release(&out);
    if (has_gains_from) PyBuffer_Release(&gains_from);
    if (has_only) PyBuffer_Release(&only);
    return result;
}

/* out = entr(beliefs) / ln2, element by element (scipy.special.entr(b) / ln2): the
 * entropy terms -b log2 b, 0 where b is 0. */
static PyObject *py_entropy_terms(PyObject *self, PyObject *args)
{
    PyObject *o_beliefs, *o_out;
    double ln2;
    if (!PyArg_ParseTuple(args, "OdO:entropy_terms", &o_beliefs, &ln2, &o_out)) return NULL;
    Py_buffer beliefs = {0}, out = {0};
    PyObject *result = NULL;
    if (get_array(o_beliefs, &beliefs, 'd', 0, 0, "beliefs") ||
        get_array(o_out, &out, 'd', 1, 0, "out"))
        goto done;
    if (ITEMS(out) != ITEMS(beliefs)) {
        PyErr_SetString(PyExc_ValueError, "entropy_terms: out must be as large as beliefs");
        goto done;
    }
    const double *b = beliefs.buf;
    double *t = out.buf;
    const int64_t count = ITEMS(beliefs);
    Py_BEGIN_ALLOW_THREADS;
    for (int64_t k = 0; k < count; ++k) t[k] = b[k] == 0.0 ? 0.0 : entr(b[k]) / ln2;
    Py_END_ALLOW_THREADS;
    Py_INCREF(Py_None);
    result = Py_None;
done:
    PyBuffer_Release(&beliefs), PyBuffer_Release(&out);
    return result;
}

static PyObject *py_reach_max(PyObject *self, PyObject *args)
{
    PyObject *o_levels, *o_orders, *o_table, *o_gains, *o_starts, *o_out;
    if (!PyArg_ParseTuple(args, "OOOOOO:reach_max", &o_levels, &o_orders, &o_table, &o_gains,
                          &o_starts, &o_out))
        return NULL;
    PyObject *discounts = PySequence_Fast(o_levels, "reach_max: levels must be a list");
    if (!discounts) return NULL;
    PyObject *orders = PySequence_Fast(o_orders, "reach_max: orders must be a list");
    if (!orders) {
        Py_DECREF(discounts);
        return NULL;
    }
    const Py_ssize_t B = PySequence_Fast_GET_SIZE(discounts);
    Py_buffer table = {0}, gains = {0}, starts = {0}, out = {0};
    PyObject *result = NULL;
    Py_buffer *blocks = calloc((size_t)B + 1, sizeof(Py_buffer));
    Py_buffer *nearest = calloc((size_t)B + 1, sizeof(Py_buffer));
    Py_ssize_t got_orders = 0;
    Py_ssize_t got = 0;
    if (!blocks || !nearest) {
        PyErr_NoMemory();
        goto done;
    }
    if (get_array(o_table, &table, 'd', 0, 0, "table") ||
        get_array(o_gains, &gains, 'd', 0, 0, "gains") ||
        get_array(o_starts, &starts, 'l', 0, 0, "starts") ||
        get_array(o_out, &out, 'd', 1, 0, "out"))
        goto done;
    if (ITEMS(starts) != B || PySequence_Fast_GET_SIZE(orders) != B ||
        ITEMS(out) != ITEMS(gains)) {
        PyErr_SetString(PyExc_ValueError,
                        "reach_max: one start and one order per levels matrix, out as long as "
                        "gains");
        goto done;
    }
    for (; got < B; ++got)
        if (get_array(PySequence_Fast_GET_ITEM(discounts, got), &blocks[got], 'H', 0, 0,
                      "a levels matrix"))
            goto done;
    for (; got_orders < B; ++got_orders)
        if (get_array(PySequence_Fast_GET_ITEM(orders, got_orders), &nearest[got_orders], 'H',
                      0, 0, "an order matrix"))
            goto done;
    const int64_t *first = starts.buf;
    for (Py_ssize_t b = 0; b < B; ++b) {
        const int64_t n = blocks[b].ndim == 2 ? blocks[b].shape[0] : -1;
        if (n < 1 || blocks[b].shape[1] != n || ITEMS(nearest[b]) != n * n || first[b] < 0 ||
            first[b] + n > ITEMS(gains)) {
            PyErr_SetString(PyExc_ValueError,
                            "reach_max: each levels and order matrix is (n, n), its graph's n "
                            "nodes inside gains from its start");
            goto done;
        }
    }
    if (ITEMS(table) != 65536) { /* every uint16 a hop count may hold */
        PyErr_SetString(PyExc_ValueError, "reach_max: the table has one entry per uint16");
        goto done;
    }
    int bad_order = 0;
    Py_BEGIN_ALLOW_THREADS;
    for (Py_ssize_t b = 0; b < B && !bad_order; ++b)
        bad_order = reach_max(blocks[b].buf, nearest[b].buf, table.buf,
                              (const double *)gains.buf + first[b], blocks[b].shape[0],
                              (double *)out.buf + first[b]);
    Py_END_ALLOW_THREADS;
    if (bad_order) {
        PyErr_SetString(PyExc_ValueError, "reach_max: an order matrix holds a node past n");
        goto done;
    }
    Py_INCREF(Py_None);
    result = Py_None;
done:
    for (Py_ssize_t b = 0; b < got; ++b) PyBuffer_Release(&blocks[b]);
    for (Py_ssize_t b = 0; b < got_orders; ++b) PyBuffer_Release(&nearest[b]);
    free(blocks), free(nearest);
    PyBuffer_Release(&table), PyBuffer_Release(&gains), PyBuffer_Release(&starts);
    PyBuffer_Release(&out);
    Py_DECREF(discounts), Py_DECREF(orders);
    return result;
}

/* hop_counts(neighbors, out): out (n, n) int64 = the hop counts along neighbors (n, k)
 * int64, -1 where unreachable. */
static PyObject *py_hop_counts(PyObject *self, PyObject *args)
{
    PyObject *o_neighbors, *o_out;
    if (!PyArg_ParseTuple(args, "OO:hop_counts", &o_neighbors, &o_out)) return NULL;
    Py_buffer neighbors = {0}, out = {0};
    PyObject *result = NULL;
    int64_t *queue = NULL;
    if (get_array(o_neighbors, &neighbors, 'l', 0, 0, "neighbors") ||
        get_array(o_out, &out, 'l', 1, 0, "out"))
        goto done;
    const int64_t n = neighbors.ndim == 2 ? neighbors.shape[0] : -1;
    if (n < 1 || ITEMS(out) != n * n) {
        PyErr_SetString(PyExc_ValueError,
                        "hop_counts: neighbors must be (n, k) with n >= 1, out (n, n)");
        goto done;
    }
    queue = malloc((size_t)n * sizeof(int64_t));
    if (!queue) {
        PyErr_NoMemory();
        goto done;
    }
    int bad = 0;
    Py_BEGIN_ALLOW_THREADS;
    bad = hop_counts(neighbors.buf, n, neighbors.shape[1], queue, out.buf);
    Py_END_ALLOW_THREADS;
    if (bad) {
        PyErr_SetString(PyExc_ValueError, "hop_counts: a neighbour lies outside [-1, n)");
        goto done;
    }
    Py_INCREF(Py_None);
    result = Py_None;
done:
    free(queue);
    PyBuffer_Release(&neighbors), PyBuffer_Release(&out);
    return result;
}

/* miss_update(beliefs, known, detected, view_nodes, view_counts, starts, sizes, keep, ln2,
 * with_after, missed, total, terms, terms_after): see miss_update above. */
static PyObject *py_miss_update(PyObject *self, PyObject *args)
{
    PyObject *o_beliefs, *o_known, *o_detected, *o_view, *o_counts, *o_starts, *o_sizes;
    PyObject *o_missed, *o_total, *o_terms, *o_after;
    double keep, ln2;
    int with_after;
    if (!PyArg_ParseTuple(args, "OOOOOOOddpOOOO:miss_update", &o_beliefs, &o_known,
                          &o_detected, &o_view, &o_counts, &o_starts, &o_sizes, &keep, &ln2,
                          &with_after, &o_missed, &o_total, &o_terms, &o_after))
        return NULL;
    Py_buffer beliefs = {0}, known = {0}, detected = {0}, view = {0}, counts = {0};
    Py_buffer starts = {0}, sizes = {0}, missed = {0}, total = {0}, terms = {0}, after = {0};
    PyObject *result = NULL;
    double *scratch = NULL;
    if (get_array(o_beliefs, &beliefs, 'd', 1, 0, "beliefs") ||
        get_array(o_known, &known, '?', 0, 0, "known") ||
        get_array(o_detected, &detected, '?', 0, 0, "detected") ||
        get_array(o_view, &view, 'l', 0, 0, "view_nodes") ||
        get_array(o_counts, &counts, 'l', 0, 0, "view_counts") ||
        get_array(o_starts, &starts, 'l', 0, 0, "starts") ||
        get_array(o_sizes, &sizes, 'l', 0, 0, "sizes") ||
        get_array(o_missed, &missed, '?', 1, 0, "missed") ||
        get_array(o_total, &total, 'd', 1, 0, "total") ||
        get_array(o_terms, &terms, 'd', 1, 0, "terms") ||
        get_array(o_after, &after, 'd', 1, 0, "terms_after"))
        goto done;
    const int64_t B = ITEMS(starts);
    const int64_t M = beliefs.ndim == 2 ? beliefs.shape[0] : -1;
    const int64_t N = beliefs.ndim == 2 ? beliefs.shape[1] : -1;
    int64_t views = 0, largest = 0, bad = B < 1 || M < 0 || ITEMS(sizes) != B ||
                                         ITEMS(counts) != B;
    for (int64_t b = 0; !bad && b < B; ++b) {
        const int64_t c = ((const int64_t *)counts.buf)[b];
        const int64_t first = ((const int64_t *)starts.buf)[b];
        const int64_t size = ((const int64_t *)sizes.buf)[b];
        bad = c < 0 || size < 1 || first < 0 || first + size > N;
        views += c;
        largest = c > largest ? c : largest;
    }
    if (bad || views != ITEMS(view) || ITEMS(known) != M * B || ITEMS(detected) != M * B ||
        ITEMS(missed) != M * B || ITEMS(total) != M * B || ITEMS(terms) != M * B ||
        ITEMS(after) != M * B) {
        PyErr_SetString(PyExc_ValueError,
                        "miss_update: beliefs (M, N), known, detected and the outputs (M, B), "
                        "one start, size and view count per episode inside N, the views end "
                        "to end");
        goto done;
    }
    scratch = malloc((size_t)(2 * largest + 1) * sizeof(double));
    if (!scratch) {
        PyErr_NoMemory();
        goto done;
    }
    int outside = 0;
    Py_BEGIN_ALLOW_THREADS;
    outside = miss_update(beliefs.buf, M, N, B, known.buf, detected.buf, view.buf, counts.buf,
                          starts.buf, sizes.buf, keep, ln2, with_after, missed.buf, total.buf,
                          terms.buf, after.buf, scratch);
    Py_END_ALLOW_THREADS;
    if (outside) {
        PyErr_SetString(PyExc_ValueError, "miss_update: a view node lies outside its episode");
        goto done;
    }
    Py_INCREF(Py_None);
    result = Py_None;
done:
    free(scratch);
    PyBuffer_Release(&beliefs), PyBuffer_Release(&known), PyBuffer_Release(&detected);
    PyBuffer_Release(&view), PyBuffer_Release(&counts), PyBuffer_Release(&starts);
    PyBuffer_Release(&sizes), PyBuffer_Release(&missed), PyBuffer_Release(&total);
    PyBuffer_Release(&terms), PyBuffer_Release(&after);
    return result;
}

/* target_xi(beliefs, entropies, starts, sizes, out): see segmented_target_xi above. */
static PyObject *py_target_xi(PyObject *self, PyObject *args)
{
    PyObject *o_beliefs, *o_entropies, *o_starts, *o_sizes, *o_out;
    if (!PyArg_ParseTuple(args, "OOOOO:target_xi", &o_beliefs, &o_entropies, &o_starts,
                          &o_sizes, &o_out))
        return NULL;
    Py_buffer beliefs = {0}, entropies = {0}, starts = {0}, sizes = {0}, out = {0};
    PyObject *result = NULL;
    if (get_array(o_beliefs, &beliefs, 'd', 0, 0, "beliefs") ||
        get_array(o_entropies, &entropies, 'd', 0, 0, "entropies") ||
        get_array(o_starts, &starts, 'l', 0, 0, "starts") ||
        get_array(o_sizes, &sizes, 'l', 0, 0, "sizes") ||
        get_array(o_out, &out, 'd', 1, 0, "out"))
        goto done;
    const int64_t B = ITEMS(starts);
    const int64_t N = ITEMS(out);
    const int64_t M = N > 0 ? ITEMS(beliefs) / N : -1;
    int bad = B < 1 || ITEMS(sizes) != B || M < 0 || M * N != ITEMS(beliefs) ||
              ITEMS(entropies) != M * B;
    for (int64_t b = 0; !bad && b < B; ++b) {
        const int64_t first = ((const int64_t *)starts.buf)[b];
        const int64_t size = ((const int64_t *)sizes.buf)[b];
        bad = first < 0 || size < 0 || first + size > N;
    }
    if (bad) {
        PyErr_SetString(PyExc_ValueError,
                        "target_xi: beliefs (M, N), entropies (M, B), out (N,), one start and "
                        "size per episode inside N");
        goto done;
    }
    Py_BEGIN_ALLOW_THREADS;
    segmented_target_xi(beliefs.buf, entropies.buf, M, N, B, starts.buf, sizes.buf, out.buf);
    Py_END_ALLOW_THREADS;
    Py_INCREF(Py_None);
    result = Py_None;
done:
    PyBuffer_Release(&beliefs), PyBuffer_Release(&entropies), PyBuffer_Release(&starts);
    PyBuffer_Release(&sizes), PyBuffer_Release(&out);
    return result;
}

static PyMethodDef kernel_methods[] = {
    {"expected_entropy", py_expected_entropy, METH_VARARGS,
     "expected_entropy(indptr, indices, data, beliefs, terms, entropies, starts, p_detect, "
     "log2_miss, ln2, out[, gains_from[, only]]): model.expected_entropy_after_sensing into out "
     "(V, M), or gains_from[episode, m] minus it (model.information_gains)."},
    {"entropy_terms", py_entropy_terms, METH_VARARGS,
     "entropy_terms(beliefs, ln2, out): out = scipy.special.entr(beliefs) / ln2."},
    {"reach_max", py_reach_max, METH_VARARGS,
     "reach_max(levels, orders, table, gains, starts, out): out[k] = max_g table[hops[k, g]] "
     "gains[g] per graph, each row's nodes nearest first (orders) with their hops (levels)."},
    {"miss_update", py_miss_update, METH_VARARGS,
     "miss_update(beliefs, known, detected, view_nodes, view_counts, starts, sizes, keep, ln2, "
     "with_after, missed, total, terms, terms_after): the misses of "
     "model.update_segmented_beliefs, in place."},
    {"target_xi", py_target_xi, METH_VARARGS,
     "target_xi(beliefs, entropies, starts, sizes, out): model.target_xi of B episodes end to "
     "end into out."},
    {"hop_counts", py_hop_counts, METH_VARARGS,
     "hop_counts(neighbors, out): out (n, n) int64 the fewest edges from each node to each "
     "along the (n, k) neighbour table, -1 where unreachable."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef kernels_module = {
    PyModuleDef_HEAD_INIT, "_kernels", "C kernels of the observation channels' arithmetic.", -1,
    kernel_methods,
};

PyMODINIT_FUNC PyInit__kernels(void)
{
    PyObject *module = PyModule_Create(&kernels_module);
    if (module && PyModule_AddIntConstant(module, "VERSION", KERNELS_VERSION) != 0) {
        Py_DECREF(module);
        return NULL;
    }
    return module;
}
