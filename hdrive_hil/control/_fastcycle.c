/*
 * _fastcycle: the per-cycle arithmetic of the ``observer`` strategy in C.
 *
 * One ObserverCore holds the five axis controllers (Y1, Y2, X, the skew axis and C_y on the
 * skew: hdrive_hil/control/axis.py), their biquads (control/filters.py), the disturbance
 * low-pass and the constants of the Kalman observer's cycle (observer/kalman.py
 * Observer.update with observer/forces.py KnownForces.axis).  ObserverCore.update mirrors
 * ObserverStrategy.update operation for operation, so that the two agree bit for bit; the
 * Python code stays the reference and the fallback when no C compiler is available, and
 * tests/control/test_fastcycle.py compares them on whole moves.
 *
 * The one operation not written out here is the Kalman filter's matrix-vector product: the
 * Python path gets it from numpy's BLAS (np.dot), whose kernel sums in its own blocked order
 * with fused multiply-adds.  The core calls that same BLAS function (its address is found by
 * hdrive_hil/control/fastcycle.py and checked against np.dot before the core is used), with the
 * arguments numpy passes, on the same arrays: the observer's state vector, product buffer and
 * gain cells are the Python Observer's own numpy arrays, shared, not copied.
 *
 * Build flags: no -ffast-math, -ffp-contract=off (no fused multiply-add), so each C expression
 * rounds as the Python one does; atan, sin and cos are libm's, as Python's math module's are.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <structmember.h>
#include <math.h>
#include <stdint.h>

#define MAX_STAGES 8
#define N_AXES 5
#define N_STATES 18

typedef struct {
    double b0, b1, b2, a1, a2, z1, z2;
} BQ;

typedef struct {
    double kp, kd, ki_dt, lim, integ;
    int saturated;
    int n_stages;
    BQ dfilt;
    BQ stages[MAX_STAGES];
} Axis;

/* cblas_dgemv with 64-bit (ILP64) or 32-bit (LP64) integers */
typedef void (*gemv64_t)(int, int, int64_t, int64_t, double, const double *, int64_t,
                         const double *, int64_t, double, double *, int64_t);
typedef void (*gemv32_t)(int, int, int, int, double, const double *, int, const double *, int,
                         double, double *, int);

typedef struct {
    PyObject_HEAD
    Axis ax[N_AXES];
    int n_axes; /* 3: no skew axis, 5: with it */
    int has_dlp;
    BQ dlp;
    double h, hs, damp, lim, dist_scale;
    int vel_from_obs, yaw_from_obs;
    /* the Y motors' feedforward adaptation (control/adaptation.py) */
    int has_adapt;
    double ad_k0[2], ad_v0, ad_lam, ad_nv, ad_clamp, ad_gate[2];
    double ad_th[2][2], ad_p[2][4];
    double yaw_est_rad;
    /* the observer */
    int has_obs;
    Py_buffer zb, bufb, cellb;
    double *z, *buf, *cells;
    Py_ssize_t nz, nrow, ncells;
    double x0, inv_h, ilim, q, oh;
    int use_v;
    int fric, cog, rip;
    double bv[3], fc[3], c[3], wr[3], ph[3], r6[3], cga[3], cph[3];
    PyObject *prev_p, *prev_v, *estimate;
    PyObject *dist, *cur; /* the estimate's lists (disturbance_n, current_a) */
    void *gemv;
    int ilp64;
} Core;

static PyObject *s_k, *s_yaw_rad, *s_yaw_rate;

/* Biquad.update */
static inline double bq_update(BQ *b, double x) {
    const double y = b->b0 * x + b->z1;
    b->z1 = b->b1 * x - b->a1 * y + b->z2;
    b->z2 = b->b2 * x - b->a2 * y;
    return y;
}

/* AxisController.update */
static double axis_update(Axis *a, double pos_ref, double vel_ref, double ff, double pos,
                          double vel) {
    const double e = pos_ref - pos;
    const double v_f = bq_update(&a->dfilt, vel);
    double x = a->kp * e + a->integ + a->kd * (vel_ref - v_f);
    for (int s = 0; s < a->n_stages; s++)
        x = bq_update(&a->stages[s], x);
    const double u = x + ff;
    const double lim = a->lim;
    if (u > lim) {
        a->saturated = 1;
        if (e < 0.0)
            a->integ += a->ki_dt * e;
        return lim;
    }
    if (u < -lim) {
        a->saturated = -1;
        if (e > 0.0)
            a->integ += a->ki_dt * e;
        return -lim;
    }
    a->saturated = 0;
    a->integ += a->ki_dt * e;
    return u;
}

static inline double clampd(double v, double lim) {
    return v > lim ? lim : (v < -lim ? -lim : v);
}

