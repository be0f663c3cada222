# The lower controller's firmware: the portable C99 core (core/) and the STM32F407 board layer (board/).
#
#   make host     build/firmware/libdpcore.so: the core for this machine (the emulator's --firmware c)
#   make target   build/firmware/dragonpick.elf + .bin: the Cortex-M4F image, flash and RAM use printed
#   make bench    build/firmware/tick_bench (host) and tick_bench_target.elf (Cortex-M4F): the worst-case
#                 tick on the same stream on both (eval/benchmarks/firmware.py runs them)
#   make qemu     boot the image in QEMU's netduinoplus2: USART1 on a pty, USART2 here (Ctrl-C quits)
#   make flash    write the .bin at 0x08000000 with st-flash (OPENOCD=1: with openocd)
#
# Needs gcc (host) and Debian's gcc-arm-none-eabi + libnewlib-arm-none-eabi (target), qemu-system-arm
# (qemu). Everything lands in build/firmware/ at the repository root (git-ignored). docs/firmware.md.

HERE := $(patsubst %/,%,$(dir $(abspath $(lastword $(MAKEFILE_LIST)))))
ROOT := $(abspath $(HERE)/../../..)
BUILD ?= $(ROOT)/build/firmware
CORE ?= $(HERE)/core
BOARD := $(HERE)/board

