/* C kernels of the observation channels' arithmetic, a CPython extension module
 * (sb3_satgraph/world/kernels.py wraps it; sb3_satgraph/world/model.py and
 * sb3_satgraph/envs/observation.py call it through that).
 *
 * They compute exactly what the numpy path computes, operation for operation and in the
 * same order, so that the results are equal bit for bit, not merely close: a greedy
 * planner's ties and a policy's observations must not depend on whether the module is
 * built. Hence no FMA contraction and no fast-math (setup.py compiles this file with
 * -ffp-contract=off), the sums run in the order scipy's CSR product runs them, and the
 * logarithm is libm's, as scipy.special.entr's is. What the kernels save is the numpy
 * path's temporaries and calls, and the work on beliefs a viewpoint does not see:
 * a zero term leaves a sum of non-negative terms unchanged, so it is skipped.
 *
 * Arrays come through the buffer protocol (numpy arrays, C-contiguous, float64 or int64,
 * indices also int32), checked here; the arithmetic runs without the GIL.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

/* Bumped whenever a function's arguments or meaning change: kernels.py refuses a stale build. */
#define KERNELS_VERSION 2

/* scipy.special.entr for a probability: -x log x, 0 at 0. */
static inline double entr(double x)
{
    if (x == 1.0) return -0.0; /* -1 * log(1), without the call */
    if (x > 0.0) return -x * log(x);
    if (x == 0.0) return 0.0;
    return isnan(x) ? x : -INFINITY;
}

/* model.expected_entropy_after_sensing after its numpy prologue: for each viewpoint v
 * (a CSR row of the fields of view: indptr (V + 1), indices, data) and belief m (rows of
 * the (M, N) beliefs and of their entropy terms -b log2 b),
 *   mass = sum over the view of b, in_view = the same of the terms (row order),
 *   z = clip(1 - p mass, 0, 1),
 *   E = (H - p in_view) - entr(z) / ln2 [- ((1 - p) mass) log2(1 - p) where p < 1],
 *   out[v, m] = max(E, 0),
 * with H = entropies[owner[v], m] (no owner: row 0). b_t, t_t: (N, M) scratch; held: (N,)
 * scratch; mass, in_view: (M,) scratch. */
static void expected_entropy(const int64_t *indptr, const void *indices, int wide_indices,
                             const double *data, int64_t V, const double *beliefs,
                             const double *terms, int64_t M, int64_t N, const double *entropies,
                             const int64_t *owner, double p_detect, double log2_miss, double ln2,
                             int miss_term, double *out, double *b_t, double *t_t,
                             unsigned char *held, double *mass, double *in_view)
{
    memset(held, 0, (size_t)N);
    /* (N, M) copies, so that one node's beliefs are adjacent, and each node's flag of
     * whether any belief holds mass there. */
    for (int64_t m = 0; m < M; ++m)
        for (int64_t j = 0; j < N; ++j) {
            const double b = beliefs[m * N + j];
            b_t[j * M + m] = b;
            t_t[j * M + m] = terms[m * N + j];
            if (b != 0.0) held[j] = 1;
        }
    const int64_t *indices64 = indices;
    const int32_t *indices32 = indices;
    for (int64_t v = 0; v < V; ++v) {
        for (int64_t m = 0; m < M; ++m) mass[m] = 0.0, in_view[m] = 0.0;
        for (int64_t jj = indptr[v]; jj < indptr[v + 1]; ++jj) {
            const int64_t j = wide_indices ? indices64[jj] : (int64_t)indices32[jj];
            if (!held[j]) continue; /* every term is +0 (b = 0) */
            const double a = data[jj];
            const double *bj = b_t + j * M, *tj = t_t + j * M;
            for (int64_t m = 0; m < M; ++m) {
                mass[m] += a * bj[m];
                in_view[m] += a * tj[m];
            }
        }
        const double *h = entropies + (owner ? owner[v] : 0) * M;
        double *row = out + v * M;
        for (int64_t m = 0; m < M; ++m) {
            double z = 1.0 - p_detect * mass[m];
            z = z > 0.0 ? z : 0.0; /* numpy.clip: max, then min */
            z = z < 1.0 ? z : 1.0;
            double e = (h[m] - p_detect * in_view[m]) - entr(z) / ln2;
            if (miss_term) e -= ((1.0 - p_detect) * mass[m]) * log2_miss;
            row[m] = (e >= 0.0 || isnan(e)) ? e : 0.0; /* numpy.maximum(e, 0) */
        }
    }
}

