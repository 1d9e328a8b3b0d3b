/* Receive side of the framing: bytes in, validated messages out. Accumulates bytes up
 * to each 0x00, then COBS-decodes and checks length (≥ header + CRC), CRC, type and the
 * exact body length. Every failing frame is counted and dropped; decoding resumes after
 * the delimiter (protocol.py's FrameDecoder, same counters). */
#ifndef FW_FRAMER_H
#define FW_FRAMER_H

#include <stdbool.h>
#include <stdint.h>

#include "protocol.h"

typedef struct {
    uint8_t buf[PROTO_MAX_FRAME_BYTES];
    uint16_t len;
    bool overflow;           /* discarding until the next delimiter */
    uint16_t framing_errors; /* COBS, short, overlong (wraps) */
    uint16_t crc_errors;     /* wraps */
    uint16_t bad_messages;   /* valid CRC, unknown type or wrong body length (wraps) */
} framer_t;

void framer_init(framer_t *f);

/* Feeds one byte. Returns true when it completed a valid message, described in *msg;
 * msg->body points into the framer's buffer and stays valid until the next call. */
bool framer_push(framer_t *f, uint8_t byte, msg_t *msg);

/* All frames dropped so far (wraps like the telemetry's rx_errors). */
uint16_t framer_errors(const framer_t *f);

#endif
