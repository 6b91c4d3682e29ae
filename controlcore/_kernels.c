/* The compiled form of the control tick's and the simulated plant's arithmetic; the numpy functions of
 * controlcore (kinematics, dynamics, dmp, admittance, pdg) are the readable reference, and
 * tests/test_kernels.py holds the kernels to it within rounding tolerances.
 *
 * Why C: a CPython interpreter spends about 100 instructions on each float operation and numpy about 1 us on
 * each call on a 4-vector, while the tick and the plant's five 2 ms steps per period work on 4-vectors only.
 * One function per step of a law, on one sample: kinematics.md's IK, J_D (sec. 4.2, 5), adj(J_D), det J_D
 * and the OTS angles (sec. 7-8), forward kinematics' Newton loop, the DMP's and H's zero-order-hold step, the
 * admittance coupling and error, the evader's look-ahead, PD+G, and the plant's implicit Euler step.
 *
 * The geometry enters as the 11-float tuple Geometry._scalars:
 *     (a_x0, b_x0, b_y0, c_x0, c_y0, d_s, p_ax, p_bx, p_by, p_cx, p_cy)   [m]
 * and the body as BodyParams._scalars (mass, CoM x3, inertias x3).
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>

typedef struct {
    double ax0, bx0, by0, cx0, cy0, ds, pax, pbx, pby, pcx, pcy;
} geom_t;

static const double RAD_TO_DEG = 180.0 / 3.14159265358979323846; /* math.degrees' factor */

static int parse_doubles(PyObject *const *args, Py_ssize_t n, double *out)
{
    for (Py_ssize_t i = 0; i < n; i++) {
        out[i] = PyFloat_AsDouble(args[i]);
        if (out[i] == -1.0 && PyErr_Occurred())
            return -1;
    }
    return 0;
}

static int parse_geom(PyObject *obj, geom_t *g)
{
    if (!PyTuple_Check(obj) || PyTuple_GET_SIZE(obj) != 11) {
        PyErr_SetString(PyExc_TypeError, "the geometry must be Geometry._scalars, a tuple of 11 floats");
        return -1;
    }
    return parse_doubles(&PyTuple_GET_ITEM(obj, 0), 11, &g->ax0);
}

static int parse_pose_geom(PyObject *const *args, Py_ssize_t nargs, double *y, geom_t *g)
{
    if (nargs != 5) {
        PyErr_SetString(PyExc_TypeError, "expected (y0, y1, y2, y3, geometry scalars)");
        return -1;
    }
    if (parse_doubles(args, 4, y) < 0)
        return -1;
    return parse_geom(args[4], g);
}

/* J_D's rows at one pose: for each UPS limb (v_x, v_z, (r x v)_y, (r x v) . n) and for the RPU limb
 * (v_x, v_z, 0, 0), with v the unit limb vector z_i = d_i / q_i (q gets the lengths [m]) or, when q is NULL,
 * the limb vector d_i itself. */
static void jd_rows(const double *y, const geom_t *g, double *q, double m[4][4])
{
    double y0 = y[0], y1 = y[1];
    double ct = cos(y[2]), st = sin(y[2]), cp = cos(y[3]), sp = sin(y[3]);
    double px[3] = {g->pax, g->pbx, g->pcx}, py[3] = {0.0, g->pby, g->pcy};
    double bx[3] = {g->ax0, g->bx0, g->cx0}, by[3] = {0.0, g->by0, g->cy0};
    for (int i = 0; i < 3; i++) {
        /* limb A has no y offsets: its expressions are those of kinematics.md without the zero terms */
        double u = i == 0 ? px[i] * cp : px[i] * cp - py[i] * sp;
        double ry = i == 0 ? px[i] * sp : px[i] * sp + py[i] * cp;
        double rx = u * ct, rz = -u * st;
        double vx = y0 + rx - bx[i], vy = i == 0 ? ry : ry - by[i], vz = y1 + rz;
        if (q != NULL) {
            q[i] = sqrt(vx * vx + vy * vy + vz * vz);
            double inv = 1.0 / q[i];
            vx = vx * inv;
            vy = vy * inv;
            vz = vz * inv;
        }
        m[i][0] = vx;
        m[i][1] = vz;
        m[i][2] = rz * vx - rx * vz;
        m[i][3] = (ry * vz - rz * vy) * st + (rx * vy - ry * vx) * ct;
    }
    double dx = y0 - g->ds;
    if (q != NULL) {
        q[3] = sqrt(dx * dx + y1 * y1);
        m[3][0] = dx / q[3];
        m[3][1] = y1 / q[3];
    } else {
        m[3][0] = dx;
        m[3][1] = y1;
    }
    m[3][2] = 0.0;
    m[3][3] = 0.0;
}

/* Rows 2 and 3 (theta, psi) of adj(J_D) and det J_D, with J_D[3][2] = J_D[3][3] = 0: every minor from the
 * 2x2 determinants of two of the first three rows. */
static double adj_rows23_det(double m[4][4], double *a, double *b)
{
    double a0 = m[0][0], a1 = m[0][1], a2 = m[0][2], a3 = m[0][3];
    double b0 = m[1][0], b1 = m[1][1], b2 = m[1][2], b3 = m[1][3];
    double c0 = m[2][0], c1 = m[2][1], c2 = m[2][2], c3 = m[2][3];
    double d0 = m[3][0], d1 = m[3][1];
    double x01 = b0 * c1 - b1 * c0, x02 = b0 * c2 - b2 * c0, x03 = b0 * c3 - b3 * c0;
    double x12 = b1 * c2 - b2 * c1, x13 = b1 * c3 - b3 * c1, x23 = b2 * c3 - b3 * c2;
    double u02 = a0 * c2 - a2 * c0, u03 = a0 * c3 - a3 * c0, u12 = a1 * c2 - a2 * c1, u13 = a1 * c3 - a3 * c1;
    double w02 = a0 * b2 - a2 * b0, w03 = a0 * b3 - a3 * b0, w12 = a1 * b2 - a2 * b1, w13 = a1 * b3 - a3 * b1;
    if (a != NULL) {
        a[0] = d0 * x13 - d1 * x03;
        a[1] = -(d0 * u13 - d1 * u03);
        a[2] = d0 * w13 - d1 * w03;
        a[3] = -(a0 * x13 - a1 * x03 + a3 * x01);
        b[0] = -(d0 * x12 - d1 * x02);
        b[1] = d0 * u12 - d1 * u02;
        b[2] = -(d0 * w12 - d1 * w02);
        b[3] = a0 * x12 - a1 * x02 + a2 * x01;
    }
    return -d0 * (a1 * x23 - a2 * x13 + a3 * x12) + d1 * (a0 * x23 - a2 * x03 + a3 * x02);
}

