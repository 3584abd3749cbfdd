# Portable firmware core: host build + unit tests (CI), golden vectors, Cortex-M4 cross-compile check.
#   make -C firmware test     build with gcc and run the unit tests (fails on any failed check)
#   make -C firmware vectors  regenerate vectors/golden_c.{bin,txt} from the core
#   make -C firmware cross    compile the core for the Teensy 3.2 (needs gcc-arm-none-eabi)
CC ?= gcc
CFLAGS ?= -std=c99 -O2 -Wall -Wextra -Werror -pedantic
ARM_CC ?= arm-none-eabi-gcc
ARM_CFLAGS ?= -std=c99 -Os -mcpu=cortex-m4 -mthumb -Wall -Wextra -Werror -ffunction-sections -fdata-sections
PYTHON ?= python3
BUILD ?= build
CORE := core/swarm_v2.c core/sweep.c
HDRS := core/swarm_v2.h core/sweep.h

.PHONY: test vectors python-vectors cross clean

$(BUILD):
	mkdir -p $(BUILD)

$(BUILD)/test_core: tests/test_core.c $(CORE) $(HDRS) | $(BUILD)
	$(CC) $(CFLAGS) -o $@ tests/test_core.c $(CORE) -lm

$(BUILD)/gen_vectors: tests/gen_vectors.c $(CORE) $(HDRS) | $(BUILD)
	$(CC) $(CFLAGS) -o $@ tests/gen_vectors.c $(CORE) -lm

test: $(BUILD)/test_core
	$(abspath $(BUILD))/test_core vectors

vectors: $(BUILD)/gen_vectors
	$(abspath $(BUILD))/gen_vectors vectors

# frames encoded by the Python host implementation, decoded by test_core
python-vectors:
	$(PYTHON) vectors/gen_python_vectors.py vectors

cross: | $(BUILD)
	$(ARM_CC) $(ARM_CFLAGS) -c core/swarm_v2.c -o $(BUILD)/swarm_v2.arm.o
	$(ARM_CC) $(ARM_CFLAGS) -c core/sweep.c -o $(BUILD)/sweep.arm.o
	arm-none-eabi-size $(BUILD)/swarm_v2.arm.o $(BUILD)/sweep.arm.o

clean:
	rm -rf $(BUILD)
