/* Fuzz target for the C decoder (libFuzzer: build with clang -fsanitize=fuzzer,address,undefined
 * -DSL_LIBFUZZER). Without libFuzzer the same target is driven by a built-in generator of
 * streams (valid frames, corruption, junk, any chunking), for a sanitizer run with any C
 * compiler: ./fuzz_decoder [iterations] [seed].
 *
 * Checked on every input: the decoder never reads or writes out of bounds (the sanitizers),
 * its pending buffer stays bounded, every byte is counted at most once, and every frame it
 * delivers re-encodes to a frame that decodes back to the same header and payload. The
 * payload's bytes are then fed to both filters as sensor samples (counts; doubles, NaN and
 * infinity included), so the filters meet every value too. */
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "suitlink/ekf.h"
#include "suitlink/ekf_fixed.h"
#include "suitlink/frame.h"
#include "suitlink/messages.h"

#define CHECK(c)                                                                   \
    do {                                                                           \
        if (!(c)) {                                                                \
            fprintf(stderr, "%s:%d: check failed: %s\n", __FILE__, __LINE__, #c); \
            abort();                                                               \
        }                                                                          \
    } while (0)

typedef struct {
    sl_header h;
    uint8_t payload[SL_MAX_WIRE];
    size_t len;
    int count;
} last_frame;

static void keep_last(void *ctx, const sl_header *h, const uint8_t *p, size_t len, size_t w)
{
    last_frame *f = (last_frame *)ctx;
    (void)w;
    f->h = *h;
    memcpy(f->payload, p, len);
    f->len = len;
    f->count++;
}

static void filters_meet(const uint8_t *p, size_t len)
{
    int16_t counts[9];
    double values[9];
    size_t i;
    static sl_fx_word q[1][4], b[1][3], pp[1][36], lp[1][3], nr[1], dr[1], du[1], ru[1], qc[1][6];
    static uint8_t in[1], mk[1], md[1], ar[1], mc[1];
    static double fq[1][4], fb[1][3], fp[1][36], fnr[1], fdr[1], fds[1], frs[1], flp[1][3], fage[1];
    static uint8_t fi[1], fk[1], fd[1], fa[1], fr[1], sat[1], cal[1];
    sl_fixed_state fs = {q, b, pp, lp, nr, dr, du, ru, qc, in, mk, md, ar, mc};
    sl_ekf_state es = {fq, fb, fp, fi, fnr, fdr, fk, fds, frs, flp, fd, fa, fr, fage};
    sl_fixed_coef c;
    sl_ekf_params prm;
    if (len < sizeof counts) return;
    for (i = 0; i < 9; i++) counts[i] = (int16_t)sl_get_u16(p + 2 * i);
    if (fq[0][0] == 0 && fq[0][1] == 0 && fq[0][2] == 0 && fq[0][3] == 0) {
        fq[0][0] = 1.0;
        sl_fixed_reset(&fs, 0);
    }
    sl_fixed_coef_default(&c);
    mc[0] = p[2] & 1; /* a calibrated magnetometer, or not */
    CHECK(sl_fixed_step(&c, &fs, 1, counts + 3, counts, p[0] & 1 ? counts + 6 : NULL,
                        1 + (int32_t)(sl_get_u16(p + 16) * 15)) == 0);
    if (len >= sizeof values) {
        memcpy(values, p, sizeof values);
        sl_ekf_params_default(&prm);
        sat[0] = p[1] & 1;
        cal[0] = p[2] & 1;
        CHECK(sl_ekf_step(&prm, &es, 1, values + 3, values, p[3] & 1 ? values + 6 : NULL, 1e-3,
                          p[4] & 1 ? sat : NULL, cal) == 0);
        /* a state that went non-finite is what a host resets (Ekf.forget); do the same */
        for (i = 0; i < 4; i++) {
            if (!(fq[0][i] == fq[0][i]) || fq[0][i] > 2 || fq[0][i] < -2) {
                memset(fq, 0, sizeof fq);
                fi[0] = 0;
                break;
            }
        }
    }
}

static void check_frame(void *ctx, const sl_header *h, const uint8_t *p, size_t len, size_t w)
{
    uint8_t wire[SL_MAX_ENCODED];
    static sl_decoder again;
    last_frame f;
    size_t k;
    (void)w;
    ++*(long *)ctx;
    k = sl_frame_encode(h, p, len, wire);
    if (len > SL_MAX_PAYLOAD) {
        CHECK(k == 0);
    } else {
        CHECK(k >= SL_MIN_WIRE + 2 && k <= SL_MAX_ENCODED);
        sl_decoder_init(&again);
        f.count = 0;
        sl_decoder_feed(&again, wire, k, keep_last, &f);
        CHECK(f.count == 1 && f.len == len && memcmp(f.payload, p, len) == 0);
        CHECK(f.h.version == h->version && f.h.msg_type == h->msg_type && f.h.flags == h->flags &&
              f.h.seq == h->seq && f.h.ref_seq == h->ref_seq && f.h.time_us == h->time_us);
    }
    if (h->msg_type == SL_RAW_FRAME) {
        sl_raw_entry e[32];
        uint32_t mask;
        int n = sl_raw_decode(p, len, &mask, e);
        uint8_t back[SL_MAX_PAYLOAD];
        if (n >= 0) CHECK(sl_raw_encode(mask, e, back) == len && memcmp(back, p, len) == 0);
    } else if (h->msg_type == SL_ORIENTATION_FRAME) {
        sl_orientation_entry e[32];
        uint32_t mask;
        int n = sl_orientation_decode(p, len, &mask, e);
        uint8_t back[SL_MAX_PAYLOAD];
        if (n >= 0) CHECK(sl_orientation_encode(mask, e, back) == len && memcmp(back, p, len) == 0);
    }
    filters_meet(p, len);
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size);

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    static sl_decoder d;
    size_t chunk, at = 0, zeros = 0, i;
    long frames = 0;
    const sl_decoder_stats *s = &d.stats;
    if (size == 0) return 0;
    chunk = 1 + data[0];
    data++;
    size--;
    sl_decoder_init(&d);
    while (at < size) {
        size_t n = size - at < chunk ? size - at : chunk;
        sl_decoder_feed(&d, data + at, n, check_frame, &frames);
        CHECK(d.pending <= SL_MAX_WIRE);
        at += n;
    }
    for (i = 0; i < size; i++) zeros += data[i] == 0;
    CHECK((uint64_t)frames == s->frames);
    CHECK(s->frame_bytes + s->junk_bytes + s->crc_error_bytes + d.pending + zeros == size);
    return 0;
}

