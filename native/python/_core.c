/* suitlink.native._core: the thin CPython binding of the C core (native/src). It only moves
 * buffers in and out: every algorithm is in the core files, which know nothing of Python.
 * Arrays cross through the buffer protocol (numpy arrays, bytes, bytearray, memoryview), so the
 * binding needs no numpy headers at build time and copies nothing it can use in place. */
#define PY_SSIZE_T_CLEAN
#include <Python.h>

#include <string.h>

#include "suitlink/cobs.h"
#include "suitlink/crc32.h"
#include "suitlink/ekf.h"
#include "suitlink/ekf_fixed.h"
#include "suitlink/frame.h"
#include "suitlink/messages.h"

/* -- buffers ------------------------------------------------------------------------------ */

/* A C-contiguous buffer of `count` items of one of the format characters in `kinds` (each of
 * size `itemsize`); count < 0: any length. kinds NULL: raw bytes of any format (a structured
 * array), length unchecked. */
static int get_array(PyObject *obj, Py_buffer *view, const char *name, const char *kinds,
                     Py_ssize_t itemsize, Py_ssize_t count, int writable)
{
    const char *f;
    int flags = PyBUF_C_CONTIGUOUS | (kinds ? PyBUF_FORMAT : 0) | (writable ? PyBUF_WRITABLE : 0);
    if (PyObject_GetBuffer(obj, view, flags) < 0) {
        PyErr_Format(PyExc_TypeError, "%s: needs a C-contiguous%s array", name,
                     writable ? " writable" : "");
        return -1;
    }
    if (kinds == NULL) {
        return 0;
    }
    f = view->format ? view->format : "B";
    while (*f == '@' || *f == '=' || *f == '<') f++;
    if (view->itemsize != itemsize || f[0] == '\0' || f[1] != '\0' || strchr(kinds, f[0]) == NULL) {
        PyErr_Format(PyExc_TypeError, "%s: items must be of format %s (size %zd), got '%s' (size %zd)",
                     name, kinds, itemsize, view->format ? view->format : "B", view->itemsize);
        PyBuffer_Release(view);
        return -1;
    }
    if (count >= 0 && view->len != count * itemsize) {
        PyErr_Format(PyExc_ValueError, "%s: needs %zd items, got %zd", name, count,
                     view->len / itemsize);
        PyBuffer_Release(view);
        return -1;
    }
    return 0;
}

#define F64 "d"
#define I64 "qlL"
#define I16 "h"
#define BOOL "?bB"

#define MAX_SENSORS_BINDING 1024

typedef struct {
    Py_buffer b[24];
    int n;
} buffers;

static void release_all(buffers *bs)
{
    while (bs->n > 0) PyBuffer_Release(&bs->b[--bs->n]);
}

static void *take(buffers *bs, PyObject *o, const char *name, const char *kinds, Py_ssize_t size,
                  Py_ssize_t count, int writable)
{
    if (get_array(o, &bs->b[bs->n], name, kinds, size, count, writable) < 0) return NULL;
    return bs->b[bs->n++].buf;
}

/* -- CRC and COBS --------------------------------------------------------------------------- */

static PyObject *py_crc32(PyObject *self, PyObject *args)
{
    Py_buffer b;
    unsigned long crc = 0;
    uint32_t c;
    (void)self;
    if (!PyArg_ParseTuple(args, "y*|k", &b, &crc)) return NULL;
    c = sl_crc32((uint32_t)crc, (const uint8_t *)b.buf, (size_t)b.len);
    PyBuffer_Release(&b);
    return PyLong_FromUnsignedLong(c);
}

