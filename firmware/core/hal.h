/* What the portable core needs from the board: implemented by avr/hal_avr.c on the
 * ATmega2560 and by host/hal_host.c (a simulated motor, a settable clock) for the unit
 * tests. The core calls these from the main loop only, never from an interrupt. */
#ifndef FW_HAL_H
#define FW_HAL_H

#include <stdbool.h>
#include <stdint.h>

/* Microseconds since boot, wrapping at 2^32 (71.6 min). */
uint32_t hal_micros(void);

/* The step generator's position, steps, per joint (read atomically). */
void hal_read_steps(int32_t steps[3]);

/* Step rates to generate from now on, steps/s, signed (positive: DIR high). */
void hal_set_step_rates(const float steps_per_s[3]);

/* The drivers' enable input (all three share it): true = energised. */
void hal_drives_enable(bool on);

/* Bit j set: joint j's endstop is triggered. */
uint8_t hal_endstops(void);

/* The HOME push-button is held (hold-to-run homing). */
bool hal_home_button(void);

/* A timing probe: high while the control tick runs (a pin on the board, for a scope or
 * the simavr harness; nothing on the host). */
void hal_tick_probe(bool busy);

/* Queues a whole frame for transmission; false (nothing queued) if it does not fit. */
bool hal_tx(const uint8_t *frame, uint16_t len);

#endif
