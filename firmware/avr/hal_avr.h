/* ATmega2560 specifics beyond hal.h: start-up and the receive buffer. */
#ifndef FW_HAL_AVR_H
#define FW_HAL_AVR_H

#include <stdbool.h>
#include <stdint.h>

/* Pins, the step timer and USART0; interrupts still off, the clock stopped (reads 0). */
void hal_avr_init(void);

/* Starts the µs clock and with it the main loop's 1 ms wake-up. Call it right after
 * fw_init(), which then read 0 as its boot time: its ticks fall due at the wake-ups. */
void hal_avr_start_clock(void);

/* Next received byte, if any (main loop only). */
bool hal_uart_read(uint8_t *byte);

#include "pins.h"

/* Drives the main-loop probe pin (D12): high while the loop works, for timing it.
 * sbi/cbi: atomic against the step interrupt's own PORTB writes. */
static inline void hal_avr_loop_probe(bool busy)
{
    if (busy)
        PORTB |= LOOP_PROBE_BIT;
    else
        PORTB &= (uint8_t)~LOOP_PROBE_BIT;
}

#endif
