/* The receiver model's per-fix arithmetic over its grid of hypotheses, compiled.
 *
 * fusion.receiver_model runs one two-state Kalman filter per hypothesis (white share,
 * wander share, wander τ) and axis on the residuals of the fixes against the dead
 * reckoning. In numpy that is ~25 whole-array operations a fix on 729 hypotheses, each
 * paying numpy's call overhead for a few hundred nanoseconds of arithmetic; here it is
 * two loops. Every element is computed with the same operations in the same order as
 * the numpy code (receiver_model.grid_predict_py / grid_update_py), so the results are
 * the same doubles: no reduction is involved, and the exponentials and logarithms stay
 * numpy's (the caller passes them in). The tests hold the two to each other bit for bit.
 * Pure like the rest of fusion/: no I/O, no clock, no allocation. Built as an optional
 * extension: without a compiler receiver_model runs its numpy versions.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <string.h>

/* The arrays a call works on: writable (where it writes), C-contiguous float64, all of
 * one length. Views are released by release(). */
#define MAX_VIEWS 8

typedef struct {
    Py_buffer v[MAX_VIEWS];
    int n;
} Views;

static void release(Views *vs)
{
    for (int i = 0; i < vs->n; i++)
        PyBuffer_Release(&vs->v[i]);
    vs->n = 0;
}

/* The float64 array ``o`` of ``len`` elements (``len`` < 0: any, set to its length). */
static double *array(Views *vs, PyObject *o, Py_ssize_t *len, int writable, const char *what)
{
    Py_buffer *b = &vs->v[vs->n];
    int flags = PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0);
    if (PyObject_GetBuffer(o, b, flags) < 0)
        return NULL;
    vs->n++;
    if (b->itemsize != 8 || b->format == NULL || strcmp(b->format, "d") != 0) {
        PyErr_Format(PyExc_TypeError, "%s: a float64 array expected", what);
        return NULL;
    }
    Py_ssize_t n = b->len / 8;
    if (*len < 0) {
        *len = n;
    } else if (n != *len) {
        PyErr_Format(PyExc_ValueError, "%s: %zd elements, %zd expected", what, n, *len);
        return NULL;
    }
    return (double *)b->buf;
}

static int doubles(PyObject *const *args, Py_ssize_t from, Py_ssize_t count, double *out)
{
    for (Py_ssize_t i = 0; i < count; i++) {
        out[i] = PyFloat_AsDouble(args[from + i]);
        if (out[i] == -1.0 && PyErr_Occurred())
            return -1;
    }
    return 0;
}

/* The arrays among ``args`` by ``spec``, one letter each: 'w' a writable array of the
 * grid's length, 'r' a read-only one, 'o' the same or None (out NULL), 's' the writable
 * 4-row state (bx, ax, by, ay). The grid's length into ``n``; 0, or -1 with the error set
 * (the views taken so far are in ``vs`` for release()). */
static int grid_arrays(Views *vs, PyObject *const *args, const char *spec,
                       const char *const *names, double **out, Py_ssize_t *n)
{
    Py_ssize_t n_st = -1;
    *n = -1;
    for (int i = 0; spec[i]; i++) {
        char c = spec[i];
        out[i] = NULL;
        if (c == 'o' && args[i] == Py_None)
            continue;
        out[i] = array(vs, args[i], c == 's' ? &n_st : n, c == 'w' || c == 's', names[i]);
        if (!out[i])
            return -1;
    }
    if (n_st >= 0 && n_st != 4 * *n) {
        PyErr_SetString(PyExc_ValueError, "st: 4 rows of the grid's length expected");
        return -1;
    }
    return 0;
}

static int check_nargs(Py_ssize_t nargs, Py_ssize_t want, const char *name)
{
    if (nargs == want)
        return 0;
    PyErr_Format(PyExc_TypeError, "%s() takes %zd arguments (%zd given)", name, want, nargs);
    return -1;
}

/* grid_predict(st, pbb, pba, paa, qb, phi, var, qa): the hypotheses carried over dt
 * (phi = exp(−dt/τ) per hypothesis; qa the offset's added variance); phi None: the
 * first fix after a restart, the wander starts at its stationary variance. */
