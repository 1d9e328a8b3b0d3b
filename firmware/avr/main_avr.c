/* The firmware on the ATmega2560: start-up, then a main loop that feeds received bytes
 * to the core, runs what is due (fw_poll) and sleeps until the next interrupt (Timer5
 * wakes it every 1 ms, the step interrupt every 50 µs while a joint moves, the UART with
 * each byte). The AVR watchdog resets the chip if the loop hangs for
 * 60 ms; after such a reset the core latches fault RESET. */
#include <avr/interrupt.h>
#include <avr/io.h>
#include <avr/sleep.h>
#include <avr/wdt.h>

#include "../core/fw.h"
#include "hal_avr.h"

static fw_t fw;

/* MCUSR says why the chip started; power-on and brown-out count as a power-on (no
 * fault), anything else (reset pin, watchdog, JTAG) latches RESET. A bootloader that
 * clears MCUSR leaves 0: taken as a power-on. */
static bool started_from_power_on(void)
{
    uint8_t cause = MCUSR;
    MCUSR = 0;
    return cause == 0 || (cause & (_BV(PORF) | _BV(BORF)));
}

int main(void)
{
    bool power_on = started_from_power_on();
    wdt_disable();
    hal_avr_init();
    sei();
    fw_init(&fw, power_on);
    hal_avr_start_clock();
    wdt_enable(WDTO_60MS);
    set_sleep_mode(SLEEP_MODE_IDLE);
    for (;;) {
        uint8_t byte;
        bool ran;
        do { /* one job at a time, the received bytes after each until a job falls due:
              * a backlog of commands does not hold back the telemetry's time stamp */
            hal_avr_loop_probe(true);
            ran = fw_poll(&fw);
            while (!fw_due(&fw) && hal_uart_read(&byte))
                fw_rx_byte(&fw, byte);
            hal_avr_loop_probe(false);
        } while (ran || fw_due(&fw));
        wdt_reset();
        cli();
        sleep_enable();
        sei(); /* the instruction after sei runs before any interrupt: no lost wake-up */
        sleep_cpu();
        sleep_disable();
    }
}
