/* The estimator's EKF core in C: the same algebra as augmented.PyCore, so a predict is
 * ~0.3 µs and an update ~0.5 µs instead of ~20 / ~55 µs in Python.
 *
 * The model (prediction, covariance prediction, measurement functions and Jacobians) is
 * generated from its symbolic derivation (tools/derive_ekf.py) into _ekf_generated.h, the
 * same expressions the Python core runs from _generated.py; this file holds what is not
 * the model: the guards, the angle wrap, the scale bounds, the Joseph update and the
 * Python interface. The tests hold it to FilterPy and to the Python core. Pure like the
 * rest of fusion/: no I/O, no clock, no allocation in the hot path (only the Python
 * objects a caller asks for). Built as an optional extension: without a compiler the
 * pure-Python core is used.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <structmember.h>
#include <math.h>
#include <string.h>

#include "_ekf_generated.h"

#define N EKF_N
/* π as Python's math.pi (M_PI is not standard C). */
#define PI 3.141592653589793

typedef struct {
    PyObject_HEAD
    double s[N];
    double p[N * N];
    double l2, l1, tau_b, k_density, c_density, bias_var, asym_density;
    double wheel_sigma_mps, wheel_sigma_frac, yaw_rate_density, yaw_rate_frac, document_sigma;
    double k_lo, k_hi, c_lo, c_hi, asym_lo, asym_hi;
    double nis;
    double innov[2];
    int n_innov;
    char document_noise;
} Core;

/* Python's math.remainder(a, 2π) with π kept for −π: (−π, π]. */
static double wrap_angle(double a)
{
    double r = remainder(a, 2.0 * PI);
    return r == -PI ? PI : r;
}

static int get_doubles(PyObject *const *args, Py_ssize_t nargs, Py_ssize_t want,
                       double *out, const char *name)
{
    if (nargs != want) {
        PyErr_Format(PyExc_TypeError, "%s() takes %zd arguments (%zd given)", name, want, nargs);
        return -1;
    }
    for (Py_ssize_t i = 0; i < want; i++) {
        PyObject *o = args[i];
        if (PyFloat_CheckExact(o)) {
            out[i] = PyFloat_AS_DOUBLE(o);
        } else {
            out[i] = PyFloat_AsDouble(o);
            if (out[i] == -1.0 && PyErr_Occurred())
                return -1;
        }
    }
    return 0;
}

static void reset_defaults(Core *self)
{
    memset(self->s, 0, sizeof self->s);
    memset(self->p, 0, sizeof self->p);
    self->s[IK] = self->s[IC] = 1.0;
    for (int i = 0; i < N; i++)
        self->p[i * N + i] = 1.0;
    self->tau_b = 30.0;
    self->l2 = 0.325;
    self->k_lo = self->c_lo = self->asym_lo = -INFINITY;
    self->k_hi = self->c_hi = self->asym_hi = INFINITY;
}

static PyObject *Core_new(PyTypeObject *type, PyObject *args, PyObject *kw)
{
    (void)args;
    (void)kw;
    Core *self = (Core *)type->tp_alloc(type, 0);
    if (self)
        reset_defaults(self);
    return (PyObject *)self;
}

static PyObject *list_of(const double *v, int n);

/* -- predict ------------------------------------------------------------------------ */

static void predict(Core *self, double v_odo, double w_odo, double dt, double v_left,
                    double v_right, double w_reg)
{
    /* No time, or a number that is not one: no motion, and nothing may poison P. */
    if (!(dt > 0.0) || !isfinite(dt) || !isfinite(v_odo) || !isfinite(w_odo) ||
        !isfinite(v_left) || !isfinite(v_right) || !isfinite(w_reg))
        return;
    double in[3] = {0.0, 0.0, 0.0}, q[3] = {0.0, 0.0, 0.0};
    if (self->document_noise)
        ekf_document_noise(self->document_sigma, self->l2, dt, q);
    else
        ekf_wheel_input_covariance(v_left, v_right, dt, self->l2, self->wheel_sigma_mps,
                                   self->wheel_sigma_frac, self->yaw_rate_density,
                                   self->yaw_rate_frac, in);
    ekf_predict(self->s, self->p, v_odo, w_odo, w_reg, dt, self->tau_b, self->l2, in[0], in[1], in[2],
                q[0], q[1], q[2], self->k_density, self->c_density, self->bias_var,
                self->asym_density, self->s, self->p);
    double yaw = self->s[IYAW];
    if (yaw > PI || yaw <= -PI)
        self->s[IYAW] = wrap_angle(yaw);
}

