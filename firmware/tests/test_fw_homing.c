/* Unit tests of the firmware core's homing (HOME, the button) on the host HAL;
 * test_fw.c's main runs them. */

#include "fw_harness.h"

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

void homing_tests(void)
{
    test_homing_finds_the_true_angle();
    test_homing_stops_when_the_button_is_released_and_fails_without_endstop();
    test_home_is_refused_with_a_reason_and_changes_nothing();
    test_home_sets_each_joints_zero_at_its_endstop();
    test_home_ends_on_stop_disable_watchdog_and_stuck_or_missing_endstops();
    test_home_fails_after_its_timeout();
}