/* FeedforwardAdaptation.step: the corrected feedforward current; *e the disturbance left */
static inline double adapt_step(Core *s, int a, double d, double c, double ff, double vref,
                                double *e) {
    double *th = s->ad_th[a];
    const double k0 = s->ad_k0[a];
    const double phi0 = k0 * c;
    const double phi1 = tanh(vref / s->ad_v0);
    const double gate = s->ad_gate[a];
    *e = d - (th[0] * phi0 + th[1] * phi1);
    if (gate > 0.0 && fabs(ff) >= gate) {
        double *p = s->ad_p[a];
        const double lam = s->ad_lam;
        const double pp0 = p[0] * phi0 + p[1] * phi1;
        const double pp1 = p[2] * phi0 + p[3] * phi1;
        const double den = s->ad_nv + phi0 * pp0 + phi1 * pp1;
        const double g0 = pp0 / den;
        const double g1 = pp1 / den;
        th[0] = clampd(th[0] + g0 * *e, s->ad_clamp);
        th[1] = th[1] + g1 * *e;
        p[0] = (p[0] - g0 * pp0) / lam;
        p[1] = (p[1] - g0 * pp1) / lam;
        p[2] = (p[2] - g1 * pp0) / lam;
        p[3] = (p[3] - g1 * pp1) / lam;
    }
    return (ff - th[1] * phi1 / k0) / (1.0 + th[0]);
}

/* KnownForces.axis */
static double known_axis(const Core *o, int k, double p0, double p1, double v0, double v1,
                         double i) {
    double f = 0.0;
    if (o->fric) {
        const double bv = o->bv[k], fc = o->fc[k], c = o->c[k];
        f = f - 0.5 * (bv * (v0 + v1) + fc * (atan(c * v0) + atan(c * v1)));
    }
    if (o->cog || o->rip) {
        const double wr = o->wr[k];
        if (o->cog) {
            const double a = o->cga[k], ph = o->cph[k];
            f = f + 0.5 * a * (sin(2.0 * wr * p0 + ph) + sin(2.0 * wr * p1 + ph));
        }
        if (o->rip) {
            const double r6 = o->r6[k], ph = o->ph[k];
            f = f + 0.5 * r6 * i * (cos(6.0 * (wr * p0 + ph)) + cos(6.0 * (wr * p1 + ph)));
        }
    }
    return f;
}

static int get_item(PyObject *seq, Py_ssize_t i, double *out) {
    PyObject *v = PySequence_GetItem(seq, i);
    if (v == NULL)
        return -1;
    *out = PyFloat_AsDouble(v);
    Py_DECREF(v);
    if (*out == -1.0 && PyErr_Occurred())
        return -1;
    return 0;
}

/* row[a][i] of a list of lists of floats */
static int get_ref(PyObject *rows, Py_ssize_t a, Py_ssize_t i, double *out) {
    if (PyList_CheckExact(rows) && PyList_GET_SIZE(rows) > a) {
        PyObject *row = PyList_GET_ITEM(rows, a);
        if (PyList_CheckExact(row) && i >= 0 && i < PyList_GET_SIZE(row)) {
            PyObject *v = PyList_GET_ITEM(row, i);
            if (PyFloat_CheckExact(v)) {
                *out = PyFloat_AS_DOUBLE(v);
                return 0;
            }
        }
    }
    PyObject *row = PySequence_GetItem(rows, a);
    if (row == NULL)
        return -1;
    int r = get_item(row, i, out);
    Py_DECREF(row);
    return r;
}

/* list[i] = v, or obj.name = v where name is given: 0 or -1 (exception set) */
static int set_float(PyObject *obj, PyObject *name, Py_ssize_t i, double v) {
    PyObject *f = PyFloat_FromDouble(v);
    if (f == NULL)
        return -1;
    const int r = name != NULL ? PyObject_SetAttr(obj, name, f) : PySequence_SetItem(obj, i, f);
    Py_DECREF(f);
    return r;
}

/* Python's round(x) * q for a finite x: half to even, and an integer (no negative zero) */
static inline double round_step(double x, double q) { return (nearbyint(x / q) + 0.0) * q; }

