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
#include <float.h>
#include <math.h>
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

static const double POW10[23] = {1e0,  1e1,  1e2,  1e3,  1e4,  1e5,  1e6,  1e7,
                                  1e8,  1e9,  1e10, 1e11, 1e12, 1e13, 1e14, 1e15,
                                  1e16, 1e17, 1e18, 1e19, 1e20, 1e21, 1e22};

/* float() of s[a:b] when it is [-+]?d+[.d*] with at most 15 digits: N / 10^k with N and
 * 10^k both exact doubles, so the one correctly rounded division is the correctly rounded
 * value, as float() gives it (Clinger's fast path). 1 on success, 0 to go the long way. */
static int parse_short_decimal(const char *s, Py_ssize_t a, Py_ssize_t b, double *out)
{
#if FLT_EVAL_METHOD == 0 /* no excess precision (x87) to round twice */
    Py_ssize_t i = a;
    int neg = 0;
    if (i < b && (s[i] == '-' || s[i] == '+'))
        neg = s[i++] == '-';
    long long n = 0;
    int digits = 0, frac = -1;
    for (; i < b; i++) {
        char c = s[i];
        if (c >= '0' && c <= '9') {
            if (++digits > 15)
                return 0;
            n = n * 10 + (c - '0');
            if (frac >= 0)
                frac++;
        } else if (c == '.' && frac < 0) {
            frac = 0;
        } else {
            return 0;
        }
    }
    if (digits == 0)
        return 0;
    double v = (double)n / POW10[frac < 0 ? 0 : frac];
    *out = neg ? -v : v;
    return 1;
#else
    (void)s, (void)a, (void)b, (void)out;
    return 0;
#endif
}

/* float() of s[a:b]: the short decimal above, or a NUL-terminated copy through
 * PyOS_string_to_double. 1 on success, 0 when it is not a number, -1 on an error
 * (memory). */
