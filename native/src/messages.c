#include "suitlink/messages.h"

#include <math.h>
#include <string.h>

#include "suitlink/frame.h"

/* f32 on the wire is IEEE 754 binary32: the host's float must be that (every C99 target of this
 * project is; the check below refuses to compile anywhere else). */
typedef char sl_float_is_32_bits[sizeof(float) == 4 ? 1 : -1];

/* A bounded little-endian writer: an overflow or a bad field sets ok to 0. */
typedef struct {
    uint8_t *p;
    size_t n;
    int ok;
} writer;

static void w_u8(writer *w, uint8_t v)
{
    if (w->n + 1 > SL_MAX_PAYLOAD) {
        w->ok = 0;
        return;
    }
    w->p[w->n++] = v;
}

static void w_u16(writer *w, uint16_t v)
{
    w_u8(w, (uint8_t)v);
    w_u8(w, (uint8_t)(v >> 8));
}

static void w_u32(writer *w, uint32_t v)
{
    w_u16(w, (uint16_t)v);
    w_u16(w, (uint16_t)(v >> 16));
}

static void w_f32(writer *w, float v)
{
    uint32_t u;
    if (!isfinite(v)) {
        w->ok = 0;
    }
    memcpy(&u, &v, sizeof u);
    w_u32(w, u);
}

static void need(writer *w, int cond)
{
    if (!cond) {
        w->ok = 0;
    }
}

static size_t done(const writer *w) { return w->ok ? w->n : 0; }

static int entries_in(uint32_t mask)
{
    int c = 0;
    while (mask) {
        mask &= mask - 1;
        c++;
    }
    return c;
}

/* A stream frame's mask, and its entry count if the payload is exactly that long (else -1). */
static int stream_entries(const uint8_t *p, size_t len, size_t entry_size, uint32_t *mask)
{
    int n;
    if (len < 4) {
        return -1;
    }
    *mask = sl_get_u32(p);
    n = entries_in(*mask);
    return len == 4 + (size_t)n * entry_size ? n : -1;
}

int sl_raw_decode(const uint8_t *p, size_t len, uint32_t *mask, sl_raw_entry *out)
{
    int n = stream_entries(p, len, SL_RAW_ENTRY_SIZE, mask), i, k;
    if (n < 0) {
        return -1;
    }
    p += 4;
    for (i = 0; i < n; i++, p += SL_RAW_ENTRY_SIZE) {
        for (k = 0; k < 3; k++) {
            out[i].acc[k] = (int16_t)sl_get_u16(p + 2 * k);
            out[i].gyr[k] = (int16_t)sl_get_u16(p + 6 + 2 * k);
            out[i].mag[k] = (int16_t)sl_get_u16(p + 12 + 2 * k);
        }
        out[i].status = p[18];
    }
    return n;
}

int sl_orientation_decode(const uint8_t *p, size_t len, uint32_t *mask, sl_orientation_entry *out)
{
    int n = stream_entries(p, len, SL_ORIENTATION_ENTRY_SIZE, mask), i, k;
    if (n < 0) {
        return -1;
    }
    p += 4;
    for (i = 0; i < n; i++, p += SL_ORIENTATION_ENTRY_SIZE) {
        for (k = 0; k < 4; k++) {
            out[i].quat[k] = (int32_t)sl_get_u32(p + 4 * k);
        }
        out[i].status = p[16];
    }
    return n;
}

size_t sl_raw_encode(uint32_t mask, const sl_raw_entry *e, uint8_t *out)
{
    writer w = {0, 0, 1};
    int i, k, n = entries_in(mask);
    w.p = out;
    w_u32(&w, mask);
    for (i = 0; i < n; i++) {
        for (k = 0; k < 3; k++) w_u16(&w, (uint16_t)e[i].acc[k]);
        for (k = 0; k < 3; k++) w_u16(&w, (uint16_t)e[i].gyr[k]);
        for (k = 0; k < 3; k++) w_u16(&w, (uint16_t)e[i].mag[k]);
        w_u8(&w, e[i].status);
    }
    return done(&w);
}

size_t sl_orientation_encode(uint32_t mask, const sl_orientation_entry *e, uint8_t *out)
{
    writer w = {0, 0, 1};
    int i, k, n = entries_in(mask);
    w.p = out;
    w_u32(&w, mask);
    for (i = 0; i < n; i++) {
        for (k = 0; k < 4; k++) w_u32(&w, (uint32_t)e[i].quat[k]);
        w_u8(&w, e[i].status);
    }
    return done(&w);
}

