/*
 * Bitwise CRC-32 (IEEE 802.3, reflected, poly 0xEDB88320) for the tests and
 * the fuzzers: deliberately not the parser's nibble-table method, so that a
 * fault in one does not hide in the other.
 */
#ifndef CRC32_REF_H
#define CRC32_REF_H

#include <stddef.h>
#include <stdint.h>

static inline uint32_t ref_crc32(const uint8_t *p, size_t n)
{
    uint32_t c = 0xffffffffu;
    for (size_t i = 0; i < n; i++) {
        c ^= p[i];
        for (int k = 0; k < 8; k++)
            c = (c >> 1) ^ (0xedb88320u & (0u - (c & 1u)));
    }
    return c ^ 0xffffffffu;
}

#endif
