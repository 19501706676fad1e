/* The odometry sample's common case, compiled: ``odo_sample(dec, est, t, t_ms, vl, vr)``
 * is ``OdomDecoder.canonical_dt`` followed by ``Estimator.on_wheel_speeds`` (and its
 * ``_pose``), the pair ``msd700d replay`` runs on each canonical $ODOM line.
 *
 * Why: per sample the Python path is ~60 attribute reads and a dozen Python calls (the
 * wheel health's test, the scale regressor, the history event, the standstill window,
 * the pose and its geodetic conversion), none above a microsecond but ~9 µs together,
 * most of a replay. Here the same steps are the same double operations in the same order
 * on the same objects: no state of its own, so the Python path can take any sample.
 *
 * The twin is ``fusion.odo_sample.odo_sample_py`` (the two Python methods); the tests
 * hold this to it byte for byte on the simulator's presets (tests/test_odo_fast.py).
 * Anything but the common case goes to the Python methods BEFORE anything is changed:
 *   - the decoder: a speed beyond the limit, a duplicate, an odd counter: False (the
 *     caller's general path decides and counts), or its own Python method;
 *   - the estimator: not initialised, a gap (dt None) or dt <= 0, a wheel side not
 *     changed within the hold time or found implausible, a held turn pending, the RTK
 *     noise set, the chord tracker switching on: est.on_wheel_speeds does the sample.
 * Rare steps in the middle of a sample (a chord step, a standstill window that turns, a
 * calibration's motion, the auto-calibration's sample, a pose far from the geodetic
 * reference) call the same Python methods the Python path calls, at the same point.
 *
 * Doubles only through + - * / and comparisons, no libm but fmod (exact), and built
 * with -ffp-contract=off: no fused multiply-add where Python rounds twice.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <structmember.h>

/* Names, interned once. */
static PyObject *s_initialised, *s_wheels, *s_bad, *s_last, *s_changed, *s_hold, *s_held, *s_stuck_s,
    *s_wheels_were_ok, *s_held_turn, *s_l2, *s_bp, *s_ekf, *s_noise_set, *s_noise_rtk,
    *s_yaw_rate_var, *s_scale_regressor, *s_mean, *s_history, *s_times, *s_events,
    *s_span_s, *s_copy_state, *s_odo, *s_chords_wanted, *s_last_course_t,
    *s_course_recent_s, *s_chords_were_live, *s_chords_live, *s_chords_odometry,
    *s_predict_averaged, *s_turn, *s_stats, *s_odometry_integrated, *s_spin_watched, *s_spin, *s_spin_step, *s_standstill, *s_st_t,
    *s_st_dl, *s_st_dr, *s_windows, *s_last_yaw_rate, *s_standstill_turn, *s_cal, *s_state,
    *s_on_motion, *s_last_odo_t, *s_auto, *s_on_odometry, *s_frame, *s_ref, *s_to_geodetic,
    *s_x, *s_y, *s_yaw, *s_cov3, *s_last_fix_t, *s_calibrated, *s_last_pose,
    *s_max_wheel_speed, *s_last_ms, *s_max_ms, *s_tally, *s_used, *s_canonical_dt,
    *s_on_wheel_speeds;

/* From the Python modules, so nothing is written twice: the scale regressor's time
 * constant, the standstill window's thresholds, the geodetic reference's reach, the
 * calibration's and auto-calibration's idle states, the history's Event, the Pose. */
static double SPIN_MIN_RATE, TAU_S, SAMPLE_MAX_MPS, WINDOW_S, STANDSTILL_WHEEL_MPS, TURN_DIFF_MPS,
    RELINEARISE_M;
static PyObject *CAL_IDLE, *AUTO_OFF, *AUTO_DONE, *EventType, *PoseType, *bisect_right, *zero;

#define U32 4294967296LL

/* Event and Pose (slotted dataclasses) built without their generated __init__, a Python
 * function (~0.4 µs a call): allocated by their type, each field stored in its slot at
 * the offset its member descriptor gives. The fields in their declaration order. */
#define EVENT_FIELDS 5
#define POSE_FIELDS 10
static Py_ssize_t event_offsets[EVENT_FIELDS], pose_offsets[POSE_FIELDS];

static int slot_offsets(PyObject *type, const char *const *names, int n, Py_ssize_t *out)
{
    PyObject *fields = PyObject_GetAttrString(type, "__dataclass_fields__");
    if (fields == NULL)
        return -1;
    int ok = PyDict_Check(fields) && PyDict_GET_SIZE(fields) == n;
    Py_DECREF(fields);
    if (!ok) {
        PyErr_Format(PyExc_ImportError, "_odofast: %R has not the fields it was written for", type);
        return -1;
    }
    for (int i = 0; i < n; i++) {
        PyObject *d = PyDict_GetItemString(((PyTypeObject *)type)->tp_dict, names[i]);
        if (d == NULL || !PyObject_TypeCheck(d, &PyMemberDescr_Type) ||
            ((PyMemberDescrObject *)d)->d_member->type != T_OBJECT_EX) {
            PyErr_Format(PyExc_ImportError, "_odofast: %R.%s is not a slot", type, names[i]);
            return -1;
        }
        out[i] = ((PyMemberDescrObject *)d)->d_member->offset;
    }
    return 0;
}

/* A new instance of the slotted type with values (borrowed) in its slots, or NULL. */
static PyObject *new_slotted(PyObject *type, const Py_ssize_t *offsets, int n, PyObject *const *values)
{
    PyTypeObject *tp = (PyTypeObject *)type;
    PyObject *o = tp->tp_alloc(tp, 0);
    if (o == NULL)
        return NULL;
    for (int i = 0; i < n; i++) {
        Py_INCREF(values[i]);
        *(PyObject **)((char *)o + offsets[i]) = values[i];
    }
    return o;
}