static PyObject *py_cobs_encode(PyObject *self, PyObject *args)
{
    Py_buffer b;
    PyObject *out;
    size_t k;
    (void)self;
    if (!PyArg_ParseTuple(args, "y*", &b)) return NULL;
    out = PyBytes_FromStringAndSize(NULL, (Py_ssize_t)SL_COBS_MAX_ENCODED((size_t)b.len));
    if (out != NULL) {
        k = sl_cobs_encode((const uint8_t *)b.buf, (size_t)b.len, (uint8_t *)PyBytes_AS_STRING(out));
        _PyBytes_Resize(&out, (Py_ssize_t)k);
    }
    PyBuffer_Release(&b);
    return out;
}

static PyObject *py_cobs_decode(PyObject *self, PyObject *args)
{
    Py_buffer b;
    PyObject *out;
    long k;
    (void)self;
    if (!PyArg_ParseTuple(args, "y*", &b)) return NULL;
    out = PyBytes_FromStringAndSize(NULL, b.len);
    if (out == NULL) {
        PyBuffer_Release(&b);
        return NULL;
    }
    k = sl_cobs_decode((const uint8_t *)b.buf, (size_t)b.len, (uint8_t *)PyBytes_AS_STRING(out),
                       (size_t)b.len);
    PyBuffer_Release(&b);
    if (k < 0) {
        Py_DECREF(out);
        PyErr_SetString(PyExc_ValueError, k == SL_COBS_EZERO ? "zero byte inside a COBS block"
                        : k == SL_COBS_ESHORT ? "a code byte claims more bytes than remain"
                                              : "output longer than the buffer");
        return NULL;
    }
    _PyBytes_Resize(&out, (Py_ssize_t)k);
    return out;
}

/* -- the stream decoder (for the differential tests and the per-frame benchmark) ------------ */

typedef struct {
    PyObject *frames; /* list, or NULL: only count */
    Py_ssize_t count;
    int failed;
} collect_ctx;

static void collect(void *vctx, const sl_header *h, const uint8_t *payload, size_t len, size_t wire)
{
    collect_ctx *ctx = (collect_ctx *)vctx;
    PyObject *t;
    (void)wire;
    ctx->count++;
    if (ctx->frames == NULL || ctx->failed) return;
    t = Py_BuildValue("(BBBHHky#)", h->version, h->msg_type, h->flags, h->seq, h->ref_seq,
                      (unsigned long)h->time_us, (const char *)payload, (Py_ssize_t)len);
    if (t == NULL || PyList_Append(ctx->frames, t) < 0) ctx->failed = 1;
    Py_XDECREF(t);
}

static PyObject *stats_tuple(const sl_decoder *d)
{
    const sl_decoder_stats *s = &d->stats;
    return Py_BuildValue("(KKKKKKK)", (unsigned long long)s->frames,
                         (unsigned long long)s->frame_bytes, (unsigned long long)s->crc_errors,
                         (unsigned long long)s->crc_error_bytes, (unsigned long long)s->junk_bytes,
                         (unsigned long long)s->oversize, (unsigned long long)s->version_errors);
}

/* decode_stream(chunks, keep=True) -> (frames, stats, pending): the C decoder over the chunks,
 * frames as (version, type, flags, seq, ref_seq, time_us, payload) */
static PyObject *py_decode_stream(PyObject *self, PyObject *args)
{
    PyObject *chunks, *seq, *result = NULL;
    int keep = 1;
    Py_ssize_t i, n;
    sl_decoder *d;
    collect_ctx ctx = {NULL, 0, 0};
    (void)self;
    if (!PyArg_ParseTuple(args, "O|p", &chunks, &keep)) return NULL;
    seq = PySequence_Fast(chunks, "chunks must be a sequence of bytes-like objects");
    if (seq == NULL) return NULL;
    d = PyMem_Malloc(sizeof *d);
    if (d == NULL) {
        Py_DECREF(seq);
        return PyErr_NoMemory();
    }
    sl_decoder_init(d);
    if (keep && (ctx.frames = PyList_New(0)) == NULL) goto done;
    n = PySequence_Fast_GET_SIZE(seq);
    for (i = 0; i < n; i++) {
        Py_buffer b;
        if (PyObject_GetBuffer(PySequence_Fast_GET_ITEM(seq, i), &b, PyBUF_SIMPLE) < 0) goto done;
        sl_decoder_feed(d, (const uint8_t *)b.buf, (size_t)b.len, collect, &ctx);
        PyBuffer_Release(&b);
        if (ctx.failed) goto done;
    }
    if (keep) {
        result = Py_BuildValue("(ONn)", ctx.frames, stats_tuple(d), (Py_ssize_t)d->pending);
    } else {
        result = Py_BuildValue("(nNn)", ctx.count, stats_tuple(d), (Py_ssize_t)d->pending);
    }
done:
    Py_XDECREF(ctx.frames);
    Py_DECREF(seq);
    PyMem_Free(d);
    return result;
}

