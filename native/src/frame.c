#include "suitlink/frame.h"

#include <string.h>

#include "suitlink/cobs.h"
#include "suitlink/crc32.h"

void sl_decoder_init(sl_decoder *d)
{
    memset(&d->stats, 0, sizeof d->stats);
    sl_decoder_reset(d);
}

void sl_decoder_reset(sl_decoder *d)
{
    d->pending = 0;
    d->discarding = 0;
}

long sl_check_run(const uint8_t *run, size_t n, uint8_t *body, sl_header *h)
{
    long m;
    if (n > SL_MAX_WIRE) {
        return SL_RUN_OVERSIZE;
    }
    if (n < SL_MIN_WIRE) {
        return SL_RUN_JUNK;
    }
    m = sl_cobs_decode(run, n, body, SL_MAX_WIRE);
    if (m < 0) {
        return SL_RUN_JUNK;
    }
    if ((size_t)m < SL_HEADER_SIZE + SL_CRC_SIZE ||
        sl_crc32(0, body, (size_t)m - SL_CRC_SIZE) != sl_get_u32(body + m - SL_CRC_SIZE)) {
        return SL_RUN_CRC;
    }
    h->version = body[0];
    h->msg_type = body[1];
    h->flags = body[2];
    h->seq = sl_get_u16(body + 4);
    h->ref_seq = sl_get_u16(body + 6);
    h->time_us = sl_get_u32(body + 8);
    if ((h->version >> 4) != SL_PROTOCOL_MAJOR) {
        return SL_RUN_VERSION;
    }
    return m;
}

static void run_done(sl_decoder *d, const uint8_t *run, size_t n, sl_frame_fn fn, void *ctx)
{
    sl_header h;
    long m;
    if (n == 0) {
        return;
    }
    m = sl_check_run(run, n, d->body, &h);
    switch (m) {
    case SL_RUN_OVERSIZE:
        d->stats.oversize++;
        d->stats.junk_bytes += n;
        return;
    case SL_RUN_JUNK:
    case SL_RUN_VERSION:
        d->stats.version_errors += m == SL_RUN_VERSION;
        d->stats.junk_bytes += n;
        return;
    case SL_RUN_CRC:
        d->stats.crc_errors++;
        d->stats.crc_error_bytes += n;
        return;
    default:
        break;
    }
    d->stats.frames++;
    d->stats.frame_bytes += n;
    fn(ctx, &h, d->body + SL_HEADER_SIZE, (size_t)m - SL_HEADER_SIZE - SL_CRC_SIZE, n);
}

void sl_decoder_feed(sl_decoder *d, const uint8_t *data, size_t n, sl_frame_fn fn, void *ctx)
{
    const uint8_t *p = data, *end = data + n, *z;
    if (n == 0) {
        return;
    }
    z = memchr(p, 0, n);
    if (z == NULL) { /* no delimiter: the whole chunk continues the pending run */
        if (d->discarding) {
            d->stats.junk_bytes += n;
        } else if (d->pending + n > SL_MAX_WIRE) {
            d->stats.junk_bytes += d->pending + n;
            d->stats.oversize++;
            d->pending = 0;
            d->discarding = 1;
        } else {
            memcpy(d->buf + d->pending, p, n);
            d->pending += n;
        }
        return;
    }
    /* the run the delimiter closes began in an earlier chunk */
    {
        size_t first = (size_t)(z - p);
        if (d->discarding) {
            d->stats.junk_bytes += first;
            d->discarding = 0;
        } else if (d->pending == 0) {
            run_done(d, p, first, fn, ctx);
        } else if (d->pending + first > SL_MAX_WIRE) {
            d->stats.junk_bytes += d->pending + first;
            d->stats.oversize++;
        } else {
            memcpy(d->buf + d->pending, p, first);
            run_done(d, d->buf, d->pending + first, fn, ctx);
        }
        d->pending = 0;
        p = z + 1;
    }
    /* runs wholly inside this chunk */
    while (p < end && (z = memchr(p, 0, (size_t)(end - p))) != NULL) {
        run_done(d, p, (size_t)(z - p), fn, ctx);
        p = z + 1;
    }
    /* the unfinished tail */
    if ((size_t)(end - p) > SL_MAX_WIRE) {
        d->stats.junk_bytes += (size_t)(end - p);
        d->stats.oversize++;
        d->discarding = 1;
    } else {
        memcpy(d->buf, p, (size_t)(end - p));
        d->pending = (size_t)(end - p);
    }
}

void sl_header_pack(const sl_header *h, uint8_t *out)
{
    out[0] = h->version;
    out[1] = h->msg_type;
    out[2] = h->flags;
    out[3] = 0;
    sl_put_u16(out + 4, h->seq);
    sl_put_u16(out + 6, h->ref_seq);
    sl_put_u32(out + 8, h->time_us);
}

size_t sl_frame_encode(const sl_header *h, const uint8_t *payload, size_t len, uint8_t *out)
{
    uint8_t head[SL_HEADER_SIZE], crc[SL_CRC_SIZE];
    sl_cobs_enc e;
    uint32_t c;
    size_t k;
    if (len > SL_MAX_PAYLOAD) {
        return 0;
    }
    sl_header_pack(h, head);
    c = sl_crc32(0, head, sizeof head);
    c = sl_crc32(c, payload, len);
    sl_put_u32(crc, c);
    out[0] = 0;
    sl_cobs_enc_begin(&e, out + 1);
    sl_cobs_enc_push(&e, head, sizeof head);
    sl_cobs_enc_push(&e, payload, len);
    sl_cobs_enc_push(&e, crc, sizeof crc);
    k = sl_cobs_enc_end(&e);
    out[1 + k] = 0;
    return k + 2;
}