/* A new reference to o.name, or NULL with the exception set. */
#define GET(o, name) PyObject_GetAttr((o), (name))

/* o.name as a double (an int or a float); 0 on success, -1 with the exception set. */
static int get_double(PyObject *o, PyObject *name, double *out)
{
    PyObject *v = PyObject_GetAttr(o, name);
    if (v == NULL)
        return -1;
    *out = PyFloat_AsDouble(v);
    Py_DECREF(v);
    return (*out == -1.0 && PyErr_Occurred()) ? -1 : 0;
}

/* o.name = float(v); 0 or -1. */
static int set_double(PyObject *o, PyObject *name, double v)
{
    PyObject *f = PyFloat_FromDouble(v);
    if (f == NULL)
        return -1;
    int r = PyObject_SetAttr(o, name, f);
    Py_DECREF(f);
    return r;
}

/* The double of a float or an int object; 0 or -1. */
static int as_double(PyObject *v, double *out)
{
    *out = PyFloat_AsDouble(v);
    return (*out == -1.0 && PyErr_Occurred()) ? -1 : 0;
}

/* n + 1 for a Python int n, as a new reference; n's reference is taken. */
static PyObject *plus_one(PyObject *n)
{
    if (n == NULL)
        return NULL;
    PyObject *one = PyLong_FromLong(1);
    PyObject *m = one ? PyNumber_Add(n, one) : NULL;
    Py_DECREF(n);
    Py_XDECREF(one);
    return m;
}

/* counter[key] += 1 on a Counter (its __missing__ gives 0 for a new key). */
static int count_one(PyObject *counter, PyObject *key)
{
    PyObject *m = plus_one(PyObject_GetItem(counter, key));
    if (m == NULL)
        return -1;
    int r = PyObject_SetItem(counter, key, m);
    Py_DECREF(m);
    return r;
}

/* Python's float % for a positive modulus: fmod, then the sign of the modulus. */
static double py_mod(double x, double m)
{
    double r = fmod(x, m);
    if (r != 0.0) {
        if ((m < 0.0) != (r < 0.0))
            r += m;
    } else {
        r = copysign(0.0, m);
    }
    return r;
}

/* ---- OdomDecoder.canonical_dt --------------------------------------------------------
 * 1 with *dt (a new reference: a float, or None for the first sample or a gap), counted
 * as used; 0: the general path must decide (nothing changed); -1: an error. */
static int canonical_dt(PyObject *dec, PyObject *t_ms_obj, PyObject *vl_obj, PyObject *vr_obj,
                        PyObject **dt)
{
    double vl = PyFloat_AS_DOUBLE(vl_obj), vr = PyFloat_AS_DOUBLE(vr_obj);
    double limit, max_ms;
    if (get_double(dec, s_max_wheel_speed, &limit) < 0)
        return -1;
    int overflow = 0;
    long long t_ms = PyLong_AsLongLongAndOverflow(t_ms_obj, &overflow);
    if (t_ms == -1 && PyErr_Occurred())
        return -1;
    /* inf and nan fail these comparisons, as in Python. */
    if (!(-limit <= vl && vl <= limit && -limit <= vr && vr <= limit) || overflow ||
        t_ms >= U32)
        return 0;
    PyObject *last = GET(dec, s_last_ms);
    if (last == NULL)
        return -1;
    PyObject *tally = NULL;
    int result = -1;
    if (last == Py_None) {
        if (PyObject_SetAttr(dec, s_last_ms, t_ms_obj) < 0)
            goto done;
        tally = GET(dec, s_tally);
        if (tally == NULL || count_one(tally, s_used) < 0)
            goto done;
        Py_INCREF(Py_None);
        *dt = Py_None;
        result = 1;
        goto done;
    }
    long long last_ms = PyLong_AsLongLongAndOverflow(last, &overflow);
    if (last_ms == -1 && PyErr_Occurred())
        goto done;
    if (overflow || last_ms < 0 || last_ms >= U32) {
        /* Not a counter this decoder keeps (it keeps t_ms < 2**32): its own method. */
        PyObject *r = PyObject_CallMethodObjArgs(dec, s_canonical_dt, t_ms_obj, vl_obj, vr_obj, NULL);
        if (r != NULL) {
            if (r == Py_False) {
                Py_DECREF(r);
                result = 0;
            } else {
                *dt = r;
                result = 1;
            }
        }
        goto done;
    }
    long long diff = ((t_ms - last_ms) % U32 + U32) % U32; /* Python's % 2**32 */
    if (diff == 0) {                                       /* a duplicate */
        result = 0;
        goto done;
    }
    if (get_double(dec, s_max_ms, &max_ms) < 0)
        goto done;
    if (PyObject_SetAttr(dec, s_last_ms, t_ms_obj) < 0)
        goto done;
    tally = GET(dec, s_tally);
    if (tally == NULL || count_one(tally, s_used) < 0)
        goto done;
    /* diff < 2**32 is exact as a double, so the comparison and the division are Python's. */
    if ((double)diff <= max_ms) {
        *dt = PyFloat_FromDouble((double)diff / 1000.0);
        if (*dt == NULL)
            goto done;
    } else {
        Py_INCREF(Py_None);
        *dt = Py_None;
    }
    result = 1;
done:
    Py_DECREF(last);
    Py_XDECREF(tally);
    return result;
}

/* ---- Estimator.on_wheel_speeds, the common case ------------------------------------ */

/* Everything read before anything changes: the sample is the fast path's only if these
 * hold. Borrowed or owned as marked; released by release_plan. */
