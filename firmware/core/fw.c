#include "fw.h"

#include <string.h>

#include "fw_config.h"
#include "hal.h"
#include "protocol.h"

/* --- small helpers ---------------------------------------------------------------------- */

/* Signed difference a − b of two wrapping µs times. */
static int32_t us_diff(uint32_t a, uint32_t b) { return (int32_t)(a - b); }

static float absf(float v) { return v < 0.0f ? -v : v; }

static float clampf(float v, float lo, float hi) { return v < lo ? lo : (v > hi ? hi : v); }

static void set_targets_zero(fw_t *fw)
{
    for (uint8_t j = 0; j < 3; j++)
        fw->target_rad_s[j] = 0.0f;
    fw->command_live = false;
}

/* The velocities change only in ramp(); what depends on them is worked out there once
 * per tick (float comparisons cost ~80 cycles each on the AVR). */
static void update_motion_state(fw_t *fw)
{
    fw->moving = false;
    fw->at_rest = true;
    for (uint8_t j = 0; j < 3; j++) {
        if (absf(fw->vel_rad_s[j]) > FW_STANDSTILL_RAD_S)
            fw->moving = true;
        if (fw->vel_rad_s[j] != 0.0f)
            fw->at_rest = false;
    }
}

void fw_angles(const fw_t *fw, float angle_rad[3])
{
    int32_t steps[3];
    hal_read_steps(steps);
    for (uint8_t j = 0; j < 3; j++)
        angle_rad[j] = (float)steps[j] * FW_RAD_PER_STEP + fw->zero_rad[j];
}

uint16_t fw_flags(const fw_t *fw)
{
    uint16_t f = fw->latched;
    if (fw->enabled)
        f |= FLAG_ENABLED;
    if (fw->moving)
        f |= FLAG_MOVING;
    if (fw->stopping)
        f |= FLAG_STOPPING;
    if (!fw->session)
        f |= FLAG_NO_SESSION;
    if (fw->homing.phase != HOMING_IDLE)
        f |= FLAG_HOMING;
    if (fw->homed)
        f |= FLAG_HOMED;
    return f | FLAG_CAN_HOME;
}

/* --- sending ------------------------------------------------------------------------------ */

/* Every frame sent takes the next sequence number, whether or not it fits the buffer
 * (a frame that does not fit is a gap the host counts as dropped). */
static void send_frame(fw_t *fw, const uint8_t *frame, size_t len)
{
    fw->tx_seq++;
    if (!hal_tx(frame, (uint16_t)len))
        fw->tx_dropped++;
}

static void send_ack(fw_t *fw, const msg_t *msg)
{
    uint8_t frame[PROTO_FRAME_MAX];
    send_frame(fw, frame, proto_ack(fw->tx_seq, msg->type, msg->seq, frame));
}

static void send_nack(fw_t *fw, const msg_t *msg, uint16_t reason)
{
    uint8_t frame[PROTO_FRAME_MAX];
    send_frame(fw, frame, proto_nack(fw->tx_seq, msg->type, msg->seq, reason, frame));
}

static void send_hello_ack(fw_t *fw)
{
    uint8_t frame[PROTO_FRAME_MAX];
    size_t n = proto_hello_ack(fw->tx_seq, FW_TELEMETRY_HZ, FW_WATCHDOG_MS, FW_VERSION_STRING, frame);
    send_frame(fw, frame, n);
}

static void send_telemetry(fw_t *fw)
{
    telemetry_t t;
    uint32_t now = hal_micros(); /* read with the steps: "when the encoders were read" */
    fw_angles(fw, t.encoders_rad);
    t.device_time_us = now - fw->boot_us;
    for (uint8_t j = 0; j < 3; j++)
        t.velocities_rad_s[j] = fw->vel_rad_s[j];
    t.flags = fw_flags(fw);
    t.fault_code = fw->fault;
    t.last_command_seq = fw->have_last_cmd ? fw->last_cmd_seq : 0;
    t.last_command_host_us = fw->last_cmd_host_us;
    t.rejected_commands = fw->rejected_commands;
    t.late_commands = fw->late_commands;
    t.rx_errors = framer_errors(&fw->rx);
    uint8_t frame[PROTO_FRAME_MAX];
    send_frame(fw, frame, proto_telemetry(fw->tx_seq, &t, frame));
}

