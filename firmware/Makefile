# odocal 3pi+ firmware.
#
#   make -C firmware             AVR build: build/odocal3pi.hex + size report (limits enforced)
#   make -C firmware host-test   portable core + unit/conformance tests on the host (g++)
#   make -C firmware EDITION=1   Turtle edition (0 Standard, 1 Turtle, 2 Hyper)
#   make -C firmware DISPLAY=1   with the OLED status display (1.8 KB more flash: over the limit)
#   make -C firmware flash PORT=/dev/ttyACM0   1200-baud touch + avrdude (Debian's avrdude)
#   make -C firmware clean
#
# The AVR build uses only Debian packages: gcc-avr, avr-libc, arduino-core-avr (the Arduino AVR
# core 1.8.x in /usr/share/arduino, Leonardo variant for the ATmega32U4). No downloads.

EDITION ?= 0
BUILD   ?= build
SKETCH  := odocal3pi
SRC     := $(SKETCH)/src
CORE_SRCS := $(SRC)/cobs.cpp $(SRC)/crc16.cpp $(SRC)/msgpack_lite.cpp $(SRC)/protocol.cpp \
             $(SRC)/params_store.cpp $(SRC)/odometry.cpp $(SRC)/procedures.cpp
HW_SRCS   := $(wildcard $(SRC)/hw_*.cpp)
HEADERS   := $(wildcard $(SRC)/*.h)

# Size limits (bytes): flash 26 KB of the 28 KB the caterina bootloader leaves, static RAM 2 KB
# of 2.5 KB (the rest is stack).
FLASH_LIMIT ?= 26624
RAM_LIMIT   ?= 2048

# ------------------------------------------------------------------------------------ host
# The core is compiled as C++11 with every warning an error (-O2: some warnings need the
# optimiser); the test programs at -O0 (they dominate compile time). The co-simulation harness
# core_cli is built as the robot is: robot -> host message types not decoded.
HOST_CXX   ?= g++
HOST_WARN  := -std=c++11 -Wall -Wextra -Werror -DODOCAL_EDITION=$(EDITION)
HOST_DIR   := $(BUILD)/host
CORE_NAMES := $(basename $(notdir $(CORE_SRCS)))
HOST_CORE_OBJS  := $(CORE_NAMES:%=$(HOST_DIR)/core/%.o)
ROBOT_CORE_OBJS := $(CORE_NAMES:%=$(HOST_DIR)/robot/%.o)
TEST_NAMES := test_main test_codec test_params test_procedures plant
TEST_OBJS  := $(TEST_NAMES:%=$(HOST_DIR)/tests/%.o)
TEST_HDRS  := $(wildcard tests/*.h)
VECTORS    ?= ../schemas/serial_vectors.json

.PHONY: all avr host-test host-build clean size flash

all: avr

$(HOST_DIR)/core/%.o: $(SRC)/%.cpp $(HEADERS) Makefile
	@mkdir -p $(dir $@)
	$(HOST_CXX) $(HOST_WARN) -O2 -g -c $< -o $@
$(HOST_DIR)/robot/%.o: $(SRC)/%.cpp $(HEADERS) Makefile
	@mkdir -p $(dir $@)
	$(HOST_CXX) $(HOST_WARN) -O2 -g -DODOCAL_DECODE_ROBOT_MESSAGES=0 -c $< -o $@
$(HOST_DIR)/tests/%.o: tests/%.cpp $(HEADERS) $(TEST_HDRS) Makefile
	@mkdir -p $(dir $@)
	$(HOST_CXX) $(HOST_WARN) -O0 -g -c $< -o $@

$(HOST_DIR)/test_runner: $(HOST_CORE_OBJS) $(TEST_OBJS)
	$(HOST_CXX) -o $@ $^ -lm
$(HOST_DIR)/core_cli: $(ROBOT_CORE_OBJS) $(HOST_DIR)/tests/core_cli.o
	$(HOST_CXX) -o $@ $^ -lm

host-build: $(HOST_DIR)/test_runner $(HOST_DIR)/core_cli

host-test: host-build
	ODOCAL_VECTORS=$(VECTORS) $(HOST_DIR)/test_runner

# ------------------------------------------------------------------------------------- AVR
ARDUINO_DIR ?= /usr/share/arduino/hardware/arduino/avr
CORE_DIR    := $(ARDUINO_DIR)/cores/arduino
VARIANT_DIR := $(ARDUINO_DIR)/variants/leonardo
AVR_DIR     := $(BUILD)/avr
MCU         := atmega32u4
AVR_CC      := avr-gcc
AVR_CXX     := avr-g++
AVR_AR      := avr-gcc-ar
AVR_OBJCOPY := avr-objcopy
AVR_SIZE    := avr-size

# USB identity of the 3pi+ 32U4 (Pololu's A-Star 32U4 board definition: VID 0x1ffb, PID 0x2300).
USB_FLAGS := -DUSB_VID=0x1ffb -DUSB_PID=0x2300 '-DUSB_PRODUCT="Pololu 3pi+ 32U4"' \
             '-DUSB_MANUFACTURER="Pololu Corporation"'
# The OLED status display is off by default: with it the image no longer fits (docs/firmware.md).
DISPLAY   ?= 0
AVR_DEFS  := -mmcu=$(MCU) -DF_CPU=16000000L -DARDUINO=10807 -DARDUINO_AVR_A_STAR_32U4 \
             -DARDUINO_ARCH_AVR $(USB_FLAGS) -DODOCAL_EDITION=$(EDITION) \
             -DODOCAL_DISPLAY=$(DISPLAY) -DDECIMAL_DIG=__DECIMAL_DIG__
AVR_INC   := -I$(CORE_DIR) -I$(VARIANT_DIR)
# Size matters most (26 KB budget): -mrelax turns calls into rcalls, -mcall-prologues shares
# register save/restore code, and limiting inlining keeps the float-heavy control law from being
# duplicated (measured: 30.8 KB with plain -Os -flto, 25.9 KB with these).
AVR_OPT    := -Os -mcall-prologues -mrelax -fno-split-wide-types -fno-inline-small-functions \
              -fno-inline-functions-called-once
AVR_COMMON := -g -flto -ffunction-sections -fdata-sections -MMD $(AVR_DEFS) $(AVR_INC)
# The Arduino core as the Arduino IDE compiles it (plain -Os: smaller for that code).
AVR_CFLAGS   := -Os $(AVR_COMMON) -std=gnu11 -fno-fat-lto-objects
AVR_CXXFLAGS := -Os $(AVR_COMMON) -std=gnu++11 -fpermissive -fno-exceptions \
                -fno-threadsafe-statics -fno-rtti -fno-fat-lto-objects
# Our own sources: tuned for size, and warnings are errors.
OWN_CXXFLAGS := $(AVR_OPT) $(AVR_COMMON) -std=gnu++11 -fno-exceptions -fno-threadsafe-statics \
                -fno-rtti -fno-fat-lto-objects -Wall -Wextra -Werror
AVR_LDFLAGS  := $(AVR_OPT) -g -flto -fuse-linker-plugin -Wl,--gc-sections -mmcu=$(MCU)

ARDUINO_C   := $(wildcard $(CORE_DIR)/*.c)
ARDUINO_CPP := $(wildcard $(CORE_DIR)/*.cpp)
ARDUINO_S   := $(wildcard $(CORE_DIR)/*.S)
ARDUINO_OBJS := $(patsubst $(CORE_DIR)/%,$(AVR_DIR)/core/%.o,$(ARDUINO_C) $(ARDUINO_CPP) $(ARDUINO_S))
OWN_SRCS    := $(CORE_SRCS) $(HW_SRCS)
OWN_OBJS    := $(patsubst $(SRC)/%.cpp,$(AVR_DIR)/src/%.o,$(OWN_SRCS)) $(AVR_DIR)/$(SKETCH).ino.o

avr: $(BUILD)/$(SKETCH).hex size

$(AVR_DIR)/core/%.c.o: $(CORE_DIR)/%.c
	@mkdir -p $(dir $@)
	$(AVR_CC) $(AVR_CFLAGS) -c $< -o $@
$(AVR_DIR)/core/%.cpp.o: $(CORE_DIR)/%.cpp
	@mkdir -p $(dir $@)
	$(AVR_CXX) $(AVR_CXXFLAGS) -c $< -o $@
$(AVR_DIR)/core/%.S.o: $(CORE_DIR)/%.S
	@mkdir -p $(dir $@)
	$(AVR_CC) $(AVR_CFLAGS) -x assembler-with-cpp -c $< -o $@
$(AVR_DIR)/core.a: $(ARDUINO_OBJS)
	rm -f $@
	$(AVR_AR) rcs $@ $^

$(AVR_DIR)/src/%.o: $(SRC)/%.cpp $(HEADERS) Makefile
	@mkdir -p $(dir $@)
	$(AVR_CXX) $(OWN_CXXFLAGS) -c $< -o $@
# The sketch, compiled as the Arduino IDE does: Arduino.h first, then the .ino as C++ (it only
# forwards setup() and loop() to src/hw_app.cpp).
$(AVR_DIR)/$(SKETCH).ino.o: $(SKETCH)/$(SKETCH).ino $(HEADERS) Makefile
	@mkdir -p $(dir $@)
	$(AVR_CXX) $(OWN_CXXFLAGS) -I$(SKETCH) -include Arduino.h -x c++ -c $< -o $@

$(AVR_DIR)/$(SKETCH).elf: $(OWN_OBJS) $(AVR_DIR)/core.a
	$(AVR_CC) $(AVR_LDFLAGS) -o $@ $(OWN_OBJS) $(AVR_DIR)/core.a -lm

$(BUILD)/$(SKETCH).hex: $(AVR_DIR)/$(SKETCH).elf
	$(AVR_OBJCOPY) -O ihex -R .eeprom $< $@

# Flash = text + data (initialised data is stored in flash too); static RAM = data + bss.
size: $(AVR_DIR)/$(SKETCH).elf
	@$(AVR_SIZE) -A $< | awk -v fl=$(FLASH_LIMIT) -v rl=$(RAM_LIMIT) ' \
	  $$1 == ".text" { t = $$2 } $$1 == ".data" { d = $$2 } $$1 == ".bss" { b = $$2 } \
	  END { printf "odocal3pi: flash %d B (limit %d), static RAM %d B (limit %d; data %d + bss %d)\n", \
	        t + d, fl, d + b, rl, d, b; \
	        if (t + d > fl) { print "FAIL: flash over the limit"; exit 1 } \
	        if (d + b > rl) { print "FAIL: static RAM over the limit"; exit 1 } }'

# Flashing is the only place a port is opened at 1200 baud: that resets the 32U4 into its
# bootloader (the odocal host tools refuse 1200 baud).
PORT ?= /dev/ttyACM0
flash: $(BUILD)/$(SKETCH).hex
	stty -F $(PORT) 1200 || true
	sleep 2
	avrdude -p $(MCU) -c avr109 -P $(PORT) -b 57600 -D -U flash:w:$<:i

clean:
	rm -rf $(BUILD)

-include $(wildcard $(AVR_DIR)/*.d $(AVR_DIR)/*/*.d)