typedef struct {
    PyObject *wheels, *last, *changed; /* wheels._last, wheels._changed: lists of 2 */
    PyObject *ekf, *history, *times, *events, *regressor;
    double l2, hold, c0, c1;
    int bp_on;
    double bp_lo, bp_hi, bp_gain;
    int chords_live, chords_switch_on;
} Plan;

static void release_plan(Plan *p)
{
    Py_XDECREF(p->wheels);
    Py_XDECREF(p->last);
    Py_XDECREF(p->changed);
    Py_XDECREF(p->ekf);
    Py_XDECREF(p->history);
    Py_XDECREF(p->times);
    Py_XDECREF(p->events);
    Py_XDECREF(p->regressor);
}

/* 1 when ``o.name`` is ``want`` (by identity), 0 when not, -1 on an error. */
/* Whether the attribute is true (Python's truth), -1 with an exception set. */
static int attr_true(PyObject *o, PyObject *name)
{
    PyObject *v = GET(o, name);
    if (v == NULL)
        return -1;
    int r = PyObject_IsTrue(v);
    Py_DECREF(v);
    return r;
}

static int attr_is(PyObject *o, PyObject *name, PyObject *want)
{
    PyObject *v = GET(o, name);
    if (v == NULL)
        return -1;
    int r = v == want;
    Py_DECREF(v);
    return r;
}

/* The list item i as a double, where the list holds floats (or ints). */
static int item_double(PyObject *list, Py_ssize_t i, double *out)
{
    if (!PyList_Check(list) || PyList_GET_SIZE(list) <= i) {
        PyErr_SetString(PyExc_TypeError, "odo_sample: a list of two expected");
        return -1;
    }
    return as_double(PyList_GET_ITEM(list, i), out);
}

/* 1: the plan is filled and the sample is the fast path's; 0: it is not (the Python
 * method takes it; nothing was changed); -1: an error. */
static int make_plan(PyObject *est, double t, double vl, double vr, Plan *p)
{
    memset(p, 0, sizeof(*p));
    int r = attr_is(est, s_initialised, Py_True);
    if (r <= 0)
        return r;
    if ((r = attr_is(est, s_wheels_were_ok, Py_True)) <= 0)
        return r;
    double held_turn;
    if (get_double(est, s_held_turn, &held_turn) < 0)
        return -1;
    if (held_turn != 0.0) /* a held turn to make good: _release_held_turn */
        return 0;
    if ((p->wheels = GET(est, s_wheels)) == NULL)
        return -1;
    if ((r = attr_is(p->wheels, s_bad, Py_None)) <= 0)
        return r;
    /* WheelHealth.on_wheels' cheap first test, on the readings it would store. */
    double last0, last1, ch0, ch1;
    if ((p->last = GET(p->wheels, s_last)) == NULL || (p->changed = GET(p->wheels, s_changed)) == NULL)
        return -1;
    if (item_double(p->last, 0, &last0) < 0 || item_double(p->last, 1, &last1) < 0 ||
        item_double(p->changed, 0, &ch0) < 0 || item_double(p->changed, 1, &ch1) < 0 ||
        get_double(p->wheels, s_hold, &p->hold) < 0)
        return -1;
    p->c0 = vl != last0 ? t : ch0;
    p->c1 = vr != last1 ? t : ch1;
    if (!(t - p->c0 < p->hold && t - p->c1 < p->hold)) {
        /* Its slow path, when both sides stand (a stop, most of a short log's start):
         * neither is held (none stands while the other moves), nor stuck while the other
         * is not. One side standing alone, or one held already: the Python method. */
        if (!(t - p->c0 >= p->hold && t - p->c1 >= p->hold))
            return 0;
        if ((r = attr_is(p->wheels, s_held, Py_None)) <= 0)
            return r;
        double stuck;
        if (get_double(p->wheels, s_stuck_s, &stuck) < 0)
            return -1;
        int s0 = t - p->c0 < stuck, s1 = t - p->c1 < stuck;
        if (s0 != s1)
            return 0;
    }
    if ((p->ekf = GET(est, s_ekf)) == NULL)
        return -1;
    PyObject *rtk = GET(est, s_noise_rtk);
    if (rtk == NULL)
        return -1;
    r = attr_is(p->ekf, s_noise_set, rtk); /* the ``noise`` property's own attribute */
    Py_DECREF(rtk);
    if (r != 0)
        return r < 0 ? -1 : 0; /* the RTK set: the regressor's turn by the after set */
    if (get_double(est, s_l2, &p->l2) < 0)
        return -1;
    PyObject *bp = GET(est, s_bp);
    if (bp == NULL)
        return -1;
    if (bp != Py_None) {
        if (!PyTuple_Check(bp) || PyTuple_GET_SIZE(bp) != 3 ||
            as_double(PyTuple_GET_ITEM(bp, 0), &p->bp_lo) < 0 ||
            as_double(PyTuple_GET_ITEM(bp, 1), &p->bp_hi) < 0 ||
            as_double(PyTuple_GET_ITEM(bp, 2), &p->bp_gain) < 0) {
            Py_DECREF(bp);
            if (!PyErr_Occurred())
                PyErr_SetString(PyExc_TypeError, "odo_sample: _bp is not 3 numbers");
            return -1;
        }
        p->bp_on = 1;
    }
    Py_DECREF(bp);
    /* AidingMixin._chords_live, read only: switching on clears the tracker (Python). */
    int want = attr_true(est, s_chords_wanted);
    if (want < 0)
        return -1;
    int live = 0;
    if (want) {
        PyObject *last_course = GET(est, s_last_course_t);
        if (last_course == NULL)
            return -1;
        int recent = 0;
        if (last_course != Py_None) {
            double lc, recent_s;
            if (as_double(last_course, &lc) < 0 || get_double(est, s_course_recent_s, &recent_s) < 0) {
                Py_DECREF(last_course);
                return -1;
            }
            recent = t - lc <= recent_s;
        }
        Py_DECREF(last_course);
        live = !recent;
    }
    if (live) {
        int w = attr_true(est, s_chords_were_live);
        if (w < 0)
            return -1;
        p->chords_switch_on = !w;
    }
    p->chords_live = live;
    if ((p->regressor = GET(est, s_scale_regressor)) == NULL ||
        (p->history = GET(est, s_history)) == NULL ||
        (p->times = GET(p->history, s_times)) == NULL ||
        (p->events = GET(p->history, s_events)) == NULL)
        return -1;
    if (!PyList_CheckExact(p->times) || !PyList_CheckExact(p->events)) {
        PyErr_SetString(PyExc_TypeError, "odo_sample: the history's lists are not lists");
        return -1;
    }
    return 1;
}