/* The six OTS pairs in the order 12 13 14 23 24 34. */
static const int PAIR_I[6] = {0, 0, 0, 1, 1, 2}, PAIR_J[6] = {1, 2, 3, 2, 3, 3};

/* Omega_min alone [deg]: IK, J_D and rows 2, 3 of its adjugate fused.  J_D's rows enter unnormalised (the
 * limb vectors d_i, not z_i = d_i / q_i): that scales the OTS (a_i, b_i) by q_i > 0 and leaves every angle
 * as it is; each column's sign is dropped too (the folding into [0, 90] deg takes |cross| and |dot|).  A
 * pure-translation OTS (a zero column) makes Omega 0 whichever pair it is in. */
static double omega_min(const double *y, const geom_t *g)
{
    double m[4][4];
    jd_rows(y, g, NULL, m);
    double p[4], r[4];
    /* the (theta, psi) rows of adj(J_D); |cross| and |dot| below fold their columns' signs */
    adj_rows23_det(m, p, r);
    for (int k = 0; k < 4; k++)
        if (p[k] == 0.0 && r[k] == 0.0)
            return 0.0;
    /* the smallest angle is the smallest |cross| / |dot|, compared cross-multiplied; one atan2 */
    double best_c = 1.0, best_d = 0.0;
    for (int k = 0; k < 6; k++) {
        int i = PAIR_I[k], j = PAIR_J[k];
        double c = fabs(p[i] * r[j] - r[i] * p[j]), d = fabs(p[i] * p[j] + r[i] * r[j]);
        if (c * best_d < best_c * d) {
            best_c = c;
            best_d = d;
        }
    }
    return atan2(best_c, best_d) * RAD_TO_DEG;
}

static double det_of(double m[4][4])
{
    return adj_rows23_det(m, NULL, NULL);
}

/* m x = r for a 4x4 system by Gaussian elimination with partial pivoting (the first largest |entry| of
 * its column); returns -1 when a pivot is exactly 0. */
static int solve4(double m[4][4], const double *r, double *x)
{
    double a[4][5];
    for (int i = 0; i < 4; i++) {
        for (int j = 0; j < 4; j++)
            a[i][j] = m[i][j];
        a[i][4] = r[i];
    }
    for (int col = 0; col < 3; col++) {
        int p = col;
        double best = fabs(a[col][col]);
        for (int i = col + 1; i < 4; i++)
            if (fabs(a[i][col]) > best) {
                p = i;
                best = fabs(a[i][col]);
            }
        if (best == 0.0)
            return -1;
        if (p != col)
            for (int j = col; j < 5; j++) {
                double t = a[col][j];
                a[col][j] = a[p][j];
                a[p][j] = t;
            }
        double inv = 1.0 / a[col][col];
        for (int i = col + 1; i < 4; i++) {
            double f = a[i][col] * inv;
            for (int j = col + 1; j < 5; j++)
                a[i][j] = a[i][j] - f * a[col][j];
        }
    }
    if (a[3][3] == 0.0)
        return -1;
    x[3] = a[3][4] / a[3][3];
    x[2] = (a[2][4] - a[2][3] * x[3]) / a[2][2];
    x[1] = (a[1][4] - a[1][2] * x[2] - a[1][3] * x[3]) / a[1][1];
    x[0] = (a[0][4] - a[0][1] * x[1] - a[0][2] * x[2] - a[0][3] * x[3]) / a[0][0];
    return 0;
}

/* ---- conversions ---------------------------------------------------------------------------------- */

static PyObject *list_of(const double *v, Py_ssize_t n)
{
    PyObject *out = PyList_New(n);
    if (out == NULL)
        return NULL;
    for (Py_ssize_t i = 0; i < n; i++) {
        PyObject *f = PyFloat_FromDouble(v[i]);
        if (f == NULL) {
            Py_DECREF(out);
            return NULL;
        }
        PyList_SET_ITEM(out, i, f);
    }
    return out;
}

static PyObject *rows_of(double m[4][4])
{
    PyObject *out = PyList_New(4);
    if (out == NULL)
        return NULL;
    for (int i = 0; i < 4; i++) {
        PyObject *row = list_of(m[i], 4);
        if (row == NULL) {
            Py_DECREF(out);
            return NULL;
        }
        PyList_SET_ITEM(out, i, row);
    }
    return out;
}

/* n floats from a sequence of exactly n numbers */
static int read_vector(PyObject *obj, Py_ssize_t n, double *out, const char *what)
{
    PyObject *seq = PySequence_Fast(obj, what);
    if (seq == NULL)
        return -1;
    if (PySequence_Fast_GET_SIZE(seq) != n) {
        Py_DECREF(seq);
        PyErr_Format(PyExc_ValueError, "%s must have %zd entries", what, n);
        return -1;
    }
    int rc = parse_doubles(PySequence_Fast_ITEMS(seq), n, out);
    Py_DECREF(seq);
    return rc;
}

static int read_matrix(PyObject *obj, double m[4][4])
{
    PyObject *seq = PySequence_Fast(obj, "J_D must be 4 rows of 4 numbers");
    if (seq == NULL)
        return -1;
    if (PySequence_Fast_GET_SIZE(seq) != 4) {
        Py_DECREF(seq);
        PyErr_SetString(PyExc_ValueError, "J_D must be 4 rows of 4 numbers");
        return -1;
    }
    for (int i = 0; i < 4; i++)
        if (read_vector(PySequence_Fast_GET_ITEM(seq, i), 4, m[i], "a row of J_D") < 0) {
            Py_DECREF(seq);
            return -1;
        }
    Py_DECREF(seq);
    return 0;
}

/* ---- kinematics (Python functions) ---------------------------------------------------------------- */