#ifndef SL_LIBFUZZER
static uint64_t rng_state;

static uint32_t rnd(void)
{
    rng_state ^= rng_state << 13;
    rng_state ^= rng_state >> 7;
    rng_state ^= rng_state << 17;
    return (uint32_t)(rng_state >> 16);
}

int main(int argc, char **argv)
{
    static uint8_t buf[1 << 16];
    long iterations = argc > 1 ? atol(argv[1]) : 2000, it;
    rng_state = 0x9E3779B97F4A7C15ull ^ (uint64_t)(argc > 2 ? atol(argv[2]) : 1);
    for (it = 0; it < iterations; it++) {
        size_t len = 1, k;
        buf[0] = (uint8_t)rnd();
        while (len < sizeof buf - 2 * SL_MAX_ENCODED && rnd() % 16) {
            uint32_t kind = rnd() % 8;
            if (kind < 5) { /* a frame of a known or random type, sometimes broken */
                uint8_t payload[SL_MAX_PAYLOAD];
                sl_header h;
                size_t pl = kind == 0 ? 4 + 19 * 17 : rnd() % (kind == 4 ? SL_MAX_PAYLOAD + 1 : 64);
                for (k = 0; k < pl; k++) payload[k] = (uint8_t)(rnd() % 3 ? rnd() : 0);
                if (kind == 0) sl_put_u32(payload, (1u << 17) - 1u);
                h.version = rnd() % 8 ? SL_PROTOCOL_VERSION : (uint8_t)rnd();
                h.msg_type = kind == 0 ? SL_RAW_FRAME : kind == 1 ? SL_ORIENTATION_FRAME
                                                                  : (uint8_t)rnd();
                h.flags = (uint8_t)(rnd() % 4);
                h.seq = (uint16_t)rnd();
                h.ref_seq = (uint16_t)(rnd() % 3 ? 0 : rnd());
                h.time_us = rnd();
                k = sl_frame_encode(&h, payload, pl, buf + len);
                if (k && rnd() % 6 == 0) buf[len + 1 + rnd() % (k - 2)] ^= (uint8_t)(1u << (rnd() % 8));
                if (k && rnd() % 10 == 0) k = 1 + rnd() % k; /* cut short */
                len += k;
            } else if (kind == 5) { /* junk */
                size_t n = rnd() % 700;
                for (k = 0; k < n && len < sizeof buf; k++) buf[len++] = (uint8_t)rnd();
            } else { /* stray delimiters */
                buf[len++] = 0;
            }
        }
        LLVMFuzzerTestOneInput(buf, len);
    }
    printf("%ld streams\n", iterations);
    return 0;
}
#endif