/* history.append(ekf, t, "odo", data): the new Event (a new reference) or NULL. */
static PyObject *history_append(Plan *p, double t, PyObject *t_obj, PyObject *data)
{
    PyObject *times = p->times, *events = p->events;
    Py_ssize_t n = PyList_GET_SIZE(times);
    PyObject *et = t_obj;
    Py_INCREF(et);
    if (n > 0) {
        double last;
        if (as_double(PyList_GET_ITEM(times, n - 1), &last) < 0) {
            Py_DECREF(et);
            return NULL;
        }
        if (t < last) { /* keep the list sorted even if a clock steps back */
            Py_DECREF(et);
            et = PyList_GET_ITEM(times, n - 1);
            Py_INCREF(et);
            t = last;
        }
    }
    PyObject *snapshot = PyObject_CallMethodNoArgs(p->ekf, s_copy_state);
    PyObject *ev = NULL;
    if (snapshot != NULL) {
        PyObject *values[EVENT_FIELDS] = {et, s_odo, data, snapshot, zero};
        ev = new_slotted(EventType, event_offsets, EVENT_FIELDS, values);
    }
    Py_XDECREF(snapshot);
    if (ev == NULL || PyList_Append(events, ev) < 0 || PyList_Append(times, et) < 0) {
        Py_DECREF(et);
        Py_XDECREF(ev);
        return NULL;
    }
    Py_DECREF(et);
    double span, t0;
    if (get_double(p->history, s_span_s, &span) < 0 || as_double(PyList_GET_ITEM(times, 0), &t0) < 0) {
        Py_DECREF(ev);
        return NULL;
    }
    double cut = t - span;
    if (t0 < cut) {
        /* Once per sample at a steady rate exactly one event falls out: no search. */
        Py_ssize_t k = 1;
        double t1 = -INFINITY; /* a single event (not reached: it is the one at t) */
        if (PyList_GET_SIZE(times) > 1 && as_double(PyList_GET_ITEM(times, 1), &t1) < 0) {
            Py_DECREF(ev);
            return NULL;
        }
        if (!(t1 >= cut)) {
            PyObject *cut_obj = PyFloat_FromDouble(cut);
            PyObject *i = cut_obj ? PyObject_CallFunctionObjArgs(bisect_right, times, cut_obj, NULL) : NULL;
            Py_XDECREF(cut_obj);
            k = i ? PyLong_AsSsize_t(i) : -1;
            Py_XDECREF(i);
            if (k == -1 && PyErr_Occurred()) {
                Py_DECREF(ev);
                return NULL;
            }
        }
        if (PyList_SetSlice(events, 0, k, NULL) < 0 || PyList_SetSlice(times, 0, k, NULL) < 0) {
            Py_DECREF(ev);
            return NULL;
        }
    }
    return ev;
}

/* StandstillTurn.on_wheels: 1 when the step completes a window that turns at standstill,
 * 0 when not, -1 on an error. */
static int standstill_step(PyObject *st, double vl, double vr, double dt, double l2)
{
    if (fabs(vl) > SAMPLE_MAX_MPS || fabs(vr) > SAMPLE_MAX_MPS) {
        if (set_double(st, s_st_t, 0.0) < 0 || set_double(st, s_st_dl, 0.0) < 0 ||
            set_double(st, s_st_dr, 0.0) < 0)
            return -1;
        return 0;
    }
    double tt, dl, dr;
    if (get_double(st, s_st_t, &tt) < 0 || get_double(st, s_st_dl, &dl) < 0 ||
        get_double(st, s_st_dr, &dr) < 0)
        return -1;
    tt += dt;
    dl += vl * dt;
    dr += vr * dt;
    if (tt < WINDOW_S) {
        if (set_double(st, s_st_t, tt) < 0 || set_double(st, s_st_dl, dl) < 0 ||
            set_double(st, s_st_dr, dr) < 0)
            return -1;
        return 0;
    }
    double ml = dl / tt, mr = dr / tt;
    if (set_double(st, s_st_t, 0.0) < 0 || set_double(st, s_st_dl, 0.0) < 0 ||
        set_double(st, s_st_dr, 0.0) < 0)
        return -1;
    double big = fabs(mr) > fabs(ml) ? fabs(mr) : fabs(ml); /* max(): the first unless the second is larger */
    if (big < STANDSTILL_WHEEL_MPS && fabs(mr - ml) > TURN_DIFF_MPS) {
        PyObject *w1 = plus_one(GET(st, s_windows));
        if (w1 == NULL)
            return -1;
        int r = PyObject_SetAttr(st, s_windows, w1);
        Py_DECREF(w1);
        if (r < 0 || set_double(st, s_last_yaw_rate, (mr - ml) / l2) < 0)
            return -1;
        return 1;
    }
    return 0;
}

