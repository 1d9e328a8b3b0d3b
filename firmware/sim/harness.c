/* simavr harness for the joint firmware: an Arduino Mega 2560 with three stepper drivers,
 * their endstops and a HOME button, simulated around the real ELF.
 *
 *   build/simavr-harness build/csm-firmware.elf [--link PATH] [--offset A,B,C]
 *       [--speed X] [--seconds S] [--home MS_FROM:MS_TO] [--angles] [--catch-up MS]
 *
 * It loads the ELF on an ATmega2560 at 16 MHz, bridges USART0 to a pty (libsimavrparts'
 * uart_pty) and prints "pty: /dev/pts/N" on stdout (and points the symbolic link PATH at
 * it: the driver reopens a path that stays). It decodes the RAMPS step/dir pins into joint
 * angles (steps / steps-per-rad + the power-on offset), drives each endstop from its
 * joint's angle (triggered at FW_ENDSTOP_ANGLE_RAD and above), holds the HOME button in a
 * window of simulated time, and times the step interrupt from its probe pin (PB7).
 *
 * --angles: the joints' true angles on stdout every millisecond of simulated time, one
 * line "angles T M A0 A1 A2" (T the simulated time, s; M the CLOCK_MONOTONIC time, s, it
 * is paced to; rad), after a line "t0: M0" (the monotonic time simulated time 0 is paced
 * to): what a simulated world needs to move its robot with the MCU's step output
 * (csm_console/controller/sim/simavr.py).
 *
 * Time: paced to the wall clock at --speed × real time (1 by default; 0 = as fast as it
 * can, to measure the headroom). Behind the wall clock, it runs flat out until it has
 * caught up; with --catch-up MS only while it is at most MS behind, and beyond that it
 * drops the lag (the MCU's clock then runs late, never fast: flat out, the simulated
 * firmware would see the host's commands come faster than they were sent, and its
 * watchdog and stale-command checks would trip on the simulation's stall, not on the
 * host's). On SIGINT/SIGTERM or after --seconds it prints its
 * figures on stderr: simulated and wall time, the speed it could have run at, the worst
 * step-interrupt time, and each joint's decoded angle and step count.
 *
 * Two harnesses at once are fine for their ptys, but uart_pty also repoints the fixed
 * link /tmp/simavr-uart0 at the newest one: use --link or the printed path, never that. */
#include <errno.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include <unistd.h>

#include <avr_ioport.h>
#include <avr_uart.h>
#include <parts/uart_pty.h>
#include <sim_avr.h>
#include <sim_elf.h>

#include "../core/fw_config.h"

#define F_CPU_HZ 16000000u
#define PACE_EVERY_CYCLES (F_CPU_HZ / 1000u) /* compare with the wall clock every 1 ms */

typedef struct {
    char step_port, dir_port, en_port, end_port;
    uint8_t step_pin, dir_pin, en_pin, end_pin;
} joint_wiring_t;

/* avr/pins.h, as port letters and bit numbers */
static const joint_wiring_t wiring[3] = {
    {'F', 'F', 'D', 'E', 0, 1, 7, 4},
    {'F', 'F', 'F', 'J', 6, 7, 2, 0},
    {'L', 'L', 'K', 'D', 3, 1, 0, 2},
};
#define HOME_PORT 'E'
#define HOME_PIN 5
#define PROBE_PORT 'B'
#define PROBE_PIN 7      /* high during the step interrupt */
#define LOOP_PROBE_PIN 6 /* high while the main loop works */
#define TICK_PROBE_PIN 5 /* high while the core's control tick runs */

typedef struct {
    long steps;
    int dir_up;              /* DIR pin level */
    int enabled;             /* EN pin low */
    long steps_while_off;    /* steps the driver would ignore: lost ones */
    double offset_rad;       /* true angle at power-on */
    int endstop_low;         /* level driven on the endstop pin: 0 = triggered */
    avr_irq_t *endstop_irq;
} joint_t;

static avr_t *avr;
static joint_t joints[3];
static avr_irq_t *home_irq;
static volatile sig_atomic_t stop_requested;

#define PROBE_BUCKET_CYCLES 16u /* 1 µs */
#define PROBE_BUCKETS 4096u      /* up to 4.096 ms; longer ones land in the last */

/* A distribution of durations, cycles: a probe pin's high times, or the turnaround. */
typedef struct {
    uint64_t rise_cycle; /* probe pins: when it went high; 0 = low */
    uint64_t worst_cycles;
    uint64_t count;
    uint64_t histogram[PROBE_BUCKETS]; /* 1 µs buckets */
} timing_t;

static timing_t isr_probe, loop_probe, tick_probe, turnaround;