static PyObject *Core_predict(Core *self, PyObject *const *args, Py_ssize_t nargs)
{
    /* The sixth argument, the turn k's Jacobian is taken at, defaults to the exact one. */
    double a[6];
    if (get_doubles(args, nargs, nargs == 6 ? 6 : 5, a, "predict") < 0)
        return NULL;
    predict(self, a[0], a[1], a[2], a[3], a[4],
            nargs == 6 ? a[5] : a[1] - self->s[IASYM] * a[0] / self->l2);
    Py_RETURN_NONE;
}

/* predict_averaged(v, w, dt, v_left, v_right, w_avg, w_var): predict with k's Jacobian at
 * the averaged turn (fusion.scale_regressor.regressor_turn, the asymmetry the state's
 * now), so a step and its re-application after a late fix cost one call each. Returns
 * the step's odometry turn by the state before it, k·(ω − asym·v/L2)·dt (body_rates). */
static double predict_averaged(Core *self, const double *a)
{
    double step_turn = self->s[IK] * (a[1] - self->s[IASYM] * a[0] / self->l2) * a[2];
    /* Shrunk by the wheels' own turn standing out of its noise, not the turn less the
     * asymmetry's share: on a straight an unlearnt asymmetry is no turn k scales. */
    double turn = a[5] - self->s[IASYM] * a[0] / self->l2;
    double oo = a[5] * a[5];
    double d = oo + a[6];
    predict(self, a[0], a[1], a[2], a[3], a[4], d > 0.0 ? turn * oo / d : 0.0);
    return step_turn;
}

static PyObject *Core_predict_averaged(Core *self, PyObject *const *args, Py_ssize_t nargs)
{
    double a[7];
    if (get_doubles(args, nargs, 7, a, "predict_averaged") < 0)
        return NULL;
    return PyFloat_FromDouble(predict_averaged(self, a));
}

static PyObject *Core_copy_state(Core *self, PyObject *unused);

/* The attribute names reapply reads and writes, interned once. */
static PyObject *str_kind, *str_data, *str_snapshot, *str_turn, *str_odo;

/* reapply(events, apply): the history's events (fusion.history.Event, oldest first)
 * applied again on top of the state, each with a fresh snapshot first, as
 * History.insert does after a late measurement. An odometry step (kind "odo", data
 * predict_averaged's seven arguments) is predicted here and its turn kept; any other
 * event goes through apply(event, False). One call for the tens of steps a late fix
 * re-applies, instead of three Python calls each. */
static PyObject *Core_reapply(Core *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs != 2 || !PyList_Check(args[0])) {
        PyErr_SetString(PyExc_TypeError, "reapply(events: list, apply) expected");
        return NULL;
    }
    PyObject *events = args[0], *apply = args[1];
    for (Py_ssize_t i = 0; i < PyList_GET_SIZE(events); i++) {
        PyObject *e = PyList_GET_ITEM(events, i);
        Py_INCREF(e); /* apply may run anything */
        PyObject *snap = Core_copy_state(self, NULL);
        int bad = !snap || PyObject_SetAttr(e, str_snapshot, snap) < 0;
        Py_XDECREF(snap);
        PyObject *kind = bad ? NULL : PyObject_GetAttr(e, str_kind);
        bad = bad || !kind;
        int odo = !bad && PyUnicode_Check(kind) && PyUnicode_Compare(kind, str_odo) == 0;
        Py_XDECREF(kind);
        if (!bad && odo) {
            PyObject *data = PyObject_GetAttr(e, str_data);
            double a[7];
            bad = !data || !PyTuple_Check(data) ||
                  get_doubles(&PyTuple_GET_ITEM(data, 0), PyTuple_GET_SIZE(data), 7, a,
                              "an odometry event's data") < 0;
            if (data && !PyTuple_Check(data))
                PyErr_SetString(PyExc_TypeError, "an odometry event's data is a tuple");
            Py_XDECREF(data);
            PyObject *turn = bad ? NULL : PyFloat_FromDouble(predict_averaged(self, a));
            bad = bad || !turn || PyObject_SetAttr(e, str_turn, turn) < 0;
            Py_XDECREF(turn);
        } else if (!bad) {
            PyObject *r = PyObject_CallFunctionObjArgs(apply, e, Py_False, NULL);
            bad = !r;
            Py_XDECREF(r);
        }
        Py_DECREF(e);
        if (bad)
            return NULL;
    }
    Py_RETURN_NONE;
}