/* Estimator._pose(t): the Pose (a new reference), also set as est.last_pose. */
static PyObject *make_pose(PyObject *est, double t, PyObject *t_obj)
{
    PyObject *ekf = NULL, *x = NULL, *y = NULL, *yaw = NULL, *frame = NULL, *ref = NULL,
             *lat = NULL, *lon = NULL, *latlon = NULL, *heading = NULL, *cov = NULL,
             *lf = NULL, *fix_age = NULL, *cal = NULL, *pose = NULL;
    if ((ekf = GET(est, s_ekf)) == NULL || (x = GET(ekf, s_x)) == NULL ||
        (y = GET(ekf, s_y)) == NULL || (yaw = GET(ekf, s_yaw)) == NULL ||
        (frame = GET(est, s_frame)) == NULL)
        goto done;
    double xd, yd, yawd;
    if (as_double(x, &xd) < 0 || as_double(y, &yd) < 0 || as_double(yaw, &yawd) < 0)
        goto done;
    /* LocalFrame.to_geodetic: linear about the reference point when within its reach. */
    if ((ref = GET(frame, s_ref)) == NULL)
        goto done;
    if (ref != Py_None && PyTuple_Check(ref) && PyTuple_GET_SIZE(ref) == 8) {
        double r[8];
        for (int i = 0; i < 8; i++)
            if (as_double(PyTuple_GET_ITEM(ref, i), &r[i]) < 0)
                goto done;
        double de = xd - r[0], dn = yd - r[1];
        if (-RELINEARISE_M < de && de < RELINEARISE_M && -RELINEARISE_M < dn && dn < RELINEARISE_M) {
            lat = PyFloat_FromDouble(r[2] + r[4] * de + r[5] * dn);
            lon = PyFloat_FromDouble(r[3] + r[6] * de + r[7] * dn);
            if (lat == NULL || lon == NULL)
                goto done;
        }
    }
    if (lat == NULL) { /* beyond the reach: the Python method re-linearises */
        latlon = PyObject_CallMethodObjArgs(frame, s_to_geodetic, x, y, NULL);
        if (latlon == NULL)
            goto done;
        if (!PyTuple_Check(latlon) || PyTuple_GET_SIZE(latlon) != 2) {
            PyErr_SetString(PyExc_TypeError, "odo_sample: to_geodetic gave no pair");
            goto done;
        }
        lat = PyTuple_GET_ITEM(latlon, 0);
        lon = PyTuple_GET_ITEM(latlon, 1);
        Py_INCREF(lat);
        Py_INCREF(lon);
    }
    /* (90 - math.degrees(yaw)) % 360: math.degrees is x * (180 / pi) in CPython. */
    double h = py_mod(90.0 - yawd * (180.0 / Py_MATH_PI), 360.0);
    if (h >= 360.0)
        h = 0.0;
    if ((heading = PyFloat_FromDouble(h)) == NULL || (cov = PyObject_CallMethodNoArgs(ekf, s_cov3)) == NULL ||
        (lf = GET(est, s_last_fix_t)) == NULL)
        goto done;
    if (lf == Py_None) {
        fix_age = Py_None;
        Py_INCREF(fix_age);
    } else {
        double lfd;
        if (as_double(lf, &lfd) < 0 || (fix_age = PyFloat_FromDouble(t - lfd)) == NULL)
            goto done;
    }
    if ((cal = GET(est, s_calibrated)) == NULL)
        goto done;
    PyObject *args[10] = {t_obj, lat, lon, x, y, yaw, heading, cov, cal, fix_age};
    pose = new_slotted(PoseType, pose_offsets, POSE_FIELDS, args);
    if (pose != NULL && PyObject_SetAttr(est, s_last_pose, pose) < 0)
        Py_CLEAR(pose);
done:
    Py_XDECREF(ekf);
    Py_XDECREF(x);
    Py_XDECREF(y);
    Py_XDECREF(yaw);
    Py_XDECREF(frame);
    Py_XDECREF(ref);
    Py_XDECREF(lat);
    Py_XDECREF(lon);
    Py_XDECREF(latlon);
    Py_XDECREF(heading);
    Py_XDECREF(cov);
    Py_XDECREF(lf);
    Py_XDECREF(fix_age);
    Py_XDECREF(cal);
    return pose;
}

/* The sample by the plan (make_plan said it is the fast path's), up to the tail that
 * every sample shares: 0, or -1 on an error. vl_obj, vr_obj: the speeds' floats. */
