/* Homing to the endstops: every joint moves towards its endstop at the homing speed
 * until the endstop triggers (its angle is then known: the endstop angle homing was
 * started with, FW_ENDSTOP_ANGLE_RAD for the HOME button, the host's for HOME), then
 * each joint backs off FW_HOMING_BACKOFF_DIST_RAD from it. Pure logic: the caller ramps
 * the targets, re-zeroes a joint when told and decides when homing may run. */
#ifndef FW_HOMING_H
#define FW_HOMING_H

#include <stdbool.h>
#include <stdint.h>

typedef enum {
    HOMING_IDLE,    /* not homing */
    HOMING_SEEK,    /* moving towards the endstops */
    HOMING_BACKOFF, /* every endstop found: moving back inside the soft limits */
} homing_phase_t;

typedef enum {
    HOMING_RUNNING,
    HOMING_DONE,   /* every joint homed and backed off, its endstop released */
    HOMING_FAILED, /* no endstop within FW_HOMING_MAX_TRAVEL_RAD, an endstop still
                      triggered after the back-off, or longer than FW_HOMING_TIMEOUT_US */
} homing_status_t;

typedef struct {
    homing_phase_t phase;
    bool by_host;                 /* started by HOME (else by the HOME button) */
    uint8_t found;                /* bit j: joint j's endstop found */
    float start_rad[3];           /* where each joint started to seek */
    float endstop_rad[3];         /* the angle each joint is set to at its endstop */
    uint32_t start_us;            /* when homing started, device µs */
} homing_t;

void homing_start(homing_t *h, const float angle_rad[3], const float endstop_rad[3], uint32_t now_us);

/* One control tick at now_us. angle_rad: the joints' angles now (re-zeroed ones
 * included); endstops: bit j triggered. Writes the target velocities, rad/s, and in
 * *newly_found the joints whose endstop triggered in this tick: the caller sets their
 * angle to h->endstop_rad[j] before the next tick. */
homing_status_t homing_tick(homing_t *h, const float angle_rad[3], uint8_t endstops, uint32_t now_us,
                            float target_rad_s[3], uint8_t *newly_found);

#endif
