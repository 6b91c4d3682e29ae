/* Compiled kinematics kernels of the 100 Hz tick and of the simulated plant (controlcore.kinematics).
 *
 * Each function is the plain-float expression of kinematics.md's IK, J_D (sec. 4.2), adj(J_D) and the OTS
 * angles (sec. 5), one pose at a time: a CPython interpreter spends about 100 instructions on each float
 * operation, which on the evading tick (the measured pose and four look-ahead candidates) was half of the
 * tick.  They are the operations of the plain-float Python they replaced, in its order, built with
 * -ffp-contract=off so that no multiply-add is fused: on IEEE doubles, the same results to the last bit
 * (checked on 200,000 random poses when they were written); tests/test_kernels.py checks them against the
 * array formulation (jacobian, omega_angles, det_jd) to rounding.
 *
 * The geometry enters as the 11-float tuple Geometry._scalars:
 *     (a_x0, b_x0, b_y0, c_x0, c_y0, d_s, p_ax, p_bx, p_by, p_cx, p_cy)   [m]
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

/* [fn(row) for row in rows] for a sequence of 4-number rows; fn returns a new reference or NULL with an
 * exception set. */
typedef PyObject *(*row_fn)(const double *row, void *ctx);

static PyObject *map_rows(PyObject *rows, const char *what, const char *row_what, row_fn fn, void *ctx)
{
    PyObject *seq = PySequence_Fast(rows, what);
    if (seq == NULL)
        return NULL;
    Py_ssize_t n = PySequence_Fast_GET_SIZE(seq);
    PyObject *out = PyList_New(n);
    if (out == NULL) {
        Py_DECREF(seq);
        return NULL;
    }
    for (Py_ssize_t k = 0; k < n; k++) {
        double row[4];
        PyObject *item;
        if (read_vector(PySequence_Fast_GET_ITEM(seq, k), 4, row, row_what) < 0 || (item = fn(row, ctx)) == NULL) {
            Py_DECREF(out);
            Py_DECREF(seq);
            return NULL;
        }
        PyList_SET_ITEM(out, k, item);
    }
    Py_DECREF(seq);
    return out;
}

/* ---- Python functions ----------------------------------------------------------------------------- */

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

static PyObject *py_omega_min(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    double y[4];
    geom_t g;
    if (parse_pose_geom(args, nargs, y, &g) < 0)
        return NULL;
    return PyFloat_FromDouble(omega_min(y, &g));
}

static PyObject *omega_min_of_row(const double *y, void *g)
{
    return PyFloat_FromDouble(omega_min(y, (const geom_t *)g));
}

static PyObject *py_omega_min_many(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    geom_t g;
    if (nargs != 2) {
        PyErr_SetString(PyExc_TypeError, "expected (poses, geometry scalars)");
        return NULL;
    }
    if (parse_geom(args[1], &g) < 0)
        return NULL;
    return map_rows(args[0], "poses must be a sequence of 4-number rows", "a pose", omega_min_of_row, &g);
}

static PyObject *py_det(PyObject *self, PyObject *jd_obj)
{
    double m[4][4];
    if (read_matrix(jd_obj, m) < 0)
        return NULL;
    return PyFloat_FromDouble(det_of(m));
}

/* x of m^T x = r, by solve4 on the transposed rows (the gravity balance J_D^T G = -W_g). */
static PyObject *py_solve4_transposed(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    double m[4][4], t[4][4], r[4], x[4];
    if (nargs != 2) {
        PyErr_SetString(PyExc_TypeError, "expected (m, r)");
        return NULL;
    }
    if (read_matrix(args[0], m) < 0 || read_vector(args[1], 4, r, "the right-hand side") < 0)
        return NULL;
    for (int i = 0; i < 4; i++)
        for (int j = 0; j < 4; j++)
            t[i][j] = m[j][i];
    if (solve4(t, r, x) < 0) {
        PyErr_SetString(PyExc_ZeroDivisionError, "singular 4x4 system");
        return NULL;
    }
    return list_of(x, 4);
}

/* [x_k] of m x_k = r_k for each right-hand side r_k given as a row (the look-ahead's four candidates). */
static PyObject *solve_row(const double *r, void *m)
{
    double x[4];
    if (solve4((double (*)[4])m, r, x) < 0) {
        PyErr_SetString(PyExc_ZeroDivisionError, "singular 4x4 system");
        return NULL;
    }
    return list_of(x, 4);
}

static PyObject *py_solve4_many(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    double m[4][4];
    if (nargs != 2) {
        PyErr_SetString(PyExc_TypeError, "expected (m, right-hand sides)");
        return NULL;
    }
    if (read_matrix(args[0], m) < 0)
        return NULL;
    return map_rows(args[1], "the right-hand sides must be a sequence of 4-number rows", "a right-hand side", solve_row, m);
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

static PyMethodDef methods[] = {
    {"ik_jd", (PyCFunction)(void (*)(void))py_ik_jd, METH_FASTCALL,
     "ik_jd(y0, y1, y2, y3, g) -> (q [4], J_D rows [4][4]) at one pose [m, m, rad, rad]."},
    {"pose_indices", (PyCFunction)(void (*)(void))py_pose_indices, METH_FASTCALL,
     "pose_indices(y0, y1, y2, y3, g) -> (q, J_D rows, det J_D, Omega_ij [6] deg, Omega_min deg, pair index)."},
    {"omega_min", (PyCFunction)(void (*)(void))py_omega_min, METH_FASTCALL,
     "omega_min(y0, y1, y2, y3, g) -> Omega_min [deg] at one pose (a pure-translation OTS counts as 0)."},
    {"omega_min_many", (PyCFunction)(void (*)(void))py_omega_min_many, METH_FASTCALL,
     "omega_min_many(poses, g) -> [Omega_min deg] of each 4-number pose."},
    {"det", (PyCFunction)py_det, METH_O, "det(J_D rows) -> det J_D, with J_D[3][2] = J_D[3][3] = 0."},
    {"solve4_transposed", (PyCFunction)(void (*)(void))py_solve4_transposed, METH_FASTCALL,
     "solve4_transposed(m, r) -> x of m^T x = r (4x4, partial pivoting); ZeroDivisionError on a zero pivot."},
    {"solve4_many", (PyCFunction)(void (*)(void))py_solve4_many, METH_FASTCALL,
     "solve4_many(m, rows) -> [x_k] of m x_k = r_k for each row r_k; ZeroDivisionError on a zero pivot."},
    {"fk_newton", (PyCFunction)(void (*)(void))py_fk_newton, METH_FASTCALL,
     "fk_newton(q, y, qk, jd, det0, g, tol_m, max_iter) -> (status, y, qk, jd, det, iterations)."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "_kernels", "Compiled kinematics kernels (see controlcore.kinematics).", -1, methods,
};

PyMODINIT_FUNC PyInit__kernels(void)
{
    return PyModule_Create(&module);
}
