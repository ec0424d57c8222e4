#include "suitlink/cobs.h"

#include <string.h>

void sl_cobs_enc_begin(sl_cobs_enc *e, uint8_t *out)
{
    e->out = out;
    e->code_at = 0;
    e->pos = 1;
    e->code = 1;
    e->after_full = 0;
}

void sl_cobs_enc_push(sl_cobs_enc *e, const uint8_t *data, size_t n)
{
    size_t i;
    for (i = 0; i < n; i++) {
        uint8_t b = data[i];
        e->after_full = 0;
        if (b == 0) {
            e->out[e->code_at] = e->code;
            e->code_at = e->pos++;
            e->code = 1;
            continue;
        }
        e->out[e->pos++] = b;
        if (++e->code == 0xFFu) {
            e->out[e->code_at] = 0xFFu;
            e->code_at = e->pos++;
            e->code = 1;
            e->after_full = 1;
        }
    }
}

size_t sl_cobs_enc_end(sl_cobs_enc *e)
{
    if (e->after_full) {
        return e->pos - 1; /* a full block ends the data: no final code byte */
    }
    e->out[e->code_at] = e->code;
    return e->pos;
}

size_t sl_cobs_encode(const uint8_t *src, size_t n, uint8_t *dst)
{
    sl_cobs_enc e;
    sl_cobs_enc_begin(&e, dst);
    sl_cobs_enc_push(&e, src, n);
    return sl_cobs_enc_end(&e);
}

long sl_cobs_decode(const uint8_t *src, size_t n, uint8_t *dst, size_t cap)
{
    size_t i = 0, o = 0;
    /* Any zero byte makes the block invalid wherever it stands (every byte is read either as a
     * code or as data before the end): one fast scan, then the blocks are plain copies. */
    if (memchr(src, 0, n) != NULL) {
        return SL_COBS_EZERO;
    }
    while (i < n) {
        size_t code = src[i], len = code - 1;
        if (code > n - i) {
            return SL_COBS_ESHORT;
        }
        if (o + len > cap) {
            return SL_COBS_ESPACE;
        }
        if (len > 16) {
            memcpy(dst + o, src + i + 1, len);
        } else { /* short blocks (small int16 values make many): a call costs more than a loop */
            size_t j;
            for (j = 0; j < len; j++) dst[o + j] = src[i + 1 + j];
        }
        o += len;
        i += code;
        if (code != 0xFFu && i < n) {
            if (o >= cap) {
                return SL_COBS_ESPACE;
            }
            dst[o++] = 0;
        }
    }
    return (long)o;
}