/* yaw_rate_var(v_left, v_right, dt): the odometry's yaw-rate variance over the step by the
 * noise set in use (the scale regressor's, before the predict). */
static PyObject *Core_yaw_rate_var(Core *self, PyObject *const *args, Py_ssize_t nargs)
{
    double a[3], out[1];
    if (get_doubles(args, nargs, 3, a, "yaw_rate_var") < 0)
        return NULL;
    ekf_wheel_yaw_rate_var(a[0], a[1], a[2], self->l2, self->wheel_sigma_mps,
                           self->wheel_sigma_frac, self->yaw_rate_density, self->yaw_rate_frac,
                           out);
    return PyFloat_FromDouble(out[0]);
}

/* -- updates ------------------------------------------------------------------------ */

/* The EKF update for m (1 or 2) measurements: innovation y, Jacobian H (m×N), noise R
 * (m×m), Joseph form. The innovation and its NIS are kept; a NIS above gate (or NaN)
 * leaves the state untouched. Rows of K flagged in frozen stay zero (a Schmidt update).
 * Returns whether the measurement was fused. */
static int update(Core *self, int m, const double *y, const double *H, const double *R,
                  double gate, const char *frozen)
{
    double *p = self->p;
    double pht[N * 2], S[4], Si[4], K[N * 2];
    for (int i = 0; i < N; i++)
        for (int r = 0; r < m; r++) {
            double acc = 0.0;
            for (int j = 0; j < N; j++)
                acc += p[i * N + j] * H[r * N + j];
            pht[i * m + r] = acc;
        }
    for (int r = 0; r < m; r++)
        for (int q = 0; q < m; q++) {
            double acc = R[r * m + q];
            for (int j = 0; j < N; j++)
                acc += H[r * N + j] * pht[j * m + q];
            S[r * m + q] = acc;
        }
    double nis;
    double det = m == 1 ? S[0] : S[0] * S[3] - S[1] * S[2];
    if (det == 0.0) {
        nis = INFINITY; /* no uncertainty at all: nothing can be fused */
    } else if (m == 1) {
        Si[0] = 1.0 / S[0];
        nis = y[0] * Si[0] * y[0];
    } else {
        Si[0] = S[3] / det;
        Si[1] = -S[1] / det;
        Si[2] = -S[2] / det;
        Si[3] = S[0] / det;
        nis = y[0] * (Si[0] * y[0] + Si[1] * y[1]) + y[1] * (Si[2] * y[0] + Si[3] * y[1]);
    }
    self->nis = nis;
    self->n_innov = m;
    for (int r = 0; r < m; r++)
        self->innov[r] = y[r];
    if (!(nis <= gate) || !isfinite(nis)) /* NaN or infinite: never fused */
        return 0;

    for (int i = 0; i < N; i++)
        for (int q = 0; q < m; q++) {
            double acc = 0.0;
            if (!(frozen && frozen[i]))
                for (int r = 0; r < m; r++)
                    acc += pht[i * m + r] * Si[r * m + q];
            K[i * m + q] = acc;
        }
    double *s = self->s;
    for (int i = 0; i < N; i++) {
        double acc = 0.0;
        for (int r = 0; r < m; r++)
            acc += K[i * m + r] * y[r];
        s[i] += acc;
    }
    s[IYAW] = wrap_angle(s[IYAW]);
    /* The bounds are physical; the estimator reports a value that sits on one. */
    s[IK] = fmin(fmax(s[IK], self->k_lo), self->k_hi);
    s[IC] = fmin(fmax(s[IC], self->c_lo), self->c_hi);
    s[IASYM] = fmin(fmax(s[IASYM], self->asym_lo), self->asym_hi);

    /* The Joseph form P ← (I − KH) P (I − KH)ᵀ + K R Kᵀ, grouped so that no N×N×N
     * product is formed (K and H have m ≤ 2 columns / rows): T = P − K (H P),
     * U = T Hᵀ, P = T + (K R − U) Kᵀ; then symmetrised. */
    double hp[2 * N], t[N * N], u[N * 2], kru[N * 2], np_[N * N];
    for (int r = 0; r < m; r++)
        for (int j = 0; j < N; j++) {
            double acc = 0.0;
            for (int l = 0; l < N; l++)
                acc += H[r * N + l] * p[l * N + j];
            hp[r * N + j] = acc;
        }
    for (int i = 0; i < N; i++)
        for (int j = 0; j < N; j++) {
            double acc = p[i * N + j];
            for (int r = 0; r < m; r++)
                acc -= K[i * m + r] * hp[r * N + j];
            t[i * N + j] = acc;
        }
    for (int i = 0; i < N; i++)
        for (int r = 0; r < m; r++) {
            double acc = 0.0;
            for (int j = 0; j < N; j++)
                acc += t[i * N + j] * H[r * N + j];
            u[i * m + r] = acc;
        }
    for (int i = 0; i < N; i++)
        for (int q = 0; q < m; q++) {
            double acc = -u[i * m + q];
            for (int r = 0; r < m; r++)
                acc += K[i * m + r] * R[r * m + q];
            kru[i * m + q] = acc;
        }
    for (int i = 0; i < N; i++)
        for (int j = 0; j < N; j++) {
            double acc = t[i * N + j];
            for (int q = 0; q < m; q++)
                acc += kru[i * m + q] * K[j * m + q];
            np_[i * N + j] = acc;
        }
    for (int i = 0; i < N; i++)
        for (int j = 0; j < N; j++)
            p[i * N + j] = 0.5 * (np_[i * N + j] + np_[j * N + i]);
    return 1;
}