static int wheel_sample(PyObject *est, PyObject *t_obj, double t, PyObject *vl_obj,
                        PyObject *vr_obj, double dt, PyObject *dt_obj, Plan *p)
{
    double vl = PyFloat_AS_DOUBLE(vl_obj), vr = PyFloat_AS_DOUBLE(vr_obj);
    PyObject *data = NULL, *step = NULL, *turn = NULL, *var = NULL, *tmp = NULL;
    int result = -1;
    /* WheelHealth.on_wheels: the readings and when they changed; no side held. */
    double l0, l1;
    if (item_double(p->last, 0, &l0) < 0 || item_double(p->last, 1, &l1) < 0)
        goto done;
    if (vl != l0) {
        Py_INCREF(vl_obj);
        Py_INCREF(t_obj);
        if (PyList_SetItem(p->last, 0, vl_obj) < 0 || PyList_SetItem(p->changed, 0, t_obj) < 0)
            goto done;
    }
    if (vr != l1) {
        Py_INCREF(vr_obj);
        Py_INCREF(t_obj);
        if (PyList_SetItem(p->last, 1, vr_obj) < 0 || PyList_SetItem(p->changed, 1, t_obj) < 0)
            goto done;
    }
    if (PyObject_SetAttr(p->wheels, s_held, Py_None) < 0)
        goto done;
    double v = 0.5 * (vr + vl);
    double w = (vr - vl) / p->l2;
    if (p->bp_on) {
        double a = w >= 0.0 ? w : -w;
        if (a < p->bp_lo || a > p->bp_hi)
            w *= p->bp_gain;
    }
    /* var_w by the noise set in use, which the core holds; then the scale regressor. */
    PyObject *margs[4] = {p->ekf, vl_obj, vr_obj, dt_obj};
    var = PyObject_VectorcallMethod(s_yaw_rate_var, margs, 4 | PY_VECTORCALL_ARGUMENTS_OFFSET, NULL);
    double var_w, mean;
    if (var == NULL || as_double(var, &var_w) < 0 || get_double(p->regressor, s_mean, &mean) < 0)
        goto done;
    double a = dt / (TAU_S + dt);
    double m = mean + a * (w - mean);
    if (set_double(p->regressor, s_mean, m) < 0)
        goto done;
    double w_var = a * var_w / (2.0 - a);
    /* The history's event: (v, w, dt, vl, vr, w_avg, w_var) and the state before it. */
    /* Filled directly: Py_BuildValue's format parsing would be a good part of it. */
    if ((data = PyTuple_New(7)) == NULL)
        goto done;
    {
        PyObject *items[7] = {PyFloat_FromDouble(v), PyFloat_FromDouble(w), dt_obj, vl_obj,
                              vr_obj, PyFloat_FromDouble(m), PyFloat_FromDouble(w_var)};
        Py_INCREF(dt_obj);
        Py_INCREF(vl_obj);
        Py_INCREF(vr_obj);
        int missing = 0;
        for (int i = 0; i < 7; i++) {
            if (items[i] == NULL)
                missing = 1;
            else
                PyTuple_SET_ITEM(data, i, items[i]); /* steals; an unset item stays NULL */
        }
        if (missing)
            goto done; /* the tuple's dealloc skips its NULL items */
    }
    if ((step = history_append(p, t, t_obj, data)) == NULL)
        goto done;
    if (p->chords_live) {
        /* The chord tracker's step in Python (_chords_live clears it when it comes on). */
        if (p->chords_switch_on) {
            if ((tmp = PyObject_CallMethodOneArg(est, s_chords_live, t_obj)) == NULL)
                goto done;
            Py_CLEAR(tmp);
        } else if (PyObject_SetAttr(est, s_chords_were_live, Py_True) < 0) {
            goto done;
        }
        PyObject *cargs[6] = {est, t_obj, PyTuple_GET_ITEM(data, 0), PyTuple_GET_ITEM(data, 1), dt_obj, Py_True};
        tmp = PyObject_VectorcallMethod(s_chords_odometry, cargs, 6 | PY_VECTORCALL_ARGUMENTS_OFFSET, NULL);
        if (tmp == NULL)
            goto done;
        Py_CLEAR(tmp);
    } else if (PyObject_SetAttr(est, s_chords_were_live, Py_False) < 0) {
        goto done;
    }
    /* ekf.predict_averaged(*data): the step's turn, kept on its event. */
    PyObject *pargs[8] = {p->ekf};
    for (int i = 0; i < 7; i++)
        pargs[i + 1] = PyTuple_GET_ITEM(data, i);
    turn = PyObject_VectorcallMethod(s_predict_averaged, pargs, 8 | PY_VECTORCALL_ARGUMENTS_OFFSET, NULL);
    if (turn == NULL || PyObject_SetAttr(step, s_turn, turn) < 0)
        goto done;
    if ((tmp = GET(est, s_stats)) == NULL || count_one(tmp, s_odometry_integrated) < 0)
        goto done;
    Py_CLEAR(tmp);
    /* The spin watch (Estimator._spin_step) in Python, but only where SpinTurn.on_step
       could do anything: a turn at a spin's rate, or a spin under way to end. */
    int watched = attr_is(est, s_spin_watched, Py_True);
    if (watched < 0)
        goto done;
    if (watched) {
        int call = (w >= 0.0 ? w : -w) >= SPIN_MIN_RATE;
        if (!call) {
            double spun;
            if ((tmp = GET(est, s_spin)) == NULL || get_double(tmp, s_turn, &spun) < 0)
                goto done;
            Py_CLEAR(tmp);
            call = spun != 0.0;
        }
        if (call) {
            PyObject *sargs[5] = {est, t_obj, PyTuple_GET_ITEM(data, 0), PyTuple_GET_ITEM(data, 1), turn};
            tmp = PyObject_VectorcallMethod(s_spin_step, sargs, 5 | PY_VECTORCALL_ARGUMENTS_OFFSET, NULL);
            if (tmp == NULL)
                goto done;
            Py_CLEAR(tmp);
        }
    }
    if ((tmp = GET(est, s_standstill)) == NULL)
        goto done;
    int turned = standstill_step(tmp, vl, vr, dt, p->l2);
    Py_CLEAR(tmp);
    if (turned < 0)
        goto done;
    if (turned) {
        if ((tmp = PyObject_CallMethodOneArg(est, s_standstill_turn, t_obj)) == NULL)
            goto done;
        Py_CLEAR(tmp);
    }
    /* A calibration under way counts the motion. */
    if ((tmp = GET(est, s_cal)) == NULL)
        goto done;
    int idle = attr_is(tmp, s_state, CAL_IDLE);
    if (idle < 0)
        goto done;
    if (!idle) {
        PyObject *turn_rad = PyFloat_FromDouble(w * dt), *dist = PyFloat_FromDouble(fabs(v) * dt);
        PyObject *r = (turn_rad && dist) ? PyObject_CallMethodObjArgs(tmp, s_on_motion, turn_rad, dist, NULL) : NULL;
        Py_XDECREF(turn_rad);
        Py_XDECREF(dist);
        if (r == NULL)
            goto done;
        Py_DECREF(r);
    }
    result = 0;
done:
    Py_XDECREF(var);
    Py_XDECREF(data);
    Py_XDECREF(step);
    Py_XDECREF(turn);
    Py_XDECREF(tmp);
    return result;
}