static int parse_double(const char *s, Py_ssize_t a, Py_ssize_t b, double *out)
{
    if (parse_short_decimal(s, a, b, out))
        return 1;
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

/* The head of a raw-log line, "<t> <sss> <payload>\n" (or \r\n), t \d{1,16}(\.\d*)?
 * and sss its stream's three bytes: what both fast paths below read before their
 * payload. */
typedef struct {
    char *s;            /* the line's bytes */
    Py_ssize_t end;     /* the line end (before \r\n) */
    Py_ssize_t payload; /* where the payload starts, after "<t> <sss> " */
    const char *stream; /* the stream name's three bytes */
    double t;           /* the timestamp */
} LogHead;

/* 1 with *h filled, 0 if the line has no such head, -1 with an exception set if it is
 * not bytes (or no memory). */
static int log_head(PyObject *arg, LogHead *h)
{
    char *s;
    Py_ssize_t n;
    if (PyBytes_AsStringAndSize(arg, &s, &n) < 0)
        return -1;
    if (n < 1 || s[n - 1] != '\n')
        return 0;
    Py_ssize_t e = n - 1;
    if (e > 0 && s[e - 1] == '\r')
        e--;
    Py_ssize_t i = 0;
    while (i < e && s[i] >= '0' && s[i] <= '9')
        i++;
    if (i == 0 || i > 16)
        return 0;
    if (i < e && s[i] == '.') {
        i++;
        while (i < e && s[i] >= '0' && s[i] <= '9')
            i++;
    }
    if (e - i < 5 || s[i] != ' ' || s[i + 4] != ' ')
        return 0;
    int ok = parse_double(s, 0, i, &h->t);
    if (ok <= 0)
        return ok;
    h->s = s;
    h->end = e;
    h->stream = s + i + 1;
    h->payload = i + 5;
    return 1;
}

/* ---- a raw-log line of a canonical $ODOM frame ------------------------------------ */

/* "<t> odo <payload>\n" (or \r\n) as recording/rawlog.py's _LINE reads it, with a
 * payload that is a canonical $ODOM line: the frame and its decoded numbers in one call.
 * Anything else (another stream, an escape, a torn line) gives None and goes the
 * general way. */
static PyObject *odo_log_line(PyObject *module, PyObject *arg)
{
    (void)module;
    LogHead h;
    int head = log_head(arg, &h);
    if (head <= 0)
        return head < 0 ? NULL : Py_NewRef(Py_None);
    if (memcmp(h.stream, "odo", 3) != 0)
        Py_RETURN_NONE;
    unsigned long long t_ms;
    double vl, vr;
    /* The canonical form admits only printable bytes and no backslash (no escapes). */
    int ok = parse_odom(h.s + h.payload, h.end - h.payload, &t_ms, &vl, &vr);
    if (ok < 0)
        return NULL;
    if (!ok)
        Py_RETURN_NONE;
    PyObject *ms = PyLong_FromUnsignedLongLong(t_ms);
    if (!ms)
        return NULL;
    return Py_BuildValue("(dNdd)", h.t, ms, vl, vr);
}

/* ---- any raw-log line of a plain frame ------------------------------------------------ */

static PyObject *s_gps, *s_odo, *s_ctl;

/* "<t> <stream> <payload>\n" (or \r\n) as recording/rawlog.py's _LINE reads it, with a
 * payload of printable bytes and no backslash (no escapes to undo): (t, stream, payload),
 * the fields of its Frame. Anything else (an escape, a comment, a bad or torn line) gives
 * None and goes through LineReader, which diagnoses and counts it. */
static PyObject *log_line(PyObject *module, PyObject *arg)
{
    (void)module;
    LogHead h;
    int head = log_head(arg, &h);
    if (head <= 0)
        return head < 0 ? NULL : Py_NewRef(Py_None);
    PyObject *stream;
    if (memcmp(h.stream, "gps", 3) == 0)
        stream = s_gps;
    else if (memcmp(h.stream, "odo", 3) == 0)
        stream = s_odo;
    else if (memcmp(h.stream, "ctl", 3) == 0)
        stream = s_ctl;
    else
        Py_RETURN_NONE;
    for (Py_ssize_t k = h.payload; k < h.end; k++) {
        unsigned char c = (unsigned char)h.s[k];
        if (c < 0x20 || c > 0x7e || c == '\\')
            Py_RETURN_NONE;
    }
    return Py_BuildValue("(dOy#)", h.t, stream, h.s + h.payload, h.end - h.payload);
}

/* ---- the pose object -------------------------------------------------------------- */

static PyObject *s_t, *s_lat, *s_lon, *s_x, *s_y, *s_yaw, *s_heading, *s_cov, *s_calibrated,
    *s_fix_age;

typedef struct {
    char buf[8192]; /* 19 numbers of at most ~330 characters (%.9f of 1.8e308) */
    Py_ssize_t len;
} Out;

/* ``k`` bytes of ``text``; put() a NUL-terminated text, PUT_LIT a literal (its length
 * known at compile time: a pose is ~35 pieces, and strlen was a percent of a replay). */
static int put_n(Out *o, const char *text, size_t k)
{
    if (o->len + (Py_ssize_t)k >= (Py_ssize_t)sizeof o->buf) {
        PyErr_SetString(PyExc_OverflowError, "pose too long for the fast encoder");
        return -1;
    }
    memcpy(o->buf + o->len, text, k);
    o->len += (Py_ssize_t)k;
    return 0;
}

static int put(Out *o, const char *text)
{
    return put_n(o, text, strlen(text));
}

#define PUT_LIT(o, lit) put_n((o), (lit), sizeof(lit) - 1)

/* Exact decimal printing without dtoa, for the numbers a pose holds. A finite double is
 * m·2^e exactly (m < 2^53), so |v|·10^p = m·5^p·2^(e+p), and m·5^p fits in 128 bits for
 * p ≤ 25: the integer nearest to it, ties to even, is computed exactly, which is what
 * dtoa's correctly rounded result is. Outside that range (non-finite, huge, or more than
 * 25 decimals needed) the caller goes through PyOS_double_to_string. */

static const unsigned long long POW5[26] = {
    1ULL, 5ULL, 25ULL, 125ULL, 625ULL, 3125ULL, 15625ULL, 78125ULL, 390625ULL,
    1953125ULL, 9765625ULL, 48828125ULL, 244140625ULL, 1220703125ULL, 6103515625ULL,
    30517578125ULL, 152587890625ULL, 762939453125ULL, 3814697265625ULL,
    19073486328125ULL, 95367431640625ULL, 476837158203125ULL, 2384185791015625ULL,
    11920928955078125ULL, 59604644775390625ULL, 298023223876953125ULL,
};

/* round(a·10^p), ties to even, for finite a ≥ 0 and 0 ≤ p ≤ 25: 1 and *out when the
 * result is below 2^63, else 0. */
static int scaled_round(double a, int p, unsigned long long *out)
{
    if (a == 0.0) {
        *out = 0;
        return 1;
    }
    /* a = m·2^e from its bits (not frexp and ldexp: two library calls per number); for
     * a normal number m is frexp's mantissa times 2^53, the same integer. */
    unsigned long long bits;
    memcpy(&bits, &a, sizeof bits);
    int field = (int)((bits >> 52) & 0x7ff);
    unsigned long long m = bits & ((1ULL << 52) - 1);
    int e = field ? field - 1075 : -1074;
    if (field)
        m |= 1ULL << 52;
    unsigned __int128 x = (unsigned __int128)m * POW5[p];
    int sh = e + p; /* a·10^p = x·2^sh */
    unsigned __int128 q;
    if (sh >= 0) {
        if (sh > 10)
            return 0;
        q = x << sh;
    } else if (sh < -120) {
        q = 0; /* x < 2^112: below half a unit */
    } else {
        int k = -sh;
        q = x >> k;
        unsigned __int128 r = x - (q << k), half = (unsigned __int128)1 << (k - 1);
        if (r > half || (r == half && (q & 1)))
            q++;
    }
    if (q >> 63)
        return 0;
    *out = (unsigned long long)q;
    return 1;
}

/* The decimal digits of n into d (no terminator); their count. */
static int digits_of(unsigned long long n, char *d)
{
    char tmp[24];
    int k = 0;
    do {
        tmp[k++] = (char)('0' + n % 10);
        n /= 10;
    } while (n);
    for (int i = 0; i < k; i++)
        d[i] = tmp[k - 1 - i];
    return k;
}

/* '%.<p>f' % v: the text's length (> 0) and the text in buf, or 0 to fall back. */
static int format_f(double v, int p, char *buf)
{
    unsigned long long n;
    if (!isfinite(v) || p > 25 || !scaled_round(fabs(v), p, &n))
        return 0;
    char d[24];
    int k = digits_of(n, d), i = 0, j = 0;
    if (signbit(v))
        buf[i++] = '-';
    if (k <= p) { /* 0.00ddd */
        buf[i++] = '0';
        buf[i++] = '.';
        for (int z = 0; z < p - k; z++)
            buf[i++] = '0';
    } else {
        for (; j < k - p; j++)
            buf[i++] = d[j];
        buf[i++] = '.';
    }
    for (; j < k; j++)
        buf[i++] = d[j];
    buf[i] = '\0';
    return i;
}

/* '%.6g' % v: the text's length (> 0) and the text in buf, or 0 to fall back. */
static int format_g6(double v, char *buf)
{
    int i = 0;
    if (!isfinite(v))
        return 0;
    if (signbit(v))
        buf[i++] = '-';
    double a = fabs(v);
    if (a == 0.0) {
        buf[i++] = '0';
        buf[i] = '\0';
        return i;
    }
    /* The decimal exponent x of the value rounded to 6 digits: 10^5 ≤ round(a·10^(5−x)) <
     * 10^6; log10 is only the first guess. */
    int x = (int)floor(log10(a));
    unsigned long long n = 0;
    for (int tries = 0;; tries++) {
        if (tries > 3 || 5 - x < 0 || 5 - x > 25 || !scaled_round(a, 5 - x, &n))
            return 0;
        if (n >= 1000000ULL)
            x++;
        else if (n < 100000ULL)
            x--;
        else
            break;
    }
    char d[8];
    digits_of(n, d); /* six digits */
    int last = 5;
    while (last > 0 && d[last] == '0')
        last--; /* no trailing zeros, as %g without '#' */
    if (x < -4) { /* d.ddddde-XX */
        buf[i++] = d[0];
        if (last > 0) {
            buf[i++] = '.';
            for (int j = 1; j <= last; j++)
                buf[i++] = d[j];
        }
        int ex = -x;
        buf[i++] = 'e';
        buf[i++] = '-';
        if (ex < 10)
            buf[i++] = '0';
        i += digits_of((unsigned long long)ex, buf + i);
    } else if (x < 0) { /* 0.000dddddd */
        buf[i++] = '0';
        buf[i++] = '.';
        for (int z = 0; z < -x - 1; z++)
            buf[i++] = '0';
        for (int j = 0; j <= last; j++)
            buf[i++] = d[j];
    } else { /* ddd.ddd, x ≤ 5 */
        for (int j = 0; j <= x; j++)
            buf[i++] = d[j];
        if (last > x) {
            buf[i++] = '.';
            for (int j = x + 1; j <= last; j++)
                buf[i++] = d[j];
        }
    }
    buf[i] = '\0';
    return i;
}

/* '%.<prec><code>' % value ('f', or 'g' with prec 6), exactly as Python's %-format prints
 * it: the fast exact path above, else the function Python's %-format calls. */
static int put_number(Out *o, PyObject *value, char code, int prec)
{
    double v = PyFloat_AsDouble(value);
    if (v == -1.0 && PyErr_Occurred())
        return -1;
    char fast[64];
    int k = code == 'f' ? format_f(v, prec, fast) : prec == 6 ? format_g6(v, fast) : 0;
    if (k > 0)
        return put_n(o, fast, (size_t)k);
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
    if (PUT_LIT(&o, "{\"t\": ") < 0 || put_attr_number(&o, p, s_t, 'f', 6) < 0 ||
        PUT_LIT(&o, ", \"lat\": ") < 0 || put_attr_number(&o, p, s_lat, 'f', 9) < 0 ||
        PUT_LIT(&o, ", \"lon\": ") < 0 || put_attr_number(&o, p, s_lon, 'f', 9) < 0 ||
        PUT_LIT(&o, ", \"x\": ") < 0 || put_attr_number(&o, p, s_x, 'f', 4) < 0 ||
        PUT_LIT(&o, ", \"y\": ") < 0 || put_attr_number(&o, p, s_y, 'f', 4) < 0 ||
        PUT_LIT(&o, ", \"yaw\": ") < 0 || put_attr_number(&o, p, s_yaw, 'f', 6) < 0 ||
        PUT_LIT(&o, ", \"heading\": ") < 0 || put_attr_number(&o, p, s_heading, 'f', 4) < 0 ||
        PUT_LIT(&o, ", \"cov\": [") < 0)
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
        if ((i && PUT_LIT(&o, ", ") < 0) || put_number(&o, items[i], 'g', 6) < 0) {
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
    if (truth < 0 || (truth ? PUT_LIT(&o, "], \"calibrated\": true, \"fix_age\": ")
                            : PUT_LIT(&o, "], \"calibrated\": false, \"fix_age\": ")) < 0)
        return NULL;
    PyObject *age = PyObject_GetAttr(p, s_fix_age);
    if (!age)
        return NULL;
    int rc = age == Py_None ? PUT_LIT(&o, "null") : put_number(&o, age, 'f', 3);
    Py_DECREF(age);
    if (rc < 0 || (newline ? PUT_LIT(&o, "}\n") : PUT_LIT(&o, "}")) < 0)
        return NULL;
    return PyBytes_FromStringAndSize(o.buf, o.len);
}

/* The NMEA XOR checksum of a bytes-like object (checksum.xor_checksum_py): every GPS
 * line's, where the Python version folds a big integer. */
static PyObject *xor_checksum(PyObject *self, PyObject *arg)
{
    (void)self;
    Py_buffer b;
    if (PyObject_GetBuffer(arg, &b, PyBUF_SIMPLE) < 0)
        return NULL;
    const unsigned char *p = b.buf;
    unsigned x = 0;
    for (Py_ssize_t i = 0; i < b.len; i++)
        x ^= p[i];
    PyBuffer_Release(&b);
    return PyLong_FromUnsignedLong(x);
}

static PyMethodDef methods[] = {
    {"xor_checksum", (PyCFunction)xor_checksum, METH_O,
     "XOR of all bytes of a bytes-like object (the NMEA checksum)."},
    {"canonical_odom", (PyCFunction)canonical_odom, METH_O,
     "(t_ms, v_left, v_right) of a canonical $ODOM line with a right checksum, else None."},
    {"log_line", (PyCFunction)log_line, METH_O,
     "log_line(line): (t, stream, payload) of a raw-log line of a plain frame, else None."},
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
        {&s_gps, "gps"}, {&s_odo, "odo"}, {&s_ctl, "ctl"},
    };
    for (size_t i = 0; i < sizeof names / sizeof names[0]; i++) {
        *names[i].slot = PyUnicode_InternFromString(names[i].name);
        if (!*names[i].slot)
            return NULL;
    }
    return PyModule_Create(&module_def);
}
