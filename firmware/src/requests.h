/* Decoding and checking the payloads of host-to-device requests (internal to the firmware). */
#ifndef FW_REQUESTS_H
#define FW_REQUESTS_H
#include <stddef.h>
#include <stdint.h>

#include "suitlink/frame.h"
#include "suitlink/messages.h"

enum fw_nack {
    SL_NACK_UNKNOWN_MESSAGE = 1, SL_NACK_BAD_LENGTH = 2, SL_NACK_BAD_PARAMETER = 3,
    SL_NACK_WRONG_STATE = 4, SL_NACK_BUSY = 5, SL_NACK_INTERNAL = 6,
    SL_NACK_UNSUPPORTED_VERSION = 7
};

typedef struct {
    uint8_t code;   /* 0: good, else the NACK code */
    uint8_t field;  /* the offending field, 255 if none */
} fw_verdict;

typedef struct {
    uint8_t hello_version;
    uint32_t hello_nonce;
    uint16_t rate_hz;
    uint8_t acc_range_g;
    uint16_t gyr_range_dps, mag_range_ut;
    uint8_t mode;
    uint8_t cal_kind;
    uint32_t cal_mask;
    uint16_t cal_duration_ms;
    uint8_t mag_sensor;
    float mag_hard_ut[3], mag_soft[9];
    uint64_t host_time_us;
} fw_request;

/* A request type (host to device, HEARTBEAT included). */
int fw_is_request(uint8_t type);
fw_verdict fw_parse_request(uint8_t type, const uint8_t *payload, size_t n, int allow_trailing,
                            fw_request *req);

#endif