static PyObject *py_ik_jd(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    double y[4], q[4], jd[4][4];
    geom_t g;
    if (parse_pose_geom(args, nargs, y, &g) < 0)
        return NULL;
    jd_rows(y, &g, q, jd);
    PyObject *ql = list_of(q, 4), *rows = ql == NULL ? NULL : rows_of(jd);
    if (rows == NULL) {
        Py_XDECREF(ql);
        return NULL;
    }
    return Py_BuildValue("(NN)", ql, rows);
}

static PyObject *py_pose_indices(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    double y[4], q[4], jd[4][4], a[4], b[4], om[6];
    geom_t g;
    if (parse_pose_geom(args, nargs, y, &g) < 0)
        return NULL;
    jd_rows(y, &g, q, jd);
    double det = adj_rows23_det(jd, a, b);
    /* a pure-translation OTS (a zero (a, b) column) gives NaN in every pair it is in, and counts as 0 for
     * the minimum; the minimum is the first smallest */
    int zero_col[4];
    for (int k = 0; k < 4; k++)
        zero_col[k] = a[k] == 0.0 && b[k] == 0.0;
    double best = INFINITY;
    int best_k = 0;
    for (int k = 0; k < 6; k++) {
        int i = PAIR_I[k], j = PAIR_J[k];
        double val;
        if (zero_col[i] || zero_col[j]) {
            om[k] = NAN;
            val = 0.0;
        } else {
            om[k] = atan2(fabs(a[i] * b[j] - b[i] * a[j]), fabs(a[i] * a[j] + b[i] * b[j])) * RAD_TO_DEG;
            val = om[k];
        }
        if (val < best) {
            best = val;
            best_k = k;
        }
    }
    PyObject *ql = list_of(q, 4), *rows = ql == NULL ? NULL : rows_of(jd), *oml = rows == NULL ? NULL : list_of(om, 6);
    if (oml == NULL) {
        Py_XDECREF(ql);
        Py_XDECREF(rows);
        return NULL;
    }
    return Py_BuildValue("(NNdNdi)", ql, rows, det, oml, best, best_k);
}

static PyObject *py_det(PyObject *self, PyObject *jd_obj)
{
    double m[4][4];
    if (read_matrix(jd_obj, m) < 0)
        return NULL;
    return PyFloat_FromDouble(det_of(m));
}

/* Forward kinematics' Newton loop (kinematics.forward_kinematics): from the guess y with IK (qk, jd) and the
 * guess's det J_D det0, iterate y -= J_D^-1 (IK(y) - q) until max |IK(y) - q| < tol.  Returns
 * (status, y, qk, jd, det, iterations): status 0 converged (qk and jd None when wrapping the angles by whole
 * turns changed y), 1 a mirror solution, 2 another assembly mode, 3 a singular J_D, 4 no convergence. */
static PyObject *py_fk_newton(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    double qv[4], y[4], qk[4], jd[4][4], det0, tol;
    geom_t g;
    long max_iter;
    if (nargs != 8) {
        PyErr_SetString(PyExc_TypeError, "expected (q, y, qk, jd, det0, geometry scalars, tol_m, max_iter)");
        return NULL;
    }
    if (read_vector(args[0], 4, qv, "q") < 0 || read_vector(args[1], 4, y, "the guess") < 0 ||
        read_vector(args[2], 4, qk, "IK at the guess") < 0 || read_matrix(args[3], jd) < 0 ||
        parse_doubles(&args[4], 1, &det0) < 0 || parse_geom(args[5], &g) < 0 || parse_doubles(&args[6], 1, &tol) < 0)
        return NULL;
    max_iter = PyLong_AsLong(args[7]);
    if (max_iter == -1 && PyErr_Occurred())
        return NULL;
    int status = 4, wrapped = 0;
    long it;
    double det = 0.0;
    for (it = 0; it <= max_iter; it++) {
        double r[4], s[4];
        for (int i = 0; i < 4; i++)
            r[i] = qk[i] - qv[i];
        double worst = fmax(fmax(fabs(r[0]), fabs(r[1])), fmax(fabs(r[2]), fabs(r[3])));
        if (worst < tol) {
            double w2 = remainder(y[2], 2.0 * M_PI), w3 = remainder(y[3], 2.0 * M_PI);
            if (w2 != y[2] || w3 != y[3]) {
                y[2] = w2;
                y[3] = w3;
                wrapped = 1;
            }
            det = det_of(jd);
            if (y[1] <= 0.0 || fabs(y[2]) >= M_PI / 2 || fabs(y[3]) >= M_PI / 2)
                status = 1;
            else if (det * det0 <= 0.0)
                status = 2;
            else
                status = 0;
            break;
        }
        if (it == max_iter)
            break;
        if (solve4(jd, r, s) < 0) {
            status = 3;
            break;
        }
        for (int i = 0; i < 4; i++)
            y[i] = y[i] - s[i];
        if (!(isfinite(y[0]) && isfinite(y[1]) && isfinite(y[2]) && isfinite(y[3])))
            break;
        jd_rows(y, &g, qk, jd);
    }
    PyObject *yl = list_of(y, 4);
    if (yl == NULL)
        return NULL;
    if (status != 0 || wrapped)
        return Py_BuildValue("(iNOOdl)", status, yl, Py_None, Py_None, det, it);
    PyObject *ql = list_of(qk, 4), *rows = ql == NULL ? NULL : rows_of(jd);
    if (rows == NULL) {
        Py_DECREF(yl);
        Py_XDECREF(ql);
        return NULL;
    }
    return Py_BuildValue("(iNNNdl)", status, yl, ql, rows, det, it);
}


/* ---- the control laws' and the plant's 4-vector steps ------------------------------------------------
 * Each is the numpy reference of its module (named in its comment) in plain C on one sample; tests compare
 * them to that reference to rounding. */

#define MAX_DOF 16

/* up to max floats from a sequence; returns its length or -1 */
static Py_ssize_t read_any(PyObject *obj, Py_ssize_t max, double *out, const char *what)
{
    PyObject *seq = PySequence_Fast(obj, what);
    if (seq == NULL)
        return -1;
    Py_ssize_t n = PySequence_Fast_GET_SIZE(seq);
    if (n > max) {
        Py_DECREF(seq);
        PyErr_Format(PyExc_ValueError, "%s must have at most %zd entries", what, max);
        return -1;
    }
    int rc = parse_doubles(PySequence_Fast_ITEMS(seq), n, out);
    Py_DECREF(seq);
    return rc < 0 ? -1 : n;
}

