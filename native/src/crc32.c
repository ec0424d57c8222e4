#include "suitlink/crc32.h"

#include "crc32_table.h"

uint32_t sl_crc32(uint32_t crc, const uint8_t *p, size_t n)
{
    uint32_t c = ~crc;
#ifndef SL_CRC32_SMALL
    while (n >= 8) {
        uint32_t lo = c ^ ((uint32_t)p[0] | (uint32_t)p[1] << 8 | (uint32_t)p[2] << 16 |
                           (uint32_t)p[3] << 24);
        c = sl_crc32_tab[7][lo & 0xFFu] ^ sl_crc32_tab[6][(lo >> 8) & 0xFFu] ^
            sl_crc32_tab[5][(lo >> 16) & 0xFFu] ^ sl_crc32_tab[4][lo >> 24] ^
            sl_crc32_tab[3][p[4]] ^ sl_crc32_tab[2][p[5]] ^ sl_crc32_tab[1][p[6]] ^
            sl_crc32_tab[0][p[7]];
        p += 8;
        n -= 8;
    }
#endif
    while (n--) {
        c = sl_crc32_tab[0][(c ^ *p++) & 0xFFu] ^ (c >> 8);
    }
    return ~c;
}
