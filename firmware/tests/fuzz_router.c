/* Fuzz target for the router firmware's logic (libFuzzer: build with clang
 * -fsanitize=fuzzer,address,undefined -DSL_LIBFUZZER). Without libFuzzer a built-in generator
 * drives it, for a sanitizer run with any C compiler: ./fuzz_router [iterations] [seed].
 *
 * The input is a script for a host, a radio and a clock: host bytes (junk, or requests of any
 * type with any payload, well framed), radio packets (any bytes, or SAMPLES / HEALTH / CONTROL
 * of the right size with any contents), time passing, the host reading some of the output, a
 * reboot. Checked after every step: no out-of-bounds access (the sanitizers), every queue
 * within its size; and at the end, everything the router sent decodes as frames of a
 * device-to-host type with a good CRC (but for the bad_crc misbehaviour) and no junk between
 * them (but where a reboot or a link reset cut a frame). */
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fw/router.h"

#define CHECK(c)                                                                   \
    do {                                                                           \
        if (!(c)) {                                                                \
            fprintf(stderr, "%s:%d: check failed: %s\n", __FILE__, __LINE__, #c); \
            abort();                                                               \
        }                                                                          \
    } while (0)

/* payload sizes of the requests, by type (docs/protocol.md §4) */
static const uint8_t NOMINAL[256] = {[SL_HELLO] = 5, [SL_SET_RATE] = 2, [SL_SET_RANGES] = 5,
                                     [SL_SET_OUTPUT_MODE] = 1, [SL_CALIBRATE] = 7,
                                     [SL_SET_MAG_CALIBRATION] = 49, [SL_TIME_SYNC_REQUEST] = 8};

/* the requests that lead somewhere (a session, a stream, a calibration), more often */
static const uint8_t LIKELY[8] = {SL_HELLO, SL_START_STREAM, SL_START_STREAM, SL_HEARTBEAT,
                                  SL_SET_OUTPUT_MODE, SL_CALIBRATE, SL_GET_STATUS, 0};

static sl_router router;
static sl_decoder out_decoder;

typedef struct {
    const uint8_t *p;
    size_t n;
} script;

static unsigned take(script *s)
{
    unsigned v;
    if (!s->n) return 0;
    v = *s->p++;
    s->n--;
    return v;
}

static void on_out(void *ctx, const sl_header *h, const uint8_t *payload, size_t len, size_t w)
{
    (void)ctx;
    (void)payload;
    (void)w;
    CHECK(h->msg_type >= SL_DEVICE_INFO || h->msg_type == SL_HEARTBEAT);
    CHECK(len <= SL_MAX_PAYLOAD);
}

static void drain(uint64_t now, size_t max)
{
    const uint8_t *p;
    size_t n;
    while (max && (n = sl_router_tx_peek(&router, &p)) > 0) {
        if (n > max) n = max;
        sl_decoder_feed(&out_decoder, p, n, on_out, NULL);
        sl_router_tx_consume(&router, n, now);
        max -= n;
    }
    while (sl_router_radio_peek(&router, &p) > 0) sl_router_radio_pop(&router);
}

static void run(const uint8_t *data, size_t size)
{
    script s = {data, size};
    fw_config c = {0x5117u, 100, 1, 0};
    uint64_t now = 0;
    uint8_t buf[700];
    uint16_t seq = 0;
    unsigned bad_crc = 0;
    sl_router_init(&router, &c, NULL);
    sl_decoder_init(&out_decoder);
    while (s.n) {
        unsigned op = take(&s) % 8u, k, n;
        sl_header h;
        switch (op) {
        case 0: /* junk on the host link */
            n = take(&s) % 64u;
            for (k = 0; k < n; k++) buf[k] = (uint8_t)take(&s);
            sl_router_receive(&router, buf, n, now);
            break;
        case 1:
        case 2: { /* a well-framed request: any type, any payload */
            uint8_t payload[64];
            size_t len;
            h.version = (uint8_t)((take(&s) & 3u) ? 0x10u : take(&s));
            h.msg_type = (uint8_t)(op == 1 ? LIKELY[take(&s) % 8u] : take(&s));
            if (!h.msg_type) h.msg_type = (uint8_t)(1u + take(&s) % 11u);
            h.flags = (uint8_t)(take(&s) % 8u ? 0u : take(&s) & 3u); /* mostly a request */
            h.seq = seq = (uint16_t)(seq + take(&s) % 3u);
            h.ref_seq = 0;
            h.time_us = (uint32_t)now;
            len = take(&s) % sizeof payload;
            if (op == 1 && (take(&s) & 3u)) len = NOMINAL[h.msg_type]; /* mostly the right size */
            for (k = 0; k < len; k++) payload[k] = (uint8_t)take(&s);
            if (h.msg_type == SL_HELLO && len && (take(&s) & 3u)) payload[0] = 0x10;
            n = (unsigned)sl_frame_encode(&h, payload, len, buf);
            sl_router_receive(&router, buf, n, now);
            break;
        }
        case 3: { /* a radio packet of a known kind and size, any contents */
            static const unsigned sizes[] = {FW_SAMPLES_HEADER + FW_SLOTS * FW_SAMPLE_ENTRY,
                                             2u + FW_SLOTS * FW_HEALTH_ENTRY, FW_CONTROL_SIZE};
            unsigned kind = take(&s) % 3u;
            n = sizes[kind];
            for (k = 0; k < n; k++) buf[k] = (uint8_t)take(&s);
            buf[0] = (uint8_t)(kind + 1u);
            if (kind == 0) {
                buf[1] = router.epoch;   /* mostly for the current configuration */
                buf[3] = FW_SLOTS;
                buf[8] = buf[9] = buf[10] = buf[11] = 0; /* dt from the rate, mostly */
            } else if (kind == 1) {
                buf[1] = FW_SLOTS;
            }
            sl_router_radio(&router, buf, n, now);
            break;
        }
        case 4: /* any radio bytes */
            n = take(&s) % sizeof buf;
            for (k = 0; k < n; k++) buf[k] = (uint8_t)take(&s);
            sl_router_radio(&router, buf, n, now);
            break;
        case 5: /* time passes, in steps of up to 16 ms (as a board wakes), or 30 s at once */
            n = take(&s);
            if (n == 255u) {
                now += 30000000u;
                n = 1;
            } else {
                n = n % 48u + 1u;
            }
            for (k = 0; k < n; k++) {
                now += (take(&s) % 16u + 1u) * 1000u;
                sl_router_advance(&router, now);
                if (sl_router_take_link_reset(&router)) {
                    sl_decoder_reset(&out_decoder); /* a frame may have been cut: resync */
                }
            }
            break;
        case 6: /* the host reads some, or all, or is busy elsewhere */
            n = take(&s);
            if (n & 1u) drain(now, n & 2u ? (size_t)take(&s) * 16u : (size_t)-1);
            break;
        default:
            if (take(&s) == 7u) { /* a reboot, maybe in the middle of a frame */
                sl_router_init(&router, &c, NULL);
                sl_decoder_reset(&out_decoder);
            }
            break;
        }
        bad_crc |= router.misbehave & FW_MIS_BAD_CRC;
        CHECK(router.tx_len <= FW_TX_RING && router.q_len <= FW_SAMPLE_QUEUE);
        CHECK(router.ro_len <= FW_RADIO_OUT && router.held_n <= FW_HELD);
    }
    drain(now, (size_t)-1);
    CHECK(out_decoder.stats.junk_bytes == 0);
    CHECK(out_decoder.stats.crc_errors == 0 || bad_crc);
}

#ifdef SL_LIBFUZZER
int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size);
int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    run(data, size);
    return 0;
}
#else
static uint64_t rng_state;

static unsigned rnd(void)
{
    rng_state = rng_state * 6364136223846793005ull + 1442695040888963407ull;
    return (unsigned)(rng_state >> 33);
}

int main(int argc, char **argv)
{
    static uint8_t script_bytes[20000];
    long iterations = argc > 1 ? atol(argv[1]) : 200;
    long i;
    rng_state = argc > 2 ? (uint64_t)atol(argv[2]) : 1u;
    for (i = 0; i < iterations; i++) {
        size_t n = 1000u + rnd() % (sizeof script_bytes - 1000u), k;
        for (k = 0; k < n; k++) script_bytes[k] = (uint8_t)rnd();
        run(script_bytes, n);
    }
    printf("%ld scripts\n", iterations);
    return 0;
}
#endif