static void timing_record(timing_t *t, uint64_t cycles)
{
    if (cycles > t->worst_cycles)
        t->worst_cycles = cycles;
    uint64_t b = cycles / PROBE_BUCKET_CYCLES;
    t->histogram[b < PROBE_BUCKETS ? b : PROBE_BUCKETS - 1]++;
    t->count++;
}

static double joint_angle(const joint_t *j) { return j->steps / (double)FW_STEPS_PER_RAD + j->offset_rad; }

/* Endstop pins follow the angle; only a change is raised (simavr then updates PINx). */
static void update_endstop(joint_t *j)
{
    int low = joint_angle(j) >= FW_ENDSTOP_ANGLE_RAD ? 0 : 1;
    if (low != j->endstop_low) {
        j->endstop_low = low;
        avr_raise_irq(j->endstop_irq, (uint32_t)low);
    }
}

static void on_step(struct avr_irq_t *irq, uint32_t value, void *param)
{
    joint_t *j = param;
    if (!value || irq->value == value)
        return; /* count rising edges only */
    j->steps += j->dir_up ? 1 : -1;
    if (!j->enabled)
        j->steps_while_off++;
    update_endstop(j);
}

static void on_dir(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq;
    ((joint_t *)param)->dir_up = value != 0;
}

static void on_enable(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq;
    ((joint_t *)param)->enabled = value == 0; /* active low */
}

/* A probe pin's high time, in cycles: from the instruction that sets it to the one that
 * clears it (the interrupt's prologue and epilogue, ~40 cycles, are outside). */
static void on_probe(struct avr_irq_t *irq, uint32_t value, void *param)
{
    timing_t *p = param;
    if (value && !irq->value)
        p->rise_cycle = avr->cycle;
    else if (!value && irq->value && p->rise_cycle)
        timing_record(p, avr->cycle - p->rise_cycle);
}

/* --- turnaround: a host frame's last byte in, the reply's first byte out -----------------
 * uart_pty hands the host's bytes to the simulated UART as fast as it takes them; the
 * line is modelled here: each byte ends 10 bits (160 cycles at 1 Mbaud) after the
 * previous one ended or after it was handed over, whichever is later. Only frames that
 * are always answered (HELLO, ENABLE, DISABLE, STOP) start a measurement; it ends at the
 * first HELLO_ACK, ACK or NACK the firmware starts to send (a UDR0 write). */
#define BYTE_CYCLES 160u
#define COBS_TYPE_POS 1 /* byte 0 is the COBS code, byte 1 the message type (never 0) */

static uint64_t rx_line_free;   /* when the modelled line has sent the last byte */
static uint64_t rx_answer_due;  /* end of a frame awaiting its reply; 0 = none */
static int rx_pos, rx_type;
static int tx_pos;

static void on_uart_in(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq;
    (void)param;
    uint64_t start = avr->cycle > rx_line_free ? avr->cycle : rx_line_free;
    rx_line_free = start + BYTE_CYCLES;
    if (value != 0) {
        if (rx_pos++ == COBS_TYPE_POS)
            rx_type = (int)value;
        return;
    }
    if (rx_pos > COBS_TYPE_POS && rx_type >= 0x01 && rx_type <= 0x05 && rx_type != 0x04)
        rx_answer_due = rx_line_free;
    rx_pos = 0;
}

static void on_uart_out(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq;
    (void)param;
    if (tx_pos == COBS_TYPE_POS && value >= 0x81 && value <= 0x83 && rx_answer_due) {
        uint64_t now = avr->cycle;
        timing_record(&turnaround, now > rx_answer_due ? now - rx_answer_due : 0);
        rx_answer_due = 0;
    }
    tx_pos = value == 0 ? 0 : tx_pos + 1;
}

static avr_irq_t *pin_irq(char port, uint8_t pin) { return avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ(port), pin); }

static void wire_joints(const double offset_rad[3])
{
    for (int i = 0; i < 3; i++) {
        joint_t *j = &joints[i];
        const joint_wiring_t *w = &wiring[i];
        j->offset_rad = offset_rad[i];
        avr_irq_register_notify(pin_irq(w->step_port, w->step_pin), on_step, j);
        avr_irq_register_notify(pin_irq(w->dir_port, w->dir_pin), on_dir, j);
        avr_irq_register_notify(pin_irq(w->en_port, w->en_pin), on_enable, j);
        j->endstop_irq = pin_irq(w->end_port, w->end_pin);
        j->endstop_low = -1;
        update_endstop(j); /* an open switch reads high (the pull-up) */
    }
    home_irq = pin_irq(HOME_PORT, HOME_PIN);
    avr_raise_irq(home_irq, 1); /* released */
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_INPUT), on_uart_in, NULL);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUTPUT), on_uart_out, NULL);
    avr_irq_register_notify(pin_irq(PROBE_PORT, PROBE_PIN), on_probe, &isr_probe);
    avr_irq_register_notify(pin_irq(PROBE_PORT, LOOP_PROBE_PIN), on_probe, &loop_probe);
    avr_irq_register_notify(pin_irq(PROBE_PORT, TICK_PROBE_PIN), on_probe, &tick_probe);
}

