# The serial box firmware (ATmega2560, Arduino Mega 2560) and its host-side test tools.
#   make              firmware ELF + HEX, the wrap-test ELF, the codec tool and the co-simulation harness
#   make firmware     build/scorbot-box.elf and build/scorbot-box.hex only (needs gcc-avr, avr-libc)
#   make flash PORT=/dev/ttyACM0   flash through the Mega's bootloader with avrdude
#   make size         flash and RAM use
# Options (config.h): HOME_ACTIVE_LOW=0x07 HOME_DEBOUNCE_MS=4 OVERCURRENT_MA=5300 OVERCURRENT_MS=20
MCU      := atmega2560
F_CPU    := 16000000UL
AVRCC    ?= avr-gcc
OBJCOPY  ?= avr-objcopy
AVRSIZE  ?= avr-size
HOSTCC   ?= gcc
PORT     ?= /dev/ttyACM0
BUILD    := build
SRC      := src/main.c src/box.c src/wire.c src/hw_avr.c src/encoder.c src/uart.c
HDR      := $(wildcard src/*.h)
OPTIONS  := $(foreach v,HOME_ACTIVE_LOW HOME_DEBOUNCE_MS OVERCURRENT_MA OVERCURRENT_MS,$(if $($(v)),-D$(v)=$($(v))))
AVRFLAGS := -mmcu=$(MCU) -DF_CPU=$(F_CPU) -Os -std=gnu99 -Wall -Wextra -Werror -ffunction-sections \
            -fdata-sections -Wl,--gc-sections $(OPTIONS)
HOSTFLAGS := -O2 -std=gnu99 -Wall -Wextra -Werror

.PHONY: all firmware tools size flash clean

all: firmware $(BUILD)/scorbot-box-wrap.elf $(BUILD)/scorbot-box-home-high.elf tools

firmware: $(BUILD)/scorbot-box.elf $(BUILD)/scorbot-box.hex

tools: $(BUILD)/wire_tool $(BUILD)/cosim

$(BUILD):
	mkdir -p $@

$(BUILD)/scorbot-box.elf: $(SRC) $(HDR) Makefile | $(BUILD)
	$(AVRCC) $(AVRFLAGS) -o $@ $(SRC)

# The same sources with the box clock starting 2 s before its 2^32 us wrap (tests only).
$(BUILD)/scorbot-box-wrap.elf: $(SRC) $(HDR) Makefile | $(BUILD)
	$(AVRCC) $(AVRFLAGS) -DCLOCK_START_US=4292967296UL -o $@ $(SRC)

# The same sources for home switches that read HIGH when closed (tests of the polarity option).
$(BUILD)/scorbot-box-home-high.elf: $(SRC) $(HDR) Makefile | $(BUILD)
	$(AVRCC) $(AVRFLAGS) -DHOME_ACTIVE_LOW=0 -o $@ $(SRC)

$(BUILD)/scorbot-box.hex: $(BUILD)/scorbot-box.elf
	$(OBJCOPY) -O ihex -R .eeprom $< $@

$(BUILD)/wire_tool: tools/wire_tool.c src/wire.c src/wire.h | $(BUILD)
	$(HOSTCC) $(HOSTFLAGS) -Isrc -o $@ tools/wire_tool.c src/wire.c

$(BUILD)/cosim: sim/cosim.c | $(BUILD)
	$(HOSTCC) -O2 -std=gnu99 -Wall -Wextra -I/usr/include/simavr -o $@ sim/cosim.c \
	    -lsimavrparts -lsimavr -lelf -lpthread -lutil

size: $(BUILD)/scorbot-box.elf
	$(AVRSIZE) --format=avr --mcu=$(MCU) $<

# The Mega 2560's stk500v2 bootloader ("wiring" in avrdude) at 115200 baud.
flash: $(BUILD)/scorbot-box.hex
	avrdude -p $(MCU) -c wiring -P $(PORT) -b 115200 -D -U flash:w:$<:i

clean:
	rm -rf $(BUILD)
