/* The router firmware's logic (fw/router.h): the device session of docs/protocol.md §5.1, the
 * sample scheduler, the stream frames, STATUS, SENSOR_EVENT, the two calibrations, the
 * on-device filter, the deliberate misbehaviours of a conformance bench, and the recovery from
 * a stuck host link. Sans-IO: every function takes the time; nothing here touches hardware. */
#include "fw/router.h"

#include <string.h>

#include "requests.h"
#include "suitlink/cobs.h"
#include "suitlink/crc32.h"

#define FW_MAJOR 1u
#define FW_MINOR 0u
#define FW_PATCH 0u
#define LATE_REPLY_US 300000u
#define OVERRUN_PERIODS 8u  /* this far behind, the scheduler skips ahead instead of catching up */
#define GYRO_STILL_VAR 1600 /* counts²: σ above 40 counts (about 2.4 °/s) means the sensor moved */

static const uint16_t RATES[] = {60, 100, 120, 200, 240, 500, 1000};
static const uint8_t ACC_RANGES[] = {2, 4, 8, 16};
static const uint16_t GYR_RANGES[] = {250, 500, 1000, 2000};
static const uint16_t MAG_RANGES[] = {4900};
static const uint8_t PLACEMENTS[FW_SLOTS] = {0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14,
                                              15, 16};

/* -- small helpers ------------------------------------------------------------------------ */

uint32_t sl_router_device_us(const sl_router *r, uint64_t now_us)
{
    return (uint32_t)(now_us + r->clock_offset_us);
}

static uint32_t tick(const sl_router *r)
{
    return r->ticks ? r->ticks() : 0u;
}

static int streaming(const sl_router *r)
{
    return r->state == FW_STREAMING;
}

/* period k of the current sampling run starts at t0 + floor(k * 1e6 * factor / rate) µs */
static uint64_t period_start(const sl_router *r, uint64_t k)
{
    uint64_t scale = (r->misbehave & FW_MIS_RATE_OFF) ? 1050000u : 1000000u;
    return r->sample_t0_us + k * scale / r->rate_hz;
}

static uint32_t period_us(const sl_router *r)
{
    return (uint32_t)((2000000u / r->rate_hz + 1u) / 2u); /* rounded, as the Python router */
}

/* -- output: the TX ring, the held replies, the radio queue --------------------------------- */

static int tx_put(sl_router *r, const uint8_t *data, size_t n)
{
    size_t tail, first;
    if (n > FW_TX_RING - r->tx_len) {
        r->counters.tx_dropped++;
        return 0;
    }
    if (r->tx_len == 0) r->tx_progress_us = r->now_us;
    tail = (r->tx_head + r->tx_len) % FW_TX_RING;
    first = FW_TX_RING - tail < n ? FW_TX_RING - tail : n;
    memcpy(r->tx + tail, data, first);
    memcpy(r->tx, data + first, n - first);
    r->tx_len += n;
    return 1;
}

size_t sl_router_tx_peek(const sl_router *r, const uint8_t **data)
{
    size_t run = FW_TX_RING - r->tx_head;
    *data = r->tx + r->tx_head;
    return r->tx_len < run ? r->tx_len : run;
}

void sl_router_tx_consume(sl_router *r, size_t n, uint64_t now_us)
{
    if (n > r->tx_len) n = r->tx_len;
    if (n == 0) return;
    r->tx_head = (r->tx_head + n) % FW_TX_RING;
    r->tx_len -= n;
    r->tx_progress_us = now_us;
}

static void radio_put(sl_router *r, const uint8_t *pkt, uint8_t n)
{
    uint8_t slot;
    if (r->ro_len == FW_RADIO_OUT) { /* the radio is behind: the oldest report goes */
        r->ro_head = (uint8_t)((r->ro_head + 1u) % FW_RADIO_OUT);
        r->ro_len--;
    }
    slot = (uint8_t)((r->ro_head + r->ro_len) % FW_RADIO_OUT);
    memcpy(r->radio_out[slot], pkt, n);
    r->radio_out_len[slot] = n;
    r->ro_len++;
}

size_t sl_router_radio_peek(const sl_router *r, const uint8_t **data)
{
    if (!r->ro_len) return 0;
    *data = r->radio_out[r->ro_head];
    return r->radio_out_len[r->ro_head];
}

void sl_router_radio_pop(sl_router *r)
{
    if (!r->ro_len) return;
    r->ro_head = (uint8_t)((r->ro_head + 1u) % FW_RADIO_OUT);
    r->ro_len--;
}

static void hold(sl_router *r, const uint8_t *data, size_t n)
{
    if (r->held_n == FW_HELD || n > FW_HELD_BYTES - r->held_used) {
        r->counters.tx_dropped++;
        return;
    }
    memcpy(r->held + r->held_used, data, n);
    r->held_len[r->held_n] = (uint16_t)n;
    r->held_until[r->held_n] = r->now_us + LATE_REPLY_US;
    r->held_used = (uint16_t)(r->held_used + n);
    r->held_n++;
}

static void release_held(sl_router *r, uint64_t now_us)
{
    while (r->held_n && r->held_until[0] <= now_us) {
        size_t n = r->held_len[0];
        uint8_t i;
        tx_put(r, r->held, n);
        memmove(r->held, r->held + n, r->held_used - n);
        r->held_used = (uint16_t)(r->held_used - n);
        for (i = 1; i < r->held_n; i++) {
            r->held_len[i - 1] = r->held_len[i];
            r->held_until[i - 1] = r->held_until[i];
        }
        r->held_n--;
    }
}

