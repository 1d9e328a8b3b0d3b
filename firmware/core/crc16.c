#include "crc16.h"

/* Bitwise, MSB first: 8 shifts per byte. No table: 512 bytes of flash saved, and at most
 * ~60 bytes per frame are checked, so the speed does not matter. */
uint16_t crc16_update(uint16_t crc, const uint8_t *data, size_t n)
{
    for (size_t i = 0; i < n; i++) {
        crc ^= (uint16_t)((uint16_t)data[i] << 8);
        for (uint8_t bit = 0; bit < 8; bit++)
            crc = (crc & 0x8000u) ? (uint16_t)((crc << 1) ^ 0x1021u) : (uint16_t)(crc << 1);
    }
    return crc;
}

uint16_t crc16(const uint8_t *data, size_t n)
{
    return crc16_update(0xFFFFu, data, n);
}
