/* Consistent Overhead Byte Stuffing (Cheshire & Baker 1999): removes every 0x00 from a
 * frame so that 0x00 can delimit frames. Same algorithm as protocol.py's cobs_encode /
 * cobs_decode (a block of 254 non-zero bytes has no implied zero after it). */
#ifndef FW_COBS_H
#define FW_COBS_H

#include <stddef.h>
#include <stdint.h>

/* Largest encoded size of n input bytes (delimiter not included). */
#define COBS_MAX_ENCODED(n) ((n) + 1 + (n) / 254)

/* Encodes n bytes from in into out (room for COBS_MAX_ENCODED(n) bytes); returns the
 * encoded length. Writes no delimiter. */
size_t cobs_encode(const uint8_t *in, size_t n, uint8_t *out);

/* Decodes n stuffed bytes from in into out (room for n bytes; decoding in place,
 * out == in, is allowed). Returns the decoded length, or -1 for a malformed frame
 * (empty, a zero byte inside, a block running past the end). */
int cobs_decode(const uint8_t *in, size_t n, uint8_t *out);

#endif