/* A frame with a CRC that is off by one bit: the bad_crc misbehaviour. */
static size_t encode_bad_crc(const sl_header *h, const uint8_t *payload, size_t len, uint8_t *out)
{
    uint8_t body[SL_MAX_FRAME];
    uint32_t crc;
    size_t n;
    sl_header_pack(h, body);
    memcpy(body + SL_HEADER_SIZE, payload, len);
    crc = sl_crc32(0, body, SL_HEADER_SIZE + len) ^ 1u;
    sl_put_u32(body + SL_HEADER_SIZE + len, crc);
    out[0] = 0;
    n = sl_cobs_encode(body, SL_HEADER_SIZE + len + SL_CRC_SIZE, out + 1);
    out[n + 1] = 0;
    return n + 2;
}

/* Send one frame: numbered, flagged, encoded, into the ring (or held, or dropped when full). */
static void send(sl_router *r, uint8_t type, size_t len, int reply, uint16_t ref_seq,
                 uint32_t time_us)
{
    sl_header h;
    size_t n;
    int stream = type == SL_RAW_FRAME || type == SL_ORIENTATION_FRAME;
    int corrupt = 0;
    if (stream) {
        r->stream_frames++;
        if ((r->misbehave & FW_MIS_SKIP_SEQ) && r->stream_frames % 50u == 0) r->seq_shift++;
        corrupt = (r->misbehave & FW_MIS_BAD_CRC) && r->stream_frames % 25u == 0;
    }
    h.version = SL_PROTOCOL_VERSION;
    h.msg_type = type;
    h.flags = (uint8_t)((reply ? SL_FLAG_RESPONSE : 0u) | (r->unsynced ? SL_FLAG_SEQ_RESET : 0u));
    h.seq = (uint16_t)(r->seq + r->seq_shift);
    h.ref_seq = reply ? ref_seq : 0;
    h.time_us = time_us;
    r->seq++;
    n = corrupt ? encode_bad_crc(&h, r->payload, len, r->frame_buf)
                : sl_frame_encode(&h, r->payload, len, r->frame_buf);
    if (n == 0) return;
    if (reply && (r->misbehave & FW_MIS_LATE_REPLY)) {
        hold(r, r->frame_buf, n);
    } else {
        tx_put(r, r->frame_buf, n);
    }
}

static void send_now(sl_router *r, uint8_t type, size_t len, int reply, uint16_t ref_seq)
{
    send(r, type, len, reply, ref_seq, sl_router_device_us(r, r->now_us));
}

static void nack(sl_router *r, uint8_t type, uint8_t code, uint16_t ref, uint8_t field)
{
    if ((r->misbehave & FW_MIS_WRONG_NACK) && code == SL_NACK_BAD_PARAMETER) {
        code = SL_NACK_INTERNAL;
    }
    send_now(r, SL_NACK, sl_nack_encode(type, code, field, r->payload), 1, ref);
}

static void ack(sl_router *r, uint8_t type, uint16_t ref)
{
    send_now(r, SL_ACK, sl_ack_encode(type, r->payload), 1, ref);
}

static void log_line(sl_router *r, uint8_t level, const char *text)
{
    send_now(r, SL_LOG, sl_log_encode(level, text, strlen(text), r->payload), 0, 0);
}

/* -- radio reports ------------------------------------------------------------------------ */

static void report_config(sl_router *r, int boot)
{
    uint8_t p[FW_CONFIG_SIZE];
    p[0] = FW_RADIO_CONFIG;
    p[1] = r->epoch;
    sl_put_u16(p + 2, r->rate_hz);
    p[4] = r->acc_range_g;
    sl_put_u16(p + 5, r->gyr_range_dps);
    sl_put_u16(p + 7, r->mag_range_ut);
    p[9] = (uint8_t)((r->sampling ? 1u : 0u) | (boot ? 2u : 0u));
    radio_put(r, p, FW_CONFIG_SIZE);
}

static void report_taken(sl_router *r, const fw_sample *s, uint8_t flags, uint32_t t_us,
                         uint16_t seq)
{
    uint8_t p[FW_TAKEN_SIZE];
    p[0] = FW_RADIO_TAKEN;
    p[1] = s->epoch;
    p[2] = flags;
    p[3] = 0;
    sl_put_u32(p + 4, s->index);
    sl_put_u32(p + 8, t_us);
    sl_put_u16(p + 12, seq);
    radio_put(r, p, FW_TAKEN_SIZE);
}

static void report_cost(sl_router *r)
{
    uint8_t p[FW_COST_SIZE];
    memset(p, 0, sizeof p);
    p[0] = FW_RADIO_COST;
    sl_put_u32(p + 4, r->counters.steps);
    sl_put_u32(p + 8, r->counters.fuse_ticks);
    sl_put_u32(p + 12, r->counters.encode_ticks);
    sl_put_u32(p + 16, r->counters.frames);
    sl_put_u32(p + 20, r->config.tick_hz);
    sl_put_u32(p + 24, r->counters.stack_used);
    radio_put(r, p, FW_COST_SIZE);
}

/* -- the filter --------------------------------------------------------------------------- */

