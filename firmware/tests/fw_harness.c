/* The firmware core's unit-test harness (fw_harness.h). */

#include "fw_harness.h"

int checks, failures;
fw_t fw;
framer_t host_rx;
rx_msg_t rx[MAX_RX];
int rx_count;
uint16_t host_seq;
void on_tx(const uint8_t *frame, uint16_t len)
{
    msg_t m;
    for (uint16_t i = 0; i < len; i++) {
        if (framer_push(&host_rx, frame[i], &m) && rx_count < MAX_RX) {
            rx[rx_count].type = m.type;
            rx[rx_count].seq = m.seq;
            memcpy(rx[rx_count].body, m.body, m.body_len);
            rx[rx_count].at_us = hal_host.now_us;
            rx_count++;
        }
    }
}
void boot(bool power_on)
{
    hal_host_reset(on_tx);
    framer_init(&host_rx);
    rx_count = 0;
    host_seq = 0;
    fw_init(&fw, power_on);
}
void feed(const uint8_t *bytes, size_t n)
{
    for (size_t i = 0; i < n; i++)
        fw_rx_byte(&fw, bytes[i]);
}
/* Sends one host → firmware message; returns its sequence number. */
uint16_t send(uint8_t type, const uint8_t *body, uint8_t len)
{
    uint8_t frame[PROTO_FRAME_MAX];
    uint16_t seq = host_seq++;
    feed(frame, proto_frame(type, seq, body, len, frame));
    return seq;
}
uint16_t send_hello(uint16_t version)
{
    uint8_t body[2];
    put_u16(body, version);
    return send(MSG_HELLO, body, 2);
}
/* VELOCITY_COMMAND stamped with the device clock (a host whose clock equals ours). */
uint16_t send_velocity_at(float q0, float q1, float q2, uint32_t host_us)
{
    uint8_t body[BODY_VELOCITY_COMMAND];
    put_u32(body, host_us);
    put_f32(body + 4, q0);
    put_f32(body + 8, q1);
    put_f32(body + 12, q2);
    return send(MSG_VELOCITY_COMMAND, body, sizeof body);
}
uint16_t send_velocity(float q0, float q1, float q2)
{
    return send_velocity_at(q0, q1, q2, hal_host.now_us);
}
void run_ms(double ms)
{
    long steps = (long)(ms * 20.0 + 0.5);
    for (long i = 0; i < steps; i++) {
        hal_host_advance(50);
        fw_poll(&fw);
    }
}
/* Runs ms while sending the command every 10 ms (a 100 Hz host). */
void drive_ms(float q0, float q1, float q2, double ms)
{
    for (double t = 0; t < ms; t += 10.0) {
        send_velocity(q0, q1, q2);
        run_ms(10.0);
    }
}
const rx_msg_t *last_of(uint8_t type)
{
    for (int i = rx_count - 1; i >= 0; i--)
        if (rx[i].type == type)
            return &rx[i];
    return NULL;
}
float body_f32(const rx_msg_t *m, int off)
{
    uint32_t bits = get_u32(m->body + off);
    float v;
    memcpy(&v, &bits, sizeof v);
    return v;
}
uint16_t tel_flags(const rx_msg_t *t) { return get_u16(t->body + 28); }
/* The flags without the capability bit that every frame carries. */
uint16_t state_flags(const rx_msg_t *t) { return (uint16_t)(tel_flags(t) & ~FLAG_CAN_HOME); }
uint16_t tel_fault(const rx_msg_t *t) { return get_u16(t->body + 30); }
float tel_enc(const rx_msg_t *t, int j) { return body_f32(t, 4 + 4 * j); }
float tel_vel(const rx_msg_t *t, int j) { return body_f32(t, 16 + 4 * j); }
const rx_msg_t *telemetry_now(void)
{
    run_ms(4.0);
    return last_of(MSG_TELEMETRY);
}
void open_session_and_enable(void)
{
    send_hello(PROTOCOL_VERSION);
    send(MSG_ENABLE, NULL, 0);
    run_ms(1.0);
}
