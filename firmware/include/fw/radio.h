/* The radio side of the router: the packets that travel between the sensors' receiver and the
 * router firmware. On a real router these come from the radio transceiver's driver; on the
 * emulated board (board/mps2_an385) they arrive as Ethernet frames from suitlink's Python sensor
 * model (emulator/firmware.py), which plays the same motions, faults and ground truth as the
 * Python router. The layout is little-endian and fixed; docs/firmware.md tables it.
 *
 * Sensors -> router:
 *   SAMPLES  one sample period of every slot: what each sensor measured, as int16 counts
 *   HEALTH   battery, signal and temperature of every slot (about once a second)
 *   CONTROL  the bench's knobs: deliberate protocol misbehaviour, serial number, clock offset
 * Router -> sensors:
 *   CONFIG   the router booted or changed rate / ranges: samples of older epochs are void
 *   TAKEN    the router used sample `index` at device time `time_us` (flow control and truth)
 *   COST     what the router's own counters measured (profiling builds and benchmarks) */
#ifndef FW_RADIO_H
#define FW_RADIO_H
#include <stdint.h>

#define FW_SLOTS 17u

enum fw_radio_kind {
    FW_RADIO_SAMPLES = 0x01,
    FW_RADIO_HEALTH = 0x02,
    FW_RADIO_CONTROL = 0x03,
    FW_RADIO_CONFIG = 0x81,
    FW_RADIO_TAKEN = 0x82,
    FW_RADIO_COST = 0x83
};

/* SAMPLES: kind, epoch, flags, n, index u32, dt_us u32, then n entries of FW_SAMPLE_ENTRY bytes:
 * link (FW_LINK_*), status bits, acc[3], gyr[3], mag[3] as int16. */
#define FW_SAMPLES_HEADER 12u
#define FW_SAMPLE_ENTRY 20u
#define FW_SAMPLES_NO_MAG 0x01u  /* flags: no magnetometer reading this period */
enum fw_link { FW_LINK_SAMPLE = 0, FW_LINK_LOST = 1, FW_LINK_DISCONNECTED = 2 };

/* HEALTH: kind, n, then n entries: battery_pct u8, rssi_dbm i8, temperature_cc i16. */
#define FW_HEALTH_ENTRY 4u

/* CONTROL: kind, misbehaviour bits u8 (FW_MIS_*), serial u32, clock offset u32 (µs added to
 * the device clock), power-up rate_hz u16 and output mode u8 (taken only before a session, as
 * a router's stored settings would be). */
#define FW_CONTROL_SIZE 13u
enum fw_misbehaviour {
    FW_MIS_BAD_CRC = 0x01,    /* every 25th stream frame goes out with a wrong CRC */
    FW_MIS_SKIP_SEQ = 0x02,   /* every 50th stream frame skips a sequence number */
    FW_MIS_WRONG_NACK = 0x04, /* BAD_PARAMETER NACKs go out as INTERNAL */
    FW_MIS_LATE_REPLY = 0x08, /* every reply is held back 300 ms */
    FW_MIS_RATE_OFF = 0x10,   /* the sample clock runs 5 % slow */
    FW_MIS_HANG = 0x80        /* the main loop stops (to show the watchdog resetting the board) */
};

/* CONFIG: kind, epoch, rate_hz u16, acc_range_g u8, gyr_range_dps u16, mag_range_ut u16,
 * sampling u8 (1 while the router consumes samples). */
#define FW_CONFIG_SIZE 10u
/* TAKEN: kind, epoch, flags (bit 0 sent in a stream frame, bit 1 stale), pad, index u32,
 * time_us u32, seq u16 (the stream frame's sequence number). */
#define FW_TAKEN_SIZE 14u
#define FW_TAKEN_SENT 0x01u
#define FW_TAKEN_STALE 0x02u
/* COST: kind, pad[3], steps u32, fuse_ticks u32, encode_ticks u32, frames u32, tick_hz u32,
 * stack_used u32 (bytes: the deepest the stack has been) */
#define FW_COST_SIZE 28u

#endif