static void fusion_reset(sl_router *r)
{
    int i;
    sl_fixed_state *s = &r->fusion;
    s->q = r->f_q;
    s->bias = r->f_bias;
    s->p = r->f_p;
    s->acc_lp = r->f_acc;
    s->mag_norm_ref = r->f_norm;
    s->mag_dip_ref = r->f_dip;
    s->mag_disturbed_us = r->f_dist_us;
    s->rest_us = r->f_rest_us;
    s->q_carry = r->f_carry;
    s->initialised = r->f_init;
    s->mag_ref_known = r->f_ref;
    s->mag_disturbed = r->f_dist;
    s->at_rest = r->f_rest;
    s->mag_calibrated = r->mag_calibrated; /* the host's calibrations, as applied here */
    for (i = 0; i < (int)FW_SLOTS; i++) sl_fixed_reset(s, i);
    sl_fixed_coef_default(&r->coef);
}

/* -- configuration ------------------------------------------------------------------------ */

static void config_changed(sl_router *r)
{
    r->epoch++;
    r->q_len = 0;       /* samples made for the old rate or ranges are void */
    fusion_reset(r);
    report_config(r, 0);
}

static void set_streaming(sl_router *r, int on)
{
    if (on == streaming(r)) return;
    r->state = on ? FW_STREAMING : FW_SESSION;
}

static size_t device_info(sl_router *r)
{
    sl_device_info m;
    m.fw_major = FW_MAJOR;
    m.fw_minor = FW_MINOR;
    m.fw_patch = FW_PATCH;
    m.protocol_version = SL_PROTOCOL_VERSION;
    m.serial = r->serial;
    m.sensor_count = FW_SLOTS;
    m.n_placements = FW_SLOTS;
    m.placements = PLACEMENTS;
    m.n_rates = (uint8_t)(sizeof RATES / sizeof RATES[0]);
    m.rates_hz = RATES;
    m.n_acc_ranges = (uint8_t)sizeof ACC_RANGES;
    m.acc_ranges_g = ACC_RANGES;
    m.n_gyr_ranges = (uint8_t)(sizeof GYR_RANGES / sizeof GYR_RANGES[0]);
    m.gyr_ranges_dps = GYR_RANGES;
    m.n_mag_ranges = (uint8_t)(sizeof MAG_RANGES / sizeof MAG_RANGES[0]);
    m.mag_ranges_ut = MAG_RANGES;
    m.rate_hz = r->rate_hz;
    m.acc_range_g = r->acc_range_g;
    m.gyr_range_dps = r->gyr_range_dps;
    m.mag_range_ut = r->mag_range_ut;
    m.acc_lsb_g = (float)r->acc_range_g / 32768.0f;
    m.gyr_lsb_dps = (float)r->gyr_range_dps / 32768.0f;
    m.mag_lsb_ut = (float)r->mag_range_ut / 32768.0f;
    m.output_mode = r->output_mode;
    m.streaming = (uint8_t)streaming(r);
    return sl_device_info_encode(&m, r->payload);
}

static void send_status(sl_router *r, int reply, uint16_t ref)
{
    sl_sensor_status s[FW_SLOTS];
    uint8_t n = 0, i;
    uint64_t dev = r->now_us + r->clock_offset_us;
    for (i = 0; i < FW_SLOTS; i++) {
        if (!r->connected[i]) continue;
        s[n].sensor = i;
        s[n].battery_pct = r->battery[i];
        s[n].rssi_dbm = r->rssi[i];
        s[n].temperature_cc = r->temperature[i];
        s[n].radio_lost = r->radio_lost[i];
        n++;
    }
    r->last_status_us = r->now_us;
    send_now(r, SL_STATUS,
             sl_status_encode((uint32_t)(dev / 1000u), r->counters.tx_dropped, s, n, r->payload),
             reply, ref);
}

/* -- requests ------------------------------------------------------------------------------ */

static int in_u16(const uint16_t *list, size_t n, uint32_t v)
{
    size_t i;
    for (i = 0; i < n; i++) {
        if (list[i] == v) return 1;
    }
    return 0;
}

static void start_calibration(sl_router *r, const fw_request *q, uint16_t ref)
{
    int i;
    memset(&r->cal, 0, sizeof r->cal);
    r->cal.kind = q->cal_kind;
    r->cal.mask = q->cal_mask;
    r->cal.ref_seq = ref;
    r->cal.end_us = r->now_us + (uint64_t)q->cal_duration_ms * 1000u;
    for (i = 0; i < (int)FW_SLOTS; i++) {
        int a;
        for (a = 0; a < 3; a++) {
            r->cal.lo[i][a] = INT16_MAX;
            r->cal.hi[i][a] = INT16_MIN;
        }
    }
}

static void store_mag(sl_router *r, uint8_t sensor, const float hard_ut[3], const float soft[9])
{
    float lsb = (float)r->mag_range_ut / 32768.0f;
    int a, clear = 1;
    for (a = 0; a < 3; a++) r->mag_hard[sensor][a] = hard_ut[a] / lsb;
    memcpy(r->mag_soft[sensor], soft, 9 * sizeof(float));
    /* a zero offset and the identity clear it (the protocol's SET_MAG_CALIBRATION): the filter
     * then treats the magnetometer as uncalibrated again */
    for (a = 0; a < 3; a++) clear = clear && hard_ut[a] == 0.0f;
    for (a = 0; a < 9; a++) clear = clear && soft[a] == (a % 4 == 0 ? 1.0f : 0.0f);
    r->mag_calibrated[sensor] = (uint8_t)!clear;
    /* the filter's field reference and heading were learned on the field as it was: start
     * them again, as the host's filter does on a new calibration */
    sl_fixed_relearn(&r->coef, &r->fusion, sensor);
}

