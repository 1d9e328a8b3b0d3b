#include "homing.h"

#include "fw_config.h"

#define ALL_JOINTS 0x07u

void homing_start(homing_t *h, const float angle_rad[3], const float endstop_rad[3], uint32_t now_us)
{
    h->phase = HOMING_SEEK;
    h->found = 0;
    h->start_us = now_us;
    for (uint8_t j = 0; j < 3; j++) {
        h->start_rad[j] = angle_rad[j];
        h->endstop_rad[j] = endstop_rad[j];
    }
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

static homing_status_t homing_backoff(const homing_t *h, const float angle_rad[3], uint8_t endstops,
                                      float target_rad_s[3])
{
    bool all_back = true;
    for (uint8_t j = 0; j < 3; j++) {
        if (angle_rad[j] > h->endstop_rad[j] - FW_HOMING_BACKOFF_DIST_RAD) {
            target_rad_s[j] = -FW_HOMING_SPEED_RAD_S;
            all_back = false;
        } else {
            target_rad_s[j] = 0.0f;
        }
    }
    if (!all_back)
        return HOMING_RUNNING;
    return endstops ? HOMING_FAILED : HOMING_DONE; /* a switch that stays closed: stuck */
}

homing_status_t homing_tick(homing_t *h, const float angle_rad[3], uint8_t endstops, uint32_t now_us,
                            float target_rad_s[3], uint8_t *newly_found)
{
    *newly_found = 0;
    homing_status_t st = HOMING_RUNNING;
    if ((int32_t)(now_us - h->start_us) > (int32_t)FW_HOMING_TIMEOUT_US)
        st = HOMING_FAILED;
    else if (h->phase == HOMING_SEEK)
        st = homing_seek(h, angle_rad, endstops, target_rad_s, newly_found);
    else if (h->phase == HOMING_BACKOFF)
        st = homing_backoff(h, angle_rad, endstops, target_rad_s);
    if (st != HOMING_RUNNING)
        h->phase = HOMING_IDLE;
    return st;
}
