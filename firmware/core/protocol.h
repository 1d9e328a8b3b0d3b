/* The serial protocol, version 1 with the HOME capability (docs/serial-protocol.md):
 * message types, codes, body layouts and the frame codec. Little-endian, no padding; floats are IEEE-754 binary32
 * (true for the ATmega2560's avr-gcc and for x86/ARM hosts). */
#ifndef FW_PROTOCOL_H
#define FW_PROTOCOL_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include "cobs.h"

#define PROTOCOL_VERSION 1u
#define PROTO_JOINTS 3u
#define PROTO_HEADER_BYTES 3u     /* type u8, seq u16 */
#define PROTO_CRC_BYTES 2u
#define PROTO_MAX_FRAME_BYTES 256u /* longest stuffed frame without its delimiter */
#define PROTO_VERSION_BYTES 16u   /* HELLO_ACK firmware_version, NUL-padded UTF-8 */

enum msg_type {
    MSG_HELLO = 0x01,
    MSG_ENABLE = 0x02,
    MSG_DISABLE = 0x03,
    MSG_VELOCITY_COMMAND = 0x04,
    MSG_STOP = 0x05,
    MSG_HEARTBEAT = 0x06,
    MSG_HOME = 0x07, /* capability CAN_HOME */
    MSG_HELLO_ACK = 0x81,
    MSG_ACK = 0x82,
    MSG_NACK = 0x83,
    MSG_TELEMETRY = 0x84,
};

/* Body sizes, bytes (header and CRC not included). */
enum body_bytes {
    BODY_HELLO = 2,
    BODY_EMPTY = 0,
    BODY_VELOCITY_COMMAND = 16,
    BODY_HOME = 12,
    BODY_HELLO_ACK = 23,
    BODY_ACK = 3,
    BODY_NACK = 5,
    BODY_TELEMETRY = 44,
};

enum status_flag {
    FLAG_ENABLED = 0x0001,
    FLAG_MOVING = 0x0002,
    FLAG_WATCHDOG_TRIPPED = 0x0004,
    FLAG_LIMIT_HIT = 0x0008,
    FLAG_FAULT = 0x0010,
    FLAG_STOPPING = 0x0020,
    FLAG_NO_SESSION = 0x0040,
    FLAG_HOMING = 0x0080,   /* homing runs (HOME or the HOME button) */
    FLAG_HOMED = 0x0100,    /* the zero was set by homing since boot */
    FLAG_CAN_HOME = 0x0200, /* capability: this firmware accepts HOME */
};

enum fault_code {
    FAULT_NONE = 0,
    FAULT_WATCHDOG = 1,
    FAULT_JOINT_LIMIT = 2,
    FAULT_NON_FINITE_COMMAND = 3,
    FAULT_STOP_REQUESTED = 4,
    FAULT_RESET = 5,
    FAULT_HOMING = 6, /* homing failed: no endstop, a stuck endstop, or too long */
};

enum nack_reason {
    NACK_NOT_ENABLED = 1,
    NACK_NON_FINITE = 2,
    NACK_BAD_MESSAGE = 3,
    NACK_UNKNOWN_TYPE = 4,
    NACK_VERSION_MISMATCH = 5,
    NACK_LATE_COMMAND = 6,
    NACK_NO_SESSION = 7,
    NACK_STILL_MOVING = 8,
    NACK_JOINT_LIMIT = 9,
    NACK_BAD_VALUE = 10, /* a value outside its range (HOME: an angle outside the joint's) */
    NACK_HOMING = 11,    /* homing runs: the firmware moves the joints */
};

/* A decoded message: header and the raw body (decoded lazily by the getters below). */
typedef struct {
    uint8_t type;
    uint16_t seq;
    const uint8_t *body;
    uint8_t body_len;
} msg_t;

typedef struct {
    uint32_t host_time_us;
    float q_dot[PROTO_JOINTS];  /* rad/s; may be NaN/Inf as received */
    bool finite;                /* all three q_dot finite (checked on the raw bits) */
} velocity_command_t;

typedef struct {
    uint32_t device_time_us;
    float encoders_rad[PROTO_JOINTS];
    float velocities_rad_s[PROTO_JOINTS];
    uint16_t flags;
    uint16_t fault_code;
    uint16_t last_command_seq;
    uint32_t last_command_host_us;
    uint16_t rejected_commands;
    uint16_t late_commands;
    uint16_t rx_errors;
} telemetry_t;

/* Expected body length of a message type, or -1 for a type code the protocol does not
 * define. */
int proto_body_len(uint8_t type);

/* Little-endian field access. */
uint16_t get_u16(const uint8_t *p);
uint32_t get_u32(const uint8_t *p);
void put_u16(uint8_t *p, uint16_t v);
void put_u32(uint8_t *p, uint32_t v);
void put_f32(uint8_t *p, float v);

/* Body of a VELOCITY_COMMAND (msg->body_len must be BODY_VELOCITY_COMMAND). */
void proto_velocity_command(const msg_t *msg, velocity_command_t *out);

/* Body of a HOME: the encoder angle each joint is set to where its endstop triggers,
 * rad; *finite false if one is NaN or ±Inf. */
void proto_home(const msg_t *msg, float endstop_rad[PROTO_JOINTS], bool *finite);

/* Body of a HELLO: the host's protocol version. */
uint16_t proto_hello_version(const msg_t *msg);

/* Frame builders: each writes a complete wire frame, COBS(header ‖ body ‖ crc) ‖ 0x00,
 * to out (room for PROTO_FRAME_MAX bytes) and returns its length. */
#define PROTO_FRAME_MAX (COBS_MAX_ENCODED(PROTO_HEADER_BYTES + BODY_TELEMETRY + PROTO_CRC_BYTES) + 1)
size_t proto_frame(uint8_t type, uint16_t seq, const uint8_t *body, uint8_t body_len, uint8_t *out);
size_t proto_hello_ack(uint16_t seq, uint16_t telemetry_hz, uint16_t watchdog_ms,
                       const char *firmware_version, uint8_t *out);
size_t proto_ack(uint16_t seq, uint8_t acked_type, uint16_t acked_seq, uint8_t *out);
size_t proto_nack(uint16_t seq, uint8_t acked_type, uint16_t acked_seq, uint16_t reason, uint8_t *out);
size_t proto_telemetry(uint16_t seq, const telemetry_t *t, uint8_t *out);

/* seq_diff(a, b): signed wrapping difference a − b of two u16 sequence numbers. */
int16_t seq_diff(uint16_t a, uint16_t b);

#endif