static void handle(sl_router *r, const sl_header *h, const uint8_t *payload, size_t len)
{
    uint8_t t = h->msg_type;
    uint16_t ref = h->seq;
    fw_request q;
    fw_verdict v;
    if (h->flags & SL_FLAG_RESPONSE) return; /* replies from the host are not requests */
    if (!fw_is_request(t)) { /* unknown, or a device-to-host type: not a request */
        nack(r, t, SL_NACK_UNKNOWN_MESSAGE, ref, 255);
        return;
    }
    v = fw_parse_request(t, payload, len, (h->version & 15u) > SL_PROTOCOL_MINOR, &q);
    if (v.code) {
        nack(r, t, v.code, ref, v.field);
        return;
    }
    if (r->state == FW_IDLE && t != SL_HELLO && t != SL_STOP_STREAM && t != SL_HEARTBEAT &&
        t != SL_TIME_SYNC_REQUEST && t != SL_GET_STATUS) {
        nack(r, t, SL_NACK_WRONG_STATE, ref, 255);
        return;
    }
    switch (t) {
    case SL_HELLO:
        if (q.hello_version >> 4 != SL_PROTOCOL_MAJOR) {
            nack(r, t, SL_NACK_UNSUPPORTED_VERSION, ref, 0);
            return;
        }
        set_streaming(r, 0);
        r->state = FW_SESSION;
        r->unsynced = 0;
        send_now(r, SL_DEVICE_INFO, device_info(r), 1, ref);
        return;
    case SL_START_STREAM:
        set_streaming(r, 1);
        ack(r, t, ref);
        return;
    case SL_STOP_STREAM:
        set_streaming(r, 0);
        ack(r, t, ref);
        return;
    case SL_HEARTBEAT:
        send_now(r, SL_HEARTBEAT, 0, 1, ref);
        return;
    case SL_TIME_SYNC_REQUEST: {
        uint32_t now = sl_router_device_us(r, r->now_us);
        send_now(r, SL_TIME_SYNC_RESPONSE,
                 sl_time_sync_response_encode(q.host_time_us, now, now, r->payload), 1, ref);
        return;
    }
    case SL_GET_STATUS:
        send_status(r, 1, ref);
        return;
    case SL_SET_RATE:
    case SL_SET_RANGES:
    case SL_SET_OUTPUT_MODE:
        if (streaming(r)) {
            nack(r, t, SL_NACK_WRONG_STATE, ref, 255);
            return;
        }
        if (t == SL_SET_RATE) {
            if (!in_u16(RATES, sizeof RATES / sizeof RATES[0], q.rate_hz)) {
                nack(r, t, SL_NACK_BAD_PARAMETER, ref, 0);
                return;
            }
            r->rate_hz = q.rate_hz;
        } else if (t == SL_SET_RANGES) {
            int acc_ok = 0;
            size_t i;
            for (i = 0; i < sizeof ACC_RANGES; i++) acc_ok |= ACC_RANGES[i] == q.acc_range_g;
            if (!acc_ok) {
                nack(r, t, SL_NACK_BAD_PARAMETER, ref, 0);
                return;
            }
            if (!in_u16(GYR_RANGES, sizeof GYR_RANGES / sizeof GYR_RANGES[0], q.gyr_range_dps)) {
                nack(r, t, SL_NACK_BAD_PARAMETER, ref, 1);
                return;
            }
            if (!in_u16(MAG_RANGES, sizeof MAG_RANGES / sizeof MAG_RANGES[0], q.mag_range_ut)) {
                nack(r, t, SL_NACK_BAD_PARAMETER, ref, 2);
                return;
            }
            r->acc_range_g = q.acc_range_g;
            r->gyr_range_dps = q.gyr_range_dps;
            r->mag_range_ut = q.mag_range_ut;
        } else {
            r->output_mode = q.mode;
        }
        ack(r, t, ref);
        config_changed(r);
        return;
    case SL_CALIBRATE:
        if (q.cal_mask >> FW_SLOTS) {
            nack(r, t, SL_NACK_BAD_PARAMETER, ref, 1);
            return;
        }
        if (r->cal.kind) {
            nack(r, t, SL_NACK_BUSY, ref, 255);
            return;
        }
        start_calibration(r, &q, ref);
        ack(r, t, ref);
        return;
    case SL_SET_MAG_CALIBRATION:
        if (q.mag_sensor >= FW_SLOTS) {
            nack(r, t, SL_NACK_BAD_PARAMETER, ref, 0);
            return;
        }
        ack(r, t, ref);
        store_mag(r, q.mag_sensor, q.mag_hard_ut, q.mag_soft);
        return;
    default:
        nack(r, t, SL_NACK_INTERNAL, ref, 255);
        return;
    }
}

/* -- sequence numbers of host frames (protocol/sequence.py, with its 1024-frame window) ---- */

#define SEQ_WORDS ((FW_SEQ_WINDOW + 1u + 31u) / 32u)

static void gaps_shift(uint32_t *g, uint32_t d)
{
    uint32_t words = d / 32u, bits = d % 32u, i;
    for (i = SEQ_WORDS; i-- > 0;) {
        uint32_t v = 0;
        if (i >= words) {
            v = g[i - words] << bits;
            if (bits && i > words) v |= g[i - words - 1u] >> (32u - bits);
        }
        g[i] = v;
    }
}