/* Observer.update: writes the new state into z and the estimate; 0 or -1 (exception set) */
static int observer_update(Core *o, long long k, PyObject *applied, PyObject *pos,
                           PyObject *vel) {
    double *z = o->z;
    double pp[3], pv[3];
    for (int a = 0; a < 3; a++) {
        if (get_item(o->prev_p, a, &pp[a]) < 0 || get_item(o->prev_v, a, &pv[a]) < 0)
            return -1;
    }
    const double lim = o->ilim, q = o->q, h = o->oh;
    for (int a = 0; a < 3; a++) {
        double i, p1, v1;
        if (get_item(applied, a, &i) < 0 || get_item(pos, a, &p1) < 0 ||
            get_item(vel, a, &v1) < 0)
            return -1;
        i = i < -lim ? -lim : (i > lim ? lim : i);
        if (isnan(i / q)) {
            PyErr_SetString(PyExc_ValueError, "cannot convert float NaN to integer");
            return -1;
        }
        if (isinf(i / q)) {
            PyErr_SetString(PyExc_OverflowError, "cannot convert float infinity to integer");
            return -1;
        }
        i = round_step(i, q);
        p1 = p1 + h;
        z[18 + a] = i;
        z[21 + a] = known_axis(o, a, pp[a], p1, pv[a], v1, i);
        z[24 + a] = p1;
        if (o->use_v)
            z[27 + a] = v1;
        pp[a] = p1;
        pv[a] = v1;
    }
    for (int a = 0; a < 3; a++) {
        if (set_float(o->prev_p, NULL, a, pp[a]) < 0 || set_float(o->prev_v, NULL, a, pv[a]) < 0)
            return -1;
    }
    /* Observer._locate */
    const double u = (pp[2] - o->x0) * o->inv_h;
    const Py_ssize_t last = o->ncells - 1;
    Py_ssize_t cell;
    double f;
    if (u <= 0.0) {
        cell = 0;
        f = 0.0;
    } else if (isnan(u)) {
        PyErr_SetString(PyExc_ValueError, "cannot convert float NaN to integer");
        return -1;
    } else if (isinf(u)) {
        PyErr_SetString(PyExc_OverflowError, "cannot convert float infinity to integer");
        return -1;
    } else if (u >= (double)last + 1.0) {
        cell = last;
        f = 1.0;
    } else {
        cell = (Py_ssize_t)u;
        f = u - (double)cell;
    }
    /* np.dot(cells[cell], z, out=buf): numpy's cblas_dgemv call, row-major, no transpose */
    const double *c = o->cells + (size_t)cell * (size_t)(o->nrow * o->nz);
    if (o->ilp64)
        ((gemv64_t)o->gemv)(101, 111, o->nrow, o->nz, 1.0, c, o->nz, z, 1, 0.0, o->buf, 1);
    else
        ((gemv32_t)o->gemv)(101, 111, (int)o->nrow, (int)o->nz, 1.0, c, (int)o->nz, z, 1, 0.0,
                            o->buf, 1);
    /* np.multiply(hi, f, out=tmp); np.add(lo, tmp, out=s) */
    const double *lo = o->buf, *hi = o->buf + N_STATES;
    for (int j = 0; j < N_STATES; j++) {
        const double t = hi[j] * f;
        z[j] = lo[j] + t;
    }
    PyObject *kk = PyLong_FromLongLong(k);
    if (kk == NULL)
        return -1;
    int r = PyObject_SetAttr(o->estimate, s_k, kk);
    Py_DECREF(kk);
    if (r < 0 || set_float(o->estimate, s_yaw_rad, 0, z[3]) < 0 ||
        set_float(o->estimate, s_yaw_rate, 0, z[9]) < 0)
        return -1;
    for (int a = 0; a < 3; a++) {
        if (set_float(o->dist, NULL, a, z[15 + a]) < 0 || set_float(o->cur, NULL, a, z[12 + a]) < 0)
            return -1;
    }
    return 0;
}

static PyObject *Core_update(Core *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 10) {
        PyErr_SetString(PyExc_TypeError,
                        "update(k, i, applied, pos, vel, ref, vref, ff, vdef, vskew)");
        return NULL;
    }
    const long long k = PyLong_AsLongLong(args[0]);
    if (k == -1 && PyErr_Occurred())
        return NULL;
    const Py_ssize_t i = PyLong_AsSsize_t(args[1]);
    if (i == -1 && PyErr_Occurred())
        return NULL;
    PyObject *pos = args[3], *vel = args[4];
    PyObject *ref = args[5], *vref = args[6], *ffr = args[7], *vdef = args[8];
    double pm[3], pv[3];
    for (int a = 0; a < 3; a++) {
        if (get_item(pos, a, &pm[a]) < 0 || get_item(vel, a, &pv[a]) < 0)
            return NULL;
    }
    const double h = self->h, hs = self->hs;
    const double p0 = pm[0] + h, p1 = pm[1] + h;
    double r1, r2, rx, v0i, v1i, vxi, f0, f1, fx, vd0, vd1;
    if (get_ref(ref, 0, i, &r1) < 0 || get_ref(ref, 1, i, &r2) < 0 ||
        get_ref(ref, 2, i, &rx) < 0 || get_ref(vref, 0, i, &v0i) < 0 ||
        get_ref(vref, 1, i, &v1i) < 0 || get_ref(vref, 2, i, &vxi) < 0 ||
        get_ref(ffr, 0, i, &f0) < 0 || get_ref(ffr, 1, i, &f1) < 0 ||
        get_ref(ffr, 2, i, &fx) < 0 || get_ref(vdef, 0, i, &vd0) < 0 ||
        get_ref(vdef, 1, i, &vd1) < 0)
        return NULL;
    if (self->has_obs) {
        if (observer_update(self, k, args[2], pos, vel) < 0)
            return NULL;
        self->yaw_est_rad = self->z[3];
        if (self->vel_from_obs) {
            pv[0] = self->z[6];
            pv[1] = self->z[7];
            pv[2] = self->z[11];
        }
    }
    double e0 = 0.0, e1 = 0.0;
    if (self->has_adapt && self->has_obs) {
        f0 = adapt_step(self, 0, self->z[15], self->z[12], f0, vd0, &e0);
        f1 = adapt_step(self, 1, self->z[16], self->z[13], f1, vd1, &e1);
    }
    const double i1 = axis_update(&self->ax[0], r1, v0i, f0, p0, pv[0]);
    const double i2 = axis_update(&self->ax[1], r2, v1i, f1, p1, pv[1]);
    const double ix = axis_update(&self->ax[2], rx, vxi, fx, pm[2], pv[2]);
    double yaw_rate = ((pv[1] - vd1) - (pv[0] - vd0)) * hs;
    if (self->has_obs) {
        if (self->yaw_from_obs)
            yaw_rate = self->z[9];
    } else {
        self->yaw_est_rad = ((p1 - r2) - (p0 - r1)) * hs;
    }
    double u = self->damp * yaw_rate;
    if (self->n_axes == N_AXES) {
        double vs;
        if (get_item(args[9], i, &vs) < 0)
            return NULL;
        const double sr = 0.5 * (r2 - r1), sm = 0.5 * (p1 - p0), svm = 0.5 * (pv[1] - pv[0]);
        u -= axis_update(&self->ax[3], sr, vs, 0.0, sm, svm);
        u += axis_update(&self->ax[4], sr, 0.5 * (v1i - v0i), 0.0, sm, svm);
    }
    if (self->has_dlp && self->has_obs) {
        /* the estimate's disturbance, as the Python strategy reads it back */
        const double dd = self->has_adapt ? 0.5 * (e1 - e0) : 0.5 * (self->z[16] - self->z[15]);
        u += self->dist_scale * bq_update(&self->dlp, dd);
    }
    const double lim = self->lim;
    return Py_BuildValue("(ddd)", clampd(i1 + u, lim), clampd(i2 - u, lim), ix);
}

