/* hal.h on the ATmega2560 at 16 MHz:
 *   Timer1 CTC at 20 kHz: the step interrupt (three DDA phase accumulators);
 *   Timer3 free-running at 2 MHz with an overflow count: the microsecond clock;
 *   USART0 at 1 Mbaud (U2X, UBRR 1: exact at 16 MHz), interrupt-driven ring buffers. */
#include "hal_avr.h"

#include <avr/interrupt.h>
#include <avr/io.h>
#include <util/atomic.h>

#include "../core/hal.h"
#include "pins.h"

/* --- step generation ------------------------------------------------------------------
 * Each axis adds its rate to a 32-bit phase every tick; a carry is one step. Rates are
 * capped at half the tick rate (phase increment ≤ 2^31), so every step pulse is followed
 * by at least one tick (50 µs) low: the drivers see ≥ 50 µs high, ≥ 50 µs low (A4988 and
 * DRV8825 need ≥ 1 µs). A change of direction is written one tick before the next step
 * (DIR setup ≥ 50 µs; DRV8825 needs 650 ns). */
#define STEP_TICK_HZ 20000ul
#define PHASE_PER_STEP_S (4294967296.0f / (float)STEP_TICK_HZ) /* increment per 1 step/s */
#define PHASE_MAX 0x80000000ul

typedef struct {
    uint32_t phase;
    uint32_t increment;  /* steps per tick · 2^32 (written by the main loop) */
    int32_t steps;       /* position, steps */
    uint8_t want_up;     /* direction asked for: 1 = positive (DIR high) */
    uint8_t is_up;       /* direction on the pin */
} axis_t;

/* Not volatile: the interrupt owns it, and the main loop touches it only inside
 * ATOMIC_BLOCK (whose memory barrier makes the compiler reload and store). Volatile would
 * make the interrupt re-read every 32-bit field at each use. */
static axis_t axes[3];

/* One tick of one axis: 1 if it steps now, 2 if its direction pin must flip (a tick of
 * its own, without a step), 0 otherwise. */
static inline uint8_t axis_tick(axis_t *a)
{
    if (a->want_up != a->is_up) {
        a->is_up = a->want_up;
        return 2; /* flip DIR, no step in this tick */
    }
    uint32_t before = a->phase;
    a->phase = before + a->increment;
    if (a->phase >= before)
        return 0;
    a->steps += a->is_up ? 1 : -1;
    return 1;
}

ISR(TIMER1_COMPA_vect)
{
    PORTB |= ISR_PROBE_BIT;
    PORTF &= (uint8_t)~(STEP0_BIT | STEP1_BIT); /* end the pulses of the last tick */
    PORTL &= (uint8_t)~STEP2_BIT;
    uint8_t f_step = 0, l_step = 0;
    uint8_t r;
    if ((r = axis_tick(&axes[0])) == 1) f_step |= STEP0_BIT;
    else if (r == 2) PORTF = axes[0].is_up ? (PORTF | DIR0_BIT) : (PORTF & (uint8_t)~DIR0_BIT);
    if ((r = axis_tick(&axes[1])) == 1) f_step |= STEP1_BIT;
    else if (r == 2) PORTF = axes[1].is_up ? (PORTF | DIR1_BIT) : (PORTF & (uint8_t)~DIR1_BIT);
    if ((r = axis_tick(&axes[2])) == 1) l_step |= STEP2_BIT;
    else if (r == 2) PORTL = axes[2].is_up ? (PORTL | DIR2_BIT) : (PORTL & (uint8_t)~DIR2_BIT);
    PORTF |= f_step;
    PORTL |= l_step;
    PORTB &= (uint8_t)~ISR_PROBE_BIT;
}

void hal_read_steps(int32_t steps[3])
{
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
        for (uint8_t j = 0; j < 3; j++)
            steps[j] = axes[j].steps;
    }
}

void hal_set_step_rates(const float steps_per_s[3])
{
    for (uint8_t j = 0; j < 3; j++) {
        float r = steps_per_s[j];
        uint8_t up = r >= 0.0f;
        float mag = (up ? r : -r) * PHASE_PER_STEP_S;
        uint32_t inc = mag >= (float)PHASE_MAX ? PHASE_MAX : (uint32_t)mag;
        ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
            axes[j].increment = inc;
            if (inc != 0)
                axes[j].want_up = up; /* at rest the direction pin stays where it is */
        }
    }
}

static void steps_init(void)
{
    DDRF |= STEP0_BIT | DIR0_BIT | STEP1_BIT | DIR1_BIT;
    DDRL |= STEP2_BIT | DIR2_BIT;
    DDRB |= ISR_PROBE_BIT | LOOP_PROBE_BIT;
    for (uint8_t j = 0; j < 3; j++)
        axes[j].want_up = axes[j].is_up = 0;
    OCR1A = (uint16_t)(F_CPU / STEP_TICK_HZ - 1); /* 799: 20 kHz */
    TCCR1A = 0;
    TCCR1B = _BV(WGM12) | _BV(CS10); /* CTC on OCR1A, no prescaler */
    TIMSK1 = _BV(OCIE1A);
}

/* --- enable, endstops, button -------------------------------------------------------------- */

