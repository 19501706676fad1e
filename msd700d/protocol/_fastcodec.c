/* The two codecs that run once per odometry sample, compiled: the canonical $ODOM line
 * and the pose JSON. Optional, like the filter core: protocol/odom.py and
 * protocol/pose_json.py hold the pure-Python versions, which the tests hold this to byte
 * for byte (tests/test_fast_codec.py).
 *
 * Identical by construction, not by approximation: numbers are parsed by
 * PyOS_string_to_double and printed by PyOS_double_to_string, the very functions behind
 * Python's float() and its %-formatting.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <string.h>

/* ---- $ODOM,<t_ms>,<v_left>,<v_right>*hh ------------------------------------------ */

/* [-+]?\d+\.?\d* starting at s[i]; returns the index after it, or -1. */
static Py_ssize_t scan_number(const char *s, Py_ssize_t i, Py_ssize_t n)
{
    if (i < n && (s[i] == '-' || s[i] == '+'))
        i++;
    Py_ssize_t d0 = i;
    while (i < n && s[i] >= '0' && s[i] <= '9')
        i++;
    if (i == d0)
        return -1;
    if (i < n && s[i] == '.') {
        i++;
        while (i < n && s[i] >= '0' && s[i] <= '9')
            i++;
    }
    return i;
}

static int hex_value(char c)
{
    if (c >= '0' && c <= '9')
        return c - '0';
    if (c >= 'a' && c <= 'f')
        return c - 'a' + 10;
    if (c >= 'A' && c <= 'F')
        return c - 'A' + 10;
    return -1;
}

/* float() of s[a:b]: a NUL-terminated copy through PyOS_string_to_double. 1 on success,
 * 0 when it is not a number, -1 on an error (memory). */
static int parse_double(const char *s, Py_ssize_t a, Py_ssize_t b, double *out)
{
    char small[64];
    Py_ssize_t len = b - a;
    char *buf = small;
    if (len >= (Py_ssize_t)sizeof small) {
        buf = PyMem_Malloc((size_t)len + 1);
        if (!buf) {
            PyErr_NoMemory();
            return -1;
        }
    }
    memcpy(buf, s + a, (size_t)len);
    buf[len] = '\0';
    char *end = NULL;
    double v = PyOS_string_to_double(buf, &end, NULL);
    int ok = 1;
    if (v == -1.0 && PyErr_Occurred()) {
        PyErr_Clear();
        ok = 0;
    } else if (end != buf + len) {
        ok = 0;
    }
    if (buf != small)
        PyMem_Free(buf);
    if (ok)
        *out = v;
    return ok;
}

/* The canonical $ODOM line s[0:n] with a right checksum: 1 and its numbers, 0 when it is
 * not one, -1 on an error (memory). */
static int parse_odom(const char *s, Py_ssize_t n, unsigned long long *t_ms, double *vl,
                      double *vr)
{
    /* Shortest: "$ODOM,0,0,0*hh" (14 bytes). */
    if (n < 14 || memcmp(s, "$ODOM,", 6) != 0 || s[n - 3] != '*')
        return 0;
    Py_ssize_t i = 6, t0 = 6;
    while (i < n && s[i] >= '0' && s[i] <= '9')
        i++;
    if (i == t0 || i - t0 > 10 || i >= n || s[i] != ',')
        return 0;
    Py_ssize_t t1 = i;
    Py_ssize_t l0 = i + 1, l1 = scan_number(s, l0, n);
    if (l1 < 0 || l1 >= n || s[l1] != ',')
        return 0;
    Py_ssize_t r0 = l1 + 1, r1 = scan_number(s, r0, n);
    if (r1 != n - 3)
        return 0;
    int hi = hex_value(s[n - 2]), lo = hex_value(s[n - 1]);
    if (hi < 0 || lo < 0)
        return 0;
    unsigned char x = 0;
    for (Py_ssize_t k = 1; k < n - 3; k++)
        x ^= (unsigned char)s[k];
    if (x != (unsigned char)(hi * 16 + lo))
        return 0;
    unsigned long long ms = 0;
    for (Py_ssize_t k = t0; k < t1; k++)
        ms = ms * 10 + (unsigned long long)(s[k] - '0');
    int ok = parse_double(s, l0, l1, vl);
    if (ok <= 0)
        return ok;
    ok = parse_double(s, r0, r1, vr);
    if (ok <= 0)
        return ok;
    *t_ms = ms;
    return 1;
}