/* The tail every sample shares: _last_odo_t, the auto-calibration's sample, the pose. */
static PyObject *sample_tail(PyObject *est, PyObject *t_obj, double t, double vl, double vr)
{
    if (PyObject_SetAttr(est, s_last_odo_t, t_obj) < 0)
        return NULL;
    PyObject *autocal = GET(est, s_auto);
    if (autocal == NULL)
        return NULL;
    PyObject *state = GET(autocal, s_state);
    if (state == NULL) {
        Py_DECREF(autocal);
        return NULL;
    }
    int active = state != AUTO_OFF && state != AUTO_DONE;
    Py_DECREF(state);
    if (active) {
        PyObject *l = PyFloat_FromDouble(vl), *r = PyFloat_FromDouble(vr);
        PyObject *res = (l && r) ? PyObject_CallMethodObjArgs(autocal, s_on_odometry, t_obj, l, r, NULL) : NULL;
        Py_XDECREF(l);
        Py_XDECREF(r);
        if (res == NULL) {
            Py_DECREF(autocal);
            return NULL;
        }
        Py_DECREF(res);
    }
    Py_DECREF(autocal);
    return make_pose(est, t, t_obj);
}

/* odo_sample(dec, est, t, t_ms, v_left, v_right) -> Pose | None | False. */
static PyObject *odo_sample(PyObject *Py_UNUSED(module), PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs != 6) {
        PyErr_SetString(PyExc_TypeError, "odo_sample(dec, est, t, t_ms, v_left, v_right)");
        return NULL;
    }
    PyObject *dec = args[0], *est = args[1], *t_obj = args[2], *t_ms = args[3];
    double t, vl, vr;
    if (!PyFloat_CheckExact(t_obj) || !PyLong_CheckExact(t_ms) || !PyFloat_CheckExact(args[4]) ||
        !PyFloat_CheckExact(args[5])) {
        PyErr_SetString(PyExc_TypeError, "odo_sample: t, v_left, v_right floats and t_ms an int");
        return NULL;
    }
    t = PyFloat_AS_DOUBLE(t_obj);
    vl = PyFloat_AS_DOUBLE(args[4]);
    vr = PyFloat_AS_DOUBLE(args[5]);
    PyObject *dt_obj = NULL;
    int r = canonical_dt(dec, t_ms, args[4], args[5], &dt_obj);
    if (r < 0)
        return NULL;
    if (r == 0)
        Py_RETURN_FALSE;
    PyObject *pose = NULL;
    Plan plan;
    int fast = 0;
    if (dt_obj != Py_None) {
        double dt = PyFloat_AS_DOUBLE(dt_obj);
        if (dt > 0.0) {
            fast = make_plan(est, t, vl, vr, &plan);
            if (fast > 0) {
                if (wheel_sample(est, t_obj, t, args[4], args[5], dt, dt_obj, &plan) == 0)
                    pose = sample_tail(est, t_obj, t, vl, vr);
            }
            release_plan(&plan);
        }
    }
    if (fast == 0) { /* anything unusual: the Python method, from an unchanged state */
        PyObject *cargs[5] = {est, t_obj, args[4], args[5], dt_obj};
        pose = PyObject_VectorcallMethod(s_on_wheel_speeds, cargs, 5 | PY_VECTORCALL_ARGUMENTS_OFFSET, NULL);
    }
    Py_DECREF(dt_obj);
    return pose;
}

/* pose(est, t) -> Pose: Estimator._pose(t), the pose the sample above builds (for
 * tools/stage_budget.py's pose stage; its twin is _pose itself). */
static PyObject *pose(PyObject *Py_UNUSED(module), PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs != 2 || !PyFloat_CheckExact(args[1])) {
        PyErr_SetString(PyExc_TypeError, "pose(est, t: float)");
        return NULL;
    }
    return make_pose(args[0], PyFloat_AS_DOUBLE(args[1]), args[1]);
}

