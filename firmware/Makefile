# csm-console joint firmware: ATmega2560 (Arduino Mega 2560 + RAMPS 1.4), the protocol
# of docs/serial-protocol.md. docs/firmware.md describes the targets.
#
#   make -C firmware           the AVR ELF and HEX (avr-gcc), with flash and RAM use
#   make -C firmware test      the core's unit tests, built and run natively
#   make -C firmware harness   the simavr harness (libsimavr, libsimavrparts)
#   make -C firmware pty       the core natively on a pty (host HAL, no simavr)
#   make -C firmware flash PORT=/dev/ttyACM0   avrdude (untested here)

BUILD := build
MCU := atmega2560
F_CPU := 16000000UL

CORE_SRC := core/cobs.c core/crc16.c core/protocol.c core/framer.c core/homing.c core/fw.c
AVR_SRC := $(CORE_SRC) avr/hal_avr.c avr/main_avr.c
TEST_SRC := $(CORE_SRC) host/hal_host.c tests/fw_harness.c tests/test_fw.c tests/test_fw_homing.c
HARNESS_SRC := sim/harness.c
PTY_SRC := $(CORE_SRC) host/hal_host.c host/main_pty.c
HEADERS := $(wildcard core/*.h avr/*.h host/*.h tests/*.h)

WARN := -Wall -Wextra -Wshadow -Wstrict-prototypes -Wmissing-prototypes -Werror

AVR_CC := avr-gcc
AVR_CFLAGS := -std=c99 -mmcu=$(MCU) -DF_CPU=$(F_CPU) -Os -g $(WARN) \
	-ffunction-sections -fdata-sections -fshort-enums
AVR_LDFLAGS := -mmcu=$(MCU) -Wl,--gc-sections

HOST_CC ?= cc
HOST_CFLAGS := -std=c99 -D_POSIX_C_SOURCE=200809L -O2 -g $(WARN)

SIMAVR_CFLAGS := -I/usr/include/simavr
SIMAVR_LIBS := -lsimavr -lsimavrparts -lelf -lpthread -lutil -lm

ELF := $(BUILD)/csm-firmware.elf
HEX := $(BUILD)/csm-firmware.hex
TEST := $(BUILD)/test_fw
HARNESS := $(BUILD)/simavr-harness
PTY := $(BUILD)/fw-pty

.PHONY: all test harness pty flash clean

all: $(HEX)
	@avr-size --mcu=$(MCU) -C $(ELF) 2>/dev/null || avr-size $(ELF)

$(ELF): $(AVR_SRC) $(HEADERS) Makefile | $(BUILD)
	$(AVR_CC) $(AVR_CFLAGS) $(AVR_SRC) $(AVR_LDFLAGS) -o $@

$(HEX): $(ELF)
	avr-objcopy -O ihex -R .eeprom $< $@

test: $(TEST)
	./$(TEST)

$(TEST): $(TEST_SRC) $(HEADERS) Makefile | $(BUILD)
	$(HOST_CC) $(HOST_CFLAGS) $(TEST_SRC) -lm -o $@

harness: $(HARNESS)

$(HARNESS): $(HARNESS_SRC) $(HEADERS) Makefile | $(BUILD)
	$(HOST_CC) $(HOST_CFLAGS) -D_DEFAULT_SOURCE $(SIMAVR_CFLAGS) $(HARNESS_SRC) $(SIMAVR_LIBS) -o $@

pty: $(PTY)

$(PTY): $(PTY_SRC) $(HEADERS) Makefile | $(BUILD)
	$(HOST_CC) $(HOST_CFLAGS) -D_DEFAULT_SOURCE -D_XOPEN_SOURCE=600 $(PTY_SRC) -lm -o $@

# Untested here (no board): the Mega 2560's stk500v2 bootloader at 115200 Bd.
PORT ?= /dev/ttyACM0
flash: $(HEX)
	avrdude -p $(MCU) -c wiring -P $(PORT) -b 115200 -D -U flash:w:$(HEX):i

$(BUILD):
	mkdir -p $@

clean:
	rm -rf $(BUILD)