static PyObject *grid_predict(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    static const char *const names[] = {"st", "pbb", "pba", "paa", "qb", "phi"};
    double sc[2], *a[6];
    Py_ssize_t n;
    Views vs = {.n = 0};
    if (check_nargs(nargs, 8, "grid_predict") < 0 || doubles(args, 6, 2, sc) < 0 ||
        grid_arrays(&vs, args, "swwwro", names, a, &n) < 0) {
        release(&vs);
        return NULL;
    }
    const double var = sc[0], qa = sc[1];
    double *st = a[0], *pbb = a[1], *pba = a[2], *paa = a[3];
    const double *qb = a[4], *phi = a[5];
    if (phi == NULL) {
        for (Py_ssize_t i = 0; i < n; i++)
            pbb[i] = qb[i] * var;
    } else {
        double *bx = st, *by = st + 2 * n;
        for (Py_ssize_t i = 0; i < n; i++) {
            double f = phi[i];
            double f2 = f * f;
            bx[i] *= f;
            by[i] *= f;
            pbb[i] = pbb[i] * f2 + qb[i] * var * (1.0 - f2);
            pba[i] *= f;
            paa[i] += qa;
        }
    }
    release(&vs);
    Py_RETURN_NONE;
}

/* grid_innovation(s, pbb, pba, paa, qw, var): each hypothesis's innovation variance
 * into ``s``; its log is the caller's (numpy's), for grid_update. */
static PyObject *grid_innovation(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    static const char *const names[] = {"s", "pbb", "pba", "paa", "qw"};
    double var, *a[5];
    Py_ssize_t n;
    Views vs = {.n = 0};
    if (check_nargs(nargs, 6, "grid_innovation") < 0 || doubles(args, 5, 1, &var) < 0 ||
        grid_arrays(&vs, args, "wrrrr", names, a, &n) < 0) {
        release(&vs);
        return NULL;
    }
    double *s = a[0];
    const double *pbb = a[1], *pba = a[2], *paa = a[3], *qw = a[4];
    for (Py_ssize_t i = 0; i < n; i++)
        s[i] = pbb[i] + 2.0 * pba[i] + paa[i] + qw[i] * var;
    release(&vs);
    Py_RETURN_NONE;
}

/* grid_update(st, pbb, pba, paa, s, log_s, loglik, rx, ry, score, cap): the residual
 * (rx, ry) scored into ``loglik`` (unless ``score`` is false: the first residual after a
 * restart only places the offset; log_s may then be None), each NIS capped at ``cap``,
 * then fused. */
static PyObject *grid_update(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    static const char *const names[] = {"st", "pbb", "pba", "paa", "s", "log_s", "loglik"};
    double sc[2], cap, *a[7];
    Py_ssize_t n;
    int score = -1;
    Views vs = {.n = 0};
    if (check_nargs(nargs, 11, "grid_update") < 0 || doubles(args, 7, 2, sc) < 0 ||
        doubles(args, 10, 1, &cap) < 0 || (score = PyObject_IsTrue(args[9])) < 0 ||
        grid_arrays(&vs, args, "swwwrow", names, a, &n) < 0) {
        release(&vs);
        return NULL;
    }
    if (score && a[5] == NULL) {
        release(&vs);
        PyErr_SetString(PyExc_TypeError, "log_s: an array expected when scoring");
        return NULL;
    }
    const double rx = sc[0], ry = sc[1];
    double *st = a[0], *pbb = a[1], *pba = a[2], *paa = a[3], *loglik = a[6];
    const double *s = a[4], *log_s = a[5];
    double *bx = st, *ax = st + n, *by = st + 2 * n, *ay = st + 3 * n;
    for (Py_ssize_t i = 0; i < n; i++) {
        double si = s[i];
        double ex = rx - bx[i] - ax[i];
        double ey = ry - by[i] - ay[i];
        if (score) {
            /* np.minimum: a NaN stays NaN */
            double nx = ex * ex / si, ny = ey * ey / si;
            if (!isnan(nx) && !(nx < cap))
                nx = cap;
            if (!isnan(ny) && !(ny < cap))
                ny = cap;
            loglik[i] -= log_s[i] + 0.5 * (nx + ny);
        }
        double b_sum = pbb[i] + pba[i];
        double a_sum = pba[i] + paa[i];
        double kb = b_sum / si;
        double ka = a_sum / si;
        bx[i] += kb * ex;
        ax[i] += ka * ex;
        by[i] += kb * ey;
        ay[i] += ka * ey;
        pbb[i] = pbb[i] - kb * b_sum;
        pba[i] = pba[i] - kb * a_sum;
        paa[i] = paa[i] - ka * a_sum;
    }
    release(&vs);
    Py_RETURN_NONE;
}

/* dr_check_step(st, predict, phi, dx, dy, grow, qa, d_scale, d_heading, w, rx, ry): one
 * step of the dead-reckoning check (receiver_model._DeadReckoningCheck) on its state
 * ``st`` (x: 6, then P: 6x6 row-major), in place. The same operations in the same order
 * as receiver_model.dr_check_step_py, so the same doubles. */