/* scan_raw(pieces, start, newest, slots, entries, seq, time_us, flags, row)
 *   -> (next, count, frame_bytes, newest)
 * The decoder's hot path: from pieces[start], every run that is a complete RAW_FRAME of version
 * 1.0 with all `slots` sensors, no SEQ_RESET, ref_seq 0 and (newest >= 0) the next sequence number
 * goes into row `row` onward of the output arrays; empty pieces are skipped. Stops at the first
 * other piece (left to the caller) or when the output is full. */
static PyObject *py_scan_raw(PyObject *self, PyObject *args)
{
    PyObject *pieces, *o_entries, *o_seq, *o_time, *o_flags;
    Py_ssize_t start, row, n, i, rows, count = 0;
    long newest;
    int slots;
    unsigned long long nbytes = 0;
    buffers bs;
    uint8_t *ent, *of, body[SL_MAX_WIRE];
    uint16_t *os;
    uint32_t *ot;
    (void)self;
    bs.n = 0;
    if (!PyArg_ParseTuple(args, "O!nliOOOOn", &PyList_Type, &pieces, &start, &newest, &slots,
                          &o_entries, &o_seq, &o_time, &o_flags, &row))
        return NULL;
    if (slots < 1 || slots > 32) {
        PyErr_SetString(PyExc_ValueError, "slots must be in 1..32");
        return NULL;
    }
    if (!(ent = take(&bs, o_entries, "entries", NULL, 1, -1, 1)) ||
        !(os = take(&bs, o_seq, "seq", "H", 2, -1, 1)) ||
        !(ot = take(&bs, o_time, "time_us", "IL", 4, -1, 1)) ||
        !(of = take(&bs, o_flags, "flags", "B", 1, -1, 1))) {
        release_all(&bs);
        return NULL;
    }
    rows = bs.b[1].len / 2;
    if (bs.b[2].len / 4 < rows) rows = bs.b[2].len / 4;
    if (bs.b[3].len < rows) rows = bs.b[3].len;
    if (bs.b[0].len / (19 * slots) < rows) rows = bs.b[0].len / (19 * slots);
    n = PyList_GET_SIZE(pieces);
    {
        const uint32_t full = slots == 32 ? 0xFFFFFFFFu : (((uint32_t)1 << slots) - 1u);
        const size_t want = SL_HEADER_SIZE + 4 + (size_t)slots * SL_RAW_ENTRY_SIZE + SL_CRC_SIZE;
        for (i = start; i < n && row < rows; i++) {
            PyObject *p = PyList_GET_ITEM(pieces, i);
            sl_header h;
            if (!PyBytes_Check(p)) break;
            if (PyBytes_GET_SIZE(p) == 0) continue;
            /* the decoder's own checks (size, stuffing, CRC, major version), then the hot
             * path's: a complete, in-order 1.0 RAW_FRAME with no SEQ_RESET and no ref_seq */
            if (sl_check_run((const uint8_t *)PyBytes_AS_STRING(p), (size_t)PyBytes_GET_SIZE(p),
                             body, &h) != (long)want ||
                h.version != SL_PROTOCOL_VERSION || h.msg_type != SL_RAW_FRAME ||
                (h.flags & SL_FLAG_SEQ_RESET) || h.ref_seq != 0 || sl_get_u32(body + 12) != full)
                break;
            if (newest >= 0) {
                if (h.seq != (uint16_t)((newest + 1) & 0xFFFF)) break;
                newest = h.seq;
            }
            memcpy(ent + (size_t)row * 19u * (size_t)slots, body + 16, 19u * (size_t)slots);
            os[row] = h.seq;
            ot[row] = h.time_us;
            of[row] = h.flags;
            row++;
            count++;
            nbytes += (unsigned long long)PyBytes_GET_SIZE(p);
        }
    }
    release_all(&bs);
    return Py_BuildValue("(nnKl)", i, count, nbytes, newest);
}