/* --- the state machine ---------------------------------------------------------------------- */

/* Category-1 stop: command zero (the ramp decelerates within FW_MAX_ACCEL_RAD_S2),
 * disable, latch the fault until ENABLE. */
static void trip(fw_t *fw, uint16_t code)
{
    fw->homing.phase = HOMING_IDLE; /* a stop ends homing too, not homed */
    fw->enabled = false;
    fw->stopping = true;
    fw->fault = code;
    fw->latched |= FLAG_FAULT;
    if (code == FAULT_WATCHDOG)
        fw->latched |= FLAG_WATCHDOG_TRIPPED;
    else if (code == FAULT_JOINT_LIMIT)
        fw->latched |= FLAG_LIMIT_HIT;
    set_targets_zero(fw);
}

void fw_init(fw_t *fw, bool power_on)
{
    memset(fw, 0, sizeof *fw);
    framer_init(&fw->rx);
    fw->boot_us = hal_micros();
    if (!power_on) {
        fw->fault = FAULT_RESET;
        fw->latched = FLAG_FAULT;
    }
    for (uint8_t j = 0; j < 3; j++)
        fw->zero_rad[j] = FW_POWER_ON_ANGLE_RAD;
    update_motion_state(fw);
    fw->next_tick_us = fw->last_tick_us = fw->boot_us;
    fw->next_telemetry_us = fw->boot_us;
    float zero[3] = {0.0f, 0.0f, 0.0f};
    hal_set_step_rates(zero);
    hal_drives_enable(false);
}

static void on_hello(fw_t *fw, const msg_t *msg)
{
    if (proto_hello_version(msg) == PROTOCOL_VERSION) {
        fw->session = true;
        fw->have_last_cmd = false; /* a new session: command order and offset restart */
        fw->have_offset = false;
    }
    send_hello_ack(fw); /* always, with our own version: the host reports a mismatch */
}

static void on_enable(fw_t *fw, const msg_t *msg)
{
    if (!fw->session) {
        send_nack(fw, msg, NACK_NO_SESSION);
        return;
    }
    if (fw->moving || fw->homing.phase != HOMING_IDLE) {
        send_nack(fw, msg, NACK_STILL_MOVING); /* a reset never happens mid-stop */
        return;
    }
    fw->enabled = true;
    fw->stopping = false;
    fw->fault = FAULT_NONE;
    fw->latched = 0;
    set_targets_zero(fw); /* ENABLE never moves the robot by itself */
    fw->alive_us = hal_micros();
    fw->drives_on = true;
    hal_drives_enable(true);
    send_ack(fw, msg);
}

static void on_disable(fw_t *fw, const msg_t *msg)
{
    if (fw->enabled) { /* not a fault: decelerate, then the drives go off */
        if (fw->homing.phase != HOMING_IDLE && fw->homing.by_host)
            fw->homing.phase = HOMING_IDLE; /* homing ends, not homed */
        fw->enabled = false;
        fw->stopping = true;
        set_targets_zero(fw);
    }
    send_ack(fw, msg);
}

/* Reordered (seq not after the last applied) or stale: older than FW_MAX_COMMAND_AGE_US
 * once the clock offset (the smallest device − host difference seen, relaxed by
 * FW_CLOCK_DRIFT_US_PER_S) is removed. */
static bool command_is_late(fw_t *fw, const velocity_command_t *cmd, uint16_t seq, uint32_t now_us)
{
    if (fw->have_last_cmd && seq_diff(seq, fw->last_cmd_seq) <= 0)
        return true;
    uint32_t delay = (now_us - fw->boot_us) - cmd->host_time_us;
    if (fw->have_offset) {
        uint32_t ms = (now_us - fw->offset_relaxed_us) / 1000u; /* whole ms elapsed */
        fw->offset_us += ms * (FW_CLOCK_DRIFT_US_PER_S / 1000u);
        fw->offset_relaxed_us += ms * 1000u;
    }
    if (!fw->have_offset || us_diff(delay, fw->offset_us) < 0) {
        fw->offset_us = delay;
        fw->offset_relaxed_us = now_us;
        fw->have_offset = true;
    }
    return us_diff(delay, fw->offset_us) > FW_MAX_COMMAND_AGE_US;
}