static PyObject *canonical_odom(PyObject *module, PyObject *arg)
{
    (void)module;
    char *s;
    Py_ssize_t n;
    if (PyBytes_AsStringAndSize(arg, &s, &n) < 0)
        return NULL;
    unsigned long long t_ms;
    double vl, vr;
    int ok = parse_odom(s, n, &t_ms, &vl, &vr);
    if (ok < 0)
        return NULL;
    if (!ok)
        Py_RETURN_NONE;
    PyObject *t = PyLong_FromUnsignedLongLong(t_ms);
    if (!t)
        return NULL;
    return Py_BuildValue("(Ndd)", t, vl, vr);
}

/* ---- a raw-log line of a canonical $ODOM frame ------------------------------------ */

/* "<t> odo <payload>\n" (or \r\n) as recording/rawlog.py's _LINE reads it, with t
 * \d{1,16}(\.\d*)? and a payload that is a canonical $ODOM line: the frame and its
 * decoded numbers in one call. Anything else (another stream, an escape, a torn line)
 * gives None and goes the general way. */
static PyObject *odo_log_line(PyObject *module, PyObject *arg)
{
    (void)module;
    char *s;
    Py_ssize_t n;
    if (PyBytes_AsStringAndSize(arg, &s, &n) < 0)
        return NULL;
    if (n < 1 || s[n - 1] != '\n')
        Py_RETURN_NONE;
    Py_ssize_t end = n - 1;
    if (end > 0 && s[end - 1] == '\r')
        end--;
    Py_ssize_t i = 0;
    while (i < end && s[i] >= '0' && s[i] <= '9')
        i++;
    if (i == 0 || i > 16)
        Py_RETURN_NONE;
    if (i < end && s[i] == '.') {
        i++;
        while (i < end && s[i] >= '0' && s[i] <= '9')
            i++;
    }
    Py_ssize_t ts_end = i;
    if (end - i < 5 || memcmp(s + i, " odo ", 5) != 0)
        Py_RETURN_NONE;
    const char *payload = s + i + 5;
    unsigned long long t_ms;
    double t, vl, vr;
    /* The canonical form admits only printable bytes and no backslash (no escapes). */
    int ok = parse_odom(payload, end - (i + 5), &t_ms, &vl, &vr);
    if (ok > 0)
        ok = parse_double(s, 0, ts_end, &t);
    if (ok < 0)
        return NULL;
    if (!ok)
        Py_RETURN_NONE;
    PyObject *ms = PyLong_FromUnsignedLongLong(t_ms);
    if (!ms)
        return NULL;
    return Py_BuildValue("(dNdd)", t, ms, vl, vr);
}

/* ---- the pose object -------------------------------------------------------------- */

static PyObject *s_t, *s_lat, *s_lon, *s_x, *s_y, *s_yaw, *s_heading, *s_cov, *s_calibrated,
    *s_fix_age;

typedef struct {
    char buf[8192]; /* 19 numbers of at most ~330 characters (%.9f of 1.8e308) */
    Py_ssize_t len;
} Out;

static int put(Out *o, const char *text)
{
    size_t k = strlen(text);
    if (o->len + (Py_ssize_t)k >= (Py_ssize_t)sizeof o->buf) {
        PyErr_SetString(PyExc_OverflowError, "pose too long for the fast encoder");
        return -1;
    }
    memcpy(o->buf + o->len, text, k);
    o->len += (Py_ssize_t)k;
    return 0;
}

/* '%.<prec><code>' % value, through the function Python's %-format calls. */
static int put_number(Out *o, PyObject *value, char code, int prec)
{
    double v = PyFloat_AsDouble(value);
    if (v == -1.0 && PyErr_Occurred())
        return -1;
    char *text = PyOS_double_to_string(v, code, prec, 0, NULL);
    if (!text)
        return -1;
    int rc = put(o, text);
    PyMem_Free(text);
    return rc;
}

static int put_attr_number(Out *o, PyObject *pose, PyObject *name, char code, int prec)
{
    PyObject *v = PyObject_GetAttr(pose, name);
    if (!v)
        return -1;
    int rc = put_number(o, v, code, prec);
    Py_DECREF(v);
    return rc;
}