/* encode_frame(msg_type, payload, seq, time_us, flags, ref_seq, version) -> bytes */
static PyObject *py_encode_frame(PyObject *self, PyObject *args)
{
    Py_buffer b;
    unsigned int type, seq, flags, ref, version;
    unsigned long t;
    sl_header h;
    uint8_t out[SL_MAX_ENCODED];
    size_t k;
    (void)self;
    if (!PyArg_ParseTuple(args, "Iy*IkIII", &type, &b, &seq, &t, &flags, &ref, &version)) return NULL;
    if (type > 255 || seq > 0xFFFF || t > 0xFFFFFFFFul || flags > 255 || ref > 0xFFFF ||
        version > 255) {
        PyBuffer_Release(&b);
        PyErr_SetString(PyExc_OverflowError, "header field out of range");
        return NULL;
    }
    h.version = (uint8_t)version;
    h.msg_type = (uint8_t)type;
    h.flags = (uint8_t)flags;
    h.seq = (uint16_t)seq;
    h.ref_seq = (uint16_t)ref;
    h.time_us = (uint32_t)t;
    k = sl_frame_encode(&h, (const uint8_t *)b.buf, (size_t)b.len, out);
    PyBuffer_Release(&b);
    if (k == 0) {
        PyErr_Format(PyExc_ValueError, "payload exceeds %u bytes", SL_MAX_PAYLOAD);
        return NULL;
    }
    return PyBytes_FromStringAndSize((const char *)out, (Py_ssize_t)k);
}

/* -- message payloads ------------------------------------------------------------------------ */

static PyObject *payload_result(const uint8_t *buf, size_t k)
{
    if (k == 0) {
        PyErr_SetString(PyExc_ValueError, "a field is outside the range the spec allows");
        return NULL;
    }
    return PyBytes_FromStringAndSize((const char *)buf, (Py_ssize_t)k);
}

/* encode_payload(msg_type, fields) -> bytes: the C encoder of one device -> host message, with
 * the fields in the spec's order (lists for the prefixed ones; STATUS' records as tuples) */
