/* CRC-32/ISO-HDLC, the CRC of zlib, Ethernet and PNG: reflected polynomial 0xEDB88320,
 * initial value and final XOR 0xFFFFFFFF. suitlink appends it little-endian to every frame's
 * header and payload; the CRC-32 of a whole good frame is then the residue SL_CRC32_RESIDUE.
 *
 * Slice-by-8 (8 KiB of const tables) by default; define SL_CRC32_SMALL to build the byte-wise
 * loop over the first table only (1 KiB), for a microcontroller short of flash.
 * Portable C99: no alignment or endianness assumption (bytes are combined explicitly). */
#ifndef SUITLINK_CRC32_H
#define SUITLINK_CRC32_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

#define SL_CRC32_RESIDUE 0x2144DF1Cu

/* Continue a CRC: crc = sl_crc32(0, a, na); crc = sl_crc32(crc, b, nb) gives the CRC of a || b
 * (the same convention as zlib's crc32()). */
uint32_t sl_crc32(uint32_t crc, const uint8_t *data, size_t n);

#ifdef __cplusplus
}
#endif
#endif