/* -- construction and state ------------------------------------------------------------- */

/* Up to n_max floats of the sequence seq into out: their count, or -1 (exception set). */
static Py_ssize_t doubles(PyObject *seq, double *out, Py_ssize_t n_max, const char *what) {
    const Py_ssize_t n = PySequence_Size(seq);
    if (n < 0)
        return -1;
    if (n > n_max) {
        PyErr_Format(PyExc_ValueError, "%s: at most %zd values", what, n_max);
        return -1;
    }
    for (Py_ssize_t j = 0; j < n; j++) {
        if (get_item(seq, j, &out[j]) < 0)
            return -1;
    }
    return n;
}

static void set_bq(BQ *b, const double *v) {
    b->b0 = v[0], b->b1 = v[1], b->b2 = v[2], b->a1 = v[3], b->a2 = v[4];
    b->z1 = v[5], b->z2 = v[6];
}

/* kp, kd, ki_dt, lim, integ, saturated, then the velocity filter and the stages, seven
 * floats a biquad (b0, b1, b2, a1, a2, z1, z2) */
static int parse_axis(PyObject *t, Axis *a) {
    double v[6 + 7 * (1 + MAX_STAGES)];
    const Py_ssize_t n = doubles(t, v, 6 + 7 * (1 + MAX_STAGES), "axis");
    if (n < 0)
        return -1;
    if (n < 13 || (n - 6) % 7 != 0) {
        PyErr_SetString(PyExc_ValueError, "axis: 6 floats and 7 a biquad expected");
        return -1;
    }
    a->kp = v[0], a->kd = v[1], a->ki_dt = v[2], a->lim = v[3], a->integ = v[4];
    a->saturated = (int)v[5];
    set_bq(&a->dfilt, v + 6);
    a->n_stages = (int)((n - 13) / 7);
    for (int s = 0; s < a->n_stages; s++)
        set_bq(&a->stages[s], v + 13 + 7 * s);
    return 0;
}

static int get_buffer(PyObject *obj, Py_buffer *view, Py_ssize_t n_min, const char *what) {
    if (PyObject_GetBuffer(obj, view, PyBUF_C_CONTIGUOUS | PyBUF_WRITABLE | PyBUF_FORMAT) < 0)
        return -1;
    if (view->itemsize != 8 || view->format == NULL || strcmp(view->format, "d") != 0 ||
        view->len < n_min * 8) {
        PyErr_Format(PyExc_ValueError, "%s: a contiguous float64 array is needed", what);
        PyBuffer_Release(view);
        view->obj = NULL;
        return -1;
    }
    return 0;
}

/* (z, buf, cells, nrow, ncells, x0, inv_h, ilim, q, half_count, use_v, (friction, cogging,
 *  ripple), known-force constants (bv, fc, c, wr, ph, r6, cog, cph: three each), prev_p,
 *  prev_v, estimate, gemv address, ilp64) */
