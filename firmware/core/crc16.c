#include "crc16.h"

/* Four bits at a time with a 16-entry table (32 bytes): about 4× faster than bit by bit on
 * the AVR for the price of 32 bytes; a byte-wide table would cost 512 bytes of RAM (or
 * PROGMEM, which the portable core does not use). */
static const uint16_t nibble_table[16] = {
    0x0000, 0x1021, 0x2042, 0x3063, 0x4084, 0x50A5, 0x60C6, 0x70E7,
    0x8108, 0x9129, 0xA14A, 0xB16B, 0xC18C, 0xD1AD, 0xE1CE, 0xF1EF,
};

uint16_t crc16_update(uint16_t crc, const uint8_t *data, size_t n)
{
    for (size_t i = 0; i < n; i++) {
        uint8_t byte = data[i];
        crc = (uint16_t)((crc << 4) ^ nibble_table[(uint8_t)((crc >> 12) ^ (byte >> 4))]);
        crc = (uint16_t)((crc << 4) ^ nibble_table[(uint8_t)((crc >> 12) ^ (byte & 0x0F))]);
    }
    return crc;
}

uint16_t crc16(const uint8_t *data, size_t n)
{
    return crc16_update(0xFFFFu, data, n);
}
