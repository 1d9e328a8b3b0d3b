/* Unit tests of the firmware core on the host HAL (a simulated board and clock).
 * make -C firmware test. No framework: CHECK counts, a failure prints its line. */
#include <math.h>
#include <stdio.h>
#include <string.h>

#include "../core/cobs.h"
#include "../core/crc16.h"
#include "../core/framer.h"
#include "../core/fw.h"
#include "../core/fw_config.h"
#include "../core/protocol.h"
#include "../host/hal_host.h"

static int checks, failures;

#define CHECK(cond)                                                                      \
    do {                                                                                 \
        checks++;                                                                        \
        if (!(cond)) {                                                                   \
            failures++;                                                                  \
            fprintf(stderr, "%s:%d: %s: CHECK(%s) failed\n", __FILE__, __LINE__, __func__, #cond); \
        }                                                                                \
    } while (0)

/* --- the host side of the link ------------------------------------------------------- */

#define MAX_RX 4096

typedef struct {
    uint8_t type;
    uint16_t seq;
    uint8_t body[64];
    uint32_t at_us; /* device clock when it was sent */
} rx_msg_t;

static fw_t fw;
static framer_t host_rx;
static rx_msg_t rx[MAX_RX];
static int rx_count;
static uint16_t host_seq;

static void on_tx(const uint8_t *frame, uint16_t len)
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

static void boot(bool power_on)
{
    hal_host_reset(on_tx);
    framer_init(&host_rx);
    rx_count = 0;
    host_seq = 0;
    fw_init(&fw, power_on);
}

static void feed(const uint8_t *bytes, size_t n)
{
    for (size_t i = 0; i < n; i++)
        fw_rx_byte(&fw, bytes[i]);
}

/* Sends one host → firmware message; returns its sequence number. */
static uint16_t send(uint8_t type, const uint8_t *body, uint8_t len)
{
    uint8_t frame[PROTO_FRAME_MAX];
    uint16_t seq = host_seq++;
    feed(frame, proto_frame(type, seq, body, len, frame));
    return seq;
}

static uint16_t send_hello(uint16_t version)
{
    uint8_t body[2];
    put_u16(body, version);
    return send(MSG_HELLO, body, 2);
}

/* VELOCITY_COMMAND stamped with the device clock (a host whose clock equals ours). */
static uint16_t send_velocity_at(float q0, float q1, float q2, uint32_t host_us)
{
    uint8_t body[BODY_VELOCITY_COMMAND];
    put_u32(body, host_us);
    put_f32(body + 4, q0);
    put_f32(body + 8, q1);
    put_f32(body + 12, q2);
    return send(MSG_VELOCITY_COMMAND, body, sizeof body);
}

static uint16_t send_velocity(float q0, float q1, float q2)
{
    return send_velocity_at(q0, q1, q2, hal_host.now_us);
}

/* Runs the firmware for ms milliseconds of simulated time in 50 µs steps (the AVR
 * build's main loop wakes every 50 µs while the step interrupt runs, every 1 ms at rest). */
static void run_ms(double ms)
{
    long steps = (long)(ms * 20.0 + 0.5);
    for (long i = 0; i < steps; i++) {
        hal_host_advance(50);
        fw_poll(&fw);
    }
}

/* Runs ms while sending the command every 10 ms (a 100 Hz host). */
static void drive_ms(float q0, float q1, float q2, double ms)
{
    for (double t = 0; t < ms; t += 10.0) {
        send_velocity(q0, q1, q2);
        run_ms(10.0);
    }
}

static const rx_msg_t *last_of(uint8_t type)
{
    for (int i = rx_count - 1; i >= 0; i--)
        if (rx[i].type == type)
            return &rx[i];
    return NULL;
}

static float body_f32(const rx_msg_t *m, int off)
{
    uint32_t bits = get_u32(m->body + off);
    float v;
    memcpy(&v, &bits, sizeof v);
    return v;
}

static uint16_t tel_flags(const rx_msg_t *t) { return get_u16(t->body + 28); }
/* The flags without the capability bit that every frame carries. */
static uint16_t state_flags(const rx_msg_t *t) { return (uint16_t)(tel_flags(t) & ~FLAG_CAN_HOME); }
static uint16_t tel_fault(const rx_msg_t *t) { return get_u16(t->body + 30); }
static float tel_enc(const rx_msg_t *t, int j) { return body_f32(t, 4 + 4 * j); }
static float tel_vel(const rx_msg_t *t, int j) { return body_f32(t, 16 + 4 * j); }

static const rx_msg_t *telemetry_now(void)
{
    run_ms(4.0);
    return last_of(MSG_TELEMETRY);
}

static void open_session_and_enable(void)
{
    send_hello(PROTOCOL_VERSION);
    send(MSG_ENABLE, NULL, 0);
    run_ms(1.0);
}

/* --- framing ------------------------------------------------------------------------- */

static void test_crc16_check_value(void)
{
    CHECK(crc16((const uint8_t *)"123456789", 9) == 0x29B1);
    CHECK(crc16(NULL, 0) == 0xFFFF);
}

static void test_cobs_reference_vectors(void)
{
    const uint8_t in1[] = {0x00};
    const uint8_t out1[] = {0x01, 0x01};
    const uint8_t in2[] = {0x11, 0x22, 0x00, 0x33};
    const uint8_t out2[] = {0x03, 0x11, 0x22, 0x02, 0x33};
    uint8_t buf[600], back[600];
    CHECK(cobs_encode(in1, 1, buf) == 2 && memcmp(buf, out1, 2) == 0);
    CHECK(cobs_encode(in2, 4, buf) == 5 && memcmp(buf, out2, 5) == 0);
    CHECK(cobs_encode(NULL, 0, buf) == 1 && buf[0] == 0x01);
    /* 254 and 600 non-zero bytes: full blocks without an implied zero */
    uint8_t ones[600];
    for (int i = 0; i < 600; i++)
        ones[i] = (uint8_t)(1 + i % 255);
    size_t n = cobs_encode(ones, 254, buf);
    CHECK(n == 255 && buf[0] == 0xFF);
    CHECK(cobs_decode(buf, n, back) == 254 && memcmp(back, ones, 254) == 0);
    n = cobs_encode(ones, 600, buf);
    CHECK(n <= COBS_MAX_ENCODED(600));
    CHECK(cobs_decode(buf, n, back) == 600 && memcmp(back, ones, 600) == 0);
    for (size_t i = 0; i < n; i++)
        CHECK(buf[i] != 0);
    /* malformed: a zero inside, a block past the end, empty */
    const uint8_t bad1[] = {0x03, 0x11, 0x00};
    const uint8_t bad2[] = {0x05, 0x11};
    CHECK(cobs_decode(bad1, 3, back) < 0);
    CHECK(cobs_decode(bad2, 2, back) < 0);
    CHECK(cobs_decode(bad2, 0, back) < 0);
}

static void test_framer_counts_and_resynchronises(void)
{
    framer_t f;
    msg_t m;
    framer_init(&f);
    uint8_t frame[PROTO_FRAME_MAX];
    size_t n = proto_ack(7, MSG_ENABLE, 3, frame);
    int got = 0;
    for (size_t i = 0; i < n; i++)
        got += framer_push(&f, frame[i], &m);
    CHECK(got == 1 && m.type == MSG_ACK && m.seq == 7 && m.body[0] == MSG_ENABLE);
    /* a flipped bit: a CRC error, and the next frame still decodes */
    frame[2] ^= 0x01;
    got = 0;
    for (size_t i = 0; i < n; i++)
        got += framer_push(&f, frame[i], &m);
    frame[2] ^= 0x01;
    for (size_t i = 0; i < n; i++)
        got += framer_push(&f, frame[i], &m);
    CHECK(got == 1 && f.crc_errors == 1);
    /* idle zeros are no error; a short frame and an overlong run are framing errors */
    framer_push(&f, 0, &m);
    framer_push(&f, 0, &m);
    CHECK(framer_errors(&f) == 1);
    framer_push(&f, 0x02, &m);
    framer_push(&f, 0x11, &m);
    framer_push(&f, 0x00, &m);
    CHECK(f.framing_errors == 1);
    for (int i = 0; i < 300; i++)
        framer_push(&f, 0x55, &m);
    CHECK(!framer_push(&f, 0x00, &m) && f.framing_errors == 2);
    /* valid CRC, unknown type or wrong length: a bad message */
    uint8_t body[4] = {1, 2, 3, 4};
    n = proto_frame(0x42, 0, body, 0, frame);
    for (size_t i = 0; i < n; i++)
        framer_push(&f, frame[i], &m);
    n = proto_frame(MSG_HELLO, 0, body, 3, frame);
    for (size_t i = 0; i < n; i++)
        framer_push(&f, frame[i], &m);
    CHECK(f.bad_messages == 2 && framer_errors(&f) == 5);
}

/* --- handshake and telemetry ------------------------------------------------------------ */

static void test_telemetry_at_250_hz_with_no_session_until_hello(void)
{
    boot(true);
    run_ms(1000.0);
    int n = 0;
    uint32_t prev = 0;
    for (int i = 0; i < rx_count; i++)
        if (rx[i].type == MSG_TELEMETRY) {
            uint32_t t = get_u32(rx[i].body);
            /* the first one at the first poll, 50 µs after boot; then on the 4 ms grid */
            if (n > 0)
                CHECK(t - prev == (n == 1 ? FW_TELEMETRY_PERIOD_US - 50 : FW_TELEMETRY_PERIOD_US));
            prev = t;
            n++;
        }
    CHECK(n == 251); /* at 50 µs, then every 4 ms up to 1 s */
    const rx_msg_t *t = last_of(MSG_TELEMETRY);
    CHECK(t && state_flags(t) == FLAG_NO_SESSION && tel_fault(t) == FAULT_NONE);
    /* sequence numbers: one counter, +1 per frame */
    CHECK(rx[rx_count - 1].seq == (uint16_t)(rx_count - 1));
}

static void test_hello_ack_and_version_mismatch(void)
{
    boot(true);
    send_hello(2);
    const rx_msg_t *a = last_of(MSG_HELLO_ACK);
    CHECK(a && get_u16(a->body) == PROTOCOL_VERSION && a->body[2] == 3);
    CHECK(a && get_u16(a->body + 3) == 250 && get_u16(a->body + 5) == 100);
    CHECK(a && strncmp((const char *)a->body + 7, FW_VERSION_STRING, 16) == 0);
    uint16_t seq = send(MSG_ENABLE, NULL, 0);
    const rx_msg_t *n = last_of(MSG_NACK);
    CHECK(n && get_u16(n->body + 1) == seq && get_u16(n->body + 3) == NACK_NO_SESSION);
    send_hello(PROTOCOL_VERSION);
    CHECK(!(tel_flags(telemetry_now()) & FLAG_NO_SESSION));
}

static void test_reset_latches_until_enable(void)
{
    boot(false);
    const rx_msg_t *t = telemetry_now();
    CHECK(tel_fault(t) == FAULT_RESET && (tel_flags(t) & FLAG_FAULT));
    open_session_and_enable();
    t = telemetry_now();
    CHECK(tel_fault(t) == FAULT_NONE && state_flags(t) == FLAG_ENABLED);
}

/* --- motion ------------------------------------------------------------------------------ */

static void test_nothing_moves_before_enable(void)
{
    boot(true);
    send_hello(PROTOCOL_VERSION);
    drive_ms(1.0f, -1.0f, 0.5f, 150.0);
    const rx_msg_t *t = telemetry_now();
    CHECK(tel_enc(t, 0) == 0.0f && tel_vel(t, 0) == 0.0f && !hal_host.drives_on);
    const rx_msg_t *n = last_of(MSG_NACK);
    CHECK(n && get_u16(n->body + 3) == NACK_NOT_ENABLED);
    CHECK(get_u16(t->body + 38) == 15); /* rejected_commands */
}

static void test_ramp_within_the_acceleration_limit(void)
{
    boot(true);
    open_session_and_enable();
    CHECK(hal_host.drives_on);
    send_velocity(1.0f, -0.5f, 0.0f);
    run_ms(10.0);
    /* 10 ms at 30 rad/s² is 0.3 rad/s (one tick of slack either way) */
    const float tick_dv = FW_MAX_ACCEL_RAD_S2 * FW_TICK_US * 1e-6f * 1.01f;
    CHECK(fabsf(fw.vel_rad_s[0] - 0.3f) <= tick_dv && fabsf(fw.vel_rad_s[1] + 0.3f) <= tick_dv);
    drive_ms(1.0f, -0.5f, 0.0f, 250.0);
    const rx_msg_t *t = telemetry_now();
    CHECK(tel_vel(t, 0) == 1.0f && tel_vel(t, 1) == -0.5f && tel_vel(t, 2) == 0.0f);
    CHECK(state_flags(t) == (FLAG_ENABLED | FLAG_MOVING));
    /* 1 rad/s for ≈ 0.26 s minus the ramp's 17 ms · 0.5 */
    CHECK(tel_enc(t, 0) > 0.23f && tel_enc(t, 0) < 0.27f && tel_enc(t, 2) == 0.0f);
    float now_rad[3];
    fw_angles(&fw, now_rad);
    CHECK(fabs(hal_host_true_angle(0) - now_rad[0]) < 1e-6);
    /* the largest change between ticks never exceeds a · dt */
    float prev = fw.vel_rad_s[0], worst = 0.0f;
    send_velocity(-1.0f, 0.0f, 0.0f);
    for (int i = 0; i < 100; i++) {
        run_ms(FW_TICK_US * 1e-3);
        float dv = fabsf(fw.vel_rad_s[0] - prev);
        worst = dv > worst ? dv : worst;
        prev = fw.vel_rad_s[0];
    }
    /* a tick may run a poll (50 µs) after it fell due, behind the telemetry: the ramp
     * uses the time that really passed, so a window of one tick may hold 50 µs more */
    CHECK(worst <= FW_MAX_ACCEL_RAD_S2 * (FW_TICK_US + 50) * 1e-6f * 1.001f);
    CHECK(get_u16(t->body + 32) != 0); /* last_command_seq */
}

static void test_command_expires_but_heartbeats_keep_it_enabled(void)
{
    boot(true);
    open_session_and_enable();
    drive_ms(0.5f, 0.5f, 0.5f, 100.0);
    for (int i = 0; i < 20; i++) {
        send(MSG_HEARTBEAT, NULL, 0);
        run_ms(20.0);
    }
    const rx_msg_t *t = telemetry_now();
    CHECK(state_flags(t) == FLAG_ENABLED && tel_vel(t, 0) == 0.0f);
}

static void test_watchdog_trips_after_100_ms_and_decelerates(void)
{
    boot(true);
    open_session_and_enable();
    drive_ms(2.0f, 2.0f, 2.0f, 200.0);
    uint32_t t_last = hal_host.now_us - 10000; /* the last command was sent 10 ms ago */
    uint32_t t_trip = 0;
    for (int i = 0; i < 4000 && !t_trip; i++) {
        run_ms(0.05);
        if (fw.fault == FAULT_WATCHDOG)
            t_trip = hal_host.now_us;
    }
    CHECK(t_trip - t_last >= 100000 && t_trip - t_last <= 100000 + FW_TICK_US + 100);
    const rx_msg_t *t = telemetry_now();
    CHECK((tel_flags(t) & (FLAG_WATCHDOG_TRIPPED | FLAG_FAULT | FLAG_STOPPING)) ==
          (FLAG_WATCHDOG_TRIPPED | FLAG_FAULT | FLAG_STOPPING));
    CHECK(!(tel_flags(t) & FLAG_ENABLED) && hal_host.drives_on);
    run_ms(70.0); /* 2 rad/s at 30 rad/s² stops in 67 ms */
    t = telemetry_now();
    CHECK(tel_vel(t, 0) == 0.0f && !(tel_flags(t) & (FLAG_STOPPING | FLAG_MOVING)));
    CHECK(tel_fault(t) == FAULT_WATCHDOG && !hal_host.drives_on);
    /* latched: commands are refused until ENABLE */
    drive_ms(1.0f, 1.0f, 1.0f, 50.0);
    CHECK(fw.vel_rad_s[0] == 0.0f && get_u16(last_of(MSG_NACK)->body + 3) == NACK_NOT_ENABLED);
    CHECK(hal_host.steps_while_off == 0.0);
}

static void test_stop_latches_and_enable_waits_for_standstill(void)
{
    boot(true);
    open_session_and_enable();
    drive_ms(1.0f, 0.0f, -1.0f, 150.0);
    uint16_t stop = send(MSG_STOP, NULL, 0);
    const rx_msg_t *a = last_of(MSG_ACK);
    CHECK(a && a->body[0] == MSG_STOP && get_u16(a->body + 1) == stop);
    run_ms(5.0);
    uint16_t en = send(MSG_ENABLE, NULL, 0);
    const rx_msg_t *n = last_of(MSG_NACK);
    CHECK(n && get_u16(n->body + 1) == en && get_u16(n->body + 3) == NACK_STILL_MOVING);
    run_ms(40.0);
    const rx_msg_t *t = telemetry_now();
    CHECK(tel_fault(t) == FAULT_STOP_REQUESTED && !(tel_flags(t) & FLAG_MOVING));
    en = send(MSG_ENABLE, NULL, 0);
    a = last_of(MSG_ACK);
    CHECK(a && get_u16(a->body + 1) == en);
    t = telemetry_now();
    CHECK(state_flags(t) == FLAG_ENABLED && tel_fault(t) == FAULT_NONE);
    send(MSG_DISABLE, NULL, 0);
    run_ms(FW_TICK_US * 1e-3); /* STOPPING until the next tick sees the joints at rest */
    t = telemetry_now();
    CHECK(state_flags(t) == 0 && !hal_host.drives_on);
}

static void test_non_finite_command_faults(void)
{
    boot(true);
    open_session_and_enable();
    drive_ms(0.5f, 0.0f, 0.0f, 50.0);
    uint16_t seq = send_velocity(1.0f, NAN, 1.0f);
    const rx_msg_t *n = last_of(MSG_NACK);
    CHECK(n && get_u16(n->body + 1) == seq && get_u16(n->body + 3) == NACK_NON_FINITE);
    const rx_msg_t *t = telemetry_now();
    CHECK(tel_fault(t) == FAULT_NON_FINITE_COMMAND && !(tel_flags(t) & FLAG_ENABLED));
    CHECK(fw.target_rad_s[0] == 0.0f);
    send_velocity(INFINITY, 0.0f, 0.0f);
    CHECK(get_u16(last_of(MSG_NACK)->body + 3) == NACK_NON_FINITE);
}

static void test_stale_and_reordered_commands_are_refused(void)
{
    boot(true);
    open_session_and_enable();
    uint32_t host_us = 123456789u; /* the host's clock: any offset to ours */
    send_velocity_at(0.1f, 0.0f, 0.0f, host_us);
    run_ms(1.0);
    uint16_t stale = send_velocity_at(0.2f, 0.0f, 0.0f, host_us - 200000u);
    const rx_msg_t *n = last_of(MSG_NACK);
    CHECK(n && get_u16(n->body + 1) == stale && get_u16(n->body + 3) == NACK_LATE_COMMAND);
    CHECK(fw.target_rad_s[0] == 0.1f && fw.late_commands == 1);
    /* reordered: a sequence number not after the last applied one */
    host_seq -= 3;
    send_velocity_at(0.3f, 0.0f, 0.0f, host_us + 2000u);
    CHECK(fw.late_commands == 2 && fw.target_rad_s[0] == 0.1f);
    host_seq += 10;
    /* 50 ms late is still fresh */
    send_velocity_at(0.4f, 0.0f, 0.0f, host_us + 1000u - 50000u);
    CHECK(fw.target_rad_s[0] == 0.4f);
}

static void test_joint_limit_trips_and_refuses_driving_further(void)
{
    boot(true);
    open_session_and_enable();
    for (int i = 0; i < 150 && fw.enabled; i++) {
        send_velocity(3.0f, 0.0f, 0.0f);
        run_ms(10.0);
    }
    run_ms(150.0);
    const rx_msg_t *t = telemetry_now();
    float theta = tel_enc(t, 0);
    CHECK((tel_flags(t) & FLAG_LIMIT_HIT) && tel_fault(t) == FAULT_JOINT_LIMIT);
    CHECK(theta < FW_HARD_LIMIT_HI_RAD - FW_LIMIT_MARGIN_RAD + 0.01f);
    CHECK(theta > FW_HARD_LIMIT_HI_RAD - 3 * FW_LIMIT_MARGIN_RAD);
    /* a joint beyond its soft limit (here: it stands there at power-on) may only move out */
    boot(true);
    hal_host.steps[0] = (FW_HARD_LIMIT_HI_RAD - 0.5f * FW_LIMIT_MARGIN_RAD) * FW_STEPS_PER_RAD;
    open_session_and_enable();
    t = telemetry_now();
    CHECK(state_flags(t) == FLAG_ENABLED);
    uint16_t rejected = fw.rejected_commands;
    send_velocity(0.5f, 0.0f, 0.0f);
    CHECK(fw.rejected_commands == rejected + 1 && get_u16(last_of(MSG_NACK)->body + 3) == NACK_JOINT_LIMIT);
    CHECK(fw.target_rad_s[0] == 0.0f && fw.enabled);
    send_velocity(-0.5f, 0.0f, 0.0f); /* away from it: accepted */
    CHECK(fw.target_rad_s[0] == -0.5f);
}

/* --- homing ------------------------------------------------------------------------------ */

static void test_homing_finds_the_true_angle(void)
{
    boot(true);
    hal_host.true_offset_rad[0] = 0.30; /* the joints did not power on at 0 rad */
    hal_host.true_offset_rad[1] = -0.70;
    hal_host.true_offset_rad[2] = 1.00;
    hal_host.home_button = true;
    for (int i = 0; i < 20000 && !fw.homed; i++)
        run_ms(1.0);
    CHECK(fw.homed && fw.fault == FAULT_NONE);
    float angle[3];
    run_ms(50.0);
    fw_angles(&fw, angle);
    for (uint8_t j = 0; j < 3; j++) {
        /* detected within one tick at the homing speed (2 ms · 0.2 rad/s), plus a step */
        CHECK(fabs(angle[j] - hal_host_true_angle(j)) <
              FW_TICK_US * 1e-6 * FW_HOMING_SPEED_RAD_S + 1.0 / FW_STEPS_PER_RAD);
        const float backoff = FW_ENDSTOP_ANGLE_RAD - FW_HOMING_BACKOFF_DIST_RAD;
        CHECK(angle[j] <= backoff && angle[j] > backoff - 0.01f);
    }
    CHECK(!hal_host.drives_on && hal_host.steps_while_off == 0.0);
}

static void test_homing_stops_when_the_button_is_released_and_fails_without_endstop(void)
{
    boot(true);
    hal_host.home_button = true;
    run_ms(200.0);
    CHECK(fw.homing.phase == HOMING_SEEK && fw.vel_rad_s[0] == FW_HOMING_SPEED_RAD_S);
    send_hello(PROTOCOL_VERSION);
    send(MSG_ENABLE, NULL, 0);
    CHECK(get_u16(last_of(MSG_NACK)->body + 3) == NACK_STILL_MOVING);
    hal_host.home_button = false;
    run_ms(20.0);
    CHECK(fw.homing.phase == HOMING_IDLE && fw.vel_rad_s[0] == 0.0f && !fw.homed);
    /* an endstop that never triggers: the travel runs out, a latched fault */
    hal_host.true_offset_rad[0] = -100.0;
    hal_host.home_button = true;
    for (int i = 0; i < 30000 && fw.fault == FAULT_NONE; i++)
        run_ms(1.0);
    CHECK(fw.fault == FAULT_HOMING && !fw.homed);
}

/* --- HOME (the host's homing) ------------------------------------------------------------- */

static uint16_t send_home(float a0, float a1, float a2)
{
    uint8_t body[BODY_HOME];
    put_f32(body, a0);
    put_f32(body + 4, a1);
    put_f32(body + 8, a2);
    return send(MSG_HOME, body, sizeof body);
}

static uint16_t last_nack_reason(uint16_t seq)
{
    const rx_msg_t *n = last_of(MSG_NACK);
    return n && get_u16(n->body + 1) == seq ? get_u16(n->body + 3) : 0;
}

static bool acked(uint16_t seq)
{
    const rx_msg_t *a = last_of(MSG_ACK);
    return a && a->body[0] == MSG_HOME && get_u16(a->body + 1) == seq;
}

/* Runs ms with a heartbeat every 10 ms (a host that keeps the watchdog fed). */
static void heartbeat_ms(double ms)
{
    for (double t = 0; t < ms; t += 10.0) {
        send(MSG_HEARTBEAT, NULL, 0);
        run_ms(10.0);
    }
}

static void test_home_is_refused_with_a_reason_and_changes_nothing(void)
{
    boot(true);
    CHECK(tel_flags(telemetry_now()) & FLAG_CAN_HOME); /* the capability, before HELLO too */
    CHECK(last_nack_reason(send_home(1.7f, 1.7f, 1.7f)) == NACK_NO_SESSION);
    send_hello(PROTOCOL_VERSION);
    CHECK(last_nack_reason(send_home(1.7f, 1.7f, 1.7f)) == NACK_NOT_ENABLED);
    send(MSG_ENABLE, NULL, 0);
    CHECK(last_nack_reason(send_home(1.7f, NAN, 1.7f)) == NACK_NON_FINITE);
    CHECK(last_nack_reason(send_home(1.7f, 1.7f, INFINITY)) == NACK_NON_FINITE);
    CHECK(last_nack_reason(send_home(1.7f, 1.76f, 1.7f)) == NACK_BAD_VALUE);
    CHECK(last_nack_reason(send_home(-1.41f, 1.7f, 1.7f)) == NACK_BAD_VALUE);
    CHECK(fw.enabled && fw.fault == FAULT_NONE && fw.homing.phase == HOMING_IDLE); /* no fault */
    drive_ms(1.0f, 0.0f, 0.0f, 60.0);
    CHECK(last_nack_reason(send_home(1.7f, 1.7f, 1.7f)) == NACK_STILL_MOVING);
    CHECK(fw.homing.phase == HOMING_IDLE && fw.rejected_commands == 7);
    uint16_t flags = tel_flags(telemetry_now());
    CHECK(!(flags & (FLAG_HOMING | FLAG_HOMED)) && (flags & FLAG_ENABLED));
}

static void test_home_sets_each_joints_zero_at_its_endstop(void)
{
    boot(true);
    hal_host.true_offset_rad[0] = 0.30; /* the joints did not power on at 0 rad */
    hal_host.true_offset_rad[1] = -0.70;
    hal_host.true_offset_rad[2] = 1.00;
    const float endstop[3] = {1.71f, 1.68f, 1.70f}; /* the rig's encoder angle at each */
    open_session_and_enable();
    uint16_t seq = send_home(endstop[0], endstop[1], endstop[2]);
    CHECK(acked(seq));
    heartbeat_ms(100.0);
    const rx_msg_t *t = telemetry_now();
    CHECK((tel_flags(t) & (FLAG_HOMING | FLAG_ENABLED | FLAG_MOVING)) == (FLAG_HOMING | FLAG_ENABLED | FLAG_MOVING));
    CHECK(last_nack_reason(send_home(1.7f, 1.7f, 1.7f)) == NACK_STILL_MOVING); /* once */
    CHECK(last_nack_reason(send_velocity(0.1f, 0.0f, 0.0f)) == NACK_HOMING);
    send(MSG_ENABLE, NULL, 0);
    CHECK(get_u16(last_of(MSG_NACK)->body + 3) == NACK_STILL_MOVING);
    for (int i = 0; i < 2000 && fw.homing.phase != HOMING_IDLE; i++)
        heartbeat_ms(10.0);
    heartbeat_ms(50.0);
    t = telemetry_now();
    CHECK(fw.homed && fw.enabled && fw.fault == FAULT_NONE && !fw.moving);
    CHECK((tel_flags(t) & (FLAG_HOMING | FLAG_HOMED | FLAG_ENABLED)) == (FLAG_HOMED | FLAG_ENABLED));
    for (uint8_t j = 0; j < 3; j++) {
        /* the encoder reads the true angle moved by the host's endstop angle less the
         * endstop's true one, found within a tick at the homing speed plus a step */
        double expected = hal_host_true_angle(j) + (endstop[j] - FW_ENDSTOP_ANGLE_RAD);
        CHECK(fabs(tel_enc(t, (int)j) - expected) < FW_TICK_US * 1e-6 * FW_HOMING_SPEED_RAD_S + 1.0 / FW_STEPS_PER_RAD);
        float backoff = endstop[j] - FW_HOMING_BACKOFF_DIST_RAD;
        CHECK(tel_enc(t, (int)j) <= backoff && tel_enc(t, (int)j) > backoff - 0.01f);
    }
    drive_ms(-0.2f, 0.0f, 0.0f, 50.0); /* commands are applied again */
    CHECK(fw.target_rad_s[0] == -0.2f);
}

static void test_home_ends_on_stop_disable_watchdog_and_stuck_or_missing_endstops(void)
{
    boot(true);
    open_session_and_enable();
    CHECK(acked(send_home(1.7f, 1.7f, 1.7f)));
    heartbeat_ms(200.0);
    send(MSG_STOP, NULL, 0); /* a stop ends homing: decelerate, latched, not homed */
    heartbeat_ms(50.0);
    CHECK(fw.homing.phase == HOMING_IDLE && fw.fault == FAULT_STOP_REQUESTED && !fw.homed);
    CHECK(fw.vel_rad_s[0] == 0.0f && !hal_host.drives_on);

    send(MSG_ENABLE, NULL, 0);
    CHECK(acked(send_home(1.7f, 1.7f, 1.7f)) && fw.homing.phase == HOMING_SEEK);
    heartbeat_ms(100.0);
    send(MSG_DISABLE, NULL, 0); /* DISABLE: decelerate, drives off, not homed, no fault */
    run_ms(50.0);
    CHECK(fw.homing.phase == HOMING_IDLE && fw.fault == FAULT_NONE && !fw.enabled && fw.vel_rad_s[0] == 0.0f);

    send(MSG_ENABLE, NULL, 0);
    send_home(1.7f, 1.7f, 1.7f);
    run_ms(150.0); /* no heartbeat: the watchdog ends it */
    CHECK(fw.homing.phase == HOMING_IDLE && fw.fault == FAULT_WATCHDOG);

    run_ms(50.0);
    send(MSG_ENABLE, NULL, 0);
    hal_host.endstops_stuck = 0x02; /* joint 1's switch reads closed wherever it is */
    send_home(1.7f, 1.7f, 1.7f);
    for (int i = 0; i < 3000 && fw.homing.phase != HOMING_IDLE; i++)
        heartbeat_ms(10.0);
    CHECK(fw.fault == FAULT_HOMING && !fw.homed && !fw.enabled);
    CHECK(tel_fault(telemetry_now()) == FAULT_HOMING);

    run_ms(50.0);
    hal_host.endstops_stuck = 0;
    hal_host.true_offset_rad[2] = -100.0; /* joint 2 never reaches its endstop */
    send(MSG_ENABLE, NULL, 0);
    send_home(1.7f, 1.7f, 1.7f);
    double waited_ms = 0;
    for (; waited_ms < 40000 && fw.homing.phase != HOMING_IDLE; waited_ms += 10)
        heartbeat_ms(10.0);
    CHECK(fw.fault == FAULT_HOMING && !fw.homed);
    /* the travel (3.5 rad at 0.2 rad/s: 17.5 s) runs out before the 30 s timeout */
    CHECK(waited_ms > 17000 && waited_ms < 18500);
}

static void test_home_fails_after_its_timeout(void)
{
    boot(true);
    open_session_and_enable();
    hal_host.true_offset_rad[0] = -100.0; /* no endstop, and a travel that never counts: */
    send_home(1.7f, 1.7f, 1.7f);
    fw.homing.start_rad[0] = 1e9f; /* (test only) as if the seek had not moved */
    double waited_ms = 0;
    for (; waited_ms < 40000 && fw.homing.phase != HOMING_IDLE; waited_ms += 10)
        heartbeat_ms(10.0);
    CHECK(fw.fault == FAULT_HOMING && waited_ms >= FW_HOMING_TIMEOUT_US / 1000.0 - 20);
    CHECK(waited_ms <= FW_HOMING_TIMEOUT_US / 1000.0 + 20);
}

int main(void)
{
    test_crc16_check_value();
    test_cobs_reference_vectors();
    test_framer_counts_and_resynchronises();
    test_telemetry_at_250_hz_with_no_session_until_hello();
    test_hello_ack_and_version_mismatch();
    test_reset_latches_until_enable();
    test_nothing_moves_before_enable();
    test_ramp_within_the_acceleration_limit();
    test_command_expires_but_heartbeats_keep_it_enabled();
    test_watchdog_trips_after_100_ms_and_decelerates();
    test_stop_latches_and_enable_waits_for_standstill();
    test_non_finite_command_faults();
    test_stale_and_reordered_commands_are_refused();
    test_joint_limit_trips_and_refuses_driving_further();
    test_homing_finds_the_true_angle();
    test_homing_stops_when_the_button_is_released_and_fails_without_endstop();
    test_home_is_refused_with_a_reason_and_changes_nothing();
    test_home_sets_each_joints_zero_at_its_endstop();
    test_home_ends_on_stop_disable_watchdog_and_stuck_or_missing_endstops();
    test_home_fails_after_its_timeout();
    printf("firmware core: %d checks, %d failed\n", checks, failures);
    return failures ? 1 : 0;
}