void hal_drives_enable(bool on)
{
    if (on) { /* active low */
        PORTD &= (uint8_t)~EN0_BIT;
        PORTF &= (uint8_t)~EN1_BIT;
        PORTK &= (uint8_t)~EN2_BIT;
    } else {
        PORTD |= EN0_BIT;
        PORTF |= EN1_BIT;
        PORTK |= EN2_BIT;
    }
}

uint8_t hal_endstops(void)
{
    uint8_t bits = 0;
    if (!(PINE & END0_BIT)) bits |= 1;
    if (!(PINJ & END1_BIT)) bits |= 2;
    if (!(PIND & END2_BIT)) bits |= 4;
    return bits;
}

bool hal_home_button(void) { return !(PINE & HOME_BIT); }

static void io_init(void)
{
    PORTD |= EN0_BIT; /* drivers off before the pins become outputs */
    PORTF |= EN1_BIT;
    PORTK |= EN2_BIT;
    DDRD |= EN0_BIT;
    DDRF |= EN1_BIT;
    DDRK |= EN2_BIT;
    PORTE |= END0_BIT | HOME_BIT; /* inputs with pull-ups */
    PORTJ |= END1_BIT;
    PORTD |= END2_BIT;
    /* D2, D3 and D19 are also INT4, INT5 and INT2. Those interrupts stay masked (EIMSK 0:
     * the pins are polled), but their sense is set to "any edge" instead of the reset
     * default "low level": simavr polls a low-level external interrupt pin every few
     * cycles while it is low, which slowed the simulation 6× with an endstop triggered
     * or the HOME button held. No effect on the chip. */
    EICRA = _BV(ISC20);
    EICRB = _BV(ISC40) | _BV(ISC50);
}

/* --- microsecond clock ----------------------------------------------------------------------
 * Timer3 counts at F_CPU/8 = 2 MHz (0.5 µs); each overflow (every 32.768 ms) adds 32768 µs
 * to a base kept modulo 2^32 as the protocol's u32. µs = base + count / 2: no 32-bit
 * variable shift (a loop on the AVR) in a function the main loop calls every pass. */
#define US_PER_TIMER3_OVERFLOW 32768ul

static volatile uint32_t us_base;

ISR(TIMER3_OVF_vect) { us_base += US_PER_TIMER3_OVERFLOW; }

uint32_t hal_micros(void)
{
    uint32_t base;
    uint16_t count;
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
        count = TCNT3;
        base = us_base;
        if ((TIFR3 & _BV(TOV3)) && count < 0x8000u)
            base += US_PER_TIMER3_OVERFLOW; /* overflowed while blocked, not yet counted */
    }
    return base + (count >> 1);
}

static void clock_init(void)
{
    TCCR3A = 0;
    TCCR3B = _BV(CS31); /* normal mode, prescaler 8 */
    TIMSK3 = _BV(TOIE3);
}

/* --- USART0 ------------------------------------------------------------------------------------ */
#define RX_SIZE 256u /* 2.5 ms of bytes at 1 Mbaud: longer than the loop's worst pass */
#define TX_SIZE 256u

static volatile uint8_t rx_buf[RX_SIZE]; /* 256 for both: the uint8_t indices wrap by themselves */
static volatile uint8_t rx_head, rx_tail; /* head: written by the ISR */
static volatile uint8_t tx_buf[TX_SIZE];
static volatile uint8_t tx_head, tx_tail; /* tail: advanced by the ISR */
static volatile uint16_t rx_overruns;

ISR(USART0_RX_vect)
{
    uint8_t byte = UDR0;
    uint8_t next = (uint8_t)(rx_head + 1);
    if (next == rx_tail) {
        rx_overruns++; /* the frame it belongs to fails its CRC and is counted there */
        return;
    }
    rx_buf[rx_head] = byte;
    rx_head = next;
}

ISR(USART0_UDRE_vect)
{
    if (tx_tail == tx_head) {
        UCSR0B &= (uint8_t)~_BV(UDRIE0);
        return;
    }
    UDR0 = tx_buf[tx_tail];
    tx_tail = (uint8_t)(tx_tail + 1); /* TX_SIZE 256: wraps as a uint8_t */
}

bool hal_uart_read(uint8_t *byte)
{
    if (rx_tail == rx_head)
        return false;
    *byte = rx_buf[rx_tail];
    rx_tail = (uint8_t)(rx_tail + 1);
    return true;
}

bool hal_tx(const uint8_t *frame, uint16_t len)
{
    uint8_t used = (uint8_t)(tx_head - tx_tail);
    if (len > (uint16_t)(TX_SIZE - 1u - used))
        return false;
    for (uint16_t i = 0; i < len; i++) {
        tx_buf[tx_head] = frame[i];
        tx_head = (uint8_t)(tx_head + 1);
    }
    UCSR0B |= _BV(UDRIE0);
    return true;
}

static void uart_init(void)
{
    UBRR0 = 1; /* 16 MHz / (8 · (1 + 1)) = 1 Mbaud with U2X */
    UCSR0A = _BV(U2X0);
    UCSR0C = _BV(UCSZ01) | _BV(UCSZ00); /* 8N1 */
    UCSR0B = _BV(RXEN0) | _BV(TXEN0) | _BV(RXCIE0);
}

void hal_avr_init(void)
{
    io_init();
    steps_init();
    clock_init();
    uart_init();
}
