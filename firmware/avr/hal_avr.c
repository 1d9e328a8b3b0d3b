/* hal.h on the ATmega2560 at 16 MHz:
 *   Timer1 CTC at 20 kHz: the step interrupt (three DDA phase accumulators);
 *   Timer5 in CTC mode at 1 kHz: the microsecond clock and the main loop's wake-up;
 *   USART0 at 1 Mbaud (U2X, UBRR 1: exact at 16 MHz), interrupt-driven ring buffers. */
#include "hal_avr.h"

#include <avr/interrupt.h>
#include <avr/io.h>
#include <util/atomic.h>

#include "../core/hal.h"
#include "pins.h"

/* --- step generation ------------------------------------------------------------------
 * Each axis adds its rate to a 16-bit phase every tick; a carry is one step. Rates are
 * capped at half the tick rate (increment ≤ 2^15), so every step pulse is followed by at
 * least one tick (50 µs) low: the drivers see ≥ 50 µs high, ≥ 50 µs low (A4988 and
 * DRV8825 need ≥ 1 µs). Rate resolution: 20 kHz / 2^16 = 0.31 steps/s (0.12 mrad/s). A
 * change of direction is written one tick before the next step (DIR setup ≥ 50 µs;
 * DRV8825 needs 650 ns). The interrupt calls no function: a call would make it save
 * every call-clobbered register. */
#define STEP_TICK_HZ 20000ul
#define PHASE_PER_STEP_S (65536.0f / (float)STEP_TICK_HZ) /* increment per 1 step/s */
#define PHASE_MAX 0x8000u

typedef struct {
    uint16_t phase;
    uint16_t increment;  /* steps per tick · 2^16 (written by the main loop) */
    int32_t steps;       /* position, steps */
    uint8_t want_up;     /* direction asked for: 1 = positive (DIR high) */
    uint8_t is_up;       /* direction on the pin */
} axis_t;

/* Not volatile: the interrupt owns it, and the main loop touches it only inside
 * ATOMIC_BLOCK (whose memory barrier makes the compiler reload and store). Volatile would
 * make the interrupt re-read every field at each use. */
static axis_t axes[3];

enum { AXIS_IDLE, AXIS_STEP, AXIS_DIR_FLIP };

/* One tick of one axis: AXIS_STEP if it steps now, AXIS_DIR_FLIP if its direction pin
 * must change (a tick of its own, without a step). */
static inline __attribute__((always_inline)) uint8_t axis_tick(axis_t *a)
{
    if (a->want_up != a->is_up) {
        a->is_up = a->want_up;
        return AXIS_DIR_FLIP;
    }
    uint16_t before = a->phase;
    a->phase = (uint16_t)(before + a->increment);
    if (a->phase >= before)
        return AXIS_IDLE;
    if (a->is_up)
        a->steps++;
    else
        a->steps--;
    return AXIS_STEP;
}

ISR(TIMER1_COMPA_vect)
{
    PORTB |= ISR_PROBE_BIT;
    PORTF &= (uint8_t)~(STEP0_BIT | STEP1_BIT); /* end the pulses of the last tick */
    PORTL &= (uint8_t)~STEP2_BIT;
    uint8_t f_step = 0, l_step = 0;
    uint8_t r;
    if ((r = axis_tick(&axes[0])) == AXIS_STEP) f_step |= STEP0_BIT;
    else if (r == AXIS_DIR_FLIP) PORTF = axes[0].is_up ? (PORTF | DIR0_BIT) : (PORTF & (uint8_t)~DIR0_BIT);
    if ((r = axis_tick(&axes[1])) == AXIS_STEP) f_step |= STEP1_BIT;
    else if (r == AXIS_DIR_FLIP) PORTF = axes[1].is_up ? (PORTF | DIR1_BIT) : (PORTF & (uint8_t)~DIR1_BIT);
    if ((r = axis_tick(&axes[2])) == AXIS_STEP) l_step |= STEP2_BIT;
    else if (r == AXIS_DIR_FLIP) PORTL = axes[2].is_up ? (PORTL | DIR2_BIT) : (PORTL & (uint8_t)~DIR2_BIT);
    PORTF |= f_step;
    PORTL |= l_step;
    /* Nothing to step and no pulse left high: the interrupt switches itself off until
     * hal_set_step_rates() asks for motion (the main loop's 1 ms wake-up is Timer5's). At
     * rest this saves 20000 wake-ups a second, and most of the simulator's work. */
    if (!(f_step | l_step) && !(axes[0].increment | axes[1].increment | axes[2].increment))
        TIMSK1 = 0;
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
    uint16_t inc[3];
    uint8_t up[3];
    for (uint8_t j = 0; j < 3; j++) { /* the float work outside the critical section */
        float r = steps_per_s[j];
        up[j] = r >= 0.0f;
        float mag = (up[j] ? r : -r) * PHASE_PER_STEP_S;
        inc[j] = mag >= (float)PHASE_MAX ? PHASE_MAX : (uint16_t)mag;
    }
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) { /* all three from the same step tick on */
        for (uint8_t j = 0; j < 3; j++) {
            axes[j].increment = inc[j];
            if (inc[j] != 0) {
                axes[j].want_up = up[j]; /* at rest the direction pin stays where it is */
                TIMSK1 = _BV(OCIE1A);     /* the step interrupt on again */
            }
        }
    }
}

