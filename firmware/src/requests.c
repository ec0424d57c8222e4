/* Host-to-device payloads: decoded and checked field by field, in the order of the field tables
 * of docs/protocol.md, with the verdicts protocol/payload.py gives (a field cut short is
 * BAD_LENGTH; a value outside its range BAD_PARAMETER naming the field; bytes after the last
 * field BAD_LENGTH, unless the frame is of a newer minor version, which may append fields). */
#include "requests.h"

#include <string.h>

typedef struct {
    const uint8_t *p;
    size_t n, pos;
    fw_verdict v;
} reader;

static int need(reader *r, size_t k)
{
    if (r->v.code) return 0;
    if (r->n - r->pos < k) {
        r->v.code = SL_NACK_BAD_LENGTH;
        r->v.field = 255;
        return 0;
    }
    return 1;
}

static void bad(reader *r, uint8_t field)
{
    if (!r->v.code) {
        r->v.code = SL_NACK_BAD_PARAMETER;
        r->v.field = field;
    }
}

static uint32_t u8(reader *r)
{
    if (!need(r, 1)) return 0;
    return r->p[r->pos++];
}

static uint32_t u16(reader *r)
{
    uint32_t v;
    if (!need(r, 2)) return 0;
    v = sl_get_u16(r->p + r->pos);
    r->pos += 2;
    return v;
}

static uint32_t u32(reader *r)
{
    uint32_t v;
    if (!need(r, 4)) return 0;
    v = sl_get_u32(r->p + r->pos);
    r->pos += 4;
    return v;
}

/* count f32 items, each finite and within [lo, hi]; checked after all of them are read, as the
 * Python decoder unpacks a field's items first */
static void f32s(reader *r, float *out, int count, float lo, float hi, uint8_t field)
{
    int i, ok = 1;
    if (!need(r, (size_t)count * 4u)) return;
    for (i = 0; i < count; i++) {
        uint32_t bits = sl_get_u32(r->p + r->pos);
        r->pos += 4;
        memcpy(&out[i], &bits, sizeof bits);
        if ((bits & 0x7F800000u) == 0x7F800000u || !(out[i] >= lo && out[i] <= hi)) ok = 0;
    }
    if (!ok) bad(r, field);
}

static fw_verdict finish(reader *r, int allow_trailing)
{
    if (!r->v.code && r->pos != r->n && !allow_trailing) {
        r->v.code = SL_NACK_BAD_LENGTH;
        r->v.field = 255;
    }
    return r->v;
}

int fw_is_request(uint8_t type)
{
    return type >= SL_HELLO && type <= SL_GET_STATUS;
}

fw_verdict fw_parse_request(uint8_t type, const uint8_t *p, size_t n, int allow_trailing,
                            fw_request *req)
{
    reader r;
    uint32_t v;
    r.p = p;
    r.n = n;
    r.pos = 0;
    r.v.code = 0;
    r.v.field = 255;
    memset(req, 0, sizeof *req);
    switch (type) {
    case SL_HELLO:
        req->hello_version = (uint8_t)u8(&r);
        req->hello_nonce = u32(&r);
        break;
    case SL_SET_RATE:
        v = u16(&r);
        if (!r.v.code && (v < 1 || v > 2000)) bad(&r, 0);
        req->rate_hz = (uint16_t)v;
        break;
    case SL_SET_RANGES:
        v = u8(&r);
        if (!r.v.code && v < 1) bad(&r, 0);
        req->acc_range_g = (uint8_t)v;
        v = u16(&r);
        if (!r.v.code && v < 1) bad(&r, 1);
        req->gyr_range_dps = (uint16_t)v;
        v = u16(&r);
        if (!r.v.code && v < 1) bad(&r, 2);
        req->mag_range_ut = (uint16_t)v;
        break;
    case SL_SET_OUTPUT_MODE:
        v = u8(&r);
        if (!r.v.code && (v < 1 || v > 3)) bad(&r, 0);
        req->mode = (uint8_t)v;
        break;
    case SL_CALIBRATE:
        v = u8(&r);
        if (!r.v.code && v != 1 && v != 2) bad(&r, 0);
        req->cal_kind = (uint8_t)v;
        v = u32(&r);
        if (!r.v.code && v < 1) bad(&r, 1);
        req->cal_mask = v;
        v = u16(&r);
        if (!r.v.code && v < 100) bad(&r, 2);
        req->cal_duration_ms = (uint16_t)v;
        break;
    case SL_SET_MAG_CALIBRATION:
        v = u8(&r);
        if (!r.v.code && v > 31) bad(&r, 0);
        req->mag_sensor = (uint8_t)v;
        f32s(&r, req->mag_hard_ut, 3, -5000.0f, 5000.0f, 1);
        f32s(&r, req->mag_soft, 9, -10.0f, 10.0f, 2);
        break;
    case SL_TIME_SYNC_REQUEST:
        if (need(&r, 8)) {
            req->host_time_us = (uint64_t)sl_get_u32(p) | (uint64_t)sl_get_u32(p + 4) << 32;
            r.pos = 8;
        }
        break;
    default: /* START_STREAM, STOP_STREAM, HEARTBEAT, GET_STATUS: no payload */
        break;
    }
    return finish(&r, allow_trailing);
}
