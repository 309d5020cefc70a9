/*
 * _fastcodec: the bit-twiddling core of hdrive-hil's frame codecs, in C.
 *
 * Nothing here knows the protocol: a Layout is built at start-up from the
 * signal layout that hdrive_hil/protocol/codec.py reads out of the loaded DBC
 * (cantools Message objects), so the DBC stays the single source of truth.
 * Semantics match the pure-Python generated codec and cantools exactly:
 *   scaled -> raw: rint((v - offset) / scale)   (rint = round half to even, like Python round)
 *   raw -> scaled: raw * scale + offset         (int result for integer scale and offset)
 * and the E2E CRC is CRC-8/SAE-J1850 over the 16-bit data ID (low byte first)
 * followed by payload bytes 1..len-1, stored in byte 0; the alive counter is
 * the low nibble of byte 1.  Payloads of at most 8 bytes; longer messages use
 * the Python codec.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stdint.h>

typedef struct {
    int shift;
    int nbits;
    int is_signed;
    int big_endian;
    int identity;   /* scale 1, offset 0: value is the raw integer */
    int int_result; /* integer scale and offset: value is an integer */
    double scale;
    double offset;
    double lo; /* minimum - tolerance, or -inf */
    double hi; /* maximum + tolerance, or +inf */
    uint64_t mask;
} Sig;

typedef struct {
    PyObject_HEAD
    Py_ssize_t length;
    Py_ssize_t nsig;
    Sig *sigs;
    int has_le;
    int has_be;
    int e2e;
    int crc_index;
    int counter_index;
    Py_ssize_t npayload;  /* signals other than CRC and Counter */
    int *payload_index;
    uint8_t id_lo;
    uint8_t id_hi;
} Layout;

static uint8_t CRC8[256];

static void crc_table_init(void) {
    for (int b = 0; b < 256; b++) {
        uint8_t c = (uint8_t)b;
        for (int i = 0; i < 8; i++) {
            c = (c & 0x80) ? (uint8_t)((c << 1) ^ 0x1D) : (uint8_t)(c << 1);
        }
        CRC8[b] = c;
    }
}

static inline uint8_t layout_crc(const Layout *L, const uint8_t *d) {
    uint8_t c = CRC8[0xFF ^ L->id_lo];
    c = CRC8[c ^ L->id_hi];
    for (Py_ssize_t i = 1; i < L->length; i++) {
        c = CRC8[c ^ d[i]];
    }
    return (uint8_t)(c ^ 0xFF);
}

static void Layout_dealloc(Layout *self) {
    PyMem_Free(self->sigs);
    PyMem_Free(self->payload_index);
    Py_TYPE(self)->tp_free((PyObject *)self);
}

/* Layout(length, signals, e2e, frame_id, crc_index, counter_index)
 * signals: sequence of (shift, nbits, is_signed, big_endian, identity, int_result,
 *                       scale, offset, lo, hi) */
static int Layout_init(Layout *self, PyObject *args, PyObject *kwds) {
    Py_ssize_t length;
    PyObject *signals;
    int e2e, frame_id, crc_index, counter_index;
    if (!PyArg_ParseTuple(args, "nOpiii", &length, &signals, &e2e, &frame_id, &crc_index,
                          &counter_index)) {
        return -1;
    }
    if (length < 0 || length > 8) {
        PyErr_SetString(PyExc_ValueError, "length must be 0..8");
        return -1;
    }
    PyObject *seq = PySequence_Fast(signals, "signals must be a sequence");
    if (seq == NULL) {
        return -1;
    }
    Py_ssize_t n = PySequence_Fast_GET_SIZE(seq);
    PyMem_Free(self->sigs);
    PyMem_Free(self->payload_index);
    self->sigs = PyMem_Calloc((size_t)(n ? n : 1), sizeof(Sig));
    self->payload_index = PyMem_Calloc((size_t)(n ? n : 1), sizeof(int));
    if (self->sigs == NULL || self->payload_index == NULL) {
        Py_DECREF(seq);
        PyErr_NoMemory();
        return -1;
    }
    self->length = length;
    self->nsig = n;
    self->has_le = self->has_be = 0;
    for (Py_ssize_t i = 0; i < n; i++) {
        Sig *s = &self->sigs[i];
        if (!PyArg_ParseTuple(PySequence_Fast_GET_ITEM(seq, i), "iiiiiidddd", &s->shift, &s->nbits,
                              &s->is_signed, &s->big_endian, &s->identity, &s->int_result,
                              &s->scale, &s->offset, &s->lo, &s->hi)) {
            Py_DECREF(seq);
            return -1;
        }
        if (s->nbits < 1 || s->nbits > 64 || s->shift < 0 || s->shift + s->nbits > 8 * length) {
            Py_DECREF(seq);
            PyErr_SetString(PyExc_ValueError, "signal does not fit the frame");
            return -1;
        }
        s->mask = s->nbits == 64 ? ~(uint64_t)0 : (((uint64_t)1 << s->nbits) - 1);
        if (s->big_endian) {
            self->has_be = 1;
        } else {
            self->has_le = 1;
        }
    }
    Py_DECREF(seq);
    self->e2e = e2e;
    self->crc_index = crc_index;
    self->counter_index = counter_index;
    self->id_lo = (uint8_t)(frame_id & 0xFF);
    self->id_hi = (uint8_t)((frame_id >> 8) & 0xFF);
    self->npayload = 0;
    for (Py_ssize_t i = 0; i < n; i++) {
        if (i != crc_index && i != counter_index) {
            self->payload_index[self->npayload++] = (int)i;
        }
    }
    return 0;
}