static PyObject *py_encode_payload(PyObject *self, PyObject *args)
{
    unsigned int type;
    PyObject *f;
    uint8_t out[SL_MAX_PAYLOAD];
    (void)self;
    if (!PyArg_ParseTuple(args, "IO!", &type, &PyTuple_Type, &f)) return NULL;
    switch (type) {
    case SL_ACK: {
        unsigned char r;
        if (!PyArg_ParseTuple(f, "b", &r)) return NULL;
        return payload_result(out, sl_ack_encode(r, out));
    }
    case SL_NACK: {
        unsigned char r, c, fi;
        if (!PyArg_ParseTuple(f, "bbb", &r, &c, &fi)) return NULL;
        return payload_result(out, sl_nack_encode(r, c, fi, out));
    }
    case SL_TIME_SYNC_RESPONSE: {
        unsigned long long t1;
        unsigned long t2, t3;
        if (!PyArg_ParseTuple(f, "Kkk", &t1, &t2, &t3)) return NULL;
        return payload_result(out, sl_time_sync_response_encode(t1, (uint32_t)t2, (uint32_t)t3, out));
    }
    case SL_SENSOR_EVENT: {
        unsigned char s, e;
        if (!PyArg_ParseTuple(f, "bb", &s, &e)) return NULL;
        return payload_result(out, sl_sensor_event_encode(s, e, out));
    }
    case SL_LOG: {
        unsigned char level;
        const char *text;
        Py_ssize_t len;
        if (!PyArg_ParseTuple(f, "bs#", &level, &text, &len)) return NULL;
        return payload_result(out, sl_log_encode(level, text, (size_t)len, out));
    }
    case SL_CALIBRATION_RESULT: {
        unsigned char kind;
        unsigned long ok, failed;
        float q;
        if (!PyArg_ParseTuple(f, "bkkf", &kind, &ok, &failed, &q)) return NULL;
        return payload_result(out, sl_calibration_result_encode(kind, (uint32_t)ok, (uint32_t)failed,
                                                                q, out));
    }
    case SL_STATUS: {
        unsigned long up, drop;
        PyObject *recs, *fast;
        sl_sensor_status st[SL_MAX_SENSORS];
        Py_ssize_t i, n;
        if (!PyArg_ParseTuple(f, "kkO", &up, &drop, &recs)) return NULL;
        fast = PySequence_Fast(recs, "sensors must be a sequence");
        if (fast == NULL) return NULL;
        n = PySequence_Fast_GET_SIZE(fast);
        if (n > (Py_ssize_t)SL_MAX_SENSORS) {
            Py_DECREF(fast);
            return payload_result(out, 0);
        }
        for (i = 0; i < n; i++) {
            unsigned char s, b;
            short r, t;
            unsigned long lost;
            if (!PyArg_ParseTuple(PySequence_Fast_GET_ITEM(fast, i), "bbhhk", &s, &b, &r, &t, &lost)) {
                Py_DECREF(fast);
                return NULL;
            }
            if (r < -128 || r > 127) {
                Py_DECREF(fast);
                return payload_result(out, 0);
            }
            st[i].sensor = s;
            st[i].battery_pct = b;
            st[i].rssi_dbm = (int8_t)r;
            st[i].temperature_cc = t;
            st[i].radio_lost = (uint32_t)lost;
        }
        Py_DECREF(fast);
        return payload_result(out, sl_status_encode((uint32_t)up, (uint32_t)drop, st, (uint8_t)n, out));
    }
    case SL_DEVICE_INFO: {
        sl_device_info m;
        PyObject *lists[5];
        uint8_t placements[256], accr[256];
        uint16_t rates[256], gyrr[256], magr[256];
        unsigned long serial;
        unsigned char fw0, fw1, fw2, pv, count, accg, mode, streaming;
        unsigned short rate, gyr, mag;
        int li;
        if (!PyArg_ParseTuple(f, "bbbbkbOOOOOHbHHfffbb", &fw0, &fw1, &fw2, &pv, &serial, &count,
                              &lists[0], &lists[1], &lists[2], &lists[3], &lists[4], &rate, &accg,
                              &gyr, &mag, &m.acc_lsb_g, &m.gyr_lsb_dps, &m.mag_lsb_ut, &mode,
                              &streaming))
            return NULL;
        for (li = 0; li < 5; li++) {
            PyObject *fast = PySequence_Fast(lists[li], "a list field must be a sequence");
            Py_ssize_t i, n;
            if (fast == NULL) return NULL;
            n = PySequence_Fast_GET_SIZE(fast);
            if (n > 255) {
                Py_DECREF(fast);
                return payload_result(out, 0);
            }
            for (i = 0; i < n; i++) {
                long v = PyLong_AsLong(PySequence_Fast_GET_ITEM(fast, i));
                if (v == -1 && PyErr_Occurred()) {
                    Py_DECREF(fast);
                    return NULL;
                }
                if (v < 0 || v > (li == 0 || li == 2 ? 255 : 65535)) {
                    Py_DECREF(fast);
                    return payload_result(out, 0);
                }
                if (li == 0) placements[i] = (uint8_t)v;
                else if (li == 1) rates[i] = (uint16_t)v;
                else if (li == 2) accr[i] = (uint8_t)v;
                else if (li == 3) gyrr[i] = (uint16_t)v;
                else magr[i] = (uint16_t)v;
            }
            if (li == 0) m.n_placements = (uint8_t)n;
            else if (li == 1) m.n_rates = (uint8_t)n;
            else if (li == 2) m.n_acc_ranges = (uint8_t)n;
            else if (li == 3) m.n_gyr_ranges = (uint8_t)n;
            else m.n_mag_ranges = (uint8_t)n;
            Py_DECREF(fast);
        }
        m.fw_major = fw0;
        m.fw_minor = fw1;
        m.fw_patch = fw2;
        m.protocol_version = pv;
        m.serial = (uint32_t)serial;
        m.sensor_count = count;
        m.placements = placements;
        m.rates_hz = rates;
        m.acc_ranges_g = accr;
        m.gyr_ranges_dps = gyrr;
        m.mag_ranges_ut = magr;
        m.rate_hz = rate;
        m.acc_range_g = accg;
        m.gyr_range_dps = gyr;
        m.mag_range_ut = mag;
        m.output_mode = mode;
        m.streaming = streaming;
        return payload_result(out, sl_device_info_encode(&m, out));
    }
    case SL_RAW_FRAME:
    case SL_ORIENTATION_FRAME: {
        unsigned long mask;
        Py_buffer b;
        size_t k;
        int n = 0;
        uint32_t mm;
        if (!PyArg_ParseTuple(f, "ky*", &mask, &b)) return NULL;
        for (mm = (uint32_t)mask; mm; mm &= mm - 1) n++;
        {
            size_t esz = type == SL_RAW_FRAME ? SL_RAW_ENTRY_SIZE : SL_ORIENTATION_ENTRY_SIZE;
            sl_raw_entry re[32];
            sl_orientation_entry oe[32];
            /* the entries arrive as their wire bytes: decode them to structs, encode them back */
            uint8_t tmp[4 + 32 * 19];
            uint32_t got;
            if ((size_t)b.len != (size_t)n * esz) {
                PyBuffer_Release(&b);
                return payload_result(out, 0);
            }
            sl_put_u32(tmp, (uint32_t)mask);
            memcpy(tmp + 4, b.buf, (size_t)b.len);
            PyBuffer_Release(&b);
            if (type == SL_RAW_FRAME) {
                if (sl_raw_decode(tmp, 4 + (size_t)n * esz, &got, re) != n) return payload_result(out, 0);
                k = sl_raw_encode(got, re, out);
            } else {
                if (sl_orientation_decode(tmp, 4 + (size_t)n * esz, &got, oe) != n)
                    return payload_result(out, 0);
                k = sl_orientation_encode(got, oe, out);
            }
        }
        return payload_result(out, k);
    }
    default:
        PyErr_Format(PyExc_ValueError, "no C encoder for message type 0x%02X", type);
        return NULL;
    }
}