static double wall_s(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts.tv_sec + ts.tv_nsec * 1e-9;
}

/* The AVR sleeps between interrupts: simavr's default callback would usleep() for it; the
 * harness paces on its own (run_paced), so a sleeping AVR just jumps to the next event. */
static void sleep_nothing(avr_t *a, avr_cycle_count_t how_long)
{
    (void)a;
    (void)how_long;
}

static void on_signal(int sig)
{
    (void)sig;
    stop_requested = 1;
}

typedef struct {
    double speed;                /* × real time; 0 = unpaced */
    double seconds;              /* stop after this much simulated time; 0 = never */
    double home_from_s, home_to_s; /* HOME held in [from, to) of simulated time */
    double slept_s;              /* wall time spent waiting for the clock */
    double worst_lag_s;          /* simulated clock behind speed × wall clock, worst */
    int angles;                  /* print the joints' angles every pace (1 ms) */
    double catch_up_s;           /* run flat out to catch up at most this far behind */
    double dropped_s;            /* lag dropped beyond catch_up_s, s of wall time */
    double anchor_s;             /* monotonic time simulated time 0 is paced to */
} run_opts_t;

static double sim_s(void) { return avr->cycle / (double)F_CPU_HZ; }

static void press_home_in_window(const run_opts_t *o)
{
    static int held = 0;
    double t = sim_s();
    int want = t >= o->home_from_s && t < o->home_to_s;
    if (want != held) {
        held = want;
        avr_raise_irq(home_irq, want ? 0 : 1); /* active low */
    }
}

/* Runs the AVR until a signal, the time limit or a crash; keeps the simulated clock
 * within a millisecond of speed × the wall clock. */
static int run_paced(run_opts_t *o)
{
    uint64_t next_pace = PACE_EVERY_CYCLES;
    while (!stop_requested) {
        int state = avr_run(avr);
        if (state == cpu_Done || state == cpu_Crashed) {
            fprintf(stderr, "harness: the AVR %s at %.6f s\n", state == cpu_Done ? "stopped" : "crashed", sim_s());
            return 1;
        }
        if (avr->cycle < next_pace)
            continue;
        next_pace = avr->cycle + PACE_EVERY_CYCLES;
        press_home_in_window(o);
        if (o->seconds > 0 && sim_s() >= o->seconds)
            break;
        if (o->speed > 0) {
            double ahead = sim_s() / o->speed - (wall_s() - o->anchor_s);
            if (-ahead > o->worst_lag_s && sim_s() > 0.1)
                o->worst_lag_s = -ahead; /* the first 0.1 s holds the process start-up */
            if (-ahead > o->catch_up_s) { /* drop the lag: run late, never fast */
                o->dropped_s += -ahead;
                o->anchor_s += -ahead;
                ahead = 0.0;
            }
            if (ahead > 2e-4) {
                struct timespec ts = {0, (long)(ahead * 1e9)};
                double before = wall_s();
                nanosleep(&ts, NULL);
                o->slept_s += wall_s() - before;
            }
        }
        if (o->angles) {
            printf("angles %.6f %.6f %.7f %.7f %.7f\n", sim_s(), o->anchor_s + sim_s() / (o->speed > 0 ? o->speed : 1.0),
                   joint_angle(&joints[0]), joint_angle(&joints[1]), joint_angle(&joints[2]));
            fflush(stdout);
        }
    }
    return 0;
}

/* The high time below which a fraction q of a probe's pulses lie, µs (bucket's upper edge). */
static double probe_quantile_us(const timing_t *p, double q)
{
    uint64_t want = (uint64_t)(q * p->count), seen = 0;
    for (unsigned b = 0; b < PROBE_BUCKETS; b++) {
        seen += p->histogram[b];
        if (seen > want)
            return (b + 1) * PROBE_BUCKET_CYCLES / 16.0;
    }
    return p->worst_cycles / 16.0;
}

static void report_probe(const char *name, const timing_t *p)
{
    fprintf(stderr, "harness: %s: %llu times; median %.0f us, 99%% %.0f us, "
                    "99.9%% %.0f us, worst %.2f us (%llu cycles)\n",
            name, (unsigned long long)p->count, probe_quantile_us(p, 0.5), probe_quantile_us(p, 0.99),
            probe_quantile_us(p, 0.999), p->worst_cycles / 16.0, (unsigned long long)p->worst_cycles);
}