static void steps_init(void)
{
    DDRF |= STEP0_BIT | DIR0_BIT | STEP1_BIT | DIR1_BIT;
    DDRL |= STEP2_BIT | DIR2_BIT;
    DDRB |= ISR_PROBE_BIT | LOOP_PROBE_BIT | TICK_PROBE_BIT;
    for (uint8_t j = 0; j < 3; j++)
        axes[j].want_up = axes[j].is_up = 0;
    OCR1A = (uint16_t)(F_CPU / STEP_TICK_HZ - 1); /* 799: 20 kHz */
    TCCR1A = 0;
    TCCR1B = _BV(WGM12) | _BV(CS10); /* CTC on OCR1A, no prescaler */
    TIMSK1 = 0; /* on with the first non-zero rate */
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

void hal_tick_probe(bool busy)
{
    if (busy) /* sbi/cbi: atomic against the step interrupt's PORTB writes */
        PORTB |= TICK_PROBE_BIT;
    else
        PORTB &= (uint8_t)~TICK_PROBE_BIT;
}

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

/* --- microsecond clock and the 1 ms wake-up --------------------------------------------
 * Timer5 in CTC mode, unprescaled, wraps every 16000 cycles (1 ms); its compare interrupt
 * adds 1000 µs to a base kept modulo 2^32 (the protocol's u32) and wakes the main loop,
 * whether or not the step interrupt runs: the core's tick (every 2 ms) and telemetry
 * (every 4 ms) fall due on these wake-ups. µs = base +
 * count / 16. Started after fw_init() (hal_avr_start_clock): the core's boot time is 0,
 * so its ticks fall due exactly at the wake-ups.
 * (Tried first, in simavr 1.6: Timer3 free-running at 2 MHz read frozen between its
 * overflows once the chip slept between wake-ups; prescaled compare-match wake-ups,
 * Timer0 / 64 and Timer4 / 8, never came. Unprescaled Timer1 and Timer5 behave.) */
#define CYCLES_PER_MS ((uint16_t)(F_CPU / 1000ul))

static volatile uint32_t us_base;

ISR(TIMER5_COMPA_vect) { us_base += 1000u; }

uint32_t hal_micros(void)
{
    uint32_t base;
    uint16_t count;
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
        count = TCNT5;
        base = us_base;
        if ((TIFR5 & _BV(OCF5A)) && count < CYCLES_PER_MS / 2)
            base += 1000u; /* wrapped while blocked, not yet counted */
    }
    return base + count / 16u;
}

void hal_avr_start_clock(void)
{
    OCR5A = CYCLES_PER_MS - 1; /* 15999 */
    TCNT5 = 0;
    TCCR5A = 0;
    TIMSK5 = _BV(OCIE5A);
    TCCR5B = _BV(WGM52) | _BV(CS50); /* CTC on OCR5A, no prescaler: counting from now */
}

/* --- USART0 ------------------------------------------------------------------------------------ */
#define RX_SIZE 256u /* 2.5 ms of bytes at 1 Mbaud: longer than the loop's worst pass */
#define TX_SIZE 256u

static volatile uint8_t rx_buf[RX_SIZE]; /* 256 for both: the uint8_t indices wrap by themselves */
static volatile uint8_t rx_head, rx_tail; /* head: written by the ISR */
static volatile uint8_t tx_buf[TX_SIZE];
static volatile uint8_t tx_head, tx_tail; /* tail: advanced by the ISR */

ISR(USART0_RX_vect)
{
    uint8_t byte = UDR0;
    uint8_t next = (uint8_t)(rx_head + 1);
    if (next == rx_tail) {
        return; /* ring full: the byte is lost, its frame fails the CRC and is counted there */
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
    uart_init();
}
