#include "hal_host.h"

#include <math.h>
#include <string.h>

#include "../core/fw_config.h"
#include "../core/hal.h"

hal_host_t hal_host;

void hal_host_reset(hal_host_tx_fn tx)
{
    memset(&hal_host, 0, sizeof hal_host);
    hal_host.tx = tx;
    hal_host.tx_room = 0xFFFFu;
}

void hal_host_advance(uint32_t dt_us)
{
    double dt_s = dt_us * 1e-6;
    for (int j = 0; j < 3; j++) {
        double ds = hal_host.rates_steps_s[j] * dt_s;
        hal_host.steps[j] += ds;
        if (!hal_host.drives_on)
            hal_host.steps_while_off += fabs(ds);
    }
    hal_host.now_us += dt_us;
}

double hal_host_true_angle(uint8_t j)
{
    return floor(hal_host.steps[j]) / FW_STEPS_PER_RAD + hal_host.true_offset_rad[j];
}

uint32_t hal_micros(void) { return hal_host.now_us; }

void hal_read_steps(int32_t steps[3])
{
    for (int j = 0; j < 3; j++)
        steps[j] = (int32_t)floor(hal_host.steps[j]); /* whole steps, like a step counter */
}

void hal_set_step_rates(const float steps_per_s[3])
{
    for (int j = 0; j < 3; j++)
        hal_host.rates_steps_s[j] = steps_per_s[j];
}

void hal_drives_enable(bool on) { hal_host.drives_on = on; }

uint8_t hal_endstops(void)
{
    uint8_t bits = hal_host.endstops_stuck;
    for (uint8_t j = 0; j < 3; j++)
        if (hal_host_true_angle(j) >= FW_ENDSTOP_ANGLE_RAD)
            bits |= (uint8_t)(1u << j);
    return bits;
}

bool hal_home_button(void) { return hal_host.home_button; }

void hal_tick_probe(bool busy) { (void)busy; }

bool hal_tx(const uint8_t *frame, uint16_t len)
{
    if (len > hal_host.tx_room)
        return false;
    if (hal_host.tx)
        hal_host.tx(frame, len);
    return true;
}
