# Servo-bridge firmware for an ATmega328P at 16 MHz (Arduino Uno/Nano), and its simavr harness.
#   make                 firmware: $(BUILD)/servo_bridge.elf and .hex (avr-gcc, avr-libc)
#   make direct          the one-pin-per-servo build (no CD4017): $(BUILD)/servo_bridge_direct.hex
#   make hil             the hardware-in-the-loop harness $(BUILD)/hil (libsimavr)
#   make flash PORT=/dev/ttyACM0      via the Arduino bootloader (avrdude -c arduino)
#                                     (FW=servo_bridge_direct flashes the direct build)
#   make flash-isp ISP=usbasp         via an ISP programmer, also sets the fuses
# BUILD may point anywhere (the tests build into a temporary directory).
BUILD   ?= build
MCU     ?= atmega328p
F_CPU   ?= 16000000UL
CC      ?= cc
AVR_CC  ?= avr-gcc
OBJCOPY ?= avr-objcopy
AVRSIZE ?= avr-size
PORT    ?= /dev/ttyACM0
BAUD    ?= 115200
ISP     ?= usbasp
# Fuses (docs/flashing.md): lfuse 0xFF = 16 MHz crystal, slow rising power, no CKDIV8;
# hfuse 0xD9 = no bootloader (reset to 0x0000; the Uno/optiboot value is 0xDE), SPI programming on;
# efuse 0xFD = brown-out reset at 2.7 V.
LFUSE   ?= 0xFF
HFUSE   ?= 0xD9
EFUSE   ?= 0xFD

SRC     := src/main.c src/output.c src/uart.c
HDR     := $(wildcard src/*.h)
CFLAGS  := -mmcu=$(MCU) -DF_CPU=$(F_CPU) $(EXTRA_CFLAGS) -Os -std=gnu11 -Wall -Wextra -Werror \
           -ffunction-sections -fdata-sections -Wl,--gc-sections
SIMAVR_CFLAGS := $(shell pkg-config --cflags simavr 2>/dev/null || echo -I/usr/include/simavr)
SIMAVR_LIBS   := $(shell pkg-config --libs simavr 2>/dev/null || echo -lsimavr) -lelf

FW      ?= servo_bridge

.PHONY: all direct hil size flash flash-isp fuses clean
all: $(BUILD)/servo_bridge.hex size

$(BUILD):
	mkdir -p $(BUILD)

$(BUILD)/servo_bridge.elf: $(SRC) $(HDR) | $(BUILD)
	$(AVR_CC) $(CFLAGS) -o $@ $(SRC)

$(BUILD)/servo_bridge_direct.elf: $(SRC) $(HDR) | $(BUILD)
	$(AVR_CC) $(CFLAGS) -DDIRECT_MODE -o $@ $(SRC)

$(BUILD)/%.hex: $(BUILD)/%.elf
	$(OBJCOPY) -O ihex -R .eeprom $< $@

direct: $(BUILD)/servo_bridge_direct.hex
	$(AVRSIZE) $(BUILD)/servo_bridge_direct.elf

size: $(BUILD)/servo_bridge.elf
	$(AVRSIZE) $<

hil: $(BUILD)/hil

$(BUILD)/hil: hil/hil.c | $(BUILD)
	$(CC) -O2 -Wall -Wextra -o $@ $< $(SIMAVR_CFLAGS) $(SIMAVR_LIBS)

flash: $(BUILD)/$(FW).hex
	avrdude -p m328p -c arduino -P $(PORT) -b $(BAUD) -D -U flash:w:$<:i

fuses:
	avrdude -p m328p -c $(ISP) -U lfuse:w:$(LFUSE):m -U hfuse:w:$(HFUSE):m -U efuse:w:$(EFUSE):m

flash-isp: $(BUILD)/$(FW).hex fuses
	avrdude -p m328p -c $(ISP) -U flash:w:$(BUILD)/$(FW).hex:i

clean:
	rm -rf $(BUILD)