/* -- the filters ----------------------------------------------------------------------------- */

/* The start both packed steps share: the parameter struct from `raw` (exactly `size` bytes)
 * into `out`, and the boolean pack of `blocks` blocks taken into bs, whose length gives the
 * sensor count n (returned; -1 with an exception set). */
static Py_ssize_t packed_setup(Py_buffer *raw, void *out, size_t size, buffers *bs,
                               PyObject *bools, Py_ssize_t blocks, uint8_t **b)
{
    Py_ssize_t n;
    int ok = raw->len == (Py_ssize_t)size;
    if (ok) memcpy(out, raw->buf, size);
    PyBuffer_Release(raw);
    if (!ok) {
        PyErr_SetString(PyExc_ValueError, "parameters of the wrong size");
        return -1;
    }
    if (!(*b = take(bs, bools, "bools", BOOL, 1, -1, 1))) return -1;
    n = bs->b[0].len / blocks;
    if (n < 1 || n > MAX_SENSORS_BINDING || bs->b[0].len != blocks * n) {
        release_all(bs);
        PyErr_Format(PyExc_ValueError, "the boolean pack must hold %zd x n, n in 1..1024", blocks);
        return -1;
    }
    return n;
}

/* fixed_step_packed(coef_bytes, words, flags, gyr, acc, mag_or_None, dt_us): one step of the
 * fixed-point filter with its state in two packed buffers (fusion/ekf_fixed.py _PACK_W,
 * _PACK_B): int64 words q 4n, bias 3n, p 36n, acc_lp 3n, mag_norm_ref n, mag_dip_ref n,
 * mag_disturbed_us n, rest_us n, q_carry 6n; bools initialised, mag_ref_known, mag_disturbed,
 * at_rest, mag_calibrated, n each. */