/* dmp.zoh_msd's exact zero-order-hold step of m y'' + d y' + k y = u per DOF (eqs. 1, 5 with eq. 9's
 * M, D, K; eq. 28's H for the admittance):  [y, v] <- Phi [y, v] + Gamma (u + sum(more)).
 * msd_step(coef, y, v, u, *more) with coef = dmp.zoh_coefficients (p00, p01, p10, p11, g0, g1). */
static PyObject *py_msd_step(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    double c[6][MAX_DOF], y[MAX_DOF], v[MAX_DOF], u[MAX_DOF], extra[MAX_DOF];
    if (nargs < 4) {
        PyErr_SetString(PyExc_TypeError, "expected (coef, y, v, u, *more inputs)");
        return NULL;
    }
    if (!PyTuple_Check(args[0]) || PyTuple_GET_SIZE(args[0]) != 6) {
        PyErr_SetString(PyExc_TypeError, "coef must be dmp.zoh_coefficients' tuple of 6 rows");
        return NULL;
    }
    Py_ssize_t n = read_any(args[1], MAX_DOF, y, "the position");
    if (n < 0)
        return NULL;
    for (int k = 0; k < 6; k++)
        if (read_vector(PyTuple_GET_ITEM(args[0], k), n, c[k], "a row of coef") < 0)
            return NULL;
    if (read_vector(args[2], n, v, "the velocity") < 0 || read_vector(args[3], n, u, "the input") < 0)
        return NULL;
    /* u + (more_1 + more_2 + ...): the couplings are summed first (eq. 30), then added to the drive */
    double sum[MAX_DOF];
    for (Py_ssize_t a = 4; a < nargs; a++) {
        if (read_vector(args[a], n, extra, "an input") < 0)
            return NULL;
        for (Py_ssize_t i = 0; i < n; i++)
            sum[i] = a == 4 ? extra[i] : sum[i] + extra[i];
    }
    for (Py_ssize_t i = 0; nargs > 4 && i < n; i++)
        u[i] = u[i] + sum[i];
    double yn[MAX_DOF], vn[MAX_DOF];
    for (Py_ssize_t i = 0; i < n; i++) {
        yn[i] = c[0][i] * y[i] + c[1][i] * v[i] + c[4][i] * u[i];
        vn[i] = c[2][i] * y[i] + c[3][i] * v[i] + c[5][i] * u[i];
    }
    PyObject *yl = list_of(yn, n), *vl = yl == NULL ? NULL : list_of(vn, n);
    if (vl == NULL) {
        Py_XDECREF(yl);
        return NULL;
    }
    return Py_BuildValue("(NN)", yl, vl);
}

/* f_C_adm = J_I^-1 J_D F_H with J_I = I (eq. 27; admittance.coupling) */
static PyObject *py_matvec4(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    double m[4][4], x[4], out[4];
    if (nargs != 2) {
        PyErr_SetString(PyExc_TypeError, "expected (m, x)");
        return NULL;
    }
    if (read_matrix(args[0], m) < 0 || read_vector(args[1], 4, x, "the vector") < 0)
        return NULL;
    /* each row's products summed as (0 + 2) + (1 + 3), the order of the 4-wide SIMD sum numpy's matmul
     * runs for the reference, so that the two agree to the bit */
    for (int i = 0; i < 4; i++)
        out[i] = (m[i][0] * x[0] + m[i][2] * x[2]) + (m[i][1] * x[1] + m[i][3] * x[3]);
    return list_of(out, 4);
}

/* The generalized force W = (f_x, f_z, m . e_y, m . n) of a wrench (f; m about Om) given in {M}, rotated into
 * {F} by R = Ry(theta) Rz(psi) (dynamics.platform_wrench_to_pose); n . R m = e_z . m. */
static void wrench_to_pose(const double *w, double theta, double psi, double *out)
{
    double ct = cos(theta), st = sin(theta), cp = cos(psi), sp = sin(psi);
    out[0] = ct * cp * w[0] - ct * sp * w[1] + st * w[2];
    out[1] = -st * cp * w[0] + st * sp * w[1] + ct * w[2];
    out[2] = sp * w[3] + cp * w[4];
    out[3] = w[5];
}

/* eq. 14 with the sign convention of force_profile: F_meas = -W(reading), e_F = F_ref - F_meas.
 * force_error(f_ref, wrench [6], theta, psi) -> (F_meas, e_F) */
static PyObject *py_force_error(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    double f_ref[4], w[6], ang[2], f_meas[4], e_f[4];
    if (nargs != 4) {
        PyErr_SetString(PyExc_TypeError, "expected (f_ref, wrench, theta, psi)");
        return NULL;
    }
    if (read_vector(args[0], 4, f_ref, "F_ref") < 0 || read_vector(args[1], 6, w, "the wrench") < 0 ||
        parse_doubles(&args[2], 2, ang) < 0)
        return NULL;
    wrench_to_pose(w, ang[0], ang[1], f_meas);
    for (int i = 0; i < 4; i++) {
        f_meas[i] = -f_meas[i];
        e_f[i] = f_ref[i] - f_meas[i];
    }
    PyObject *ml = list_of(f_meas, 4), *el = ml == NULL ? NULL : list_of(e_f, 4);
    if (el == NULL) {
        Py_XDECREF(ml);
        return NULL;
    }
    return Py_BuildValue("(NN)", ml, el);
}

/* W (4) -> the wrench (R^T f; R^T m) in {M} with f = (W0, 0, W1), m = W2 e_y + W3 n in {F}
 * (dynamics.pose_to_platform_wrench; the simulated F/T sensor). */