static void gaps_keep(uint32_t *g)
{
    uint32_t top = FW_SEQ_WINDOW % 32u; /* bits 1..window are kept */
    g[0] &= ~1u;
    g[SEQ_WORDS - 1u] &= (2u << top) - 1u;
}

static int seq_accept(fw_seq *s, uint16_t seq, int reset)
{
    uint32_t d, back, i;
    if (!s->known || (reset && seq != (uint16_t)(s->newest + 1u))) {
        s->known = 1;
        s->newest = seq;
        memset(s->gaps, 0, sizeof s->gaps);
        return 1;
    }
    d = (uint32_t)(uint16_t)(seq - s->newest);
    if (d == 0) return 0;
    if (d < 0x8000u) {
        uint32_t gap = d - 1u, fill;
        if (d <= FW_SEQ_WINDOW) {
            gaps_shift(s->gaps, d);
        } else {
            memset(s->gaps, 0, sizeof s->gaps);
        }
        fill = gap < FW_SEQ_WINDOW ? gap : FW_SEQ_WINDOW;
        for (i = 1; i <= fill; i++) s->gaps[i / 32u] |= 1u << (i % 32u);
        gaps_keep(s->gaps);
        s->newest = seq;
        return 1;
    }
    back = 65536u - d;
    if (back > FW_SEQ_WINDOW) {
        s->newest = seq;
        memset(s->gaps, 0, sizeof s->gaps);
        return 1;
    }
    if (s->gaps[back / 32u] >> (back % 32u) & 1u) {
        s->gaps[back / 32u] &= ~(1u << (back % 32u));
        return 1;
    }
    return 0;
}

static void on_frame(void *ctx, const sl_header *h, const uint8_t *payload, size_t len,
                     size_t wire_len)
{
    sl_router *r = ctx;
    (void)wire_len;
    r->last_heard_us = r->now_us;
    if (!seq_accept(&r->seq_in, h->seq, (h->flags & SL_FLAG_SEQ_RESET) != 0)) return;
    handle(r, h, payload, len);
}

void sl_router_receive(sl_router *r, const uint8_t *data, size_t n, uint64_t now_us)
{
    r->now_us = now_us;
    sl_decoder_feed(&r->decoder, data, n, on_frame, r);
}

/* -- the radio ------------------------------------------------------------------------------ */

static void take_samples(sl_router *r, const uint8_t *p, size_t n)
{
    fw_sample *s;
    uint8_t i, slot;
    if (n != FW_SAMPLES_HEADER + FW_SLOTS * FW_SAMPLE_ENTRY || p[3] != FW_SLOTS) {
        r->counters.radio_bad++;
        return;
    }
    if (p[1] != r->epoch) return; /* made for an older configuration */
    if (r->q_len == FW_SAMPLE_QUEUE) { /* more than the queue holds: the oldest goes */
        r->q_head = (uint8_t)((r->q_head + 1u) % FW_SAMPLE_QUEUE);
        r->q_len--;
    }
    slot = (uint8_t)((r->q_head + r->q_len) % FW_SAMPLE_QUEUE);
    s = &r->queue[slot];
    s->epoch = p[1];
    s->flags = p[2];
    s->n = p[3];
    s->index = sl_get_u32(p + 4);
    s->dt_us = sl_get_u32(p + 8);
    for (i = 0; i < FW_SLOTS; i++) {
        const uint8_t *e = p + FW_SAMPLES_HEADER + i * FW_SAMPLE_ENTRY;
        int a;
        s->link[i] = e[0];
        s->status[i] = e[1];
        for (a = 0; a < 9; a++) s->counts[i][a] = (int16_t)sl_get_u16(e + 2 + 2 * a);
    }
    r->q_len++;
}

void sl_router_radio(sl_router *r, const uint8_t *p, size_t n, uint64_t now_us)
{
    uint8_t i;
    r->now_us = now_us;
    if (n == 0) return;
    switch (p[0]) {
    case FW_RADIO_SAMPLES:
        take_samples(r, p, n);
        return;
    case FW_RADIO_HEALTH:
        if (n != 2u + FW_SLOTS * FW_HEALTH_ENTRY || p[1] != FW_SLOTS) break;
        for (i = 0; i < FW_SLOTS; i++) {
            const uint8_t *e = p + 2 + i * FW_HEALTH_ENTRY;
            r->battery[i] = e[0];
            r->rssi[i] = (int8_t)e[1];
            r->temperature[i] = (int16_t)sl_get_u16(e + 2);
        }
        return;
    case FW_RADIO_CONTROL:
        if (n != FW_CONTROL_SIZE) break;
        r->misbehave = p[1];
        r->serial = sl_get_u32(p + 2);
        r->clock_offset_us = sl_get_u32(p + 6);
        if (r->state == FW_IDLE && !r->sampling) {
            uint16_t rate = sl_get_u16(p + 10);
            if (in_u16(RATES, sizeof RATES / sizeof RATES[0], rate)) r->rate_hz = rate;
            if (p[12] >= 1 && p[12] <= 3) r->output_mode = p[12];
            config_changed(r);
        }
        return;
    default:
        break;
    }
    r->counters.radio_bad++;
}

/* -- one sample period ---------------------------------------------------------------------- */