static int parse_observer(Core *o, PyObject *t) {
    PyObject *z, *buf, *cells, *flags, *known, *prev_p, *prev_v, *est;
    unsigned long long addr;
    if (!PyArg_ParseTuple(t, "OOOnndddddiOOOOOKi", &z, &buf, &cells, &o->nrow, &o->ncells,
                          &o->x0, &o->inv_h, &o->ilim, &o->q, &o->oh, &o->use_v, &flags,
                          &known, &prev_p, &prev_v, &est, &addr, &o->ilp64))
        return -1;
    if (!PyArg_ParseTuple(flags, "ppp", &o->fric, &o->cog, &o->rip))
        return -1;
    double kv[24];
    if (doubles(known, kv, 24, "known forces") != 24) {
        if (!PyErr_Occurred())
            PyErr_SetString(PyExc_ValueError, "known forces: 24 floats expected");
        return -1;
    }
    double *dst[8] = {o->bv, o->fc, o->c, o->wr, o->ph, o->r6, o->cga, o->cph};
    for (int j = 0; j < 24; j++)
        dst[j / 3][j % 3] = kv[j];
    if (addr == 0) {
        PyErr_SetString(PyExc_ValueError, "no gemv function");
        return -1;
    }
    o->gemv = (void *)(uintptr_t)addr;
    if (get_buffer(z, &o->zb, 0, "z") < 0)
        return -1;
    o->nz = o->zb.len / 8;
    if (o->nz != 27 && o->nz != 30) {
        PyErr_SetString(PyExc_ValueError, "z: 27 or 30 entries expected");
        return -1;
    }
    if (o->use_v != (o->nz == 30)) {
        PyErr_SetString(PyExc_ValueError, "use_v disagrees with the length of z");
        return -1;
    }
    if (o->nrow != 2 * N_STATES || o->ncells < 1) {
        PyErr_SetString(PyExc_ValueError, "cells: 36 rows and at least one cell expected");
        return -1;
    }
    if (get_buffer(buf, &o->bufb, o->nrow, "buf") < 0 ||
        get_buffer(cells, &o->cellb, o->ncells * o->nrow * o->nz, "cells") < 0)
        return -1;
    o->z = (double *)o->zb.buf;
    o->buf = (double *)o->bufb.buf;
    o->cells = (double *)o->cellb.buf;
    o->dist = PyObject_GetAttrString(est, "disturbance_n");
    o->cur = PyObject_GetAttrString(est, "current_a");
    if (o->dist == NULL || o->cur == NULL)
        return -1;
    Py_INCREF(prev_p);
    Py_INCREF(prev_v);
    Py_INCREF(est);
    o->prev_p = prev_p;
    o->prev_v = prev_v;
    o->estimate = est;
    o->has_obs = 1;
    return 0;
}

/* ObserverCore(axes, dlp, (h, half_span, damp, lim, dist_scale, vel_from_obs, yaw_from_obs),
 *              observer[, adaptation: ((k0_y1, k0_y2, v0, forgetting, noise_var, clamp,
 *              gate_y1, gate_y2), state) or None]) */
static int Core_init(Core *self, PyObject *args, PyObject *kwds) {
    PyObject *axes, *dlp, *consts, *obs, *adapt = Py_None;
    if (!PyArg_ParseTuple(args, "OOOO|O", &axes, &dlp, &consts, &obs, &adapt))
        return -1;
    self->has_adapt = adapt != Py_None;
    if (self->has_adapt &&
        !PyArg_ParseTuple(adapt, "(dddddddd)((dd)(dd)(dddd)(dddd))", &self->ad_k0[0],
                          &self->ad_k0[1], &self->ad_v0, &self->ad_lam, &self->ad_nv,
                          &self->ad_clamp, &self->ad_gate[0], &self->ad_gate[1],
                          &self->ad_th[0][0], &self->ad_th[0][1], &self->ad_th[1][0],
                          &self->ad_th[1][1], &self->ad_p[0][0], &self->ad_p[0][1],
                          &self->ad_p[0][2], &self->ad_p[0][3], &self->ad_p[1][0],
                          &self->ad_p[1][1], &self->ad_p[1][2], &self->ad_p[1][3]))
        return -1;
    if (!PyArg_ParseTuple(consts, "dddddpp", &self->h, &self->hs, &self->damp, &self->lim,
                          &self->dist_scale, &self->vel_from_obs, &self->yaw_from_obs))
        return -1;
    const Py_ssize_t n = PySequence_Size(axes);
    if (n != 3 && n != N_AXES) {
        if (!PyErr_Occurred())
            PyErr_SetString(PyExc_ValueError, "3 or 5 axes expected");
        return -1;
    }
    self->n_axes = (int)n;
    for (Py_ssize_t a = 0; a < n; a++) {
        PyObject *t = PySequence_GetItem(axes, a);
        if (t == NULL)
            return -1;
        const int r = parse_axis(t, &self->ax[a]);
        Py_DECREF(t);
        if (r < 0)
            return -1;
    }
    self->has_dlp = dlp != Py_None;
    if (self->has_dlp) {
        double v[7];
        const Py_ssize_t nd = doubles(dlp, v, 7, "dlp");
        if (nd != 7) {
            if (!PyErr_Occurred())
                PyErr_SetString(PyExc_ValueError, "dlp: 7 floats expected");
            return -1;
        }
        set_bq(&self->dlp, v);
    }
    self->yaw_est_rad = 0.0;
    if (obs != Py_None && parse_observer(self, obs) < 0)
        return -1;
    return 0;
}

static PyObject *bq_state(const BQ *b) { return Py_BuildValue("(dd)", b->z1, b->z2); }

/* state(): ((integ, saturated, (z1, z2) of the velocity filter, ((z1, z2), ...) of the
 * stages) per axis, (z1, z2) of the disturbance low-pass or None, the adaptation's state
 * (FeedforwardAdaptation.state) or None) */
