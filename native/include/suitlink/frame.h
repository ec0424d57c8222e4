/* suitlink framing (docs/protocol.md): on the wire every frame is
 *
 *     00 | COBS(header | payload | CRC-32) | 00
 *
 * with the 12-byte little-endian header
 *
 *     offset size field
 *     0      1    version   major << 4 | minor
 *     1      1    msg_type
 *     2      1    flags     bit 0 RESPONSE, bit 1 SEQ_RESET
 *     3      1    reserved  zero on send, ignored on receipt
 *     4      2    seq       sender's frame counter, mod 2^16
 *     6      2    ref_seq   with RESPONSE: the seq of the request answered, else 0
 *     8      4    time_us   sender's clock in µs, mod 2^32
 *
 * and CRC-32 (crc32.h) of header and payload appended little-endian.
 *
 * sl_decoder splits a byte stream (in chunks of any size) into frames, checks each one's size,
 * stuffing, CRC and major version, counts what it rejects, and hands every good frame to a
 * callback: the same frames and the same counters as protocol/codec.py's Decoder with
 * track_sequence=False, however the stream is split. Sequence accounting is the caller's (the
 * header carries seq); payloads are decoded by messages.h or by the caller.
 *
 * Memory: the decoder is one struct (about 1.1 KiB) the caller owns; no allocation, no
 * global state. Byte order is explicit in the code; nothing assumes the host's endianness. */
#ifndef SUITLINK_FRAME_H
#define SUITLINK_FRAME_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

#define SL_PROTOCOL_MAJOR 1u
#define SL_PROTOCOL_MINOR 0u
#define SL_PROTOCOL_VERSION ((SL_PROTOCOL_MAJOR << 4) | SL_PROTOCOL_MINOR)
#define SL_HEADER_SIZE 12u
#define SL_CRC_SIZE 4u
#define SL_MAX_FRAME 512u                      /* header + payload + CRC */
#define SL_MAX_PAYLOAD (SL_MAX_FRAME - SL_HEADER_SIZE - SL_CRC_SIZE)
#define SL_MAX_WIRE (SL_MAX_FRAME + SL_MAX_FRAME / 254u + 1u) /* stuffed, between delimiters */
#define SL_MIN_WIRE (SL_HEADER_SIZE + SL_CRC_SIZE + 1u)
#define SL_MAX_ENCODED (SL_MAX_WIRE + 2u)      /* with both delimiters */

#define SL_FLAG_RESPONSE 0x01u
#define SL_FLAG_SEQ_RESET 0x02u

typedef struct {
    uint8_t version;
    uint8_t msg_type;
    uint8_t flags;
    uint16_t seq;
    uint16_t ref_seq;
    uint32_t time_us;
} sl_header;

/* What a decoder has seen; every byte fed is counted in exactly one of frame_bytes, junk_bytes,
 * crc_error_bytes, or is still pending. */
typedef struct {
    uint64_t frames;          /* good frames (size, stuffing, CRC, major version) */
    uint64_t frame_bytes;     /* their stuffed bytes */
    uint64_t crc_errors;      /* well-stuffed runs of plausible size whose CRC failed */
    uint64_t crc_error_bytes;
    uint64_t junk_bytes;      /* bytes that could not be a frame (bad size or stuffing, other
                                 major version) */
    uint64_t oversize;        /* runs longer than SL_MAX_WIRE */
    uint64_t version_errors;  /* good frames of another major version */
} sl_decoder_stats;

/* Called for every good frame, in stream order; payload points into the decoder (valid until
 * the callback returns). wire_len is the frame's stuffed length. */
typedef void (*sl_frame_fn)(void *ctx, const sl_header *h, const uint8_t *payload, size_t len,
                            size_t wire_len);

typedef struct {
    sl_decoder_stats stats;
    size_t pending;           /* bytes of an unfinished frame held in buf */
    uint8_t discarding;       /* inside an oversize run: drop up to the next delimiter */
    uint8_t buf[SL_MAX_WIRE];
    uint8_t body[SL_MAX_WIRE];
} sl_decoder;

void sl_decoder_init(sl_decoder *d);
/* Forget a partial frame (the link was reopened); the counters go on. */
void sl_decoder_reset(sl_decoder *d);
void sl_decoder_feed(sl_decoder *d, const uint8_t *data, size_t n, sl_frame_fn fn, void *ctx);

/* Check one stuffed run (between delimiters) into body (SL_MAX_WIRE bytes): returns the decoded
 * length with the header parsed into *h, or a negative SL_RUN_* verdict. */
#define SL_RUN_JUNK (-1)     /* bad size or stuffing */
#define SL_RUN_CRC (-2)      /* CRC failed (or too short for header and CRC) */
#define SL_RUN_VERSION (-3)  /* another major version */
#define SL_RUN_OVERSIZE (-4) /* longer than SL_MAX_WIRE */
long sl_check_run(const uint8_t *run, size_t n, uint8_t *body, sl_header *h);

/* The 12 header bytes of h, little-endian, into out (reserved byte zero). */
void sl_header_pack(const sl_header *h, uint8_t *out);

/* Encode one frame into out (at least SL_MAX_ENCODED bytes): both delimiters, stuffed header,
 * payload and CRC. Returns the length, or 0 if the payload exceeds SL_MAX_PAYLOAD. */
size_t sl_frame_encode(const sl_header *h, const uint8_t *payload, size_t len, uint8_t *out);

/* Little-endian access, for payload codecs. */
static inline uint16_t sl_get_u16(const uint8_t *p) { return (uint16_t)(p[0] | (p[1] << 8)); }
static inline uint32_t sl_get_u32(const uint8_t *p)
{
    return (uint32_t)p[0] | (uint32_t)p[1] << 8 | (uint32_t)p[2] << 16 | (uint32_t)p[3] << 24;
}
static inline void sl_put_u16(uint8_t *p, uint16_t v)
{
    p[0] = (uint8_t)v;
    p[1] = (uint8_t)(v >> 8);
}
static inline void sl_put_u32(uint8_t *p, uint32_t v)
{
    p[0] = (uint8_t)v;
    p[1] = (uint8_t)(v >> 8);
    p[2] = (uint8_t)(v >> 16);
    p[3] = (uint8_t)(v >> 24);
}

#ifdef __cplusplus
}
#endif
#endif
