/* The joint firmware's core: the protocol's state machine (docs/serial-protocol.md,
 * "Firmware state machine"), the watchdog and command lifetime, velocity ramps within
 * the acceleration limit, soft limits and the fault latch, endstops, homing, and the
 * telemetry. Board-independent: it reaches the hardware only through hal.h.
 *
 * Encoders: this firmware has none. The telemetry's encoder angle is the step count
 * (steps / FW_STEPS_PER_RAD + the zero set by homing): what the firmware commanded, not
 * what the arm did. A lost step (a stall, an overload, an arm moved while the drives are
 * off) is invisible to it and offsets every later angle and both soft limits until the
 * next homing; see docs/firmware.md. */
#ifndef FW_FW_H
#define FW_FW_H

#include <stdbool.h>
#include <stdint.h>

#include "framer.h"
#include "homing.h"

typedef struct {
    framer_t rx;
    uint16_t tx_seq;            /* next firmware → host sequence number */
    uint32_t boot_us;           /* hal_micros() at fw_init: device time 0 */

    /* state machine */
    bool session;               /* a HELLO of our version since boot */
    bool enabled;               /* commands accepted */
    bool stopping;              /* a stop is decelerating */
    uint16_t fault;             /* enum fault_code, latched */
    uint16_t latched;           /* latched flags: WATCHDOG_TRIPPED, LIMIT_HIT, FAULT */
    bool drives_on;             /* the enable pin */

    /* motion */
    float target_rad_s[3];      /* the command being applied (zero when none) */
    float vel_rad_s[3];         /* the ramp's output: the step rate, rad/s */
    float zero_rad[3];          /* angle = steps / FW_STEPS_PER_RAD + zero_rad */
    bool moving;                /* some |vel| > FW_STANDSTILL_RAD_S (as of the last tick) */
    bool at_rest;               /* every vel exactly 0: the drives may go off */
    bool homed;

    /* watchdog and command lifetime, device µs */
    uint32_t alive_us;          /* last VELOCITY_COMMAND, HEARTBEAT or ENABLE */
    uint32_t command_us;        /* last applied VELOCITY_COMMAND */
    bool command_live;          /* target_rad_s holds a command not yet expired */

    /* command order and staleness (reset by HELLO) */
    bool have_last_cmd;
    uint16_t last_cmd_seq;
    uint32_t last_cmd_host_us;
    bool have_offset;
    uint32_t offset_us;         /* smallest device − host time seen, µs (mod 2^32) */
    uint32_t offset_relaxed_us; /* device time the offset was last relaxed to */

    /* counters (wrap) */
    uint16_t rejected_commands;
    uint16_t late_commands;
    uint32_t tx_dropped;        /* frames that did not fit the transmit buffer */

    /* scheduling, device µs */
    uint32_t next_tick_us;
    uint32_t last_tick_us;
    uint32_t next_telemetry_us;

    homing_t homing;
    bool home_was_held;         /* the HOME button at the last tick: homing starts on a press */
} fw_t;

/* Power-on state: disabled, no session, counters and sequence numbers at 0. After a
 * reset that was not a power-on (reset button, watchdog, brown-out…) fault RESET is
 * latched, as the protocol asks; a power-on starts without a fault. */
void fw_init(fw_t *fw, bool power_on);

/* One received byte: framing, then the message's handling and reply. */
void fw_rx_byte(fw_t *fw, uint8_t byte);

/* Runs one job that is due: the telemetry (every FW_TELEMETRY_PERIOD_US) first, else the
 * control tick (every FW_TICK_US). Returns true if it ran one: call it again (reading the
 * UART in between) until it returns false, then sleep. */
bool fw_poll(fw_t *fw);

/* A job (telemetry or tick) is due: stop handling received bytes and call fw_poll(). */
bool fw_due(const fw_t *fw);

/* The joints' angles now, rad (steps and zero). */
void fw_angles(const fw_t *fw, float angle_rad[3]);

/* The telemetry flags now. */
uint16_t fw_flags(const fw_t *fw);

#endif