/* Would q drive a joint that is beyond its soft limit (or on its endstop) further in? */
static bool command_into_limit(const fw_t *fw, const float q[3])
{
    float angle[3];
    fw_angles(fw, angle);
    uint8_t endstops = hal_endstops();
    for (uint8_t j = 0; j < 3; j++) {
        bool past_hi = angle[j] >= FW_HARD_LIMIT_HI_RAD - FW_LIMIT_MARGIN_RAD || (endstops & (1u << j));
        bool past_lo = angle[j] <= FW_HARD_LIMIT_LO_RAD + FW_LIMIT_MARGIN_RAD;
        if ((past_hi && q[j] > FW_DEADBAND_RAD_S) || (past_lo && q[j] < -FW_DEADBAND_RAD_S))
            return true;
    }
    return false;
}

/* Every endstop angle within its joint's range (the hard limits). */
static bool endstops_in_range(const float endstop[3])
{
    for (uint8_t j = 0; j < 3; j++)
        if (!(endstop[j] >= FW_HARD_LIMIT_LO_RAD && endstop[j] <= FW_HARD_LIMIT_HI_RAD))
            return false;
    return true;
}

static void on_velocity_command(fw_t *fw, const msg_t *msg)
{
    velocity_command_t cmd;
    proto_velocity_command(msg, &cmd);
    uint32_t now = hal_micros();
    uint16_t reason = 0;
    if (!fw->session) {
        reason = NACK_NO_SESSION;
    } else if (!cmd.finite) {
        reason = NACK_NON_FINITE;
        if (fw->enabled)
            trip(fw, FAULT_NON_FINITE_COMMAND);
    } else if (!fw->enabled) {
        reason = NACK_NOT_ENABLED;
    } else if (fw->homing.phase != HOMING_IDLE) {
        reason = NACK_HOMING; /* the firmware moves the joints: nothing to apply */
    } else if (command_is_late(fw, &cmd, msg->seq, now)) {
        reason = NACK_LATE_COMMAND;
        fw->late_commands++;
    } else if (command_into_limit(fw, cmd.q_dot)) {
        reason = NACK_JOINT_LIMIT;
        set_targets_zero(fw); /* hold */
    }
    if (reason != 0) {
        fw->rejected_commands++;
        send_nack(fw, msg, reason);
        return;
    }
    for (uint8_t j = 0; j < 3; j++)
        fw->target_rad_s[j] = clampf(cmd.q_dot[j], -FW_MAX_SPEED_RAD_S, FW_MAX_SPEED_RAD_S);
    fw->command_live = true;
    fw->command_us = fw->alive_us = now;
    fw->have_last_cmd = true;
    fw->last_cmd_seq = msg->seq;
    fw->last_cmd_host_us = cmd.host_time_us;
}

/* HOME: homing by the host, with the angle each joint's endstop stands for. Refused
 * without a session, with an angle that is not finite or outside the joint's range, with
 * the drives disabled (ENABLE first: homing moves the joints), and while a joint moves
 * or homing runs. The watchdog stays on meanwhile (heartbeats keep it fed). */
static void on_home(fw_t *fw, const msg_t *msg)
{
    float endstop[3];
    bool finite;
    proto_home(msg, endstop, &finite);
    uint16_t reason = 0;
    if (!fw->session) {
        reason = NACK_NO_SESSION;
    } else if (!finite) {
        reason = NACK_NON_FINITE;
    } else if (!endstops_in_range(endstop)) {
        reason = NACK_BAD_VALUE;
    } else if (!fw->enabled) {
        reason = NACK_NOT_ENABLED;
    } else if (fw->moving || fw->homing.phase != HOMING_IDLE) {
        reason = NACK_STILL_MOVING;
    }
    if (reason != 0) {
        fw->rejected_commands++;
        send_nack(fw, msg, reason);
        return;
    }
    float angle[3];
    fw_angles(fw, angle);
    set_targets_zero(fw);
    homing_start(&fw->homing, angle, endstop, hal_micros());
    fw->homing.by_host = true;
    fw->homed = false;
    fw->alive_us = hal_micros();
    send_ack(fw, msg);
}