/* The update methods' arguments: `fixed` numbers, then gate (default inf) and, for
 * update_position, heading_from_position (default True), positionally or by keyword. */
static int update_args(PyObject *const *args, Py_ssize_t nargs, PyObject *kwnames,
                       Py_ssize_t fixed, double *a, double *gate, int *flag, const char *name)
{
    Py_ssize_t max = fixed + (flag ? 2 : 1);
    if (nargs < fixed || nargs > max) {
        PyErr_Format(PyExc_TypeError, "%s() takes %zd to %zd arguments (%zd given)", name,
                     fixed, max, nargs);
        return -1;
    }
    if (get_doubles(args, fixed, fixed, a, name) < 0)
        return -1;
    PyObject *gate_obj = nargs > fixed ? args[fixed] : NULL;
    PyObject *flag_obj = flag && nargs > fixed + 1 ? args[fixed + 1] : NULL;
    Py_ssize_t nk = kwnames ? PyTuple_GET_SIZE(kwnames) : 0;
    for (Py_ssize_t i = 0; i < nk; i++) {
        PyObject *key = PyTuple_GET_ITEM(kwnames, i);
        PyObject **slot;
        if (PyUnicode_CompareWithASCIIString(key, "gate") == 0)
            slot = &gate_obj;
        else if (flag && PyUnicode_CompareWithASCIIString(key, "heading_from_position") == 0)
            slot = &flag_obj;
        else {
            PyErr_Format(PyExc_TypeError, "%s() got an unexpected keyword argument %R", name,
                         key);
            return -1;
        }
        if (*slot) {
            PyErr_Format(PyExc_TypeError, "%s() got multiple values for %R", name, key);
            return -1;
        }
        *slot = args[nargs + i];
    }
    *gate = INFINITY;
    if (gate_obj) {
        *gate = PyFloat_AsDouble(gate_obj);
        if (*gate == -1.0 && PyErr_Occurred())
            return -1;
    }
    if (flag) {
        *flag = flag_obj ? PyObject_IsTrue(flag_obj) : 1;
        if (*flag < 0)
            return -1;
    }
    return 0;
}

static PyObject *Core_update_position(Core *self, PyObject *const *args, Py_ssize_t nargs,
                                      PyObject *kwnames)
{
    double a[3], gate;
    int hfp;
    if (update_args(args, nargs, kwnames, 3, a, &gate, &hfp, "update_position") < 0)
        return NULL;
    double h[2], H[2 * N];
    ekf_gps_position(self->s, self->l1, h, H);
    double y[2] = {a[0] - h[0], a[1] - h[1]};
    double R[4] = {a[2], 0.0, 0.0, a[2]};
    /* A Schmidt update leaves what turns the heading alone: yaw, k and the asymmetry. */
    static const char freeze_heading[N] = {[IYAW] = 1, [IK] = 1, [IASYM] = 1};
    return PyBool_FromLong(update(self, 2, y, H, R, gate, hfp ? NULL : freeze_heading));
}