static void calibration_add(sl_router *r, const int16_t (*c)[9])
{
    fw_calibration *k = &r->cal;
    int i, a;
    k->n++;
    for (i = 0; i < (int)FW_SLOTS; i++) {
        if (!(k->mask >> i & 1u)) continue;
        if (k->kind == 1) {
            for (a = 0; a < 3; a++) {
                int64_t g = c[i][3 + a];
                k->sum[i][a] += g;
                k->sq[i][a] += g * g;
            }
        } else {
            int64_t x = c[i][6], y = c[i][7], z = c[i][8], rr = x * x + y * y + z * z;
            int64_t *m = k->m[i];
            m[0] += x * x; m[1] += y * y; m[2] += z * z;
            m[3] += x * y; m[4] += x * z; m[5] += y * z;
            m[6] += x; m[7] += y; m[8] += z;
            m[9] += x * rr; m[10] += y * rr; m[11] += z * rr; m[12] += rr;
            for (a = 0; a < 3; a++) {
                if (c[i][6 + a] < k->lo[i][a]) k->lo[i][a] = c[i][6 + a];
                if (c[i][6 + a] > k->hi[i][a]) k->hi[i][a] = c[i][6 + a];
            }
        }
    }
}

static void apply_calibrations(sl_router *r, const fw_sample *s, int16_t (*out)[9])
{
    int i, a;
    for (i = 0; i < (int)FW_SLOTS; i++) {
        for (a = 0; a < 9; a++) out[i][a] = s->counts[i][a];
        for (a = 0; a < 3; a++) {
            int32_t g = (int32_t)out[i][3 + a] - r->gyro_offset[i][a];
            out[i][3 + a] = (int16_t)(g < -32768 ? -32768 : g > 32767 ? 32767 : g);
        }
        if (r->mag_calibrated[i]) {
            float d[3], v;
            for (a = 0; a < 3; a++) d[a] = (float)s->counts[i][6 + a] - r->mag_hard[i][a];
            for (a = 0; a < 3; a++) {
                const float *row = r->mag_soft[i] + 3 * a;
                v = row[0] * d[0] + row[1] * d[1] + row[2] * d[2];
                v = v < -32768.0f ? -32768.0f : v > 32767.0f ? 32767.0f : v;
                out[i][6 + a] = (int16_t)(v < 0 ? v - 0.5f : v + 0.5f);
            }
        }
    }
}

static void emit(sl_router *r, uint64_t start_us)
{
    int16_t c[FW_SLOTS][9];
    const fw_sample *s;
    uint32_t t_us = sl_router_device_us(r, start_us);
    uint32_t mask = 0;
    uint8_t status[FW_SLOTS], taken = 0, i;
    uint16_t seq;
    int stale = r->q_len == 0;
    if (!stale) {
        r->last = r->queue[r->q_head];
        r->q_head = (uint8_t)((r->q_head + 1u) % FW_SAMPLE_QUEUE);
        r->q_len--;
    } else {
        r->counters.stale_periods++;
        taken |= FW_TAKEN_STALE;
    }
    s = &r->last;
    apply_calibrations(r, s, c);
    if (r->cal.kind) calibration_add(r, (const int16_t(*)[9])c);
    if (!streaming(r)) {
        if (!stale) report_taken(r, s, taken, t_us, r->seq);
        return; /* sampled for a calibration only: nothing is sent */
    }
    for (i = 0; i < FW_SLOTS; i++) {
        int gone = s->link[i] == FW_LINK_DISCONNECTED;
        if (!stale && gone == r->connected[i]) { /* joined or left the radio network */
            uint8_t kind = gone ? 2u : 1u;
            r->connected[i] = (uint8_t)!gone;
            send(r, SL_SENSOR_EVENT, sl_sensor_event_encode(i, kind, r->payload), 0, 0, t_us);
        }
        if (!stale && s->link[i] == FW_LINK_LOST) r->radio_lost[i]++;
        if (s->link[i] == FW_LINK_SAMPLE) mask |= 1u << i;
        status[i] = (uint8_t)(s->status[i] | (stale ? 0x02u : 0u));
    }
    seq = r->seq;
    if (r->output_mode & 1u) {
        sl_raw_entry e[FW_SLOTS];
        uint8_t k = 0;
        uint32_t t0 = tick(r);
        for (i = 0; i < FW_SLOTS; i++) {
            if (!(mask >> i & 1u)) continue;
            memcpy(e[k].acc, c[i], 3 * sizeof(int16_t));
            memcpy(e[k].gyr, c[i] + 3, 3 * sizeof(int16_t));
            memcpy(e[k].mag, c[i] + 6, 3 * sizeof(int16_t));
            e[k].status = status[i];
            k++;
        }
        send(r, SL_RAW_FRAME, sl_raw_encode(mask, e, r->payload), 0, 0, t_us);
        r->counters.encode_ticks += tick(r) - t0;
        r->counters.frames++;
    }
    if (r->output_mode & 2u) {
        sl_orientation_entry e[FW_SLOTS];
        uint8_t k = 0;
        if (!stale) {
            int16_t gyr[FW_SLOTS][3], acc[FW_SLOTS][3], mag[FW_SLOTS][3];
            int32_t dt = (int32_t)(s->dt_us ? s->dt_us : period_us(r));
            uint32_t t0;
            for (i = 0; i < FW_SLOTS; i++) {
                int present = (mask >> i & 1u) != 0, a;
                for (a = 0; a < 3; a++) {
                    acc[i][a] = present ? c[i][a] : 0;
                    gyr[i][a] = present ? c[i][3 + a] : 0;
                    mag[i][a] = present ? c[i][6 + a] : 0;
                }
            }
            t0 = tick(r);
            sl_fixed_step(&r->coef, &r->fusion, (int)FW_SLOTS, &gyr[0][0], &acc[0][0],
                          (s->flags & FW_SAMPLES_NO_MAG) ? NULL : &mag[0][0], dt);
            r->counters.fuse_ticks += tick(r) - t0;
            r->counters.steps++;
        }
        for (i = 0; i < FW_SLOTS; i++) {
            int a;
            if (!(mask >> i & 1u)) continue;
            for (a = 0; a < 4; a++) e[k].quat[a] = (int32_t)r->f_q[i][a];
            e[k].status = status[i];
            k++;
        }
        send(r, SL_ORIENTATION_FRAME, sl_orientation_encode(mask, e, r->payload), 0, 0, t_us);
    }
    if (!stale) report_taken(r, s, (uint8_t)(taken | FW_TAKEN_SENT), t_us, seq);
}