size_t sl_device_info_encode(const sl_device_info *m, uint8_t *out)
{
    writer w = {0, 0, 1};
    unsigned i;
    w.p = out;
    w_u8(&w, m->fw_major);
    w_u8(&w, m->fw_minor);
    w_u8(&w, m->fw_patch);
    w_u8(&w, m->protocol_version);
    w_u32(&w, m->serial);
    need(&w, m->sensor_count >= 1 && m->sensor_count <= SL_MAX_SENSORS);
    w_u8(&w, m->sensor_count);
    need(&w, m->n_placements <= SL_MAX_SENSORS);
    w_u8(&w, m->n_placements);
    for (i = 0; i < m->n_placements; i++) w_u8(&w, m->placements[i]);
    w_u8(&w, m->n_rates);
    for (i = 0; i < m->n_rates; i++) {
        need(&w, m->rates_hz[i] >= 1 && m->rates_hz[i] <= 2000);
        w_u16(&w, m->rates_hz[i]);
    }
    w_u8(&w, m->n_acc_ranges);
    for (i = 0; i < m->n_acc_ranges; i++) {
        need(&w, m->acc_ranges_g[i] >= 1);
        w_u8(&w, m->acc_ranges_g[i]);
    }
    w_u8(&w, m->n_gyr_ranges);
    for (i = 0; i < m->n_gyr_ranges; i++) {
        need(&w, m->gyr_ranges_dps[i] >= 1);
        w_u16(&w, m->gyr_ranges_dps[i]);
    }
    w_u8(&w, m->n_mag_ranges);
    for (i = 0; i < m->n_mag_ranges; i++) {
        need(&w, m->mag_ranges_ut[i] >= 1);
        w_u16(&w, m->mag_ranges_ut[i]);
    }
    need(&w, m->rate_hz >= 1 && m->rate_hz <= 2000);
    w_u16(&w, m->rate_hz);
    need(&w, m->acc_range_g >= 1 && m->gyr_range_dps >= 1 && m->mag_range_ut >= 1);
    w_u8(&w, m->acc_range_g);
    w_u16(&w, m->gyr_range_dps);
    w_u16(&w, m->mag_range_ut);
    need(&w, m->acc_lsb_g >= 0 && m->gyr_lsb_dps >= 0 && m->mag_lsb_ut >= 0);
    w_f32(&w, m->acc_lsb_g);
    w_f32(&w, m->gyr_lsb_dps);
    w_f32(&w, m->mag_lsb_ut);
    need(&w, m->output_mode >= 1 && m->output_mode <= 3);
    w_u8(&w, m->output_mode);
    need(&w, m->streaming <= 1);
    w_u8(&w, m->streaming);
    return done(&w);
}

size_t sl_ack_encode(uint8_t req_type, uint8_t *out)
{
    out[0] = req_type;
    return 1;
}

size_t sl_nack_encode(uint8_t req_type, uint8_t code, uint8_t field_index, uint8_t *out)
{
    if (code < 1 || code > 7) {
        return 0;
    }
    out[0] = req_type;
    out[1] = code;
    out[2] = field_index;
    return 3;
}

size_t sl_time_sync_response_encode(uint64_t host_time_us, uint32_t device_rx_us,
                                    uint32_t device_tx_us, uint8_t *out)
{
    sl_put_u32(out, (uint32_t)host_time_us);
    sl_put_u32(out + 4, (uint32_t)(host_time_us >> 32));
    sl_put_u32(out + 8, device_rx_us);
    sl_put_u32(out + 12, device_tx_us);
    return 16;
}

size_t sl_status_encode(uint32_t uptime_ms, uint32_t tx_dropped, const sl_sensor_status *s,
                        uint8_t n, uint8_t *out)
{
    writer w = {0, 0, 1};
    unsigned i;
    w.p = out;
    w_u32(&w, uptime_ms);
    w_u32(&w, tx_dropped);
    need(&w, n <= SL_MAX_SENSORS);
    w_u8(&w, n);
    for (i = 0; i < n && w.ok; i++) {
        need(&w, s[i].sensor < SL_MAX_SENSORS);
        w_u8(&w, s[i].sensor);
        w_u8(&w, s[i].battery_pct);
        w_u8(&w, (uint8_t)s[i].rssi_dbm);
        w_u16(&w, (uint16_t)s[i].temperature_cc);
        w_u32(&w, s[i].radio_lost);
    }
    return done(&w);
}

size_t sl_sensor_event_encode(uint8_t sensor, uint8_t event, uint8_t *out)
{
    if (sensor >= SL_MAX_SENSORS || event < 1 || event > 2) {
        return 0;
    }
    out[0] = sensor;
    out[1] = event;
    return 2;
}

size_t sl_log_encode(uint8_t level, const char *text, size_t n, uint8_t *out)
{
    if (level > 3 || n > 200) {
        return 0;
    }
    out[0] = level;
    out[1] = (uint8_t)n;
    memcpy(out + 2, text, n);
    return n + 2;
}

size_t sl_calibration_result_encode(uint8_t kind, uint32_t ok_mask, uint32_t failed_mask,
                                    float quality, uint8_t *out)
{
    writer w = {0, 0, 1};
    w.p = out;
    need(&w, kind >= 1 && kind <= 2);
    w_u8(&w, kind);
    w_u32(&w, ok_mask);
    w_u32(&w, failed_mask);
    need(&w, quality >= 0);
    w_f32(&w, quality);
    return done(&w);
}
