#include "homing.h"

#include "fw_config.h"

#define ALL_JOINTS 0x07u

void homing_start(homing_t *h, const float angle_rad[3])
{
    h->phase = HOMING_SEEK;
    h->found = 0;
    for (uint8_t j = 0; j < 3; j++)
        h->start_rad[j] = angle_rad[j];
}

static homing_status_t homing_seek(homing_t *h, const float angle_rad[3], uint8_t endstops,
                                   float target_rad_s[3], uint8_t *newly_found)
{
    for (uint8_t j = 0; j < 3; j++) {
        uint8_t bit = (uint8_t)(1u << j);
        target_rad_s[j] = 0.0f;
        if (h->found & bit)
            continue;
        if (endstops & bit) {
            h->found |= bit;
            *newly_found |= bit;
            continue;
        }
        if (angle_rad[j] - h->start_rad[j] > FW_HOMING_MAX_TRAVEL_RAD)
            return HOMING_FAILED;
        target_rad_s[j] = FW_HOMING_SPEED_RAD_S;
    }
    if (h->found == ALL_JOINTS)
        h->phase = HOMING_BACKOFF;
    return HOMING_RUNNING;
}

static homing_status_t homing_backoff(const float angle_rad[3], float target_rad_s[3])
{
    bool all_back = true;
    for (uint8_t j = 0; j < 3; j++) {
        if (angle_rad[j] > FW_HOMING_BACKOFF_RAD) {
            target_rad_s[j] = -FW_HOMING_SPEED_RAD_S;
            all_back = false;
        } else {
            target_rad_s[j] = 0.0f;
        }
    }
    return all_back ? HOMING_DONE : HOMING_RUNNING;
}

homing_status_t homing_tick(homing_t *h, const float angle_rad[3], uint8_t endstops,
                            float target_rad_s[3], uint8_t *newly_found)
{
    *newly_found = 0;
    homing_status_t st = HOMING_RUNNING;
    if (h->phase == HOMING_SEEK)
        st = homing_seek(h, angle_rad, endstops, target_rad_s, newly_found);
    else if (h->phase == HOMING_BACKOFF)
        st = homing_backoff(angle_rad, target_rad_s);
    if (st != HOMING_RUNNING)
        h->phase = HOMING_IDLE;
    return st;
}