static void report(const run_opts_t *o, double wall)
{
    double busy = wall - o->slept_s;
    fprintf(stderr, "harness: simulated %.3f s in %.3f s wall (%.3f s busy): could run at %.1fx real time\n",
            sim_s(), wall, busy, busy > 0 ? sim_s() / busy : 0.0);
    report_probe("step interrupt (PB7)", &isr_probe);
    report_probe("main loop pass, interrupts included (PB6)", &loop_probe);
    report_probe("control tick, interrupts included (PB5)", &tick_probe);
    report_probe("turnaround, frame in to reply out", &turnaround);
    fprintf(stderr, "harness: worst lag behind %.2fx real time after the first 0.1 s: %.2f ms\n",
            o->speed, o->worst_lag_s * 1e3);
    fprintf(stderr, "harness: lag dropped beyond the catch-up: %.2f ms\n", o->dropped_s * 1e3);
    for (int i = 0; i < 3; i++)
        fprintf(stderr, "harness: joint %d: angle %.6f rad, %ld steps, %ld while disabled\n", i,
                joint_angle(&joints[i]), joints[i].steps, joints[i].steps_while_off);
}

static int parse_args(int argc, char **argv, const char **elf, const char **link, double offset[3], run_opts_t *o)
{
    for (int i = 1; i < argc; i++) {
        const char *a = argv[i];
        const char *v = i + 1 < argc ? argv[i + 1] : NULL;
        if (!strcmp(a, "--link") && v) {
            *link = v;
            i++;
        } else if (!strcmp(a, "--offset") && v &&
                   sscanf(v, "%lf,%lf,%lf", &offset[0], &offset[1], &offset[2]) == 3) {
            i++;
        } else if (!strcmp(a, "--speed") && v) {
            o->speed = atof(v);
            i++;
        } else if (!strcmp(a, "--seconds") && v) {
            o->seconds = atof(v);
            i++;
        } else if (!strcmp(a, "--home") && v && sscanf(v, "%lf:%lf", &o->home_from_s, &o->home_to_s) == 2) {
            o->home_from_s *= 1e-3;
            o->home_to_s *= 1e-3;
            i++;
        } else if (!strcmp(a, "--angles")) {
            o->angles = 1;
        } else if (!strcmp(a, "--catch-up") && v) {
            o->catch_up_s = atof(v) * 1e-3;
            i++;
        } else if (a[0] != '-' && !*elf) {
            *elf = a;
        } else {
            return -1;
        }
    }
    return *elf ? 0 : -1;
}

int main(int argc, char **argv)
{
    const char *elf_path = NULL, *link = NULL;
    double offset[3] = {FW_POWER_ON_ANGLE_RAD, FW_POWER_ON_ANGLE_RAD, FW_POWER_ON_ANGLE_RAD};
    run_opts_t opts = {1.0, 0.0, -1.0, -1.0, 0.0, 0.0, 0, 1e9, 0.0, 0.0};
    if (parse_args(argc, argv, &elf_path, &link, offset, &opts) != 0) {
        fprintf(stderr, "usage: %s FIRMWARE.elf [--link PATH] [--offset A,B,C] [--speed X] "
                        "[--seconds S] [--home MS_FROM:MS_TO] [--angles] [--catch-up MS]\n", argv[0]);
        return 2;
    }
    elf_firmware_t fw;
    memset(&fw, 0, sizeof fw);
    if (elf_read_firmware(elf_path, &fw) != 0) {
        fprintf(stderr, "harness: cannot read %s\n", elf_path);
        return 1;
    }
    avr = avr_make_mcu_by_name("atmega2560");
    if (!avr || avr_init(avr) != 0) {
        fprintf(stderr, "harness: simavr has no atmega2560\n");
        return 1;
    }
    fw.frequency = F_CPU_HZ;
    avr_load_firmware(avr, &fw);
    avr->frequency = F_CPU_HZ;
    avr->sleep = sleep_nothing;
    avr->log = LOG_WARNING;

    static uart_pty_t pty;
    uart_pty_init(avr, &pty);
    uart_pty_connect(&pty, '0');
    wire_joints(offset);
    if (link) {
        unlink(link);
        if (symlink(pty.port[0].slavename, link) != 0) {
            fprintf(stderr, "harness: cannot link %s: %s\n", link, strerror(errno));
            return 1;
        }
    }
    printf("pty: %s\n", pty.port[0].slavename);
    if (link)
        printf("link: %s\n", link);
    double t0 = wall_s();
    opts.anchor_s = t0;
    if (opts.angles)
        printf("t0: %.6f\n", t0);
    fflush(stdout);

    signal(SIGINT, on_signal);
    signal(SIGTERM, on_signal);
    int rc = run_paced(&opts);
    report(&opts, wall_s() - t0);
    if (link)
        unlink(link);
    return rc;
}