static PyObject *py_pose_to_wrench(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    double w[4], ang[2], out[6];
    if (nargs != 3) {
        PyErr_SetString(PyExc_TypeError, "expected (W, theta, psi)");
        return NULL;
    }
    if (read_vector(args[0], 4, w, "W") < 0 || parse_doubles(&args[1], 2, ang) < 0)
        return NULL;
    double ct = cos(ang[0]), st = sin(ang[0]), cp = cos(ang[1]), sp = sin(ang[1]);
    double mx = w[3] * st, mz = w[3] * ct;
    out[0] = ct * cp * w[0] - st * cp * w[1];
    out[1] = -ct * sp * w[0] + st * sp * w[1];
    out[2] = st * w[0] + ct * w[1];
    out[3] = ct * cp * mx + sp * w[2] - st * cp * mz;
    out[4] = -ct * sp * mx + cp * w[2] + st * sp * mz;
    out[5] = st * mx + ct * mz;
    return list_of(out, 6);
}

/* dynamics.BodyParams._scalars: mass [kg], CoM (3) in {M} [m], principal inertias (3) [kg m^2] */
typedef struct {
    double m, cx, cy, cz, ix, iy, iz;
} body_t;

static int parse_body(PyObject *obj, body_t *b)
{
    if (!PyTuple_Check(obj) || PyTuple_GET_SIZE(obj) != 7) {
        PyErr_SetString(PyExc_TypeError, "the body must be BodyParams._scalars, a tuple of 7 floats");
        return -1;
    }
    return parse_doubles(&PyTuple_GET_ITEM(obj, 0), 7, &b->m);
}

static const double GRAVITY = 9.81; /* dynamics.GRAVITY_M_S2 */

/* M_y (by rows) and W_g at (theta, psi) (dynamics.mass_matrix, gravity_force): with r = R c the CoM offset in
 * {F}, the columns of A = d p_G / dy are e_x, e_z, (r_z, 0, -r_x) and (-n_z r_y, n_z r_x - n_x r_z, n_x r_y);
 * omega = theta' e_y + psi' n makes the rotational part B^T R I R^T B diagonal: I_x sin^2 psi + I_y cos^2 psi
 * and I_z (e_y^T R I R^T n = 0). */
static void body_terms(double theta, double psi, const body_t *b, double my[16], double wg[4])
{
    double ct = cos(theta), st = sin(theta), cp = cos(psi), sp = sin(psi), m = b->m;
    double rx = ct * cp * b->cx - ct * sp * b->cy + st * b->cz;
    double ry = sp * b->cx + cp * b->cy;
    double rz = -st * cp * b->cx + st * sp * b->cy + ct * b->cz;
    double nx = st, nz = ct, a32 = nz * rx - nx * rz;
    double m02 = m * rz, m03 = -m * nz * ry, m12 = -m * rx, m13 = m * nx * ry;
    double m22 = m * (rz * rz + rx * rx) + b->ix * sp * sp + b->iy * cp * cp;
    double m23 = -m * ry * (rz * nz + rx * nx);
    double m33 = m * (nz * nz * ry * ry + a32 * a32 + nx * nx * ry * ry) + b->iz;
    double rows[16] = {m, 0.0, m02, m03, 0.0, m, m12, m13, m02, m12, m22, m23, m03, m13, m23, m33};
    for (int k = 0; k < 16; k++)
        my[k] = rows[k];
    double mg = m * GRAVITY;
    wg[0] = 0.0;
    wg[1] = -mg;
    wg[2] = mg * rx;
    wg[3] = -mg * st * ry;
}

static PyObject *py_body_terms(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    double ang[2], my[16], wg[4];
    body_t b;
    if (nargs != 3) {
        PyErr_SetString(PyExc_TypeError, "expected (theta, psi, body scalars)");
        return NULL;
    }
    if (parse_doubles(args, 2, ang) < 0 || parse_body(args[2], &b) < 0)
        return NULL;
    body_terms(ang[0], ang[1], &b, my, wg);
    PyObject *ml = list_of(my, 16), *wl = ml == NULL ? NULL : list_of(wg, 4);
    if (wl == NULL) {
        Py_XDECREF(ml);
        return NULL;
    }
    return Py_BuildValue("(NN)", ml, wl);
}

/* PD+G (pdg): tau = Kp (q_ref - q) + Kd (qd_ref - (q - q_prev) / dt) + G, saturated to +-tau_max, with G of
 * J_D^T G = -W_g(y) (pdg.gravity_term) when a body is given (None: no gravity term).
 * pdg(q_ref, qd_ref, q, q_prev, gains (kp x4, kd x4, dt, tau_max), J_D rows, theta, psi, body or None) */
static PyObject *py_pdg(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    double q_ref[4], qd_ref[4], q[4], q_prev[4], k[10], ang[2], tau[4], grav[4] = {0.0, 0.0, 0.0, 0.0};
    if (nargs != 9) {
        PyErr_SetString(PyExc_TypeError, "expected (q_ref, qd_ref, q, q_prev, gains, jd, theta, psi, body)");
        return NULL;
    }
    if (read_vector(args[0], 4, q_ref, "q_ref") < 0 || read_vector(args[1], 4, qd_ref, "qd_ref") < 0 ||
        read_vector(args[2], 4, q, "q") < 0 || read_vector(args[3], 4, q_prev, "the previous q") < 0 ||
        read_vector(args[4], 10, k, "the gains") < 0 || parse_doubles(&args[6], 2, ang) < 0)
        return NULL;
    if (args[8] != Py_None) {
        double jd[4][4], t[4][4], wg[4], my[16], r[4];
        body_t b;
        if (read_matrix(args[5], jd) < 0 || parse_body(args[8], &b) < 0)
            return NULL;
        body_terms(ang[0], ang[1], &b, my, wg);
        for (int i = 0; i < 4; i++) {
            r[i] = -wg[i];
            for (int j = 0; j < 4; j++)
                t[i][j] = jd[j][i];
        }
        if (solve4(t, r, grav) < 0) {
            PyErr_SetString(PyExc_ZeroDivisionError, "singular J_D: no gravity balance");
            return NULL;
        }
    }
    double dt = k[8], lim = k[9];
    for (int i = 0; i < 4; i++) {
        double t = k[i] * (q_ref[i] - q[i]) + k[4 + i] * (qd_ref[i] - (q[i] - q_prev[i]) / dt) + grav[i];
        tau[i] = t < -lim ? -lim : t > lim ? lim : t;
    }
    return list_of(tau, 4);
}