static void course_prediction(const Core *self, double v_odo, double w_odo, double *h,
                              double *row)
{
    ekf_course(self->s, self->l1, self->l2, v_odo, w_odo, h, row);
    *h = wrap_angle(*h);
}

/* The antenna's speed over ground |(c·v, k·ω·L1)| and its H row: GPS measures it from
 * the Doppler shift, free of the position's wander, so it observes the speed scale c. */
static void speed_prediction(const Core *self, double v_odo, double w_odo, double *h,
                             double *row)
{
    ekf_speed(self->s, self->l1, self->l2, v_odo, w_odo, h, row);
}

/* The Python side of a 1-D measurement of the motion (course or speed over ground):
 * its prediction (h, H row) for (v_odo, w_odo), and its update, the innovation wrapped
 * to (−π, π] for an angle. */
typedef void (*motion_prediction)(const Core *, double, double, double *, double *);

static PyObject *prediction_of(Core *self, PyObject *const *args, Py_ssize_t nargs,
                               motion_prediction predict_h, const char *name)
{
    double a[2], h, row[N];
    if (get_doubles(args, nargs, 2, a, name) < 0)
        return NULL;
    predict_h(self, a[0], a[1], &h, row);
    PyObject *lst = list_of(row, N);
    if (!lst)
        return NULL;
    return Py_BuildValue("(dN)", h, lst);
}

static PyObject *update_of(Core *self, PyObject *const *args, Py_ssize_t nargs,
                           PyObject *kwnames, motion_prediction predict_h, int angle,
                           const char *name)
{
    /* (z, r_var, v_odo, w_odo, gate=inf) */
    double a[4], gate, h, row[N];
    if (update_args(args, nargs, kwnames, 4, a, &gate, NULL, name) < 0)
        return NULL;
    predict_h(self, a[2], a[3], &h, row);
    double y = angle ? wrap_angle(a[0] - h) : a[0] - h;
    return PyBool_FromLong(update(self, 1, &y, row, &a[1], gate, NULL));
}

static PyObject *Core_course_prediction(Core *self, PyObject *const *args, Py_ssize_t nargs)
{
    return prediction_of(self, args, nargs, course_prediction, "course_prediction");
}

static PyObject *Core_update_course(Core *self, PyObject *const *args, Py_ssize_t nargs,
                                    PyObject *kwnames)
{
    return update_of(self, args, nargs, kwnames, course_prediction, 1, "update_course");
}

static PyObject *Core_speed_prediction(Core *self, PyObject *const *args, Py_ssize_t nargs)
{
    return prediction_of(self, args, nargs, speed_prediction, "speed_prediction");
}

static PyObject *Core_update_speed(Core *self, PyObject *const *args, Py_ssize_t nargs,
                                   PyObject *kwnames)
{
    return update_of(self, args, nargs, kwnames, speed_prediction, 0, "update_speed");
}

static PyObject *Core_update_yaw(Core *self, PyObject *const *args, Py_ssize_t nargs,
                                 PyObject *kwnames)
{
    /* (yaw, r_var, gate=inf) */
    double a[2], gate;
    if (update_args(args, nargs, kwnames, 2, a, &gate, NULL, "update_yaw") < 0)
        return NULL;
    double h, row[N];
    ekf_heading(self->s, &h, row);
    double y = wrap_angle(a[0] - h);
    return PyBool_FromLong(update(self, 1, &y, row, &a[1], gate, NULL));
}

/* -- state access ------------------------------------------------------------------- */

static PyObject *list_of(const double *v, int n)
{
    PyObject *lst = PyList_New(n);
    if (!lst)
        return NULL;
    for (int i = 0; i < n; i++) {
        PyObject *f = PyFloat_FromDouble(v[i]);
        if (!f) {
            Py_DECREF(lst);
            return NULL;
        }
        PyList_SET_ITEM(lst, i, f);
    }
    return lst;
}

static int fill_from(PyObject *seq, double *out, Py_ssize_t n, const char *what)
{
    PyObject *fast = PySequence_Fast(seq, what);
    if (!fast)
        return -1;
    if (PySequence_Fast_GET_SIZE(fast) != n) {
        PyErr_Format(PyExc_ValueError, "%s: expected %zd numbers, got %zd", what, n,
                     PySequence_Fast_GET_SIZE(fast));
        Py_DECREF(fast);
        return -1;
    }
    PyObject **items = PySequence_Fast_ITEMS(fast);
    for (Py_ssize_t i = 0; i < n; i++) {
        double v = PyFloat_AsDouble(items[i]);
        if (v == -1.0 && PyErr_Occurred()) {
            Py_DECREF(fast);
            return -1;
        }
        out[i] = v;
    }
    Py_DECREF(fast);
    return 0;
}

