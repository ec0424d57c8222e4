/* Payloads of the messages a router sends (docs/protocol.md, "Messages"), and the decoders of the
 * two stream frames a host reads at the sample rate. Every integer is little-endian on the wire;
 * f32 is IEEE 754 binary32, little-endian. Each encoder writes into a caller buffer of at least
 * SL_MAX_PAYLOAD bytes and returns the payload length, or 0 when an argument is out of the range
 * the spec allows (the field is named in the comment of each function). */
#ifndef SUITLINK_MESSAGES_H
#define SUITLINK_MESSAGES_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

enum sl_msg_type {
    SL_HELLO = 0x01, SL_START_STREAM = 0x02, SL_STOP_STREAM = 0x03, SL_SET_RATE = 0x04,
    SL_SET_RANGES = 0x05, SL_SET_OUTPUT_MODE = 0x06, SL_CALIBRATE = 0x07,
    SL_SET_MAG_CALIBRATION = 0x08, SL_TIME_SYNC_REQUEST = 0x09, SL_HEARTBEAT = 0x0A,
    SL_GET_STATUS = 0x0B,
    SL_DEVICE_INFO = 0x80, SL_ACK = 0x81, SL_NACK = 0x82, SL_TIME_SYNC_RESPONSE = 0x83,
    SL_STATUS = 0x84, SL_SENSOR_EVENT = 0x85, SL_LOG = 0x86, SL_CALIBRATION_RESULT = 0x87,
    SL_RAW_FRAME = 0x90, SL_ORIENTATION_FRAME = 0x91
};

#define SL_MAX_SENSORS 32u
#define SL_RAW_ENTRY_SIZE 19u         /* acc, gyr, mag int16 x y z; status u8 */
#define SL_ORIENTATION_ENTRY_SIZE 17u /* quaternion int32 Q1.30 w x y z; status u8 */

/* One sensor's sample as counts; the layout of a RAW_FRAME entry. */
typedef struct {
    int16_t acc[3], gyr[3], mag[3];
    uint8_t status;
} sl_raw_entry;

typedef struct {
    int32_t quat[4];
    uint8_t status;
} sl_orientation_entry;

/* RAW_FRAME / ORIENTATION_FRAME: mask (bit i set: slot i has an entry), then one entry per set
 * bit, ascending. The decoders check the length against the mask and return the entry count,
 * or -1 if the payload is not exactly that long. */
int sl_raw_decode(const uint8_t *payload, size_t len, uint32_t *mask, sl_raw_entry *out);
int sl_orientation_decode(const uint8_t *payload, size_t len, uint32_t *mask,
                          sl_orientation_entry *out);
size_t sl_raw_encode(uint32_t mask, const sl_raw_entry *entries, uint8_t *out);
size_t sl_orientation_encode(uint32_t mask, const sl_orientation_entry *entries, uint8_t *out);

typedef struct {
    uint8_t fw_major, fw_minor, fw_patch, protocol_version;
    uint32_t serial;
    uint8_t sensor_count;        /* 1..32 */
    uint8_t n_placements;        /* ≤ 32 */
    const uint8_t *placements;
    uint8_t n_rates;
    const uint16_t *rates_hz;    /* each 1..2000 */
    uint8_t n_acc_ranges;
    const uint8_t *acc_ranges_g; /* each ≥ 1 */
    uint8_t n_gyr_ranges;
    const uint16_t *gyr_ranges_dps;
    uint8_t n_mag_ranges;
    const uint16_t *mag_ranges_ut;
    uint16_t rate_hz;            /* 1..2000 */
    uint8_t acc_range_g;
    uint16_t gyr_range_dps, mag_range_ut;
    float acc_lsb_g, gyr_lsb_dps, mag_lsb_ut; /* ≥ 0, finite */
    uint8_t output_mode;         /* 1 raw, 2 orientation, 3 both */
    uint8_t streaming;           /* 0 or 1 */
} sl_device_info;

typedef struct {
    uint8_t sensor;              /* 0..31 */
    uint8_t battery_pct;
    int8_t rssi_dbm;
    int16_t temperature_cc;
    uint32_t radio_lost;
} sl_sensor_status;

size_t sl_device_info_encode(const sl_device_info *m, uint8_t *out);
size_t sl_ack_encode(uint8_t req_type, uint8_t *out);
/* code: a NackCode 1..7 (docs/protocol.md); field_index 255 if none */
size_t sl_nack_encode(uint8_t req_type, uint8_t code, uint8_t field_index, uint8_t *out);
size_t sl_time_sync_response_encode(uint64_t host_time_us, uint32_t device_rx_us,
                                    uint32_t device_tx_us, uint8_t *out);
size_t sl_status_encode(uint32_t uptime_ms, uint32_t tx_dropped, const sl_sensor_status *s,
                        uint8_t n, uint8_t *out);
/* event: 1 connected, 2 lost */
size_t sl_sensor_event_encode(uint8_t sensor, uint8_t event, uint8_t *out);
/* level: 0 debug .. 3 error; text: ≤ 200 bytes of UTF-8 (the encoding is not checked) */
size_t sl_log_encode(uint8_t level, const char *text, size_t n, uint8_t *out);
/* kind: 1 gyro bias, 2 magnetometer; quality ≥ 0 */
size_t sl_calibration_result_encode(uint8_t kind, uint32_t ok_mask, uint32_t failed_mask,
                                    float quality, uint8_t *out);
/* HEARTBEAT has an empty payload: encode it with sl_frame_encode and len 0. */

#ifdef __cplusplus
}
#endif
#endif