static void handle(fw_t *fw, const msg_t *msg)
{
    switch (msg->type) {
    case MSG_HELLO: on_hello(fw, msg); break;
    case MSG_ENABLE: on_enable(fw, msg); break;
    case MSG_DISABLE: on_disable(fw, msg); break;
    case MSG_STOP:
        trip(fw, FAULT_STOP_REQUESTED);
        send_ack(fw, msg);
        break;
    case MSG_HEARTBEAT:
        if (fw->enabled)
            fw->alive_us = hal_micros();
        break;
    case MSG_VELOCITY_COMMAND: on_velocity_command(fw, msg); break;
    case MSG_HOME: on_home(fw, msg); break;
    default: /* a valid firmware → host message sent to the firmware */
        fw->rejected_commands++;
        send_nack(fw, msg, NACK_UNKNOWN_TYPE);
        break;
    }
}

void fw_rx_byte(fw_t *fw, uint8_t byte)
{
    msg_t msg;
    if (framer_push(&fw->rx, byte, &msg))
        handle(fw, &msg);
}

/* --- the control tick -------------------------------------------------------------------- */

/* Would a joint moving towards a limit stop beyond its soft limit? Stopping distance at
 * the ramp's deceleration, plus one tick of travel before the next check. A joint
 * farther from both soft limits than the stopping distance at full speed is skipped
 * without the float products (the commands are clamped to FW_MAX_SPEED_RAD_S). */
static bool limit_ahead(const fw_t *fw, const float angle[3])
{
    const float tick_s = (float)FW_TICK_US * 1e-6f;
    const float half_per_accel = 0.5f / FW_MAX_ACCEL_RAD_S2; /* s²/rad, folded at compile time */
    const float soft_hi = FW_HARD_LIMIT_HI_RAD - FW_LIMIT_MARGIN_RAD;
    const float soft_lo = FW_HARD_LIMIT_LO_RAD + FW_LIMIT_MARGIN_RAD;
    const float reach_max = FW_MAX_SPEED_RAD_S * (tick_s + FW_MAX_SPEED_RAD_S * half_per_accel);
    for (uint8_t j = 0; j < 3; j++) {
        if (angle[j] > soft_lo + reach_max && angle[j] < soft_hi - reach_max)
            continue;
        float v = fw->vel_rad_s[j];
        if (absf(v) <= FW_STANDSTILL_RAD_S)
            continue;
        float reach = angle[j] + v * (tick_s + absf(v) * half_per_accel);
        if ((v > 0 && reach >= soft_hi) || (v < 0 && reach <= soft_lo))
            return true;
    }
    return false;
}

/* An endstop reached outside homing: it lies beyond the soft limit, so the step count is
 * wrong (lost steps) or the limits do not match the machine. */
static bool endstop_hit(const fw_t *fw)
{
    uint8_t endstops = hal_endstops();
    for (uint8_t j = 0; j < 3; j++)
        if ((endstops & (1u << j)) && fw->vel_rad_s[j] > FW_STANDSTILL_RAD_S)
            return true;
    return false;
}

/* Watchdog, command expiry, limits (docs/serial-protocol.md "Firmware state machine"). */
static void supervise(fw_t *fw, uint32_t now, const float angle[3])
{
    if (fw->enabled) {
        if (us_diff(now, fw->alive_us) > (int32_t)FW_WATCHDOG_MS * 1000)
            trip(fw, FAULT_WATCHDOG);
        else if (fw->command_live && us_diff(now, fw->command_us) > (int32_t)FW_COMMAND_TIMEOUT_US)
            set_targets_zero(fw); /* hold still, stay enabled */
        /* homing runs past the soft limit to the endstop, which is what it looks for */
        if (fw->enabled && fw->homing.phase == HOMING_IDLE && (limit_ahead(fw, angle) || endstop_hit(fw)))
            trip(fw, FAULT_JOINT_LIMIT);
    }
    if (fw->stopping && !fw->moving)
        fw->stopping = false;
}

/* Homing by the board starts when the HOME button is pressed, at standstill with the
 * drives disabled, and runs while it is held; releasing the button aborts it (the joints
 * ramp to zero, not homed). Holding it after homing ends does not start another one.
 * Homing by the host (HOME, on_home) runs until it ends, a stop or DISABLE. */