/* The evader's virtual look-ahead (eq. 24's direction choice; dmp.DMP.lookahead and kinematics.omega_angles):
 * for each candidate coupling c, the DMP's reference after the horizon q_c = q_free + G (f_adm + c), whether
 * it stays inside [q_lo, q_hi], and Omega_min at the pose predicted to first order, y + J_D^-1 (q_c - q).
 * lookahead(candidates, q_free, gain, f_adm, q_lo, q_hi, q, y, J_D rows, geometry) -> ([inside], [Omega_min]) */
static PyObject *py_lookahead(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    double free_[4], gain[4], adm[4], lo[4], hi[4], q[4], y[4], jd[4][4];
    geom_t g;
    if (nargs != 10) {
        PyErr_SetString(PyExc_TypeError, "expected (candidates, q_free, gain, f_adm, q_lo, q_hi, q, y, jd, geometry)");
        return NULL;
    }
    if (read_vector(args[1], 4, free_, "q_free") < 0 || read_vector(args[2], 4, gain, "the gain") < 0 ||
        read_vector(args[3], 4, adm, "f_adm") < 0 || read_vector(args[4], 4, lo, "q_lo") < 0 ||
        read_vector(args[5], 4, hi, "q_hi") < 0 || read_vector(args[6], 4, q, "q") < 0 ||
        read_vector(args[7], 4, y, "y") < 0 || read_matrix(args[8], jd) < 0 || parse_geom(args[9], &g) < 0)
        return NULL;
    for (int i = 0; i < 4; i++)
        free_[i] = free_[i] + gain[i] * adm[i];
    PyObject *seq = PySequence_Fast(args[0], "the candidates must be a sequence of 4-number rows");
    if (seq == NULL)
        return NULL;
    Py_ssize_t n = PySequence_Fast_GET_SIZE(seq);
    PyObject *inside = PyList_New(n), *omega = PyList_New(n);
    if (inside == NULL || omega == NULL)
        goto fail;
    for (Py_ssize_t k = 0; k < n; k++) {
        double c[4], dq[4], dy[4], yc[4];
        if (read_vector(PySequence_Fast_GET_ITEM(seq, k), 4, c, "a candidate") < 0)
            goto fail;
        int in = 1;
        for (int i = 0; i < 4; i++) {
            double next = free_[i] + gain[i] * c[i];
            in = in && lo[i] <= next && next <= hi[i];
            dq[i] = next - q[i];
        }
        if (solve4(jd, dq, dy) < 0) {
            PyErr_SetString(PyExc_ZeroDivisionError, "singular J_D: no first-order pose prediction");
            goto fail;
        }
        for (int i = 0; i < 4; i++)
            yc[i] = y[i] + dy[i];
        PyObject *om = PyFloat_FromDouble(omega_min(yc, &g));
        if (om == NULL)
            goto fail;
        PyList_SET_ITEM(inside, k, PyBool_FromLong(in));
        PyList_SET_ITEM(omega, k, om);
    }
    Py_DECREF(seq);
    return Py_BuildValue("(NN)", inside, omega);
fail:
    Py_DECREF(seq);
    Py_XDECREF(inside);
    Py_XDECREF(omega);
    return NULL;
}

/* The evader's PID per limb (evader.Evader; paper eqs. 20-25) for one period, given the errors e = (e_Omega,
 * e_J) of eqs. 19 and 21 and those of the previous period.
 *
 * pair None (both indices above their limits, eq. 25): P and D cancelled, every integrator discharges towards 0
 * and stops there, and each limb's force is its integral action with its last direction.
 * pair (i, j): for limbs i and j, |f_C| = sum over the indices of Kp e + Kd e' + Ki [int e] for an index below
 * its limit, or Ki [int e] discharging and clamped at 0 for one above it (eqs. 20, 22, 23), clamped at >= 0;
 * the four candidates d |f_C| of eq. 24 (the order of evader.DIRECTIONS; the other limbs keep their force) go
 * to score(candidates) -> (inside, Omega_min), and the highest Omega_min among those inside wins, the
 * directions in use on a tie.
 * evader_step(int_omega, int_det, directions, force, e, e_prev, pair, gains (kp, kd, ki, dt), score)
 *     -> (int_omega, int_det, directions, force) */
static const double DIR_I[4] = {1.0, 1.0, -1.0, -1.0}, DIR_J[4] = {1.0, -1.0, 1.0, -1.0};

