#include "protocol.h"

#include <string.h>

#include "cobs.h"
#include "crc16.h"

int proto_body_len(uint8_t type)
{
    switch (type) {
    case MSG_HELLO: return BODY_HELLO;
    case MSG_ENABLE:
    case MSG_DISABLE:
    case MSG_STOP:
    case MSG_HEARTBEAT: return BODY_EMPTY;
    case MSG_VELOCITY_COMMAND: return BODY_VELOCITY_COMMAND;
    case MSG_HOME: return BODY_HOME;
    case MSG_HELLO_ACK: return BODY_HELLO_ACK;
    case MSG_ACK: return BODY_ACK;
    case MSG_NACK: return BODY_NACK;
    case MSG_TELEMETRY: return BODY_TELEMETRY;
    default: return -1;
    }
}

uint16_t get_u16(const uint8_t *p) { return (uint16_t)(p[0] | ((uint16_t)p[1] << 8)); }

uint32_t get_u32(const uint8_t *p)
{
    return (uint32_t)p[0] | ((uint32_t)p[1] << 8) | ((uint32_t)p[2] << 16) | ((uint32_t)p[3] << 24);
}

void put_u16(uint8_t *p, uint16_t v)
{
    p[0] = (uint8_t)v;
    p[1] = (uint8_t)(v >> 8);
}

void put_u32(uint8_t *p, uint32_t v)
{
    /* constant shifts: the AVR has no barrel shifter, a variable shift is a loop */
    p[0] = (uint8_t)v;
    p[1] = (uint8_t)(v >> 8);
    p[2] = (uint8_t)(v >> 16);
    p[3] = (uint8_t)(v >> 24);
}

void put_f32(uint8_t *p, float v)
{
    uint32_t bits;
    memcpy(&bits, &v, sizeof bits);
    put_u32(p, bits);
}

/* binary32 with all exponent bits set is ±Inf or NaN. Checked on the bits, so that the
 * answer does not depend on the compiler's floating-point options. */
static bool f32_bits_finite(uint32_t bits) { return (bits & 0x7F800000u) != 0x7F800000u; }

void proto_velocity_command(const msg_t *msg, velocity_command_t *out)
{
    out->host_time_us = get_u32(msg->body);
    out->finite = true;
    for (uint8_t j = 0; j < PROTO_JOINTS; j++) {
        uint32_t bits = get_u32(msg->body + 4 + 4 * j);
        memcpy(&out->q_dot[j], &bits, sizeof bits);
        if (!f32_bits_finite(bits))
            out->finite = false;
    }
}

void proto_home(const msg_t *msg, float endstop_rad[PROTO_JOINTS], bool *finite)
{
    *finite = true;
    for (uint8_t j = 0; j < PROTO_JOINTS; j++) {
        uint32_t bits = get_u32(msg->body + 4 * j);
        memcpy(&endstop_rad[j], &bits, sizeof bits);
        if (!f32_bits_finite(bits))
            *finite = false;
    }
}

uint16_t proto_hello_version(const msg_t *msg) { return get_u16(msg->body); }

size_t proto_frame(uint8_t type, uint16_t seq, const uint8_t *body, uint8_t body_len, uint8_t *out)
{
    uint8_t raw[PROTO_HEADER_BYTES + BODY_TELEMETRY + PROTO_CRC_BYTES];
    raw[0] = type;
    put_u16(raw + 1, seq);
    memcpy(raw + PROTO_HEADER_BYTES, body, body_len);
    size_t n = PROTO_HEADER_BYTES + body_len;
    put_u16(raw + n, crc16(raw, n));
    n += PROTO_CRC_BYTES;
    size_t len = cobs_encode(raw, n, out);
    out[len++] = 0x00; /* delimiter */
    return len;
}

size_t proto_hello_ack(uint16_t seq, uint16_t telemetry_hz, uint16_t watchdog_ms,
                       const char *firmware_version, uint8_t *out)
{
    uint8_t body[BODY_HELLO_ACK] = {0};
    put_u16(body, PROTOCOL_VERSION);
    body[2] = PROTO_JOINTS;
    put_u16(body + 3, telemetry_hz);
    put_u16(body + 5, watchdog_ms);
    size_t n = strlen(firmware_version);
    memcpy(body + 7, firmware_version, n < PROTO_VERSION_BYTES ? n : PROTO_VERSION_BYTES);
    return proto_frame(MSG_HELLO_ACK, seq, body, BODY_HELLO_ACK, out);
}

size_t proto_ack(uint16_t seq, uint8_t acked_type, uint16_t acked_seq, uint8_t *out)
{
    uint8_t body[BODY_ACK];
    body[0] = acked_type;
    put_u16(body + 1, acked_seq);
    return proto_frame(MSG_ACK, seq, body, BODY_ACK, out);
}

size_t proto_nack(uint16_t seq, uint8_t acked_type, uint16_t acked_seq, uint16_t reason, uint8_t *out)
{
    uint8_t body[BODY_NACK];
    body[0] = acked_type;
    put_u16(body + 1, acked_seq);
    put_u16(body + 3, reason);
    return proto_frame(MSG_NACK, seq, body, BODY_NACK, out);
}

size_t proto_telemetry(uint16_t seq, const telemetry_t *t, uint8_t *out)
{
    uint8_t body[BODY_TELEMETRY];
    put_u32(body, t->device_time_us);
    for (uint8_t j = 0; j < PROTO_JOINTS; j++) {
        put_f32(body + 4 + 4 * j, t->encoders_rad[j]);
        put_f32(body + 16 + 4 * j, t->velocities_rad_s[j]);
    }
    put_u16(body + 28, t->flags);
    put_u16(body + 30, t->fault_code);
    put_u16(body + 32, t->last_command_seq);
    put_u32(body + 34, t->last_command_host_us);
    put_u16(body + 38, t->rejected_commands);
    put_u16(body + 40, t->late_commands);
    put_u16(body + 42, t->rx_errors);
    return proto_frame(MSG_TELEMETRY, seq, body, BODY_TELEMETRY, out);
}

int16_t seq_diff(uint16_t a, uint16_t b) { return (int16_t)(uint16_t)(a - b); }
