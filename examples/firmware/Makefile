# Cross-build of the example firmware for the Minitaur mainboard (STM32F303VC, Cortex-M4F).
# The controller is the generated header: `modelgen build` writes it into ../../generated.
GENERATED ?= ../../generated
BUILD ?= build
CC = arm-none-eabi-gcc
SIZE = arm-none-eabi-size
CPU = -mcpu=cortex-m4 -mthumb -mfpu=fpv4-sp-d16 -mfloat-abi=hard
STD ?= c99
CFLAGS = $(CPU) -std=$(STD) -O2 -ffunction-sections -fdata-sections -fno-math-errno \
         -Wall -Wextra -Wpedantic -Wconversion -Wshadow -Wdouble-promotion -Werror -fstack-usage \
         -I$(GENERATED) -I.
LDFLAGS = $(CPU) -T stm32f303vc.ld -nostartfiles -specs=nano.specs -specs=nosys.specs -Wl,--gc-sections
SRCS = startup.c system.c control.c board_mailbox.c
OBJS = $(SRCS:%.c=$(BUILD)/%.o)

all: $(BUILD)/firmware.elf

$(BUILD)/%.o: %.c $(GENERATED)/minitaur.h board.h control.h system.h | $(BUILD)
	$(CC) $(CFLAGS) -c $< -o $@

$(BUILD)/firmware.elf: $(OBJS) stm32f303vc.ld
	$(CC) $(LDFLAGS) $(OBJS) -o $@ -lm
	$(SIZE) $@

$(BUILD):
	mkdir -p $(BUILD)

clean:
	rm -rf $(BUILD)

.PHONY: all clean