static PyObject *py_evader_step(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    double ints[2][4], dirs[4], force[4], e[2], e_prev[2], k[4];
    if (nargs != 9) {
        PyErr_SetString(PyExc_TypeError, "expected (int_omega, int_det, directions, force, e, e_prev, pair, gains, score)");
        return NULL;
    }
    if (read_vector(args[0], 4, ints[0], "int_omega") < 0 || read_vector(args[1], 4, ints[1], "int_det") < 0 ||
        read_vector(args[2], 4, dirs, "the directions") < 0 || read_vector(args[3], 4, force, "the force") < 0 ||
        read_vector(args[4], 2, e, "the errors") < 0 || read_vector(args[5], 2, e_prev, "the previous errors") < 0 ||
        read_vector(args[7], 4, k, "the gains") < 0)
        return NULL;
    double kp = k[0], kd = k[1], ki = k[2], dt = k[3];
    if (args[6] == Py_None) {
        for (int x = 0; x < 2; x++)
            for (int l = 0; l < 4; l++) {
                double v = ints[x][l] + e[x] * dt;
                ints[x][l] = v < 0.0 ? 0.0 : v;
            }
        for (int l = 0; l < 4; l++)
            force[l] = dirs[l] * ki * (ints[0][l] + ints[1][l]);
    } else {
        long pair[2];
        PyObject *seq = PySequence_Fast(args[6], "the pair must be two limb indices");
        if (seq == NULL)
            return NULL;
        int bad = PySequence_Fast_GET_SIZE(seq) != 2;
        for (int n = 0; !bad && n < 2; n++) {
            pair[n] = PyLong_AsLong(PySequence_Fast_GET_ITEM(seq, n));
            bad = (pair[n] == -1 && PyErr_Occurred()) || pair[n] < 0 || pair[n] > 3;
        }
        Py_DECREF(seq);
        if (bad || pair[0] == pair[1]) {
            if (!PyErr_Occurred())
                PyErr_SetString(PyExc_ValueError, "the pair must be two different limbs in 0..3");
            return NULL;
        }
        double mag[2] = {0.0, 0.0};
        for (int x = 0; x < 2; x++) {
            double pd = kp * e[x] + kd * ((e[x] - e_prev[x]) / dt);
            for (int n = 0; n < 2; n++) {
                double v = ints[x][pair[n]] + e[x] * dt;
                if (e[x] > 0.0)
                    mag[n] += pd + ki * v;
                else {
                    v = v < 0.0 ? 0.0 : v;
                    mag[n] += ki * v;
                }
                ints[x][pair[n]] = v;
            }
        }
        for (int n = 0; n < 2; n++)
            mag[n] = mag[n] < 0.0 ? 0.0 : mag[n];
        double cand[4][4];
        PyObject *cands = PyList_New(4);
        if (cands == NULL)
            return NULL;
        for (int c = 0; c < 4; c++) {
            for (int l = 0; l < 4; l++)
                cand[c][l] = force[l];
            cand[c][pair[0]] = DIR_I[c] * mag[0];
            cand[c][pair[1]] = DIR_J[c] * mag[1];
            PyObject *row = list_of(cand[c], 4);
            if (row == NULL) {
                Py_DECREF(cands);
                return NULL;
            }
            PyList_SET_ITEM(cands, c, row);
        }
        PyObject *res = PyObject_CallOneArg(args[8], cands);
        Py_DECREF(cands);
        if (res == NULL)
            return NULL;
        double value[4];
        int inside[4], any_inside = 0;
        PyObject *ins = NULL, *oms = NULL;
        if (!PyTuple_Check(res) || PyTuple_GET_SIZE(res) != 2 ||
            (ins = PySequence_Fast(PyTuple_GET_ITEM(res, 0), "inside must be a sequence")) == NULL ||
            (oms = PySequence_Fast(PyTuple_GET_ITEM(res, 1), "Omega_min must be a sequence")) == NULL ||
            PySequence_Fast_GET_SIZE(ins) != 4 || PySequence_Fast_GET_SIZE(oms) != 4) {
            if (!PyErr_Occurred())
                PyErr_SetString(PyExc_ValueError, "score must return (4 inside flags, 4 Omega_min values)");
            Py_XDECREF(ins);
            Py_XDECREF(oms);
            Py_DECREF(res);
            return NULL;
        }
        int rc = parse_doubles(PySequence_Fast_ITEMS(oms), 4, value);
        for (int c = 0; rc == 0 && c < 4; c++) {
            inside[c] = PyObject_IsTrue(PySequence_Fast_GET_ITEM(ins, c));
            rc = inside[c] < 0 ? -1 : 0;
            any_inside = any_inside || inside[c] > 0;
        }
        Py_DECREF(ins);
        Py_DECREF(oms);
        Py_DECREF(res);
        if (rc < 0)
            return NULL;
        /* among the candidates inside the ranges (all of them if none is) the first highest Omega_min */
        for (int c = 0; any_inside && c < 4; c++)
            if (!inside[c])
                value[c] = -INFINITY;
        int best = 0;
        for (int c = 1; c < 4; c++)
            if (value[c] > value[best])
                best = c;
        int current = (dirs[pair[0]] > 0 ? 0 : 2) + (dirs[pair[1]] > 0 ? 0 : 1);
        if (value[current] >= value[best])
            best = current; /* ties (e.g. a zero magnitude) keep the directions already in use */
        dirs[pair[0]] = DIR_I[best];
        dirs[pair[1]] = DIR_J[best];
        for (int l = 0; l < 4; l++)
            force[l] = cand[best][l];
    }
    PyObject *o = list_of(ints[0], 4), *j = o == NULL ? NULL : list_of(ints[1], 4);
    PyObject *d = j == NULL ? NULL : list_of(dirs, 4), *f = d == NULL ? NULL : list_of(force, 4);
    if (f == NULL) {
        Py_XDECREF(o);
        Py_XDECREF(j);
        Py_XDECREF(d);
        return NULL;
    }
    return Py_BuildValue("(NNNN)", o, j, d, f);
}

/* x of the symmetric positive definite a x = r by Cholesky (upper triangle read); -1 if not positive definite */
static int cholesky_solve4(double a[4][4], const double *r, double *x)
{
    double l[4][4] = {{0.0}}, z[4];
    for (int j = 0; j < 4; j++) {
        double d = a[j][j];
        for (int k = 0; k < j; k++)
            d -= l[j][k] * l[j][k];
        if (!(d > 0.0))
            return -1;
        l[j][j] = sqrt(d);
        for (int i = j + 1; i < 4; i++) {
            double s = a[j][i];
            for (int k = 0; k < j; k++)
                s -= l[i][k] * l[j][k];
            l[i][j] = s / l[j][j];
        }
    }
    for (int i = 0; i < 4; i++) {
        double s = r[i];
        for (int k = 0; k < i; k++)
            s -= l[i][k] * z[k];
        z[i] = s / l[i][i];
    }
    for (int i = 3; i >= 0; i--) {
        double s = z[i];
        for (int k = i + 1; k < 4; k++)
            s -= l[k][i] * x[k];
        x[i] = s / l[i][i];
    }
    return 0;
}

/* One linearly implicit Euler step of drivers/sim/plant.py's equation of motion (see its docstring):
 *     (M_y + h D_y + J^T W J) v' = M_y v + J^T (m_act J v + h f) + h (W_ext + W_g),   y' = y + h v'
 * with per actuator W = m_act + h B_act (+ brake h c_b + h^2 k_b) (+ end stop h c_s + h^2 k_s) and f the
 * command tau, or the brake's -k_b (q - q_lock), minus the end stop's k_s (q - limit) beyond a limit.
 * plant_step(y, v, q, jd, tau, w_ext, M_y [16], W_g, q_lock or None, constants) -> (y', v', [at end stop]);
 * constants = (h, m_act, w_free, w_brake, w_stop, k_b, k_s, q_lo x4, q_hi x4, h D_y x4). */
