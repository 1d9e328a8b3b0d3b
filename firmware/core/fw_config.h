/* Firmware parameters: the protocol's timings (docs/serial-protocol.md, "Timing") and the
 * robot's drive limits (controller/limits.py DriveLimits; the simulated robot's
 * JointDynamics). Units are in the names: _US µs, _RAD rad, _RAD_S rad/s, _RAD_S2 rad/s². */
#ifndef FW_CONFIG_H
#define FW_CONFIG_H

#define FW_VERSION_STRING "csm-avr 0.1.0" /* ≤ 16 bytes, in HELLO_ACK */

/* --- protocol timing ---------------------------------------------------------------- */
#define FW_TELEMETRY_HZ 250u
#define FW_TELEMETRY_PERIOD_US (1000000ul / FW_TELEMETRY_HZ) /* 4000 µs */
#define FW_TICK_US 2000ul /* control tick: ramps, watchdog, limits, homing. 2 ms, the
                             protocol's longest: at 1 ms the soft-float tick took half of
                             the ATmega2560 with all three joints at full speed, and the
                             telemetry lost its 4 ms slot (periods of 1.7 to 8 ms) */
#define FW_WATCHDOG_MS 100u           /* no VELOCITY_COMMAND/HEARTBEAT this long: trip */
#define FW_COMMAND_TIMEOUT_US 100000ul /* a command is applied at most this long */
#define FW_MAX_COMMAND_AGE_US 100000l  /* older (offset-corrected) commands are stale */
#define FW_CLOCK_DRIFT_US_PER_S 1000ul /* the clock offset relaxes 1 ms per s */

/* --- drive limits -------------------------------------------------------------------- */
#define FW_MAX_SPEED_RAD_S 3.0f   /* DriveLimits.max_joint_speed: commands are clamped */
#define FW_MAX_ACCEL_RAD_S2 30.0f /* DriveLimits.max_joint_accel: ramp slope */
#define FW_STANDSTILL_RAD_S 0.01f /* slower counts as stopped (MOVING flag, ENABLE) */
#define FW_DEADBAND_RAD_S 0.002f  /* |command| below this does not drive into a limit */
#define FW_HARD_LIMIT_LO_RAD (-1.4f) /* DriveLimits.joint_limits */
#define FW_HARD_LIMIT_HI_RAD 1.75f
#define FW_LIMIT_MARGIN_RAD 0.10f /* soft limits this far inside the hard limits */

/* --- the drive train -------------------------------------------------------------------
 * 200 full steps/rev motor, 16 microsteps (A4988/DRV8825 with MS1..3 set), 5:1 reduction
 * to the upper arm: 16000 microsteps per arm revolution = 2546.48 steps/rad, so one step
 * is 0.393 mrad (0.0225°). Change all three together with the wiring (docs/firmware.md). */
#define FW_MOTOR_STEPS_PER_REV 200.0f
#define FW_MICROSTEPS 16.0f
#define FW_GEAR_RATIO 5.0f
#define FW_STEPS_PER_RAD (FW_MOTOR_STEPS_PER_REV * FW_MICROSTEPS * FW_GEAR_RATIO / 6.2831853f)
#define FW_RAD_PER_STEP (1.0f / FW_STEPS_PER_RAD) /* multiply: a float division costs ~500
                                                     cycles on the AVR, a product ~150 */

/* Angle the joints are assumed to stand at when the firmware starts, before homing. */
#define FW_POWER_ON_ANGLE_RAD 0.0f

/* --- endstops and homing ----------------------------------------------------------------
 * One endstop per joint, at the upper end of its travel: between the soft limit (1.65)
 * and the hard limit (1.75), so that normal motion never reaches it and homing needs no
 * margin override beyond the soft limit. */
#define FW_ENDSTOP_ANGLE_RAD 1.70f
#define FW_HOMING_SPEED_RAD_S 0.2f    /* seek and back-off speed */
#define FW_HOMING_BACKOFF_DIST_RAD 0.15f /* each joint waits this far below its endstop
                                           once homed: 1.55 rad at FW_ENDSTOP_ANGLE_RAD */
#define FW_HOMING_MAX_TRAVEL_RAD 3.5f /* > the whole range (3.15): no endstop, fault */
#define FW_HOMING_TIMEOUT_US 30000000ul /* homing takes at most this long: the travel at
                                           the homing speed (17.5 s), the back-off, margin */

#endif
