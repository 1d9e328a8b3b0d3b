/* The host HAL: hal.h on a POSIX machine, for the unit tests and the native pty build.
 * The board is simulated: a clock the caller advances, a step generator that integrates
 * the step rates into whole steps, endstops at FW_ENDSTOP_ANGLE_RAD of the *true* joint
 * angle (steps plus an offset the test chooses, to play a robot that did not power on
 * where the firmware assumes), a HOME button, and a transmit sink. */
#ifndef FW_HAL_HOST_H
#define FW_HAL_HOST_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

typedef void (*hal_host_tx_fn)(const uint8_t *frame, uint16_t len);

typedef struct {
    uint32_t now_us;            /* the clock hal_micros() returns */
    double steps[3];            /* step generator position, fractional, steps */
    float rates_steps_s[3];     /* as last set by the core */
    bool drives_on;
    double true_offset_rad[3];  /* true angle = steps / FW_STEPS_PER_RAD + this */
    bool home_button;
    uint8_t endstops_stuck;     /* bit j: joint j's endstop reads triggered wherever it is */
    double steps_while_off;     /* |steps| generated with the drives off (must stay 0) */
    hal_host_tx_fn tx;          /* where frames go (NULL: discarded) */
    uint32_t tx_room;           /* frames longer than this are refused (buffer full) */
} hal_host_t;

extern hal_host_t hal_host;

/* Resets the simulated board: time 0, steps 0, drives off, no offset, no button. */
void hal_host_reset(hal_host_tx_fn tx);

/* Advances the clock by dt_us, integrating the step rates. */
void hal_host_advance(uint32_t dt_us);

/* A joint's true angle, rad. */
double hal_host_true_angle(uint8_t j);

#endif