CORE_SRC := $(sort $(wildcard $(CORE)/*.c))
CORE_HDR := $(wildcard $(CORE)/*.h)
BOARD_SRC := $(BOARD)/startup.c $(BOARD)/board.c $(BOARD)/motors.c
BOARD_HDR := $(wildcard $(BOARD)/*.h)
LDSCRIPT := $(BOARD)/stm32f407zgt6.ld

WARN := -Wall -Wextra -Werror -pedantic -Wshadow -Wdouble-promotion

# --- host build -------------------------------------------------------------------------------------
# The emulator's binding (policies/deploy/emulator/c_core.py) owns this library: its build() compiles
# core/*.c with its flags, under a lock, and stamps the result with a digest of sources and flags, so
# `make host` asks it rather than compiling the same file a second way. PY: a Python with the project
# (the repository's .venv when there is one).
PY ?= $(if $(wildcard $(ROOT)/.venv/bin/python),$(ROOT)/.venv/bin/python,python3)

# --- cross build ------------------------------------------------------------------------------------
ARM := arm-none-eabi-
ARCH := -mcpu=cortex-m4 -mthumb -mfpu=fpv4-sp-d16 -mfloat-abi=hard
# -O2, not -Os: the worst tick takes a third fewer instructions (the float-float helpers inline) for
#   about 12 KB more flash, of 1 MB (docs/firmware.md, "Timing").
# -fno-math-errno: sqrtf becomes the FPU's vsqrt.f32 (no errno to set on a negative argument);
#   NaN and Inf keep their IEEE meaning (no -ffast-math: the core rejects them by testing for them).
# -ffp-contract=off: no a*b+c fused into VFMA (the core's float-float arithmetic, core/dp_ff.h, needs
#   each product rounded; -std=c99 implies it, said here once more for whoever edits these flags).
# DEFS: the board's options, e.g. DEFS=-DDP_HSE_HZ=25000000u for a 25 MHz crystal (board/board.c).
DEFS ?=
TARGET_CFLAGS ?= $(ARCH) -O2 -g -std=c99 $(WARN) -ffunction-sections -fdata-sections -fno-math-errno \
                 -ffp-contract=off -fno-common -fstack-usage $(DEFS)
# No nosys.specs: an accidental malloc or printf would need _sbrk/_write and fail the link (no heap).
TARGET_LDFLAGS ?= $(ARCH) -T $(LDSCRIPT) -nostartfiles --specs=nano.specs -Wl,--gc-sections \
                  -Wl,-Map=$(BUILD)/dragonpick.map -Wl,--print-memory-usage
ELF := $(BUILD)/dragonpick.elf
BIN := $(BUILD)/dragonpick.bin

.PHONY: all host target bench qemu flash size clean check-core

all: host target

check-core:
	@test -n "$(CORE_SRC)" || { echo "no C sources in $(CORE): the firmware core is missing"; exit 2; }

host: check-core
	cd $(ROOT) && $(PY) -c "from policies.deploy.emulator.c_core import build; print(build())"

target: check-core $(BIN) size

$(ELF): $(CORE_SRC) $(CORE_HDR) $(BOARD_SRC) $(BOARD_HDR) $(LDSCRIPT) $(HERE)/Makefile
	@mkdir -p $(BUILD)/obj
	cd $(BUILD)/obj && $(ARM)gcc $(TARGET_CFLAGS) -I$(CORE) -I$(BOARD) -c $(CORE_SRC) $(BOARD_SRC)
	$(ARM)gcc $(TARGET_LDFLAGS) -o $@ $(addprefix $(BUILD)/obj/,$(notdir $(CORE_SRC:.c=.o) $(BOARD_SRC:.c=.o))) -lm

$(BIN): $(ELF)
	$(ARM)objcopy -O binary $< $@

# Flash = .isr_vector + .text + .ARM.exidx + .data (its initial values); RAM = .stack + .data + .bss,
# all in the 128 KB SRAM block. `size -A` lists the sections; docs/firmware.md explains them.
size: $(ELF)
	@$(ARM)size -A -x $(ELF) | grep -E '^\.(isr_vector|text|ARM.exidx|data|bss|stack) '
	@$(ARM)size $(ELF)

BENCH_TARGET := $(BUILD)/tick_bench_target.elf
BENCH_MIX := $(BUILD)/tick_bench_mix.elf
bench: check-core $(BUILD)/tick_bench $(BENCH_TARGET) $(BENCH_MIX)

$(BUILD)/tick_bench: $(HERE)/bench/tick_bench.c $(HERE)/bench/tick_load.c $(HERE)/bench/tick_load.h \
                     $(CORE_SRC) $(CORE_HDR) $(HERE)/Makefile
	@mkdir -p $(BUILD)
	$(CC) -std=c99 -O2 -ffp-contract=off $(WARN) -I$(CORE) -I$(HERE)/bench -o $@ \
	    $(HERE)/bench/tick_bench.c $(HERE)/bench/tick_load.c $(CORE_SRC) -lm

# The same loop on the Cortex-M4F: 10 000 ticks timed with SysTick (tick_bench_target.elf), and 60 ticks
# for QEMU's instruction trace (tick_bench_mix.elf: the executed instruction mix, for the cycle estimate).
BENCH_SRC := $(HERE)/bench/tick_load.c $(HERE)/bench/tick_bench_target.c
BENCH_OBJ := $(BUILD)/obj-bench/tick_load.o $(addprefix $(BUILD)/obj/,$(notdir $(CORE_SRC:.c=.o) $(BOARD_SRC:.c=.o)))
$(BENCH_TARGET) $(BENCH_MIX) &: $(ELF) $(BENCH_SRC) $(HERE)/bench/tick_load.h
	@mkdir -p $(BUILD)/obj-bench
	cd $(BUILD)/obj-bench && $(ARM)gcc $(TARGET_CFLAGS) -I$(CORE) -I$(BOARD) -I$(HERE)/bench -c $(BENCH_SRC)
	cd $(BUILD)/obj-bench && $(ARM)gcc $(TARGET_CFLAGS) -DBENCH_TICKS=60u -I$(CORE) -I$(BOARD) -I$(HERE)/bench \
	    -c $(HERE)/bench/tick_bench_target.c -o tick_bench_mix.o
	$(ARM)gcc $(subst dragonpick.map,tick_bench_target.map,$(TARGET_LDFLAGS)) -o $(BENCH_TARGET) \
	    $(BUILD)/obj-bench/tick_bench_target.o $(BENCH_OBJ) -lm
	$(ARM)gcc $(subst dragonpick.map,tick_bench_mix.map,$(TARGET_LDFLAGS)) -o $(BENCH_MIX) \
	    $(BUILD)/obj-bench/tick_bench_mix.o $(BENCH_OBJ) -lm

qemu: target
	qemu-system-arm -M netduinoplus2 -nographic -monitor none -serial pty -serial stdio -kernel $(ELF)

flash: target
ifeq ($(OPENOCD),1)
	openocd -f interface/stlink.cfg -f target/stm32f4x.cfg -c "program $(BIN) 0x08000000 verify reset exit"
else
	st-flash --reset write $(BIN) 0x08000000
endif

clean:
	rm -rf $(BUILD)
