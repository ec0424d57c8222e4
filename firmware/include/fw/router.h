/* The router firmware's logic, board-free and sans-IO (as emulator/router.py is for the Python
 * router): bytes from the host and packets from the radio go in with the time, frames for the
 * host and packets for the radio come out. It answers every request of docs/protocol.md exactly
 * as protocol/device_session.py does (the same replies, NACK codes and field indices; a test
 * holds the two to each other), streams RAW and/or ORIENTATION frames at the configured rate
 * with the fixed-point EKF of the native core on the device, reports STATUS once a second and
 * SENSOR_EVENT when a sensor comes or goes, runs the gyro-bias and magnetometer calibrations,
 * applies stored magnetometer calibrations, and recovers from a stuck host link.
 *
 * Memory: one sl_router (about 23 KiB) the board owns; no allocation, no globals. */
#ifndef FW_ROUTER_H
#define FW_ROUTER_H
#include <stddef.h>
#include <stdint.h>

#include "fw/radio.h"
#include "suitlink/ekf_fixed.h"
#include "suitlink/frame.h"
#include "suitlink/messages.h"

#define FW_TX_RING 8192u          /* host-link output; a frame that does not fit is dropped */
#define FW_SAMPLE_QUEUE 8u        /* radio samples waiting for their period */
#define FW_RADIO_OUT 8u           /* packets waiting for the radio */
#define FW_HELD 8u                /* replies held back by the late_reply misbehaviour */
#define FW_HELD_BYTES 1024u
#define FW_SEQ_WINDOW 1024u       /* as protocol/sequence.py */
#define FW_HOST_SILENCE_US 5000000u
#define FW_STATUS_PERIOD_US 1000000u
#define FW_LINK_STALL_US 1000000u /* no byte leaves for this long: the link is reset */

enum fw_state { FW_IDLE = 0, FW_SESSION = 1, FW_STREAMING = 2 };

typedef struct {
    uint32_t serial;
    uint16_t rate_hz;             /* at power-up */
    uint8_t output_mode;          /* 1 raw, 2 orientation, 3 both */
    uint32_t tick_hz;             /* rate of the ticks() counter given to sl_router_init */
} fw_config;

typedef struct {
    uint8_t epoch, flags, n;
    uint32_t index, dt_us;
    uint8_t link[FW_SLOTS], status[FW_SLOTS];
    int16_t counts[FW_SLOTS][9];  /* acc, gyr, mag */
} fw_sample;

/* Counters a benchmark or a port's bring-up reads (the STATUS message carries tx_dropped). */
typedef struct {
    uint32_t tx_dropped;          /* frames that did not fit the output ring */
    uint32_t link_resets;         /* stuck-link recoveries */
    uint32_t stale_periods;       /* periods without a new radio sample */
    uint32_t radio_bad;           /* radio packets of wrong size or kind */
    uint32_t overruns;            /* sample periods skipped because the router fell behind */
    uint32_t steps, fuse_ticks, encode_ticks, frames; /* cost counters (board ticks) */
    uint32_t stack_used;          /* set by the board: the stack's high-water mark, bytes */
} fw_counters;

typedef struct {
    /* seq tracking of host frames (duplicates are dropped, as protocol/codec.py does) */
    uint8_t known;
    uint16_t newest;
    uint32_t gaps[(FW_SEQ_WINDOW + 1 + 31) / 32]; /* bit b: frame newest - b is missing */
} fw_seq;

typedef struct {
    uint8_t kind;                 /* 0: none running */
    uint32_t mask;
    uint16_t ref_seq;
    uint64_t end_us;
    uint32_t n;
    int64_t sum[FW_SLOTS][3], sq[FW_SLOTS][3]; /* gyro: sums, sums of squares */
    int64_t m[FW_SLOTS][14];      /* magnetometer: sums for the sphere fit */
    int16_t lo[FW_SLOTS][3], hi[FW_SLOTS][3];
} fw_calibration;