static PyObject *decode_values(const Layout *L, const uint8_t *d) {
    uint64_t le = 0, be = 0;
    if (L->has_le) {
        for (Py_ssize_t i = L->length - 1; i >= 0; i--) {
            le = (le << 8) | d[i];
        }
    }
    if (L->has_be) {
        for (Py_ssize_t i = 0; i < L->length; i++) {
            be = (be << 8) | d[i];
        }
    }
    PyObject *out = PyTuple_New(L->nsig);
    if (out == NULL) {
        return NULL;
    }
    for (Py_ssize_t i = 0; i < L->nsig; i++) {
        const Sig *s = &L->sigs[i];
        uint64_t raw = ((s->big_endian ? be : le) >> s->shift) & s->mask;
        PyObject *v;
        if (s->is_signed) {
            int64_t sraw = (int64_t)raw;
            if (s->nbits < 64 && (raw >> (s->nbits - 1)) & 1) {
                sraw = (int64_t)raw - ((int64_t)1 << s->nbits);
            }
            if (s->identity) {
                v = PyLong_FromLongLong(sraw);
            } else if (s->int_result) {
                v = PyLong_FromLongLong(sraw * (int64_t)s->scale + (int64_t)s->offset);
            } else if (s->offset == 0.0) {
                v = PyFloat_FromDouble((double)sraw * s->scale);
            } else {
                v = PyFloat_FromDouble((double)sraw * s->scale + s->offset);
            }
        } else {
            if (s->identity) {
                v = PyLong_FromUnsignedLongLong(raw);
            } else if (s->int_result) {
                v = PyLong_FromLongLong((int64_t)raw * (int64_t)s->scale + (int64_t)s->offset);
            } else if (s->offset == 0.0) {
                v = PyFloat_FromDouble((double)raw * s->scale);
            } else {
                v = PyFloat_FromDouble((double)raw * s->scale + s->offset);
            }
        }
        if (v == NULL) {
            Py_DECREF(out);
            return NULL;
        }
        PyTuple_SET_ITEM(out, i, v);
    }
    return out;
}

static int get_buffer(PyObject *obj, Py_buffer *view) {
    return PyObject_GetBuffer(obj, view, PyBUF_SIMPLE);
}

/* decode_fields(data) -> tuple of values in DBC signal order */
static PyObject *Layout_decode_fields(Layout *self, PyObject *data) {
    Py_buffer view;
    if (get_buffer(data, &view) < 0) {
        return NULL;
    }
    if (view.len != self->length) {
        PyErr_Format(PyExc_ValueError, "expected %zd bytes, got %zd", self->length, view.len);
        PyBuffer_Release(&view);
        return NULL;
    }
    PyObject *out = decode_values(self, (const uint8_t *)view.buf);
    PyBuffer_Release(&view);
    return out;
}

/* Raise ValueError((index, value)) so Python can name the signal. */
static int range_error(Py_ssize_t index, PyObject *value) {
    PyObject *arg = Py_BuildValue("(nO)", index, value);
    if (arg != NULL) {
        PyErr_SetObject(PyExc_ValueError, arg);
        Py_DECREF(arg);
    }
    return -1;
}

