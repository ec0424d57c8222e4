# The reference router firmware for QEMU's mps2-an385 (Cortex-M3, no FPU).
#
#   make                 build/router.elf and its size
#   make BUILD=dir       somewhere else (suitlink emulate --firmware builds into its cache)
#   make run             the firmware alone under QEMU, its host link on a new pty (no sensors on
#                        its radio: every period is STALE; `suitlink emulate --firmware
#                        build/router.elf` brings the sensor model)
#
# Needs Debian's gcc-arm-none-eabi (no libc: the start-up code carries the five functions the
# firmware calls) and, to run, qemu-system-arm.
NATIVE ?= ../native
BUILD ?= build
CROSS ?= arm-none-eabi-
CC = $(CROSS)gcc
SIZE = $(CROSS)size
BOARD = board/mps2_an385

CFLAGS = -mcpu=cortex-m3 -mthumb -O2 -g -std=c99 -pedantic -Wall -Wextra -Werror -Wshadow \
	-Wconversion -ffunction-sections -fdata-sections -ffreestanding -fno-builtin-printf \
	-DSL_FIXED_STATE_INT32 -Iinclude -Isrc -I$(BOARD)/libc -I$(NATIVE)/include -I$(NATIVE)/src $(EXTRA_CFLAGS)
LDFLAGS = -nostdlib -Wl,--gc-sections -Wl,-T,$(BOARD)/mps2_an385.ld -Wl,-Map,$(BUILD)/router.map

CORE = crc32 cobs frame messages ekf_fixed
SOURCES = src/main.c src/router.c src/requests.c $(BOARD)/board.c $(BOARD)/startup.c \
	$(CORE:%=$(NATIVE)/src/%.c)

$(BUILD)/router.elf: $(SOURCES) $(wildcard include/fw/*.h src/*.h $(NATIVE)/include/suitlink/*.h \
		$(NATIVE)/src/*.h) $(BOARD)/mps2_an385.ld Makefile
	@mkdir -p $(BUILD)
	$(CC) $(CFLAGS) $(LDFLAGS) $(SOURCES) -lgcc -o $@
	$(SIZE) $@

run: $(BUILD)/router.elf
	qemu-system-arm -M mps2-an385 -nographic -monitor none -kernel $< -serial pty

clean:
	rm -rf $(BUILD)

.PHONY: run clean