static PyObject *dr_check_step(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    double sc[10];
    int predict = -1;
    Py_ssize_t n = 42;
    Views vs = {.n = 0};
    if (check_nargs(nargs, 12, "dr_check_step") < 0 ||
        (predict = PyObject_IsTrue(args[1])) < 0 || doubles(args, 2, 10, sc) < 0) {
        return NULL;
    }
    double *st = array(&vs, args[0], &n, 1, "st");
    if (!st) {
        release(&vs);
        return NULL;
    }
    const double phi = sc[0], dx = sc[1], dy = sc[2], grow = sc[3], qa = sc[4];
    const double d_scale = sc[5], d_heading = sc[6], w = sc[7], rx = sc[8], ry = sc[9];
    double *x = st, *p = st + 6;
    double x0 = x[0], x1 = x[1], x2 = x[2], x3 = x[3], x4 = x[4], x5 = x[5];
    if (predict) {
        x0 = x0 * phi;
        x1 = x1 * phi;
        double n2 = x2 + dx * x4 - dy * x5;
        double n3 = x3 + dy * x4 + dx * x5;
        x2 = n2;
        x3 = n3;
        for (int j = 0; j < 6; j++) {
            double p4 = p[24 + j], p5 = p[30 + j];
            p[j] = phi * p[j];
            p[6 + j] = phi * p[6 + j];
            p[12 + j] = p[12 + j] + dx * p4 - dy * p5;
            p[18 + j] = p[18 + j] + dy * p4 + dx * p5;
        }
        for (int i = 0; i < 36; i += 6) {
            double a4 = p[i + 4], a5 = p[i + 5];
            p[i] = phi * p[i];
            p[i + 1] = phi * p[i + 1];
            p[i + 2] = p[i + 2] + dx * a4 - dy * a5;
            p[i + 3] = p[i + 3] + dy * a4 + dx * a5;
        }
        p[0] += grow;
        p[7] += grow;
        p[14] += qa;
        p[21] += qa;
        p[28] += d_scale;
        p[35] += d_heading;
    }
    double g[6], h[6], k0[6], k1[6], q[36];
    for (int i = 0; i < 6; i++) {
        g[i] = p[6 * i] + p[6 * i + 2];
        h[i] = p[6 * i + 1] + p[6 * i + 3];
    }
    double s00 = g[0] + g[2] + w;
    double s01 = h[0] + h[2];
    double s10 = g[1] + g[3];
    double s11 = h[1] + h[3] + w;
    double det = s00 * s11 - s01 * s10;
    const double xs[6] = {x0, x1, x2, x3, x4, x5};
    if (det == 0.0) { /* singular: no update (the Python twin's rule, not inf and NaN) */
        memcpy(x, xs, sizeof xs);
        release(&vs);
        Py_RETURN_NONE;
    }
    double i00 = s11 / det, i01 = -s01 / det, i10 = -s10 / det, i11 = s00 / det;
    for (int i = 0; i < 6; i++) {
        k0[i] = g[i] * i00 + h[i] * i10;
        k1[i] = g[i] * i01 + h[i] * i11;
    }
    double y0 = rx - (x0 + x2);
    double y1 = ry - (x1 + x3);
    for (int i = 0; i < 6; i++)
        x[i] = xs[i] + k0[i] * y0 + k1[i] * y1;
    for (int i = 0; i < 6; i++)
        for (int j = 0; j < 6; j++)
            q[6 * i + j] = p[6 * i + j] - (k0[i] * g[j] + k1[i] * h[j]);
    for (int i = 0; i < 6; i++)
        for (int j = 0; j < 6; j++)
            p[6 * i + j] = 0.5 * (q[6 * i + j] + q[6 * j + i]);
    release(&vs);
    Py_RETURN_NONE;
}

static PyMethodDef methods[] = {
    {"grid_predict", (PyCFunction)(void (*)(void))grid_predict, METH_FASTCALL,
     "grid_predict(st, pbb, pba, paa, qb, phi, var, qa): carry the hypotheses over dt."},
    {"grid_innovation", (PyCFunction)(void (*)(void))grid_innovation, METH_FASTCALL,
     "grid_innovation(s, pbb, pba, paa, qw, var): the innovation variances into s."},
    {"grid_update", (PyCFunction)(void (*)(void))grid_update, METH_FASTCALL,
     "grid_update(st, pbb, pba, paa, s, log_s, loglik, rx, ry, score, cap): score, fuse."},
    {"dr_check_step", (PyCFunction)(void (*)(void))dr_check_step, METH_FASTCALL,
     "dr_check_step(st, predict, phi, dx, dy, grow, qa, d_scale, d_heading, w, rx, ry)."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "_receiver_grid",
    "The receiver model's per-fix grid arithmetic, compiled.", -1, methods,
    NULL, NULL, NULL, NULL,
};

PyMODINIT_FUNC PyInit__receiver_grid(void)
{
    return PyModule_Create(&module);
}