/* out[k] = max over j of table[hops[k, j]] * gains[j], for the n nodes of one graph:
 * the reach_gain channel, with the discount 1 / (1 + hops) looked up in table (the same
 * float64 values as the numpy path's discount matrix) and table decreasing. order[k] lists
 * the nodes by their hops from k, nearest first. With gains in [0, G], no node h or more
 * hops away can give more than table[h] G, so k's scan stops at the first such level that
 * cannot beat the best product so far: the maximum is the full scan's (the maximum of
 * the same products does not depend on the order they are compared in), and a state
 * whose large gains lie near every node costs far fewer than n products a node. A
 * negative or NaN gain scans every node. */
static int reach_max(const uint16_t *hops, const uint16_t *order, const double *table,
                     const double *gains, int64_t n, double *out)
{
    double largest = 0.0;
    int bounded = 1;
    for (int64_t j = 0; j < n; ++j) {
        if (!(gains[j] >= 0.0)) bounded = 0;
        else if (gains[j] > largest) largest = gains[j];
    }
    for (int64_t k = 0; k < n; ++k) {
        const uint16_t *h = hops + k * n, *nearest = order + k * n;
        if (nearest[0] >= n) return 1;
        double best = table[h[nearest[0]]] * gains[nearest[0]];
        int64_t level = -1;
        for (int64_t t = 1; t < n; ++t) {
            const int64_t j = nearest[t];
            if (j >= n) return 1;
            const double discount = table[h[j]];
            if (h[j] != level) {
                if (bounded && discount * largest <= best) break;
                level = h[j];
            }
            const double value = discount * gains[j];
            best = value > best ? value : best;
        }
        out[k] = best;
    }
    return 0;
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
    PyObject *o_indptr, *o_indices, *o_data, *o_beliefs, *o_terms, *o_entropies, *o_owner,
        *o_out;
    double p_detect, log2_miss, ln2;
    if (!PyArg_ParseTuple(args, "OOOOOOOdddO:expected_entropy", &o_indptr, &o_indices, &o_data,
                          &o_beliefs, &o_terms, &o_entropies, &o_owner, &p_detect, &log2_miss,
                          &ln2, &o_out))
        return NULL;
    Py_buffer indptr = {0}, indices = {0}, data = {0}, beliefs = {0}, terms = {0},
              entropies = {0}, owner = {0}, out = {0};
    const int has_owner = o_owner != Py_None;
    PyObject *result = NULL;
    double *scratch = NULL;
    unsigned char *held = NULL;
    if (get_array(o_indptr, &indptr, 'l', 0, 0, "indptr") ||
        get_array(o_indices, &indices, 'l', 0, 1, "indices") ||
        get_array(o_data, &data, 'd', 0, 0, "data") ||
        get_array(o_beliefs, &beliefs, 'd', 0, 0, "beliefs") ||
        get_array(o_terms, &terms, 'd', 0, 0, "terms") ||
        get_array(o_entropies, &entropies, 'd', 0, 0, "entropies") ||
        (has_owner && get_array(o_owner, &owner, 'l', 0, 0, "owner")) ||
        get_array(o_out, &out, 'd', 1, 0, "out"))
        goto done;
    const int64_t V = ITEMS(indptr) - 1;
    const int64_t M = beliefs.ndim == 2 ? beliefs.shape[0] : 0;
    const int64_t N = beliefs.ndim == 2 ? beliefs.shape[1] : 0;
    const int64_t rows = M ? ITEMS(entropies) / M : 0;
    if (V < 0 || beliefs.ndim != 2 || ITEMS(terms) != M * N || ITEMS(out) != V * M ||
        ITEMS(indices) != ITEMS(data) || (has_owner ? ITEMS(owner) != V : rows < 1) ||
        ITEMS(entropies) != rows * M) {
        PyErr_SetString(PyExc_ValueError,
                        "expected_entropy: the arrays' sizes disagree (indptr V + 1, beliefs "
                        "and terms (M, N), entropies (B, M), owner V, out (V, M))");
        goto done;
    }
    const int64_t *ptr = indptr.buf;
    const int wide = indices.itemsize == 8;
    /* Every index is checked before the arithmetic reads through it. */
    if (V >= 0 && (ptr[0] != 0 || ptr[V] != ITEMS(indices))) goto bad_index;
    for (int64_t v = 0; v < V; ++v)
        if (ptr[v + 1] < ptr[v]) goto bad_index;
    for (int64_t jj = 0; jj < ITEMS(indices); ++jj) {
        const int64_t j = wide ? ((const int64_t *)indices.buf)[jj]
                               : (int64_t)((const int32_t *)indices.buf)[jj];
        if (j < 0 || j >= N) goto bad_index;
    }
    if (has_owner)
        for (int64_t v = 0; v < V; ++v) {
            const int64_t b = ((const int64_t *)owner.buf)[v];
            if (b < 0 || b >= rows) goto bad_index;
        }
    scratch = malloc(sizeof(double) * (size_t)(2 * N * M + 2 * M + 1));
    held = malloc((size_t)N + 1);
    if (!scratch || !held) {
        PyErr_NoMemory();
        goto done;
    }
    Py_BEGIN_ALLOW_THREADS;
    expected_entropy(ptr, indices.buf, wide, data.buf, V, beliefs.buf, terms.buf, M, N,
                     entropies.buf, has_owner ? owner.buf : NULL, p_detect, log2_miss, ln2,
                     p_detect < 1.0, out.buf, scratch, scratch + N * M, held,
                     scratch + 2 * N * M, scratch + 2 * N * M + M);
    Py_END_ALLOW_THREADS;
    Py_INCREF(Py_None);
    result = Py_None;
    goto done;
bad_index:
    PyErr_SetString(PyExc_ValueError,
                    "expected_entropy: the CSR fields of view or owner index out of range");
done:
    free(scratch), free(held);
    PyBuffer_Release(&indptr), PyBuffer_Release(&indices), PyBuffer_Release(&data);
    PyBuffer_Release(&beliefs), PyBuffer_Release(&terms), PyBuffer_Release(&entropies);
    if (has_owner) PyBuffer_Release(&owner);
    PyBuffer_Release(&out);
    return result;
}