/* -- calibration results ------------------------------------------------------------------- */

static double fw_sqrt(double v)
{
    double x = v > 1.0 ? v : 1.0;
    int i;
    if (v <= 0.0) return 0.0;
    for (i = 0; i < 80; i++) x = 0.5 * (x + v / x);
    return x;
}

static int64_t round_half_even(int64_t sum, int64_t n)
{
    int64_t q = sum / n, rem = sum % n;
    if (rem < 0) {
        q--;
        rem += n;
    }
    if (2 * rem > n || (2 * rem == n && (q & 1))) q++;
    return q;
}

/* Solve the 4 x 4 system a x = b in place (Gaussian elimination, partial pivoting). */
static int solve4(double a[4][4], double b[4])
{
    int i, j, k;
    for (i = 0; i < 4; i++) {
        int p = i;
        for (j = i + 1; j < 4; j++) {
            if ((a[j][i] < 0 ? -a[j][i] : a[j][i]) > (a[p][i] < 0 ? -a[p][i] : a[p][i])) p = j;
        }
        if (a[p][i] == 0.0) return 0;
        if (p != i) {
            double t;
            for (k = 0; k < 4; k++) {
                t = a[i][k];
                a[i][k] = a[p][k];
                a[p][k] = t;
            }
            t = b[i];
            b[i] = b[p];
            b[p] = t;
        }
        for (j = i + 1; j < 4; j++) {
            double f = a[j][i] / a[i][i];
            for (k = i; k < 4; k++) a[j][k] -= f * a[i][k];
            b[j] -= f * b[i];
        }
    }
    for (i = 3; i >= 0; i--) {
        for (k = i + 1; k < 4; k++) b[i] -= a[i][k] * b[k];
        b[i] /= a[i][i];
    }
    return 1;
}

/* Hard iron by a sphere fit: |m - c|^2 = R^2, linear in (2c, R^2 - |c|^2). Needs the samples to
 * spread at least a radius along every axis (a figure-eight does; a few directions do not). */
static int mag_fit(sl_router *r, int i, float *quality)
{
    const int64_t *m = r->cal.m[i];
    double n = (double)r->cal.n, a[4][4], b[4], c[3], rad2, rad;
    static const int IDX[3][3] = {{0, 3, 4}, {3, 1, 5}, {4, 5, 2}};
    int j, k;
    if (r->cal.n < 50) return 0;
    for (j = 0; j < 3; j++) {
        for (k = 0; k < 3; k++) a[j][k] = (double)m[IDX[j][k]];
        a[j][3] = a[3][j] = (double)m[6 + j];
        b[j] = (double)m[9 + j];
    }
    a[3][3] = n;
    b[3] = (double)m[12];
    if (!solve4(a, b)) return 0;
    for (j = 0; j < 3; j++) c[j] = b[j] / 2.0;
    rad2 = b[3] + c[0] * c[0] + c[1] * c[1] + c[2] * c[2];
    if (rad2 <= 0.0) return 0;
    rad = fw_sqrt(rad2);
    for (j = 0; j < 3; j++) {
        if ((double)(r->cal.hi[i][j] - r->cal.lo[i][j]) < rad) return 0;
    }
    {
        float lsb = (float)r->mag_range_ut / 32768.0f, hard[3];
        static const float EYE[9] = {1, 0, 0, 0, 1, 0, 0, 0, 1};
        for (j = 0; j < 3; j++) hard[j] = (float)c[j] * lsb;
        store_mag(r, (uint8_t)i, hard, EYE);
    }
    /* quality: the spread of the radius, from the mean radius against the fitted one */
    {
        double mean_r2 = (double)m[12] / n - 2.0 * (c[0] * (double)m[6] + c[1] * (double)m[7] +
                                                    c[2] * (double)m[8]) / n +
                         c[0] * c[0] + c[1] * c[1] + c[2] * c[2];
        double dev = mean_r2 / rad2 - 1.0;
        *quality = (float)(dev < 0 ? -dev : dev);
    }
    return 1;
}

