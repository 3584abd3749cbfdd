# Portable firmware core: host build + unit tests (CI), golden vectors, Cortex-M4 cross-compile check.
#   make -C firmware test     build with gcc and run the unit tests (fails on any failed check),
#                             including gbp_core's replay of a recorded Python run (vectors/gbp_flock.txt)
#   make -C firmware vectors  regenerate vectors/golden_c.{bin,txt} from the core
#   make -C firmware gbp-vectors  re-record vectors/gbp_flock.txt from the Python GBPNode (needs swarm_fg)
#   make -C firmware cross    compile the core for the Teensy 3.2 (needs gcc-arm-none-eabi) and print
#                             gbp_core's flash (.text) and RAM (one gbp_node in .bss) in double and float
#   make -C firmware m4-run   replay vectors/gbp_flock.txt on an emulated Cortex-M4 (qemu-system-arm,
#                             mps2-an386, -icount shift=0) in double and float; prints SysTick ticks
CC ?= gcc
CFLAGS ?= -std=c99 -O2 -Wall -Wextra -Werror -pedantic
ARM_CC ?= arm-none-eabi-gcc
ARM_CFLAGS ?= -std=c99 -Os -mcpu=cortex-m4 -mthumb -Wall -Wextra -Werror -ffunction-sections -fdata-sections
# the Teensy 3.2's MK20DX256 is a Cortex-M4 without FPU: float and double are both library calls
ARM_GBP_FLAGS ?= -mfloat-abi=soft
QEMU ?= qemu-system-arm
PYTHON ?= python3
BUILD ?= build
CORE := core/swarm_v2.c core/sweep.c
HDRS := core/swarm_v2.h core/sweep.h
GBP := core/gbp_core.c
GBP_HDRS := core/gbp_core.h
GBP_VECTORS := vectors/gbp_flock.txt
# replay bound, max |C - Python| / max(1, max |Python|) per mean or matrix (firmware/README.md)
GBP_TOL := 2e-6
M4_SRC := m4/main.c m4/m4_timer.c tests/replay_gbp.c $(GBP)

.PHONY: test vectors python-vectors gbp-vectors cross m4 m4-run clean

$(BUILD):
	mkdir -p $(BUILD)

$(BUILD)/test_core: tests/test_core.c $(CORE) $(HDRS) | $(BUILD)
	$(CC) $(CFLAGS) -o $@ tests/test_core.c $(CORE) -lm

$(BUILD)/gen_vectors: tests/gen_vectors.c $(CORE) $(HDRS) | $(BUILD)
	$(CC) $(CFLAGS) -o $@ tests/gen_vectors.c $(CORE) -lm

$(BUILD)/test_gbp_core: tests/test_gbp_core.c $(GBP) $(GBP_HDRS) | $(BUILD)
	$(CC) $(CFLAGS) -o $@ tests/test_gbp_core.c $(GBP) -lm

$(BUILD)/replay_gbp: tests/replay_gbp.c $(GBP) $(GBP_HDRS) | $(BUILD)
	$(CC) $(CFLAGS) -o $@ tests/replay_gbp.c $(GBP) -lm

$(BUILD)/replay_gbp_float: tests/replay_gbp.c $(GBP) $(GBP_HDRS) | $(BUILD)
	$(CC) $(CFLAGS) -DGBP_SINGLE -o $@ tests/replay_gbp.c $(GBP) -lm

test: $(BUILD)/test_core $(BUILD)/test_gbp_core $(BUILD)/replay_gbp
	$(abspath $(BUILD))/test_core vectors
	$(abspath $(BUILD))/test_gbp_core
	$(abspath $(BUILD))/replay_gbp $(GBP_VECTORS) $(GBP_TOL)

vectors: $(BUILD)/gen_vectors
	$(abspath $(BUILD))/gen_vectors vectors

# frames encoded by the Python host implementation, decoded by test_core
python-vectors:
	$(PYTHON) vectors/gen_python_vectors.py vectors

# flight recording of the Python node on a 4-robot flock, 13 s, robots 2 (the anchor) and 3
gbp-vectors:
	$(PYTHON) vectors/gen_gbp_vectors.py $(GBP_VECTORS) --robots 4 --duration 13 --record 2 3 --seed 1

cross: | $(BUILD)
	$(ARM_CC) $(ARM_CFLAGS) -c core/swarm_v2.c -o $(BUILD)/swarm_v2.arm.o
	$(ARM_CC) $(ARM_CFLAGS) -c core/sweep.c -o $(BUILD)/sweep.arm.o
	$(ARM_CC) $(ARM_CFLAGS) $(ARM_GBP_FLAGS) -pedantic -c $(GBP) -o $(BUILD)/gbp_core.arm.o
	$(ARM_CC) $(ARM_CFLAGS) $(ARM_GBP_FLAGS) -pedantic -DGBP_SINGLE -c $(GBP) -o $(BUILD)/gbp_core_float.arm.o
	$(ARM_CC) $(ARM_CFLAGS) $(ARM_GBP_FLAGS) -pedantic -c m4/node_ram.c -o $(BUILD)/gbp_node.arm.o
	$(ARM_CC) $(ARM_CFLAGS) $(ARM_GBP_FLAGS) -pedantic -DGBP_SINGLE -c m4/node_ram.c -o $(BUILD)/gbp_node_float.arm.o
	arm-none-eabi-size $(BUILD)/swarm_v2.arm.o $(BUILD)/sweep.arm.o $(BUILD)/gbp_core.arm.o \
		$(BUILD)/gbp_core_float.arm.o $(BUILD)/gbp_node.arm.o $(BUILD)/gbp_node_float.arm.o

# bare-metal harness for mps2-an386 (newlib + semihosting); O2 as the timing build
M4_FLAGS := -std=c99 -O2 -mcpu=cortex-m4 -mthumb $(ARM_GBP_FLAGS) -Wall -Wextra -Werror -DREPLAY_M4 \
	--specs=rdimon.specs -T m4/m4.ld -Wl,--gc-sections
$(BUILD)/m4_double.elf: $(M4_SRC) $(GBP_HDRS) m4/m4_timer.h m4/m4.ld | $(BUILD)
	$(ARM_CC) $(M4_FLAGS) -o $@ $(M4_SRC) -lm
$(BUILD)/m4_float.elf: $(M4_SRC) $(GBP_HDRS) m4/m4_timer.h m4/m4.ld | $(BUILD)
	$(ARM_CC) $(M4_FLAGS) -DGBP_SINGLE -o $@ $(M4_SRC) -lm
m4: $(BUILD)/m4_double.elf $(BUILD)/m4_float.elf

QEMU_RUN = $(QEMU) -M mps2-an386 -nographic -monitor none -serial none -icount shift=0 -kernel
m4-run: m4
	$(QEMU_RUN) $(BUILD)/m4_double.elf -semihosting-config enable=on,target=native,arg=m4,arg=calibrate,arg=10000000
	$(QEMU_RUN) $(BUILD)/m4_double.elf -semihosting-config enable=on,target=native,arg=m4,arg=$(GBP_VECTORS),arg=$(GBP_TOL)
	$(QEMU_RUN) $(BUILD)/m4_float.elf -semihosting-config enable=on,target=native,arg=m4,arg=$(GBP_VECTORS),arg=1 || true

clean:
	rm -rf $(BUILD)