static PyObject *py_fixed_step_packed(PyObject *self, PyObject *args)
{
    Py_buffer cb;
    PyObject *wo, *fo, *g, *a, *m;
    long dt;
    sl_fixed_coef c;
    sl_fixed_state s;
    buffers bs;
    Py_ssize_t n;
    sl_fx_word *w;
    uint8_t *f;
    const int16_t *gy, *ac, *mg = NULL;
    int rc;
    (void)self;
    bs.n = 0;
    if (!PyArg_ParseTuple(args, "y*OOOOOl", &cb, &wo, &fo, &g, &a, &m, &dt)) return NULL;
    if ((n = packed_setup(&cb, &c, sizeof c, &bs, fo, 5, &f)) < 0) return NULL;
    if (!(w = take(&bs, wo, "words", I64, 8, 56 * n, 1)) ||
        !(gy = take(&bs, g, "gyr", I16, 2, 3 * n, 0)) || !(ac = take(&bs, a, "acc", I16, 2, 3 * n, 0)) ||
        (m != Py_None && !(mg = take(&bs, m, "mag", I16, 2, 3 * n, 0)))) {
        release_all(&bs);
        return NULL;
    }
    s.q = (sl_fx_word(*)[4])w;
    s.bias = (sl_fx_word(*)[3])(w + 4 * n);
    s.p = (sl_fx_word(*)[36])(w + 7 * n);
    s.acc_lp = (sl_fx_word(*)[3])(w + 43 * n);
    s.mag_norm_ref = w + 46 * n;
    s.mag_dip_ref = w + 47 * n;
    s.mag_disturbed_us = w + 48 * n;
    s.rest_us = w + 49 * n;
    s.q_carry = (sl_fx_word(*)[6])(w + 50 * n);
    s.initialised = f;
    s.mag_ref_known = f + n;
    s.mag_disturbed = f + 2 * n;
    s.at_rest = f + 3 * n;
    s.mag_calibrated = f + 4 * n;
    rc = sl_fixed_step(&c, &s, (int)n, gy, ac, mg, (int32_t)(dt > 0x7FFFFFFFL || dt < 0 ? 0 : dt));
    release_all(&bs);
    if (rc < 0) {
        PyErr_Format(PyExc_ValueError, "dt_us must be a whole number of µs in 1..999999, got %ld", dt);
        return NULL;
    }
    Py_RETURN_NONE;
}

/* ekf_step_packed(params_bytes, floats, bools, gyr, acc, mag_or_None, dt_s, saturated_or_None,
 *                 mag_calibrated): ekf_step with the state in two packed buffers (fusion/ekf.py
 * _PACK_F, _PACK_B): floats q 4n, bias 3n, p 36n, mag_norm_ref n, mag_dip_ref n,
 * mag_disturbed_s n, rest_s n, acc_lp_earth 3n, acc_lp_age_s n; bools initialised,
 * mag_ref_known, mag_disturbed, at_rest, reacquire, n each. */