static void run_homing(fw_t *fw, uint32_t now, const float angle[3])
{
    bool held = hal_home_button();
    bool pressed = held && !fw->home_was_held;
    fw->home_was_held = held;
    if (fw->homing.phase == HOMING_IDLE) {
        if (!pressed || fw->enabled || fw->stopping || !fw->at_rest)
            return;
        const float endstop[3] = {FW_ENDSTOP_ANGLE_RAD, FW_ENDSTOP_ANGLE_RAD, FW_ENDSTOP_ANGLE_RAD};
        homing_start(&fw->homing, angle, endstop, now);
        fw->homing.by_host = false;
        fw->homed = false;
    } else if (!held && !fw->homing.by_host) {
        fw->homing.phase = HOMING_IDLE;
        set_targets_zero(fw);
        return;
    }
    uint8_t found = 0;
    homing_status_t st = homing_tick(&fw->homing, angle, hal_endstops(), now, fw->target_rad_s, &found);
    for (uint8_t j = 0; j < 3; j++)
        if (found & (1u << j)) /* re-zero: this joint stands at its endstop now */
            fw->zero_rad[j] += fw->homing.endstop_rad[j] - angle[j];
    if (st == HOMING_DONE) {
        fw->homed = true;
        set_targets_zero(fw);
    } else if (st == HOMING_FAILED) {
        trip(fw, FAULT_HOMING); /* no endstop within the travel, a stuck one, too long */
    }
}

/* Moves every joint's velocity towards its target by at most FW_MAX_ACCEL_RAD_S2 · dt;
 * the step generator is told only when a velocity changed (float work is dear here). */
static void ramp(fw_t *fw, float dt_s)
{
    const float dv = FW_MAX_ACCEL_RAD_S2 * dt_s;
    bool changed = false;
    for (uint8_t j = 0; j < 3; j++) {
        float v = fw->vel_rad_s[j];
        if (v == fw->target_rad_s[j])
            continue;
        fw->vel_rad_s[j] = v + clampf(fw->target_rad_s[j] - v, -dv, dv);
        changed = true;
    }
    if (!changed)
        return;
    update_motion_state(fw);
    float rates[3];
    for (uint8_t j = 0; j < 3; j++)
        rates[j] = fw->vel_rad_s[j] * FW_STEPS_PER_RAD;
    hal_set_step_rates(rates);
}

/* The drivers are energised while enabled, stopping or homing; off at rest otherwise. */
static void update_drives(fw_t *fw)
{
    bool on = fw->enabled || fw->homing.phase != HOMING_IDLE || !fw->at_rest;
    if (on != fw->drives_on) {
        fw->drives_on = on;
        hal_drives_enable(on);
    }
}

static void tick(fw_t *fw, uint32_t now)
{
    float dt_s = (float)(now - fw->last_tick_us) * 1e-6f;
    fw->last_tick_us = now;
    if (dt_s > 0.005f)
        dt_s = 0.005f; /* after a stall never jump more than 5 ms of acceleration */
    float angle[3];
    fw_angles(fw, angle);
    supervise(fw, now, angle);
    run_homing(fw, now, angle);
    ramp(fw, dt_s);
    update_drives(fw);
}

/* The next due time on the boot-time grid after now: a late job skips the slots it
 * missed instead of bursting, and stays on the grid (the AVR's 1 ms wake-ups are on it:
 * a due time shifted off it would wait for the next wake-up, 1 ms late). */
static uint32_t next_slot(uint32_t due, uint32_t period_us, uint32_t now)
{
    do
        due += period_us;
    while (us_diff(now, due) >= 0);
    return due;
}

bool fw_due(const fw_t *fw)
{
    uint32_t now = hal_micros();
    return us_diff(now, fw->next_telemetry_us) >= 0 || us_diff(now, fw->next_tick_us) >= 0;
}

bool fw_poll(fw_t *fw)
{
    uint32_t now = hal_micros();
    if (us_diff(now, fw->next_telemetry_us) >= 0) { /* first: its time stamp is the
                                                        one that must not jitter */
        send_telemetry(fw);
        fw->next_telemetry_us = next_slot(fw->next_telemetry_us, FW_TELEMETRY_PERIOD_US, now);
        return true;
    }
    if (us_diff(now, fw->next_tick_us) >= 0) {
        hal_tick_probe(true);
        tick(fw, now);
        hal_tick_probe(false);
        fw->next_tick_us = next_slot(fw->next_tick_us, FW_TICK_US, now);
        return true;
    }
    return false;
}
