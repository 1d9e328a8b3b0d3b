#include "framer.h"

#include "cobs.h"
#include "crc16.h"

void framer_init(framer_t *f)
{
    f->len = 0;
    f->overflow = false;
    f->framing_errors = f->crc_errors = f->bad_messages = 0;
}

uint16_t framer_errors(const framer_t *f)
{
    return (uint16_t)(f->framing_errors + f->crc_errors + f->bad_messages);
}

/* Checks one complete stuffed frame (in f->buf, decoded in place). */
static bool framer_check(framer_t *f, msg_t *msg)
{
    int n = cobs_decode(f->buf, f->len, f->buf);
    if (n < (int)(PROTO_HEADER_BYTES + PROTO_CRC_BYTES)) {
        f->framing_errors++; /* bad COBS (-1) or shorter than header + CRC */
        return false;
    }
    uint16_t payload = (uint16_t)(n - PROTO_CRC_BYTES);
    if (crc16(f->buf, payload) != get_u16(f->buf + payload)) {
        f->crc_errors++;
        return false;
    }
    int expected = proto_body_len(f->buf[0]);
    if (expected < 0 || payload - PROTO_HEADER_BYTES != (uint16_t)expected) {
        f->bad_messages++;
        return false;
    }
    msg->type = f->buf[0];
    msg->seq = get_u16(f->buf + 1);
    msg->body = f->buf + PROTO_HEADER_BYTES;
    msg->body_len = (uint8_t)expected;
    return true;
}

bool framer_push(framer_t *f, uint8_t byte, msg_t *msg)
{
    if (byte != 0x00) {
        if (f->overflow)
            return false;
        if (f->len == PROTO_MAX_FRAME_BYTES) { /* too long: drop it at its delimiter */
            f->overflow = true;
            return false;
        }
        f->buf[f->len++] = byte;
        return false;
    }
    bool overflow = f->overflow;
    uint16_t len = f->len;
    f->overflow = false;
    if (overflow) {
        f->len = 0;
        f->framing_errors++;
        return false;
    }
    if (len == 0)
        return false; /* consecutive delimiters are idle fill */
    bool ok = framer_check(f, msg);
    f->len = 0; /* the buffer still holds the decoded message for the caller */
    return ok;
}