static void finish_calibration(sl_router *r)
{
    uint32_t ok = 0, failed = 0;
    float worst = 0.0f;
    int i, a;
    fw_calibration *k = &r->cal;
    for (i = 0; i < (int)FW_SLOTS; i++) {
        if (!(k->mask >> i & 1u)) continue;
        if (k->kind == 1) {
            int64_t n = (int64_t)k->n, var_max = 0;
            if (n < 10) {
                failed |= 1u << i;
                continue;
            }
            for (a = 0; a < 3; a++) { /* n² var = n Σg² - (Σg)², exactly */
                int64_t v = n * k->sq[i][a] - k->sum[i][a] * k->sum[i][a];
                if (v > var_max) var_max = v;
            }
            if (var_max > GYRO_STILL_VAR * n * n) {
                failed |= 1u << i;
                continue;
            }
            for (a = 0; a < 3; a++) {
                r->gyro_offset[i][a] = (int16_t)(r->gyro_offset[i][a] +
                                                 round_half_even(k->sum[i][a], n));
            }
            {
                float q = (float)(fw_sqrt((double)var_max) / (double)n / 40.0);
                if (q > worst) worst = q;
            }
            ok |= 1u << i;
        } else {
            float q = 0.0f;
            if (!mag_fit(r, i, &q)) {
                failed |= 1u << i;
                continue;
            }
            if (q > worst) worst = q;
            ok |= 1u << i;
        }
    }
    {
        uint8_t kind = k->kind;
        uint16_t ref = k->ref_seq;
        k->kind = 0;
        send_now(r, SL_CALIBRATION_RESULT,
                 sl_calibration_result_encode(kind, ok, failed, worst, r->payload), 1, ref);
    }
}

/* -- time ---------------------------------------------------------------------------------- */

uint64_t sl_router_advance(sl_router *r, uint64_t now_us)
{
    uint64_t next = now_us + FW_STATUS_PERIOD_US;
    int sampling;
    r->now_us = now_us;
    if (streaming(r) && now_us - r->last_heard_us > FW_HOST_SILENCE_US) set_streaming(r, 0);
    sampling = streaming(r) || r->cal.kind;
    if (sampling != r->sampling) {
        r->sampling = (uint8_t)sampling;
        report_config(r, 0);
    }
    if (!sampling) {
        r->sample_t0_us = now_us + period_us(r);
        r->sample_k = 0;
    }
    if (sampling && now_us - r->sample_t0_us >= OVERRUN_PERIODS * period_us(r) &&
        period_start(r, r->sample_k + OVERRUN_PERIODS) <= now_us) {
        /* More than OVERRUN_PERIODS behind (the CPU could not keep up, or the board slept
         * through its alarm): catching up would send a burst of stale data; the periods are
         * skipped instead, counted, and said. */
        uint64_t scale = (r->misbehave & FW_MIS_RATE_OFF) ? 1050000u : 1000000u;
        uint64_t k_now = (now_us - r->sample_t0_us) * r->rate_hz / scale;
        r->counters.overruns += (uint32_t)(k_now - r->sample_k);
        r->sample_k = k_now;
        log_line(r, 2, "fell behind the sample clock: periods skipped");
    }
    while (sampling && period_start(r, r->sample_k) <= now_us) {
        emit(r, period_start(r, r->sample_k));
        r->sample_k++;
    }
    if (sampling) next = period_start(r, r->sample_k);
    if (streaming(r)) {
        if (now_us - r->last_status_us >= FW_STATUS_PERIOD_US) {
            send_status(r, 0, 0);
            if (r->ticks) report_cost(r);
        }
        if (r->last_status_us + FW_STATUS_PERIOD_US < next) {
            next = r->last_status_us + FW_STATUS_PERIOD_US;
        }
    }
    if (r->cal.kind) {
        if (now_us >= r->cal.end_us) {
            finish_calibration(r);
        } else if (r->cal.end_us < next) {
            next = r->cal.end_us;
        }
    }
    release_held(r, now_us);
    if (r->held_n && r->held_until[0] < next) next = r->held_until[0];
    if (r->tx_len && now_us - r->tx_progress_us > FW_LINK_STALL_US) {
        /* Nothing has left for a second: the host stopped reading or the UART hung. What is
         * queued is stale by now; drop it, have the board reset the UART, and say so. */
        r->tx_len = 0;
        r->counters.link_resets++;
        r->link_reset = 1;
        log_line(r, 2, "host link stalled for 1 s: output dropped, UART reset");
    }
    if (streaming(r) && r->last_heard_us + FW_HOST_SILENCE_US < next) {
        next = r->last_heard_us + FW_HOST_SILENCE_US + 1u;
    }
    return next;
}

int sl_router_take_link_reset(sl_router *r)
{
    int v = r->link_reset;
    r->link_reset = 0;
    return v;
}

/* -- power-up -------------------------------------------------------------------------------- */

void sl_router_init(sl_router *r, const fw_config *c, uint32_t (*ticks)(void))
{
    int i;
    memset(r, 0, sizeof *r);
    r->config = *c;
    r->ticks = ticks;
    sl_decoder_init(&r->decoder);
    r->state = FW_IDLE;
    r->unsynced = 1;
    r->serial = c->serial;
    r->rate_hz = c->rate_hz;
    r->output_mode = c->output_mode;
    r->acc_range_g = 16;
    r->gyr_range_dps = 2000;
    r->mag_range_ut = 4900;
    for (i = 0; i < (int)FW_SLOTS; i++) {
        r->connected[i] = 1;
        r->battery[i] = 255;
        r->mag_soft[i][0] = r->mag_soft[i][4] = r->mag_soft[i][8] = 1.0f;
    }
    fusion_reset(r);
    report_config(r, 1);
}
