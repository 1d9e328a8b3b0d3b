/* Arduino Mega 2560 + RAMPS 1.4 wiring (docs/firmware.md, "Wiring"). Joint 0..2 use the
 * RAMPS X, Y and Z driver sockets; the endstops are on the MAX connectors (the travel's
 * upper end); the HOME button on X_MIN. Arduino pin numbers in the comments. */
#ifndef FW_PINS_H
#define FW_PINS_H

#include <avr/io.h>

/* step and direction: joints 0 and 1 on port F, joint 2 on port L */
#define STEP0_BIT _BV(PF0) /* D54 (A0)  X_STEP */
#define DIR0_BIT _BV(PF1)  /* D55 (A1)  X_DIR  */
#define STEP1_BIT _BV(PF6) /* D60 (A6)  Y_STEP */
#define DIR1_BIT _BV(PF7)  /* D61 (A7)  Y_DIR  */
#define STEP2_BIT _BV(PL3) /* D46       Z_STEP */
#define DIR2_BIT _BV(PL1)  /* D48       Z_DIR  */

/* enable, active low on A4988/DRV8825: all three driven together */
#define EN0_BIT _BV(PD7) /* D38      X_ENABLE */
#define EN1_BIT _BV(PF2) /* D56 (A2) Y_ENABLE */
#define EN2_BIT _BV(PK0) /* D62 (A8) Z_ENABLE */

/* endstops, active low (switch to GND, internal pull-up): triggered = 0 */
#define END0_BIT _BV(PE4) /* D2   X_MAX */
#define END1_BIT _BV(PJ0) /* D15  Y_MAX */
#define END2_BIT _BV(PD2) /* D19  Z_MAX */

/* HOME push-button, active low, hold to home */
#define HOME_BIT _BV(PE5) /* D3   X_MIN */

/* high while the step interrupt runs: its duration on a scope (or in the simavr harness) */
#define ISR_PROBE_BIT _BV(PB7) /* D13, the on-board LED */
/* high while the main loop works (received bytes, the tick, the telemetry) */
#define LOOP_PROBE_BIT _BV(PB6) /* D12 */
/* high while the core's control tick runs */
#define TICK_PROBE_BIT _BV(PB5) /* D11 */

#endif