static PyObject *Core_state(Core *self, PyObject *Py_UNUSED(ignored)) {
    PyObject *axes = PyTuple_New(self->n_axes);
    if (axes == NULL)
        return NULL;
    for (int a = 0; a < self->n_axes; a++) {
        const Axis *x = &self->ax[a];
        PyObject *st = PyTuple_New(x->n_stages);
        if (st == NULL) {
            Py_DECREF(axes);
            return NULL;
        }
        for (int s = 0; s < x->n_stages; s++)
            PyTuple_SET_ITEM(st, s, bq_state(&x->stages[s]));
        PyTuple_SET_ITEM(axes, a,
                         Py_BuildValue("(diNN)", x->integ, x->saturated, bq_state(&x->dfilt), st));
    }
    PyObject *d = self->has_dlp ? bq_state(&self->dlp) : Py_NewRef(Py_None);
    PyObject *ad = Py_NewRef(Py_None);
    if (self->has_adapt) {
        Py_DECREF(ad);
        ad = Py_BuildValue("((dd)(dd)(dddd)(dddd))", self->ad_th[0][0], self->ad_th[0][1],
                           self->ad_th[1][0], self->ad_th[1][1], self->ad_p[0][0],
                           self->ad_p[0][1], self->ad_p[0][2], self->ad_p[0][3],
                           self->ad_p[1][0], self->ad_p[1][1], self->ad_p[1][2],
                           self->ad_p[1][3]);
        if (ad == NULL) {
            Py_DECREF(axes);
            Py_DECREF(d);
            return NULL;
        }
    }
    return Py_BuildValue("(NNN)", axes, d, ad);
}

static void Core_dealloc(Core *self) {
    if (self->zb.obj != NULL)
        PyBuffer_Release(&self->zb);
    if (self->bufb.obj != NULL)
        PyBuffer_Release(&self->bufb);
    if (self->cellb.obj != NULL)
        PyBuffer_Release(&self->cellb);
    Py_XDECREF(self->prev_p);
    Py_XDECREF(self->prev_v);
    Py_XDECREF(self->estimate);
    Py_XDECREF(self->dist);
    Py_XDECREF(self->cur);
    PyTypeObject *type = Py_TYPE(self);
    type->tp_free((PyObject *)self);
    Py_DECREF(type);
}

/* gemv(address, ilp64, a, x, y): y = a x with that function as the core calls it (for the
 * check against np.dot before a core is used) */
static PyObject *py_gemv(PyObject *mod, PyObject *args) {
    unsigned long long addr;
    int ilp64;
    PyObject *a, *x, *y;
    Py_ssize_t m, n;
    if (!PyArg_ParseTuple(args, "KiOOOnn", &addr, &ilp64, &a, &x, &y, &m, &n))
        return NULL;
    Py_buffer ab, xb, yb;
    if (get_buffer(a, &ab, m * n, "a") < 0)
        return NULL;
    if (get_buffer(x, &xb, n, "x") < 0) {
        PyBuffer_Release(&ab);
        return NULL;
    }
    if (get_buffer(y, &yb, m, "y") < 0) {
        PyBuffer_Release(&ab);
        PyBuffer_Release(&xb);
        return NULL;
    }
    if (ilp64)
        ((gemv64_t)(uintptr_t)addr)(101, 111, m, n, 1.0, ab.buf, n, xb.buf, 1, 0.0, yb.buf, 1);
    else
        ((gemv32_t)(uintptr_t)addr)(101, 111, (int)m, (int)n, 1.0, ab.buf, (int)n, xb.buf, 1,
                                    0.0, yb.buf, 1);
    PyBuffer_Release(&ab);
    PyBuffer_Release(&xb);
    PyBuffer_Release(&yb);
    Py_RETURN_NONE;
}

/* -- the loop's bookkeeping around the strategy (hdrive_hil/loop/cycle.py) ------------- */

/* RowWriter(rows): CycleStep's first writes of a move cycle into the record rows (a
 * RunRecord), row k of current_a, pos_m, vel_mps, arrived and truth, with the values numpy's
 * rows.<name>[k] = value stores: float64 and bool items copied, Python floats as they are,
 * bools as their truth.  The record's arrays are held from construction (a record whose
 * attribute names another array by now gets numpy's own assignment); a source array (the
 * answers' pos_m, vel_mps, arrived: one per link, refilled every cycle) is held from the
 * first cycle it is seen; anything else (another dtype or shape, ints, strings) is left to
 * numpy's assignment. */
#define N_ROWS 5
static const char *ROW_NAMES[N_ROWS] = {"current_a", "pos_m", "vel_mps", "arrived", "truth"};
static const Py_ssize_t ROW_WIDTH[N_ROWS] = {3, 3, 3, 3, 4};
static PyObject *row_names[N_ROWS];

typedef struct {
    PyObject_HEAD
    Py_buffer dst[N_ROWS];
    Py_buffer src[N_ROWS]; /* by row; only the answers' three are used */
} Writer;