typedef struct {
    fw_config config;
    sl_decoder decoder;
    fw_seq seq_in;
    enum fw_state state;
    uint8_t unsynced;             /* SEQ_RESET on every frame until a HELLO is taken */
    uint8_t output_mode, acc_range_g;
    uint16_t rate_hz, gyr_range_dps, mag_range_ut;
    uint16_t seq;                 /* our frame counter */
    uint64_t last_heard_us;
    uint64_t now_us;              /* the time of the call being handled */
    uint32_t clock_offset_us, serial;
    uint8_t misbehave;
    uint32_t stream_frames;       /* for the misbehaviours' "every n-th" */
    uint16_t seq_shift;

    /* sampling */
    uint8_t epoch, sampling;
    uint64_t sample_t0_us, sample_k; /* period k starts at t0 + k * 1e6 / rate */
    fw_sample queue[FW_SAMPLE_QUEUE];
    uint8_t q_head, q_len;
    fw_sample last;               /* the last sample used (repeated, STALE, when none came) */
    uint8_t connected[FW_SLOTS];
    uint32_t radio_lost[FW_SLOTS];
    uint8_t battery[FW_SLOTS];
    int8_t rssi[FW_SLOTS];
    int16_t temperature[FW_SLOTS];
    uint64_t last_status_us;
    uint8_t link_reset;           /* the board must reset the host UART */

    /* calibration state and what it stores */
    fw_calibration cal;
    int16_t gyro_offset[FW_SLOTS][3];
    uint8_t mag_calibrated[FW_SLOTS];
    float mag_hard[FW_SLOTS][3];  /* counts */
    float mag_soft[FW_SLOTS][9];

    /* the on-device filter: int32 state words, 17 sensors */
    sl_fixed_coef coef;
    uint8_t fusion_ready;
    sl_fx_word f_q[FW_SLOTS][4], f_bias[FW_SLOTS][3], f_p[FW_SLOTS][36], f_acc[FW_SLOTS][3];
    sl_fx_word f_norm[FW_SLOTS], f_dip[FW_SLOTS], f_dist_us[FW_SLOTS], f_rest_us[FW_SLOTS];
    sl_fx_word f_carry[FW_SLOTS][6];
    uint8_t f_init[FW_SLOTS], f_ref[FW_SLOTS], f_dist[FW_SLOTS], f_rest[FW_SLOTS];
    sl_fixed_state fusion;

    /* output */
    uint8_t tx[FW_TX_RING];
    size_t tx_head, tx_len;
    uint64_t tx_progress_us;      /* the last time bytes left, or the ring became non-empty */
    uint8_t radio_out[FW_RADIO_OUT][FW_COST_SIZE];
    uint8_t radio_out_len[FW_RADIO_OUT];
    uint8_t ro_head, ro_len;
    uint8_t held[FW_HELD_BYTES];
    uint16_t held_len[FW_HELD];
    uint64_t held_until[FW_HELD];
    uint8_t held_n;
    uint16_t held_used;

    fw_counters counters;
    uint32_t (*ticks)(void);      /* the board's cycle counter, or NULL */
    uint8_t frame_buf[SL_MAX_ENCODED];
    uint8_t payload[SL_MAX_PAYLOAD];
} sl_router;

/* Power-up (also a reboot): no session, not streaming, counters from 0, SEQ_RESET set. */
void sl_router_init(sl_router *r, const fw_config *c, uint32_t (*ticks)(void));

/* Bytes from the host link, at board time now_us. */
void sl_router_receive(sl_router *r, const uint8_t *data, size_t n, uint64_t now_us);
/* One packet from the radio. */
void sl_router_radio(sl_router *r, const uint8_t *pkt, size_t n, uint64_t now_us);
/* Let time pass: periods due, STATUS, calibration end, host silence, stuck link. Returns the
 * board time of the next thing due (the board may sleep until then or until an interrupt). */
uint64_t sl_router_advance(sl_router *r, uint64_t now_us);

/* Output for the host link: the contiguous bytes ready, then how many the board took. */
size_t sl_router_tx_peek(const sl_router *r, const uint8_t **data);
void sl_router_tx_consume(sl_router *r, size_t n, uint64_t now_us);
/* The next packet for the radio (length 0: none); pop it once it is sent. */
size_t sl_router_radio_peek(const sl_router *r, const uint8_t **data);
void sl_router_radio_pop(sl_router *r);

/* 1 once after the router dropped its output for a stuck link: the board resets the UART. */
int sl_router_take_link_reset(sl_router *r);

/* The device clock: board time plus the configured offset, modulo 2^32. */
uint32_t sl_router_device_us(const sl_router *r, uint64_t now_us);

#endif