static int scaled_to_raw(const Sig *s, Py_ssize_t index, PyObject *obj, uint64_t *out) {
    double v = PyFloat_AsDouble(obj);
    if (v == -1.0 && PyErr_Occurred()) {
        return -1; /* TypeError for non-numbers */
    }
    if (isnan(v) || v < s->lo || v > s->hi) {
        return range_error(index, obj);
    }
    double r;
    if (s->identity) {
        r = rint(v);
    } else if (s->offset == 0.0) {
        r = rint(v / s->scale);
    } else {
        r = rint((v - s->offset) / s->scale);
    }
    if (!(r > -9.2e18 && r < 1.8e19)) {
        return range_error(index, obj);
    }
    int64_t ir = r < 9.2e18 ? (int64_t)r : (int64_t)(uint64_t)r;
    *out = (uint64_t)ir & s->mask;
    return 0;
}

static PyObject *assemble(const Layout *L, uint64_t le, uint64_t be) {
    uint8_t buf[8] = {0};
    for (Py_ssize_t i = 0; i < L->length; i++) {
        buf[i] = (uint8_t)((le >> (8 * i)) & 0xFF);
        buf[L->length - 1 - i] |= (uint8_t)((be >> (8 * i)) & 0xFF);
    }
    return PyBytes_FromStringAndSize((const char *)buf, L->length);
}

static inline void place(const Sig *s, uint64_t raw, uint64_t *le, uint64_t *be) {
    if (s->big_endian) {
        *be |= raw << s->shift;
    } else {
        *le |= raw << s->shift;
    }
}

/* encode_fields(values) -> bytes; values: sequence in DBC signal order */
static PyObject *Layout_encode_fields(Layout *self, PyObject *values) {
    PyObject *seq = PySequence_Fast(values, "values must be a sequence");
    if (seq == NULL) {
        return NULL;
    }
    if (PySequence_Fast_GET_SIZE(seq) != self->nsig) {
        Py_DECREF(seq);
        PyErr_Format(PyExc_TypeError, "expected %zd values", self->nsig);
        return NULL;
    }
    uint64_t le = 0, be = 0;
    for (Py_ssize_t i = 0; i < self->nsig; i++) {
        uint64_t raw;
        if (scaled_to_raw(&self->sigs[i], i, PySequence_Fast_GET_ITEM(seq, i), &raw) < 0) {
            Py_DECREF(seq);
            return NULL;
        }
        place(&self->sigs[i], raw, &le, &be);
    }
    Py_DECREF(seq);
    return assemble(self, le, be);
}

/* pack_e2e(payload_values, counter) -> bytes with Counter and CRC filled in.
 * payload_values: the signals other than CRC and Counter, in DBC order. */
static PyObject *Layout_pack_e2e(Layout *self, PyObject *const *args, Py_ssize_t nargs) {
    if (!self->e2e) {
        PyErr_SetString(PyExc_TypeError, "message is not E2E protected");
        return NULL;
    }
    if (nargs != 2) {
        PyErr_SetString(PyExc_TypeError, "pack_e2e(values, counter)");
        return NULL;
    }
    long counter = PyLong_AsLong(args[1]);
    if (counter == -1 && PyErr_Occurred()) {
        return NULL;
    }
    PyObject *seq = PySequence_Fast(args[0], "values must be a sequence");
    if (seq == NULL) {
        return NULL;
    }
    if (PySequence_Fast_GET_SIZE(seq) != self->npayload) {
        Py_DECREF(seq);
        PyErr_Format(PyExc_TypeError, "expected %zd values", self->npayload);
        return NULL;
    }
    uint64_t le = ((uint64_t)(counter & 0x0F)) << 8, be = 0;
    for (Py_ssize_t k = 0; k < self->npayload; k++) {
        int i = self->payload_index[k];
        uint64_t raw;
        if (scaled_to_raw(&self->sigs[i], i, PySequence_Fast_GET_ITEM(seq, k), &raw) < 0) {
            Py_DECREF(seq);
            return NULL;
        }
        place(&self->sigs[i], raw, &le, &be);
    }
    Py_DECREF(seq);
    uint8_t buf[8] = {0};
    for (Py_ssize_t i = 0; i < self->length; i++) {
        buf[i] = (uint8_t)((le >> (8 * i)) & 0xFF);
        buf[self->length - 1 - i] |= (uint8_t)((be >> (8 * i)) & 0xFF);
    }
    buf[0] = layout_crc(self, buf);
    return PyBytes_FromStringAndSize((const char *)buf, self->length);
}

