/* Homing to the endstops: every joint moves towards its endstop at the homing speed
 * until the endstop triggers (its angle is then known: FW_ENDSTOP_ANGLE_RAD), then all
 * joints back off to FW_HOMING_BACKOFF_RAD. Pure logic: the caller ramps the targets,
 * re-zeroes a joint when told and decides when homing may run. */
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
    HOMING_DONE,   /* every joint homed and backed off */
    HOMING_FAILED, /* a joint travelled FW_HOMING_MAX_TRAVEL_RAD without its endstop */
} homing_status_t;

typedef struct {
    homing_phase_t phase;
    uint8_t found;                /* bit j: joint j's endstop found */
    float start_rad[3];           /* where each joint started to seek */
} homing_t;

void homing_start(homing_t *h, const float angle_rad[3]);

/* One control tick. angle_rad: the joints' angles now (re-zeroed ones included);
 * endstops: bit j triggered. Writes the target velocities, rad/s, and in *newly_found
 * the joints whose endstop triggered in this tick: the caller sets their angle to
 * FW_ENDSTOP_ANGLE_RAD before the next tick. */
homing_status_t homing_tick(homing_t *h, const float angle_rad[3], uint8_t endstops,
                            float target_rad_s[3], uint8_t *newly_found);

#endif