static PyObject *Core_get_s(Core *self, void *closure)
{
    (void)closure;
    return list_of(self->s, N);
}

static int Core_set_s(Core *self, PyObject *value, void *closure)
{
    (void)closure;
    if (!value) {
        PyErr_SetString(PyExc_AttributeError, "cannot delete s");
        return -1;
    }
    return fill_from(value, self->s, N, "s");
}

static PyObject *Core_get_p(Core *self, void *closure)
{
    (void)closure;
    return list_of(self->p, N * N);
}

static int Core_set_p(Core *self, PyObject *value, void *closure)
{
    (void)closure;
    if (!value) {
        PyErr_SetString(PyExc_AttributeError, "cannot delete p_flat");
        return -1;
    }
    return fill_from(value, self->p, N * N, "p_flat");
}

static PyObject *Core_get_x(Core *self, void *c) { (void)c; return PyFloat_FromDouble(self->s[IX]); }
static PyObject *Core_get_y(Core *self, void *c) { (void)c; return PyFloat_FromDouble(self->s[IY]); }
static PyObject *Core_get_yaw(Core *self, void *c) { (void)c; return PyFloat_FromDouble(self->s[IYAW]); }

static PyObject *Core_get_innovation(Core *self, void *closure)
{
    (void)closure;
    if (self->n_innov == 1)
        return Py_BuildValue("(d)", self->innov[0]);
    if (self->n_innov == 2)
        return Py_BuildValue("(dd)", self->innov[0], self->innov[1]);
    return PyTuple_New(0);
}

static PyObject *get_range(double lo, double hi) { return Py_BuildValue("(dd)", lo, hi); }

static int set_range(PyObject *value, double *lo, double *hi, const char *what)
{
    double v[2];
    if (!value) {
        PyErr_Format(PyExc_AttributeError, "cannot delete %s", what);
        return -1;
    }
    if (fill_from(value, v, 2, what) < 0)
        return -1;
    *lo = v[0];
    *hi = v[1];
    return 0;
}

static PyObject *Core_get_k_range(Core *self, void *c) { (void)c; return get_range(self->k_lo, self->k_hi); }
static int Core_set_k_range(Core *self, PyObject *v, void *c) { (void)c; return set_range(v, &self->k_lo, &self->k_hi, "k_range"); }
static PyObject *Core_get_asym_range(Core *self, void *c) { (void)c; return get_range(self->asym_lo, self->asym_hi); }
static int Core_set_asym_range(Core *self, PyObject *v, void *c) { (void)c; return set_range(v, &self->asym_lo, &self->asym_hi, "asym_range"); }
static PyObject *Core_get_c_range(Core *self, void *c) { (void)c; return get_range(self->c_lo, self->c_hi); }
static int Core_set_c_range(Core *self, PyObject *v, void *c) { (void)c; return set_range(v, &self->c_lo, &self->c_hi, "c_range"); }

static PyObject *Core_cov3(Core *self, PyObject *unused)
{
    (void)unused;
    /* Once per pose: the tuple filled directly, not through Py_BuildValue's format. */
    const double *p = self->p;
    PyObject *t = PyTuple_New(9);
    if (!t)
        return NULL;
    for (int i = 0; i < 9; i++) {
        PyObject *f = PyFloat_FromDouble(p[(i / 3) * N + i % 3]);
        if (!f) {
            Py_DECREF(t);
            return NULL;
        }
        PyTuple_SET_ITEM(t, i, f);
    }
    return t;
}

/* A snapshot is the raw state and covariance as bytes: cheap to take per odometry
 * sample for the latency history, and equal exactly when the filter is. */
static PyObject *Core_copy_state(Core *self, PyObject *unused)
{
    (void)unused;
    PyObject *b = PyBytes_FromStringAndSize(NULL, sizeof self->s + sizeof self->p);
    if (!b)
        return NULL;
    char *dst = PyBytes_AS_STRING(b);
    memcpy(dst, self->s, sizeof self->s);
    memcpy(dst + sizeof self->s, self->p, sizeof self->p);
    return b;
}

