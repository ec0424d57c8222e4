/* COBS byte stuffing (Cheshire & Baker, 1999): the encoded block contains no 0x00 byte, so 0x00
 * can delimit frames on the wire; at most one byte of overhead per 254.
 *
 * The encoding is the canonical one (a data run that ends exactly on a full 254-byte block gets
 * no trailing 0x01 code), identical byte for byte to protocol/stuffing.py's reference. */
#ifndef SUITLINK_COBS_H
#define SUITLINK_COBS_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

/* Largest encoding of n bytes. */
#define SL_COBS_MAX_ENCODED(n) ((n) + (n) / 254u + 1u)

/* Encode n bytes of src into dst, which holds at least SL_COBS_MAX_ENCODED(n) bytes; returns the
 * encoded length. src and dst must not overlap. */
size_t sl_cobs_encode(const uint8_t *src, size_t n, uint8_t *dst);

/* Decode n bytes of src into dst (capacity cap; n bytes always suffice). Returns the decoded
 * length, or a negative SL_COBS_E* code: a zero byte inside the block, a code byte that claims
 * more bytes than remain, or an output longer than cap. src and dst must not overlap. */
#define SL_COBS_EZERO (-1)
#define SL_COBS_ESHORT (-2)
#define SL_COBS_ESPACE (-3)
long sl_cobs_decode(const uint8_t *src, size_t n, uint8_t *dst, size_t cap);

/* Incremental encoder: bytes are pushed one run at a time straight into the output (no copy of
 * the unstuffed data), as a frame encoder does for header, payload and CRC. */
typedef struct {
    uint8_t *out;
    size_t pos;      /* next free byte of out */
    size_t code_at;  /* where the current block's code byte goes */
    uint8_t code;    /* 1 + bytes in the current block */
    uint8_t after_full; /* the last block was a full one (no zero follows it) */
} sl_cobs_enc;

void sl_cobs_enc_begin(sl_cobs_enc *e, uint8_t *out);
void sl_cobs_enc_push(sl_cobs_enc *e, const uint8_t *data, size_t n);
size_t sl_cobs_enc_end(sl_cobs_enc *e); /* returns the encoded length */

#ifdef __cplusplus
}
#endif
#endif
