/* CRC-16/CCITT-FALSE: polynomial 0x1021, initial value 0xFFFF, no reflection, no final
 * XOR. crc16("123456789") == 0x29B1. docs/serial-protocol.md, "Frames". */
#ifndef FW_CRC16_H
#define FW_CRC16_H

#include <stddef.h>
#include <stdint.h>

/* CRC of n bytes at data, starting from crc (0xFFFF for a fresh CRC; pass a previous
 * result to continue over more bytes). */
uint16_t crc16_update(uint16_t crc, const uint8_t *data, size_t n);

/* CRC of n bytes at data. */
uint16_t crc16(const uint8_t *data, size_t n);

#endif