static PyObject *Core_restore(Core *self, PyObject *snap)
{
    if (!PyBytes_Check(snap) ||
        PyBytes_GET_SIZE(snap) != (Py_ssize_t)(sizeof self->s + sizeof self->p)) {
        PyErr_SetString(PyExc_TypeError, "restore() takes a snapshot from copy_state()");
        return NULL;
    }
    const char *src = PyBytes_AS_STRING(snap);
    memcpy(self->s, src, sizeof self->s);
    memcpy(self->p, src + sizeof self->s, sizeof self->p);
    Py_RETURN_NONE;
}

static PyObject *Core_snapshot_value(Core *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    if (nargs != 2 || !PyBytes_Check(args[0]) ||
        PyBytes_GET_SIZE(args[0]) != (Py_ssize_t)(sizeof self->s + sizeof self->p)) {
        PyErr_SetString(PyExc_TypeError,
                        "snapshot_value() takes a snapshot from copy_state() and an index");
        return NULL;
    }
    Py_ssize_t i = PyLong_AsSsize_t(args[1]);
    if (i == -1 && PyErr_Occurred())
        return NULL;
    if (i < 0 || i >= N) {
        PyErr_Format(PyExc_IndexError, "state index %zd out of range", i);
        return NULL;
    }
    double v;
    memcpy(&v, PyBytes_AS_STRING(args[0]) + i * sizeof(double), sizeof v);
    return PyFloat_FromDouble(v);
}

static PyObject *Core_set_noise(Core *self, PyObject *const *args, Py_ssize_t nargs)
{
    double a[5];
    if (get_doubles(args, nargs, 5, a, "set_noise") < 0)
        return NULL;
    self->wheel_sigma_mps = a[0];
    self->wheel_sigma_frac = a[1];
    self->yaw_rate_density = a[2];
    self->yaw_rate_frac = a[3];
    self->document_sigma = a[4];
    Py_RETURN_NONE;
}

static PyMethodDef Core_methods[] = {
    {"predict", (PyCFunction)(void (*)(void))Core_predict, METH_FASTCALL,
     "predict(v_odo, w_odo, dt, v_left, v_right[, w_reg]): one odometry step; k's "
     "Jacobian at the turn w_reg (default w_odo - asym*v_odo/l2, the exact one)."},
    {"predict_averaged", (PyCFunction)(void (*)(void))Core_predict_averaged, METH_FASTCALL,
     "predict_averaged(v_odo, w_odo, dt, v_left, v_right, w_avg, w_var): predict with k's "
     "Jacobian at scale_regressor.regressor_turn of the averaged turn."},
    {"reapply", (PyCFunction)(void (*)(void))Core_reapply, METH_FASTCALL,
     "reapply(events, apply): history events applied again, each with a fresh snapshot."},
    {"yaw_rate_var", (PyCFunction)(void (*)(void))Core_yaw_rate_var, METH_FASTCALL,
     "yaw_rate_var(v_left, v_right, dt): var_w of the step by the noise set in use."},
    {"update_position", (PyCFunction)(void (*)(void))Core_update_position,
     METH_FASTCALL | METH_KEYWORDS,
     "update_position(zx, zy, r_var, gate=inf, heading_from_position=True) -> bool"},
    {"update_course", (PyCFunction)(void (*)(void))Core_update_course,
     METH_FASTCALL | METH_KEYWORDS,
     "update_course(course, r_var, v_odo, w_odo, gate=inf) -> bool"},
    {"update_speed", (PyCFunction)(void (*)(void))Core_update_speed,
     METH_FASTCALL | METH_KEYWORDS,
     "update_speed(speed, r_var, v_odo, w_odo, gate=inf) -> bool"},
    {"speed_prediction", (PyCFunction)(void (*)(void))Core_speed_prediction, METH_FASTCALL,
     "speed_prediction(v_odo, w_odo) -> (h, H row)"},
    {"update_yaw", (PyCFunction)(void (*)(void))Core_update_yaw,
     METH_FASTCALL | METH_KEYWORDS,
     "update_yaw(yaw, r_var, gate=inf) -> bool"},
    {"course_prediction", (PyCFunction)(void (*)(void))Core_course_prediction, METH_FASTCALL,
     "course_prediction(v_odo, w_odo) -> (h, H row)"},
    {"cov3", (PyCFunction)Core_cov3, METH_NOARGS, "The 3×3 covariance of (x, y, yaw)."},
    {"copy_state", (PyCFunction)Core_copy_state, METH_NOARGS, "An opaque snapshot."},
    {"restore", (PyCFunction)Core_restore, METH_O, "Go back to a snapshot."},
    {"snapshot_value", (PyCFunction)(void (*)(void))Core_snapshot_value, METH_FASTCALL,
     "snapshot_value(snapshot, i): state entry i as it was in the snapshot."},
    {"set_noise", (PyCFunction)(void (*)(void))Core_set_noise, METH_FASTCALL,
     "set_noise(wheel_sigma_mps, wheel_sigma_frac, yaw_rate_density, yaw_rate_frac, "
     "document_sigma)"},
    {NULL, NULL, 0, NULL},
};