static PyObject *py_plant_step(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    double y[4], v[4], q[4], jd[4][4], f[4], e[4], my[16], wg[4], lock[4], c[19];
    if (nargs != 10) {
        PyErr_SetString(PyExc_TypeError, "expected (y, v, q, jd, tau, w_ext, m_y, w_g, q_lock, constants)");
        return NULL;
    }
    int braked = args[8] != Py_None;
    if (read_vector(args[0], 4, y, "y") < 0 || read_vector(args[1], 4, v, "v") < 0 ||
        read_vector(args[2], 4, q, "q") < 0 || read_matrix(args[3], jd) < 0 ||
        read_vector(args[4], 4, f, "tau") < 0 || read_vector(args[5], 4, e, "W_ext") < 0 ||
        read_vector(args[6], 16, my, "M_y") < 0 || read_vector(args[7], 4, wg, "W_g") < 0 ||
        (braked && read_vector(args[8], 4, lock, "q_lock") < 0) || read_vector(args[9], 19, c, "the constants") < 0)
        return NULL;
    double h = c[0], m_act = c[1], *lo = &c[7], *hi = &c[11], *hd = &c[15];
    double w[4], gi[4];
    int stop[4];
    for (int i = 0; i < 4; i++) {
        w[i] = braked ? c[3] : c[2];
        if (braked)
            f[i] = -c[5] * (q[i] - lock[i]);
        double over = q[i] > hi[i] ? q[i] - hi[i] : q[i] < lo[i] ? q[i] - lo[i] : 0.0;
        stop[i] = over != 0.0;
        if (stop[i]) {
            w[i] += c[4];
            f[i] -= c[6] * over;
        }
        double jv = jd[i][0] * v[0] + jd[i][1] * v[1] + jd[i][2] * v[2] + jd[i][3] * v[3];
        gi[i] = m_act * jv + h * f[i];
    }
    double lhs[4][4], rhs[4], vn[4];
    for (int r = 0; r < 4; r++) {
        rhs[r] = 0.0;
        for (int k = 0; k < 4; k++)
            rhs[r] += my[4 * r + k] * v[k];
        for (int k = 0; k < 4; k++)
            rhs[r] += jd[k][r] * gi[k];
        rhs[r] += h * (e[r] + wg[r]);
        for (int s = r; s < 4; s++) {
            lhs[r][s] = my[4 * r + s] + (r == s ? hd[r] : 0.0);
            for (int k = 0; k < 4; k++)
                lhs[r][s] += jd[k][r] * w[k] * jd[k][s];
        }
    }
    if (cholesky_solve4(lhs, rhs, vn) < 0) {
        PyErr_SetString(PyExc_ValueError, "the plant's step matrix is not positive definite");
        return NULL;
    }
    for (int i = 0; i < 4; i++)
        y[i] = y[i] + h * vn[i];
    PyObject *yl = list_of(y, 4), *vl = yl == NULL ? NULL : list_of(vn, 4);
    PyObject *sl = vl == NULL ? NULL : Py_BuildValue("[OOOO]", stop[0] ? Py_True : Py_False, stop[1] ? Py_True : Py_False,
                                                      stop[2] ? Py_True : Py_False, stop[3] ? Py_True : Py_False);
    if (sl == NULL) {
        Py_XDECREF(yl);
        Py_XDECREF(vl);
        return NULL;
    }
    return Py_BuildValue("(NNN)", yl, vl, sl);
}


static PyMethodDef methods[] = {
    {"ik_jd", (PyCFunction)(void (*)(void))py_ik_jd, METH_FASTCALL,
     "ik_jd(y0, y1, y2, y3, g) -> (q [4], J_D rows [4][4]) at one pose [m, m, rad, rad]."},
    {"pose_indices", (PyCFunction)(void (*)(void))py_pose_indices, METH_FASTCALL,
     "pose_indices(y0, y1, y2, y3, g) -> (q, J_D rows, det J_D, Omega_ij [6] deg, Omega_min deg, pair index)."},
    {"det", (PyCFunction)py_det, METH_O, "det(J_D rows) -> det J_D, with J_D[3][2] = J_D[3][3] = 0."},
    {"fk_newton", (PyCFunction)(void (*)(void))py_fk_newton, METH_FASTCALL,
     "fk_newton(q, y, qk, jd, det0, g, tol_m, max_iter) -> (status, y, qk, jd, det, iterations)."},
    {"msd_step", (PyCFunction)(void (*)(void))py_msd_step, METH_FASTCALL,
     "msd_step(coef, y, v, u, *more) -> (y, v) one zero-order-hold step of the mass-spring-dampers, u summed."},
    {"matvec4", (PyCFunction)(void (*)(void))py_matvec4, METH_FASTCALL, "matvec4(m, x) -> m x (4x4)."},
    {"force_error", (PyCFunction)(void (*)(void))py_force_error, METH_FASTCALL,
     "force_error(f_ref, wrench, theta, psi) -> (F_meas, e_F) in pose coordinates (eq. 14)."},
    {"pose_to_wrench", (PyCFunction)(void (*)(void))py_pose_to_wrench, METH_FASTCALL,
     "pose_to_wrench(W, theta, psi) -> the wrench (f; m about Om) in {M}."},
    {"body_terms", (PyCFunction)(void (*)(void))py_body_terms, METH_FASTCALL,
     "body_terms(theta, psi, body) -> (M_y by rows [16], W_g [4])."},
    {"pdg", (PyCFunction)(void (*)(void))py_pdg, METH_FASTCALL,
     "pdg(q_ref, qd_ref, q, q_prev, gains, jd, theta, psi, body or None) -> tau [4], saturated."},
    {"lookahead", (PyCFunction)(void (*)(void))py_lookahead, METH_FASTCALL,
     "lookahead(candidates, q_free, gain, f_adm, q_lo, q_hi, q, y, jd, g) -> ([inside], [Omega_min deg])."},
    {"evader_step", (PyCFunction)(void (*)(void))py_evader_step, METH_FASTCALL,
     "evader_step(int_omega, int_det, directions, force, e, e_prev, pair, gains, score) -> the four updated."},
    {"plant_step", (PyCFunction)(void (*)(void))py_plant_step, METH_FASTCALL,
     "plant_step(y, v, q, jd, tau, w_ext, m_y, w_g, q_lock, constants) -> (y, v, [at end stop])."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "_kernels", "Compiled kernels of the control tick and the simulated plant.", -1, methods,
};

PyMODINIT_FUNC PyInit__kernels(void)
{
    return PyModule_Create(&module);
}
