/* ATmega2560 specifics beyond hal.h: start-up and the receive buffer. */
#ifndef FW_HAL_AVR_H
#define FW_HAL_AVR_H

#include <stdbool.h>
#include <stdint.h>

/* Pins, the step timer, the µs clock and USART0; interrupts still off. */
void hal_avr_init(void);

/* Next received byte, if any (main loop only). */
bool hal_uart_read(uint8_t *byte);

#endif