static PyMemberDef Core_members[] = {
    {"l2", T_DOUBLE, offsetof(Core, l2), 0, "wheel spacing L2, m"},
    {"l1", T_DOUBLE, offsetof(Core, l1), 0, "antenna offset L1, m"},
    {"tau_b", T_DOUBLE, offsetof(Core, tau_b), 0, "wander time constant, s"},
    {"k_density", T_DOUBLE, offsetof(Core, k_density), 0, "yaw-rate scale random walk, 1/s"},
    {"c_density", T_DOUBLE, offsetof(Core, c_density), 0, "speed scale random walk, 1/s"},
    {"asym_density", T_DOUBLE, offsetof(Core, asym_density), 0, "asymmetry random walk, 1/s"},
    {"bias_var", T_DOUBLE, offsetof(Core, bias_var), 0, "wander stationary variance, m²"},
    {"document_noise", T_BOOL, offsetof(Core, document_noise), 0, "the document's Q"},
    {"nis", T_DOUBLE, offsetof(Core, nis), READONLY, "the last update's NIS"},
    {NULL, 0, 0, 0, NULL},
};

static PyGetSetDef Core_getset[] = {
    {"s", (getter)Core_get_s, (setter)Core_set_s, "the state (a copy)", NULL},
    {"p_flat", (getter)Core_get_p, (setter)Core_set_p, "P row-major (a copy)", NULL},
    {"x", (getter)Core_get_x, NULL, "east, m", NULL},
    {"y", (getter)Core_get_y, NULL, "north, m", NULL},
    {"yaw", (getter)Core_get_yaw, NULL, "yaw, rad CCW from east", NULL},
    {"innovation", (getter)Core_get_innovation, NULL, "the last update's innovation", NULL},
    {"k_range", (getter)Core_get_k_range, (setter)Core_set_k_range, "clamp of k", NULL},
    {"asym_range", (getter)Core_get_asym_range, (setter)Core_set_asym_range, "clamp of asym",
     NULL},
    {"c_range", (getter)Core_get_c_range, (setter)Core_set_c_range, "clamp of c", NULL},
    {NULL, NULL, NULL, NULL, NULL},
};

static PyTypeObject CoreType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "msd700d.fusion._ekf7.Core",
    .tp_basicsize = sizeof(Core),
    .tp_flags = Py_TPFLAGS_DEFAULT | Py_TPFLAGS_BASETYPE,
    .tp_doc = "The EKF core (see msd700d.fusion.augmented).",
    .tp_new = Core_new,
    .tp_methods = Core_methods,
    .tp_members = Core_members,
    .tp_getset = Core_getset,
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "_ekf7", "The estimator's EKF core, compiled.", -1,
    NULL, NULL, NULL, NULL, NULL,
};

PyMODINIT_FUNC PyInit__ekf7(void)
{
    if (!(str_kind = PyUnicode_InternFromString("kind")) ||
        !(str_data = PyUnicode_InternFromString("data")) ||
        !(str_snapshot = PyUnicode_InternFromString("snapshot")) ||
        !(str_turn = PyUnicode_InternFromString("turn")) ||
        !(str_odo = PyUnicode_InternFromString("odo")))
        return NULL;
    if (PyType_Ready(&CoreType) < 0)
        return NULL;
    PyObject *m = PyModule_Create(&module);
    if (!m)
        return NULL;
    Py_INCREF(&CoreType);
    if (PyModule_AddObject(m, "Core", (PyObject *)&CoreType) < 0) {
        Py_DECREF(&CoreType);
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