static int numpy_put(PyObject *arr, Py_ssize_t k, PyObject *val) {
    PyObject *key = PyLong_FromSsize_t(k);
    if (key == NULL)
        return -1;
    const int r = PyObject_SetItem(arr, key, val);
    Py_DECREF(key);
    return r;
}

static int row_format_ok(const Py_buffer *b, int is_bool, int ndim, Py_ssize_t width) {
    return b->ndim == ndim && b->format != NULL && strcmp(b->format, is_bool ? "?" : "d") == 0 &&
           b->shape[ndim - 1] == width;
}

/* the cached buffer of source array val for row r, acquiring it when val is new; NULL: not a
 * usable array (no exception set) */
static Py_buffer *source(Writer *w, int r, PyObject *val, int is_bool) {
    Py_buffer *b = &w->src[r];
    if (b->obj == val)
        return b;
    if (b->obj != NULL)
        PyBuffer_Release(b);
    b->obj = NULL;
    if (!PyObject_CheckBuffer(val))
        return NULL;
    if (PyObject_GetBuffer(val, b, PyBUF_RECORDS_RO) < 0) {
        PyErr_Clear();
        b->obj = NULL;
        return NULL;
    }
    if (!row_format_ok(b, is_bool, 1, ROW_WIDTH[r])) {
        PyBuffer_Release(b);
        b->obj = NULL;
        return NULL;
    }
    return b;
}

/* row k of destination d from val; 1: done, 0: leave it to numpy, -1: exception */
static int copy_row(Writer *w, int r, Py_ssize_t k, PyObject *val) {
    const Py_buffer *d = &w->dst[r];
    const int is_bool = r == 3;
    const Py_ssize_t n = ROW_WIDTH[r];
    char *row = (char *)d->buf + k * d->strides[0];
    Py_buffer *b = source(w, r, val, is_bool);
    if (b != NULL) {
        for (Py_ssize_t j = 0; j < n; j++) {
            const char *s = (const char *)b->buf + j * b->strides[0];
            if (is_bool)
                row[j * d->strides[1]] = *s;
            else
                memcpy(row + j * d->strides[1], s, sizeof(double));
        }
        return 1;
    }
    if (!PyTuple_CheckExact(val) || PyTuple_GET_SIZE(val) != n)
        return 0;
    for (Py_ssize_t j = 0; j < n; j++) { /* check first: numpy's assignment is all or none */
        PyObject *item = PyTuple_GET_ITEM(val, j);
        if (is_bool ? !PyBool_Check(item) : !PyFloat_Check(item))
            return 0;
    }
    for (Py_ssize_t j = 0; j < n; j++) {
        PyObject *item = PyTuple_GET_ITEM(val, j);
        if (is_bool)
            row[j * d->strides[1]] = (char)(item == Py_True);
        else {
            const double v = PyFloat_AS_DOUBLE(item);
            memcpy(row + j * d->strides[1], &v, sizeof(double));
        }
    }
    return 1;
}

static int Writer_init(Writer *self, PyObject *args, PyObject *kwds) {
    PyObject *rows;
    if (!PyArg_ParseTuple(args, "O", &rows))
        return -1;
    for (int r = 0; r < N_ROWS; r++) {
        if (self->dst[r].obj != NULL) {
            PyErr_SetString(PyExc_RuntimeError, "RowWriter: initialised twice");
            return -1;
        }
        PyObject *arr = PyObject_GetAttr(rows, row_names[r]);
        if (arr == NULL)
            return -1;
        const int got = PyObject_GetBuffer(arr, &self->dst[r], PyBUF_RECORDS);
        Py_DECREF(arr);
        if (got < 0)
            return -1;
        if (!row_format_ok(&self->dst[r], r == 3, 2, ROW_WIDTH[r])) {
            PyErr_Format(PyExc_ValueError, "RowWriter: rows.%s is not a (n, %zd) %s array",
                         ROW_NAMES[r], ROW_WIDTH[r], r == 3 ? "bool" : "float64");
            return -1;
        }
    }
    return 0;
}

/* write(rows, k, sent, answers, truth) */
static PyObject *Writer_write(Writer *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 5) {
        PyErr_SetString(PyExc_TypeError, "write(rows, k, sent, answers, truth)");
        return NULL;
    }
    PyObject *rows = args[0];
    const Py_ssize_t k = PyLong_AsSsize_t(args[1]);
    if (k == -1 && PyErr_Occurred())
        return NULL;
    for (int r = 0; r < N_ROWS; r++) {
        PyObject *arr = PyObject_GetAttr(rows, row_names[r]);
        if (arr == NULL)
            return NULL;
        PyObject *val = r == 0   ? Py_NewRef(args[2])
                        : r == 4 ? Py_NewRef(args[4])
                                 : PyObject_GetAttr(args[3], row_names[r]);
        if (val == NULL) {
            Py_DECREF(arr);
            return NULL;
        }
        int done = 0;
        if (arr == self->dst[r].obj && k >= 0 && k < self->dst[r].shape[0])
            done = copy_row(self, r, k, val);
        if (done == 0)
            done = numpy_put(arr, k, val) < 0 ? -1 : 1;
        Py_DECREF(val);
        Py_DECREF(arr);
        if (done < 0)
            return NULL;
    }
    Py_RETURN_NONE;
}