static PyObject *py_ekf_step_packed(PyObject *self, PyObject *args)
{
    Py_buffer pb;
    PyObject *fo, *bo, *g, *a, *m, *sat, *cal;
    double dt, *f;
    uint8_t *b;
    sl_ekf_params p;
    sl_ekf_state s;
    buffers bs;
    Py_ssize_t n;
    const double *gy, *ac, *mg = NULL;
    const uint8_t *sa = NULL, *ca;
    int rc;
    (void)self;
    bs.n = 0;
    if (!PyArg_ParseTuple(args, "y*OOOOOdOO", &pb, &fo, &bo, &g, &a, &m, &dt, &sat, &cal)) return NULL;
    if ((n = packed_setup(&pb, &p, sizeof p, &bs, bo, 5, &b)) < 0) return NULL;
    if (!(f = take(&bs, fo, "floats", F64, 8, 51 * n, 1)) ||
        !(gy = take(&bs, g, "gyr", F64, 8, 3 * n, 0)) || !(ac = take(&bs, a, "acc", F64, 8, 3 * n, 0)) ||
        (m != Py_None && !(mg = take(&bs, m, "mag", F64, 8, 3 * n, 0))) ||
        (sat != Py_None && !(sa = take(&bs, sat, "saturated", BOOL, 1, n, 0))) ||
        !(ca = take(&bs, cal, "mag_calibrated", BOOL, 1, n, 0))) {
        release_all(&bs);
        return NULL;
    }
    s.q = (double(*)[4])f;
    s.bias = (double(*)[3])(f + 4 * n);
    s.p = (double(*)[36])(f + 7 * n);
    s.mag_norm_ref = f + 43 * n;
    s.mag_dip_ref = f + 44 * n;
    s.mag_disturbed_s = f + 45 * n;
    s.rest_s = f + 46 * n;
    s.acc_lp_earth = (double(*)[3])(f + 47 * n);
    s.initialised = b;
    s.mag_ref_known = b + n;
    s.mag_disturbed = b + 2 * n;
    s.at_rest = b + 3 * n;
    s.reacquire = b + 4 * n;
    s.acc_lp_age_s = f + 50 * n;
    rc = sl_ekf_step(&p, &s, (int)n, gy, ac, mg, dt, sa, ca);
    release_all(&bs);
    if (rc < 0) {
        PyErr_Format(PyExc_ValueError, "dt_s must be > 0, got %g", dt);
        return NULL;
    }
    Py_RETURN_NONE;
}

static PyMethodDef methods[] = {
    {"crc32", py_crc32, METH_VARARGS, "crc32(data, crc=0): CRC-32/ISO-HDLC, as zlib.crc32"},
    {"cobs_encode", py_cobs_encode, METH_VARARGS, "COBS-encode bytes"},
    {"cobs_decode", py_cobs_decode, METH_VARARGS, "COBS-decode bytes (ValueError if invalid)"},
    {"decode_stream", py_decode_stream, METH_VARARGS, "the C stream decoder over chunks"},
    {"scan_raw", py_scan_raw, METH_VARARGS, "the decoder's RAW_FRAME hot path"},
    {"encode_frame", py_encode_frame, METH_VARARGS, "one frame on the wire"},
    {"encode_payload", py_encode_payload, METH_VARARGS, "a device -> host payload"},
    {"fixed_step_packed", py_fixed_step_packed, METH_VARARGS,
     "one step of the fixed-point filter, its state in two packed buffers"},
    {"ekf_step_packed", py_ekf_step_packed, METH_VARARGS,
     "one step of the float filter, its state in two packed buffers"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_core",
                                    "suitlink's C core (native/), bound to Python", -1, methods,
                                    NULL, NULL, NULL, NULL};

PyMODINIT_FUNC PyInit__core(void) { return PyModule_Create(&module); }