static PyObject *encode_pose(PyObject *module, PyObject *const *args, Py_ssize_t nargs)
{
    (void)module;
    if (nargs < 1 || nargs > 2) {
        PyErr_SetString(PyExc_TypeError, "encode_pose(pose, newline=False)");
        return NULL;
    }
    PyObject *p = args[0];
    int newline = 0;
    if (nargs == 2 && (newline = PyObject_IsTrue(args[1])) < 0)
        return NULL;
    Out o;
    o.len = 0;
    PyObject *cov = NULL, *fast = NULL;
    if (put(&o, "{\"t\": ") < 0 || put_attr_number(&o, p, s_t, 'f', 6) < 0 ||
        put(&o, ", \"lat\": ") < 0 || put_attr_number(&o, p, s_lat, 'f', 9) < 0 ||
        put(&o, ", \"lon\": ") < 0 || put_attr_number(&o, p, s_lon, 'f', 9) < 0 ||
        put(&o, ", \"x\": ") < 0 || put_attr_number(&o, p, s_x, 'f', 4) < 0 ||
        put(&o, ", \"y\": ") < 0 || put_attr_number(&o, p, s_y, 'f', 4) < 0 ||
        put(&o, ", \"yaw\": ") < 0 || put_attr_number(&o, p, s_yaw, 'f', 6) < 0 ||
        put(&o, ", \"heading\": ") < 0 || put_attr_number(&o, p, s_heading, 'f', 4) < 0 ||
        put(&o, ", \"cov\": [") < 0)
        return NULL;
    cov = PyObject_GetAttr(p, s_cov);
    if (!cov)
        return NULL;
    fast = PySequence_Fast(cov, "cov must be a sequence of 9 numbers");
    Py_DECREF(cov);
    if (!fast)
        return NULL;
    if (PySequence_Fast_GET_SIZE(fast) != 9) {
        Py_DECREF(fast);
        PyErr_SetString(PyExc_TypeError, "cov must be a sequence of 9 numbers");
        return NULL;
    }
    PyObject **items = PySequence_Fast_ITEMS(fast);
    for (int i = 0; i < 9; i++) {
        if ((i && put(&o, ", ") < 0) || put_number(&o, items[i], 'g', 6) < 0) {
            Py_DECREF(fast);
            return NULL;
        }
    }
    Py_DECREF(fast);
    PyObject *cal = PyObject_GetAttr(p, s_calibrated);
    if (!cal)
        return NULL;
    int truth = PyObject_IsTrue(cal);
    Py_DECREF(cal);
    if (truth < 0 || put(&o, truth ? "], \"calibrated\": true, \"fix_age\": " :
                                     "], \"calibrated\": false, \"fix_age\": ") < 0)
        return NULL;
    PyObject *age = PyObject_GetAttr(p, s_fix_age);
    if (!age)
        return NULL;
    int rc = age == Py_None ? put(&o, "null") : put_number(&o, age, 'f', 3);
    Py_DECREF(age);
    if (rc < 0 || put(&o, newline ? "}\n" : "}") < 0)
        return NULL;
    return PyBytes_FromStringAndSize(o.buf, o.len);
}

static PyMethodDef methods[] = {
    {"canonical_odom", (PyCFunction)canonical_odom, METH_O,
     "(t_ms, v_left, v_right) of a canonical $ODOM line with a right checksum, else None."},
    {"odo_log_line", (PyCFunction)odo_log_line, METH_O,
     "(t, t_ms, v_left, v_right) of a raw-log line holding a canonical $ODOM frame, else "
     "None."},
    {"encode_pose", (PyCFunction)(void (*)(void))encode_pose, METH_FASTCALL,
     "The pose object as bytes; with newline, the line of a JSON-lines file."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module_def = {
    PyModuleDef_HEAD_INIT, "_fastcodec", "Compiled per-sample codecs (optional).", -1, methods,
    NULL, NULL, NULL, NULL,
};

PyMODINIT_FUNC PyInit__fastcodec(void)
{
    struct {
        PyObject **slot;
        const char *name;
    } names[] = {
        {&s_t, "t"},     {&s_lat, "lat"}, {&s_lon, "lon"},         {&s_x, "x"},
        {&s_y, "y"},     {&s_yaw, "yaw"}, {&s_heading, "heading"}, {&s_cov, "cov"},
        {&s_calibrated, "calibrated"},    {&s_fix_age, "fix_age"},
    };
    for (size_t i = 0; i < sizeof names / sizeof names[0]; i++) {
        *names[i].slot = PyUnicode_InternFromString(names[i].name);
        if (!*names[i].slot)
            return NULL;
    }
    return PyModule_Create(&module_def);
}