static PyObject *py_reach_max(PyObject *self, PyObject *args)
{
    PyObject *o_hops, *o_orders, *o_table, *o_gains, *o_starts, *o_out;
    if (!PyArg_ParseTuple(args, "OOOOOO:reach_max", &o_hops, &o_orders, &o_table, &o_gains,
                          &o_starts, &o_out))
        return NULL;
    PyObject *discounts = PySequence_Fast(o_hops, "reach_max: hops must be a list");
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
                        "reach_max: one start and one order per hops matrix, out as long as "
                        "gains");
        goto done;
    }
    for (; got < B; ++got)
        if (get_array(PySequence_Fast_GET_ITEM(discounts, got), &blocks[got], 'H', 0, 0,
                      "a hops matrix"))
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
                            "reach_max: each hops and order matrix is (n, n), its graph's n "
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

static PyMethodDef kernel_methods[] = {
    {"expected_entropy", py_expected_entropy, METH_VARARGS,
     "expected_entropy(indptr, indices, data, beliefs, terms, entropies, owner, p_detect, "
     "log2_miss, ln2, out): model.expected_entropy_after_sensing into out (V, M)."},
    {"reach_max", py_reach_max, METH_VARARGS,
     "reach_max(discounts, gains, starts, out): out[k] = max_g discount[k, g] gains[g] per "
     "graph."},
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
