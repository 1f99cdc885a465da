# Build the omnizen firmware with plain avr-gcc against the Debian arduino-core-avr sources
# (the same core the Arduino IDE compiles), and the simavr harness for firmware-in-the-loop.
#
#   make            -> build/omnizen_fw.elf, build/omnizen_fw.hex (+ size report)
#   make simavr     -> build/omz_simavr (runs the ELF with UART0 on a pty)
#   make check      -> the generated headers match protocol_spec.toml and robot.toml
#   make upload PORT=/dev/ttyACM0   (avrdude, the Mega's stk500v2 bootloader)
#   make clean
#
# Needs: ./install_deps.sh (gcc-avr avr-libc binutils-avr arduino-core-avr simavr libsimavr-dev).

ARDUINO_DIR ?= /usr/share/arduino/hardware/arduino/avr
CORE_DIR    := $(ARDUINO_DIR)/cores/arduino
VARIANT_DIR := $(ARDUINO_DIR)/variants/mega
WIRE_DIR    := $(ARDUINO_DIR)/libraries/Wire/src
SKETCH_DIR  := omnizen_fw
BUILD       ?= build
PYTHON      ?= ../../.venv/bin/python
PORT        ?= /dev/ttyACM0

MCU   := atmega2560
F_CPU := 16000000L
FW_BUILD ?= 0x$(shell git rev-parse --short=8 HEAD 2>/dev/null || echo 0)

CC      := avr-gcc
CXX     := avr-g++
OBJCOPY := avr-objcopy
SIZE    := avr-size

DEFS     := -mmcu=$(MCU) -DF_CPU=$(F_CPU) -DARDUINO=10807 -DARDUINO_AVR_MEGA2560 -DARDUINO_ARCH_AVR
INCS     := -I$(CORE_DIR) -I$(VARIANT_DIR) -I$(WIRE_DIR) -I$(WIRE_DIR)/utility -I$(SKETCH_DIR)
OPT      := -Os -g -ffunction-sections -fdata-sections
CFLAGS   := $(DEFS) $(INCS) $(OPT) -std=gnu11
# gnu++11 as the IDE uses. avr-gcc 5.4's <float.h> defines DECIMAL_DIG for C99 only, and the
# core's WString.cpp (1.8.7) uses it from C++: supply it (that is the failure a stock
# arduino-builder call hits in WString.cpp).
CXXFLAGS := $(DEFS) $(INCS) $(OPT) -std=gnu++11 -fno-exceptions -fno-threadsafe-statics -fpermissive \
            -DDECIMAL_DIG=__DECIMAL_DIG__
ASFLAGS  := $(DEFS) $(INCS) -x assembler-with-cpp
# COMPASS=1 builds in the optional HMC5883L compass (off: the SBU robot has none).
COMPASS ?= 0
SKETCH_FLAGS := -Wall -Wextra -Wno-unused-function -DOMZ_FIRMWARE_BUILD=$(FW_BUILD)UL -DHAS_COMPASS=$(COMPASS)
LDFLAGS  := -mmcu=$(MCU) -Os -Wl,--gc-sections

CORE_SRC := $(wildcard $(CORE_DIR)/*.c) $(wildcard $(CORE_DIR)/*.cpp) $(wildcard $(CORE_DIR)/*.S) \
            $(WIRE_DIR)/Wire.cpp $(WIRE_DIR)/utility/twi.c
CORE_OBJ := $(patsubst $(ARDUINO_DIR)/%,$(BUILD)/core/%.o,$(CORE_SRC))
SKETCH_HEADERS := $(wildcard $(SKETCH_DIR)/*.h)

.PHONY: all simavr check upload clean
all: $(BUILD)/omnizen_fw.hex
	@$(SIZE) -C --mcu=$(MCU) $(BUILD)/omnizen_fw.elf 2>/dev/null || $(SIZE) $(BUILD)/omnizen_fw.elf

$(BUILD)/core/%.c.o: $(ARDUINO_DIR)/%.c
	@mkdir -p $(dir $@)
	$(CC) $(CFLAGS) -c $< -o $@

$(BUILD)/core/%.cpp.o: $(ARDUINO_DIR)/%.cpp
	@mkdir -p $(dir $@)
	$(CXX) $(CXXFLAGS) -c $< -o $@

$(BUILD)/core/%.S.o: $(ARDUINO_DIR)/%.S
	@mkdir -p $(dir $@)
	$(CC) $(ASFLAGS) -c $< -o $@

$(BUILD)/core.a: $(CORE_OBJ)
	rm -f $@
	avr-ar rcs $@ $^

# What the IDE does to a sketch: prepend Arduino.h, keep line numbers pointing at the .ino.
$(BUILD)/sketch/omnizen_fw.ino.cpp: $(SKETCH_DIR)/omnizen_fw.ino
	@mkdir -p $(dir $@)
	{ echo '#include <Arduino.h>'; echo '#line 1 "$(abspath $<)"'; cat $<; } > $@

$(BUILD)/sketch/omnizen_fw.ino.o: $(BUILD)/sketch/omnizen_fw.ino.cpp $(SKETCH_HEADERS)
	$(CXX) $(CXXFLAGS) $(SKETCH_FLAGS) -c $< -o $@

$(BUILD)/omnizen_fw.elf: $(BUILD)/sketch/omnizen_fw.ino.o $(BUILD)/core.a
	$(CC) $(LDFLAGS) -o $@ $^ -lm

$(BUILD)/omnizen_fw.hex: $(BUILD)/omnizen_fw.elf
	$(OBJCOPY) -O ihex -R .eeprom $< $@

simavr: $(BUILD)/omz_simavr
$(BUILD)/omz_simavr: ../simavr/omz_simavr.c
	@mkdir -p $(dir $@)
	cc -O2 -Wall -Wextra -o $@ $< $$(pkg-config --cflags --libs simavr simavrparts) -lelf -lpthread -lutil -lm

check:
	cd ../.. && $(PYTHON) -m omnizen.drivers.codegen --check

upload: $(BUILD)/omnizen_fw.hex
	avrdude -p m2560 -c wiring -P $(PORT) -b 115200 -D -U flash:w:$<:i

clean:
	rm -rf $(BUILD)