/* check_decode(data, last_counter, max_delta) -> tuple | int
 *   tuple: accepted, decoded values in DBC order;
 *   1: wrong length, 2: bad CRC, 3: repeated counter, 16 + counter: stale counter.
 * last_counter < 0 means "no reference yet". */
static PyObject *Layout_check_decode(Layout *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 3) {
        PyErr_SetString(PyExc_TypeError, "check_decode(data, last_counter, max_delta)");
        return NULL;
    }
    long last = PyLong_AsLong(args[1]);
    long max_delta = PyLong_AsLong(args[2]);
    if ((last == -1 || max_delta == -1) && PyErr_Occurred()) {
        return NULL;
    }
    Py_buffer view;
    if (get_buffer(args[0], &view) < 0) {
        return NULL;
    }
    PyObject *result;
    const uint8_t *d = (const uint8_t *)view.buf;
    if (view.len != self->length || view.len < 2) {
        result = PyLong_FromLong(1);
    } else if (layout_crc(self, d) != d[0]) {
        result = PyLong_FromLong(2);
    } else {
        long counter = d[1] & 0x0F;
        long delta = last < 0 ? 1 : ((counter - last) & 0x0F);
        if (delta == 0) {
            result = PyLong_FromLong(3);
        } else if (delta > max_delta) {
            result = PyLong_FromLong(16 + counter);
        } else {
            result = decode_values(self, d);
        }
    }
    PyBuffer_Release(&view);
    return result;
}

static PyMethodDef Layout_methods[] = {
    {"decode_fields", (PyCFunction)Layout_decode_fields, METH_O,
     "decode_fields(data) -> tuple of values in DBC signal order"},
    {"encode_fields", (PyCFunction)Layout_encode_fields, METH_O,
     "encode_fields(values) -> bytes"},
    {"pack_e2e", (PyCFunction)(void (*)(void))Layout_pack_e2e, METH_FASTCALL,
     "pack_e2e(payload_values, counter) -> bytes with Counter and CRC"},
    {"check_decode", (PyCFunction)(void (*)(void))Layout_check_decode, METH_FASTCALL,
     "check_decode(data, last_counter, max_delta) -> tuple | int rejection code"},
    {NULL, NULL, 0, NULL},
};

static PyTypeObject LayoutType = {
    PyVarObject_HEAD_INIT(NULL, 0).tp_name = "hdrive_hil.protocol._fastcodec.Layout",
    .tp_basicsize = sizeof(Layout),
    .tp_itemsize = 0,
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_doc = "Compiled bit layout of one CAN message (built from the DBC at start-up).",
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)Layout_init,
    .tp_dealloc = (destructor)Layout_dealloc,
    .tp_methods = Layout_methods,
};

static PyObject *fc_crc(PyObject *module, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 2) {
        PyErr_SetString(PyExc_TypeError, "e2e_crc(frame_id, payload_after_crc)");
        return NULL;
    }
    long frame_id = PyLong_AsLong(args[0]);
    if (frame_id == -1 && PyErr_Occurred()) {
        return NULL;
    }
    Py_buffer view;
    if (get_buffer(args[1], &view) < 0) {
        return NULL;
    }
    uint8_t c = CRC8[0xFF ^ (frame_id & 0xFF)];
    c = CRC8[c ^ ((frame_id >> 8) & 0xFF)];
    const uint8_t *d = (const uint8_t *)view.buf;
    for (Py_ssize_t i = 0; i < view.len; i++) {
        c = CRC8[c ^ d[i]];
    }
    PyBuffer_Release(&view);
    return PyLong_FromLong(c ^ 0xFF);
}

static PyMethodDef module_methods[] = {
    {"e2e_crc", (PyCFunction)(void (*)(void))fc_crc, METH_FASTCALL,
     "e2e_crc(frame_id, payload_after_crc) -> int"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef fastcodec_module = {
    PyModuleDef_HEAD_INIT, "_fastcodec", "Compiled core of hdrive-hil's DBC-driven codecs.", -1,
    module_methods,
};

PyMODINIT_FUNC PyInit__fastcodec(void) {
    crc_table_init();
    if (PyType_Ready(&LayoutType) < 0) {
        return NULL;
    }
    PyObject *m = PyModule_Create(&fastcodec_module);
    if (m == NULL) {
        return NULL;
    }
    Py_INCREF(&LayoutType);
    if (PyModule_AddObject(m, "Layout", (PyObject *)&LayoutType) < 0) {
        Py_DECREF(&LayoutType);
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
