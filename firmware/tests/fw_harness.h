/* The host side of the firmware core's unit tests: a simulated board and clock, the
 * link's frames as the host sees them, and the CHECK counter (make -C firmware test). */
#ifndef FW_TEST_HARNESS_H
#define FW_TEST_HARNESS_H

#include <math.h>
#include <stdio.h>
#include <string.h>
#include "../core/cobs.h"
#include "../core/crc16.h"
#include "../core/framer.h"
#include "../core/fw.h"
#include "../core/fw_config.h"
#include "../core/protocol.h"
#include "../host/hal_host.h"

extern int checks, failures;

#define CHECK(cond)                                                                      \
    do {                                                                                 \
        checks++;                                                                        \
        if (!(cond)) {                                                                   \
            failures++;                                                                  \
            fprintf(stderr, "%s:%d: %s: CHECK(%s) failed\n", __FILE__, __LINE__, __func__, #cond); \
        }                                                                                \
    } while (0)

/* --- the host side of the link ------------------------------------------------------- */

#define MAX_RX 4096

typedef struct {
    uint8_t type;
    uint16_t seq;
    uint8_t body[64];
    uint32_t at_us; /* device clock when it was sent */
} rx_msg_t;

extern fw_t fw;
extern framer_t host_rx;
extern rx_msg_t rx[MAX_RX];
extern int rx_count;
extern uint16_t host_seq;

void on_tx(const uint8_t *frame, uint16_t len);

void boot(bool power_on);

void feed(const uint8_t *bytes, size_t n);

uint16_t send(uint8_t type, const uint8_t *body, uint8_t len);

uint16_t send_hello(uint16_t version);

uint16_t send_velocity_at(float q0, float q1, float q2, uint32_t host_us);

uint16_t send_velocity(float q0, float q1, float q2);

/* Runs the firmware for ms milliseconds of simulated time in 50 µs steps (the AVR
 * build's main loop wakes every 50 µs while the step interrupt runs, every 1 ms at rest). */
void run_ms(double ms);

void drive_ms(float q0, float q1, float q2, double ms);

const rx_msg_t *last_of(uint8_t type);

float body_f32(const rx_msg_t *m, int off);

uint16_t tel_flags(const rx_msg_t *t);
uint16_t state_flags(const rx_msg_t *t);
uint16_t tel_fault(const rx_msg_t *t);
float tel_enc(const rx_msg_t *t, int j);
float tel_vel(const rx_msg_t *t, int j);

const rx_msg_t *telemetry_now(void);

void open_session_and_enable(void);


/* test_fw_homing.c: the homing tests */
void homing_tests(void);

#endif