static PyMethodDef methods[] = {
    {"pose", (PyCFunction)(void (*)(void))pose, METH_FASTCALL,
     "pose(est, t): est._pose(t), compiled (the pose odo_sample builds)."},
    {"odo_sample", (PyCFunction)(void (*)(void))odo_sample, METH_FASTCALL,
     "odo_sample(dec, est, t, t_ms, v_left, v_right): dec.canonical_dt(t_ms, v_left, "
     "v_right), then est.on_wheel_speeds(t, v_left, v_right, dt): the pose (None before "
     "the first fix), or False when the decoder's general path must decide."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module_def = {
    PyModuleDef_HEAD_INIT, "_odofast", "The odometry sample's common case, compiled.", -1, methods,
    NULL, NULL, NULL, NULL,
};

/* module.name as a new reference (a double with get_const). */
static PyObject *from_module(const char *module, const char *name)
{
    PyObject *m = PyImport_ImportModule(module);
    if (m == NULL)
        return NULL;
    PyObject *v = PyObject_GetAttrString(m, name);
    Py_DECREF(m);
    return v;
}

static int get_const(const char *module, const char *name, double *out)
{
    PyObject *v = from_module(module, name);
    if (v == NULL)
        return -1;
    int r = as_double(v, out);
    Py_DECREF(v);
    return r;
}

#define INTERN(var, text)                                  \
    if ((var = PyUnicode_InternFromString(text)) == NULL) \
    return NULL

PyMODINIT_FUNC PyInit__odofast(void)
{
    INTERN(s_initialised, "initialised");
    INTERN(s_wheels, "wheels");
    INTERN(s_bad, "bad");
    INTERN(s_last, "_last");
    INTERN(s_changed, "_changed");
    INTERN(s_hold, "_hold");
    INTERN(s_held, "held");
    INTERN(s_stuck_s, "stuck_s");
    INTERN(s_wheels_were_ok, "_wheels_were_ok");
    INTERN(s_held_turn, "_held_turn");
    INTERN(s_l2, "_l2");
    INTERN(s_bp, "_bp");
    INTERN(s_ekf, "ekf");
    INTERN(s_noise_set, "_noise_set");
    INTERN(s_noise_rtk, "_noise_rtk");
    INTERN(s_yaw_rate_var, "yaw_rate_var");
    INTERN(s_scale_regressor, "scale_regressor");
    INTERN(s_mean, "_mean");
    INTERN(s_history, "history");
    INTERN(s_times, "_times");
    INTERN(s_events, "_events");
    INTERN(s_span_s, "span_s");
    INTERN(s_copy_state, "copy_state");
    INTERN(s_odo, "odo");
    INTERN(s_chords_wanted, "_chords_wanted");
    INTERN(s_last_course_t, "_last_course_t");
    INTERN(s_course_recent_s, "_course_recent_s");
    INTERN(s_chords_were_live, "_chords_were_live");
    INTERN(s_chords_live, "_chords_live");
    INTERN(s_chords_odometry, "_chords_odometry");
    INTERN(s_predict_averaged, "predict_averaged");
    INTERN(s_turn, "turn");
    INTERN(s_stats, "stats");
    INTERN(s_odometry_integrated, "odometry_integrated");
    INTERN(s_spin_watched, "_spin_watched");
    INTERN(s_spin, "spin");
    INTERN(s_spin_step, "_spin_step");
    INTERN(s_standstill, "standstill");
    INTERN(s_st_t, "_t");
    INTERN(s_st_dl, "_dl");
    INTERN(s_st_dr, "_dr");
    INTERN(s_windows, "windows");
    INTERN(s_last_yaw_rate, "last_yaw_rate");
    INTERN(s_standstill_turn, "_standstill_turn");
    INTERN(s_cal, "cal");
    INTERN(s_state, "state");
    INTERN(s_on_motion, "on_motion");
    INTERN(s_last_odo_t, "_last_odo_t");
    INTERN(s_auto, "auto");
    INTERN(s_on_odometry, "on_odometry");
    INTERN(s_frame, "frame");
    INTERN(s_ref, "_ref");
    INTERN(s_to_geodetic, "to_geodetic");
    INTERN(s_x, "x");
    INTERN(s_y, "y");
    INTERN(s_yaw, "yaw");
    INTERN(s_cov3, "cov3");
    INTERN(s_last_fix_t, "last_fix_t");
    INTERN(s_calibrated, "calibrated");
    INTERN(s_last_pose, "last_pose");
    INTERN(s_max_wheel_speed, "max_wheel_speed");
    INTERN(s_last_ms, "_last_ms");
    INTERN(s_max_ms, "_max_ms");
    INTERN(s_tally, "tally");
    INTERN(s_used, "used");
    INTERN(s_canonical_dt, "canonical_dt");
    INTERN(s_on_wheel_speeds, "on_wheel_speeds");
    if (get_const("msd700d.fusion.scale_regressor", "_TAU_S", &TAU_S) < 0 ||
        get_const("msd700d.fusion.odometry_check", "SAMPLE_MAX_MPS", &SAMPLE_MAX_MPS) < 0 ||
        get_const("msd700d.fusion.odometry_check", "WINDOW_S", &WINDOW_S) < 0 ||
        get_const("msd700d.fusion.odometry_check", "STANDSTILL_WHEEL_MPS", &STANDSTILL_WHEEL_MPS) < 0 ||
        get_const("msd700d.fusion.odometry_check", "TURN_DIFF_MPS", &TURN_DIFF_MPS) < 0 ||
        get_const("msd700d.fusion.geodesy", "_RELINEARISE_M", &RELINEARISE_M) < 0 ||
        get_const("msd700d.fusion.spin_turn", "_MIN_RATE_RAD_S", &SPIN_MIN_RATE) < 0)
        return NULL;
    if ((CAL_IDLE = from_module("msd700d.fusion.estimator", "_CAL_IDLE")) == NULL ||
        (AUTO_OFF = from_module("msd700d.fusion.autocal", "_OFF")) == NULL ||
        (AUTO_DONE = from_module("msd700d.fusion.autocal", "_DONE")) == NULL ||
        (EventType = from_module("msd700d.fusion.history", "Event")) == NULL ||
        (PoseType = from_module("msd700d.messages", "Pose")) == NULL ||
        (bisect_right = from_module("bisect", "bisect_right")) == NULL ||
        (zero = PyFloat_FromDouble(0.0)) == NULL)
        return NULL;
    static const char *const event_names[EVENT_FIELDS] = {"t", "kind", "data", "snapshot", "turn"};
    static const char *const pose_names[POSE_FIELDS] = {"t", "lat", "lon", "x", "y", "yaw",
                                                        "heading", "cov", "calibrated", "fix_age"};
    if (slot_offsets(EventType, event_names, EVENT_FIELDS, event_offsets) < 0 ||
        slot_offsets(PoseType, pose_names, POSE_FIELDS, pose_offsets) < 0)
        return NULL;
    return PyModule_Create(&module_def);
}