static void Writer_dealloc(Writer *self) {
    for (int r = 0; r < N_ROWS; r++) {
        if (self->dst[r].obj != NULL)
            PyBuffer_Release(&self->dst[r]);
        if (self->src[r].obj != NULL)
            PyBuffer_Release(&self->src[r]);
    }
    PyTypeObject *type = Py_TYPE(self);
    type->tp_free((PyObject *)self);
    Py_DECREF(type);
}

static PyMethodDef Writer_methods[] = {
    {"write", (PyCFunction)(void (*)(void))Writer_write, METH_FASTCALL,
     "write(rows, k, sent, answers, truth): row k as CycleStep writes it."},
    {NULL, NULL, 0, NULL},
};


/* quantise(currents, step): (round(c / step) * step for each of the three), as Python rounds;
   a non-finite current is passed on unchanged */
static PyObject *py_quantise(PyObject *mod, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 2) {
        PyErr_SetString(PyExc_TypeError, "quantise(currents, step)");
        return NULL;
    }
    const double q = PyFloat_AsDouble(args[1]);
    if (q == -1.0 && PyErr_Occurred())
        return NULL;
    double c[3];
    for (int a = 0; a < 3; a++) {
        if (get_item(args[0], a, &c[a]) < 0)
            return NULL;
        if (!isfinite(c[a]))
            continue; /* passed on: the supervisor's check_currents stops on it */
        c[a] = round_step(c[a], q);
    }
    return Py_BuildValue("(ddd)", c[0], c[1], c[2]);
}

static PyMethodDef Core_methods[] = {
    {"update", (PyCFunction)(void (*)(void))Core_update, METH_FASTCALL,
     "update(k, i, applied, pos, vel, ref, vref, ff, vdef, vskew) -> (i_y1, i_y2, i_x)"},
    {"state", (PyCFunction)Core_state, METH_NOARGS, "The controllers' and filters' state."},
    {NULL, NULL, 0, NULL},
};

static PyMemberDef Core_members[] = {
    {"yaw_est_rad", T_DOUBLE, offsetof(Core, yaw_est_rad), READONLY, "The yaw estimate."},
    {NULL, 0, 0, 0, NULL},
};

static PyMethodDef module_methods[] = {
    {"gemv", py_gemv, METH_VARARGS, "gemv(address, ilp64, a, x, y, m, n): y = a x."},
    {"quantise", (PyCFunction)(void (*)(void))py_quantise, METH_FASTCALL,
     "quantise(currents, step): the currents rounded to the step, as Python rounds."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef moduledef = {
    PyModuleDef_HEAD_INIT,
    .m_name = "_fastcycle",
    .m_doc = "The observer strategy's cycle and the loop's bookkeeping in C.",
    .m_size = -1,
    .m_methods = module_methods,
};

/* module.<short name> = a heap type made from its slots (name: a literal, the type keeps it) */
static int add_type(PyObject *m, const char *name, int size, const char *doc, void *init,
                    void *dealloc, PyMethodDef *methods, PyMemberDef *members) {
    PyType_Slot slots[] = {
        {Py_tp_doc, (void *)doc},    {Py_tp_new, PyType_GenericNew}, {Py_tp_init, init},
        {Py_tp_dealloc, dealloc},    {Py_tp_methods, methods},       {Py_tp_members, members},
        {0, NULL},
    };
    PyType_Spec spec = {name, size, 0, Py_TPFLAGS_DEFAULT, slots};
    PyObject *type = PyType_FromSpec(&spec);
    if (type == NULL || PyModule_AddObject(m, strrchr(name, '.') + 1, type) < 0) {
        Py_XDECREF(type);
        return -1;
    }
    return 0;
}

static PyMemberDef no_members[] = {{NULL, 0, 0, 0, NULL}};

PyMODINIT_FUNC PyInit__fastcycle(void) {
    s_k = PyUnicode_InternFromString("k");
    s_yaw_rad = PyUnicode_InternFromString("yaw_rad");
    s_yaw_rate = PyUnicode_InternFromString("yaw_rate_radps");
    if (s_k == NULL || s_yaw_rad == NULL || s_yaw_rate == NULL)
        return NULL;
    for (int r = 0; r < N_ROWS; r++) {
        row_names[r] = PyUnicode_InternFromString(ROW_NAMES[r]);
        if (row_names[r] == NULL)
            return NULL;
    }
    PyObject *m = PyModule_Create(&moduledef);
    if (m == NULL)
        return NULL;
    if (add_type(m, "hdrive_hil.control._fastcycle.ObserverCore", sizeof(Core),
                 "The observer strategy's cycle in C (see hdrive_hil/control/fastcycle.py).",
                 Core_init, Core_dealloc, Core_methods, Core_members) < 0 ||
        add_type(m, "hdrive_hil.control._fastcycle.RowWriter", sizeof(Writer),
                 "The record rows of CycleStep's move cycles (see hdrive_hil/loop/cycle.py).",
                 Writer_init, Writer_dealloc, Writer_methods, no_members) < 0) {
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
