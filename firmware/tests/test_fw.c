/* Unit tests of the firmware core on the host HAL (a simulated board and clock).
 * make -C firmware test. No framework: CHECK counts, a failure prints its line. */

#include "fw_harness.h"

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
    homing_tests();
    printf("firmware core: %d checks, %d failed\n", checks, failures);
    return failures ? 1 : 0;
}
