# The generated controller as a firmware team consumes it: an INTERFACE library.
#   cmake -S examples/firmware -B build-fw -DCMAKE_TOOLCHAIN_FILE=examples/firmware/arm-none-eabi.cmake
cmake_minimum_required(VERSION 3.16)
project(minitaur_firmware C)

add_library(minitaur_controller INTERFACE)
target_include_directories(minitaur_controller INTERFACE ${CMAKE_CURRENT_SOURCE_DIR}/../../generated)

add_executable(firmware.elf startup.c system.c control.c board_mailbox.c)
target_link_libraries(firmware.elf PRIVATE minitaur_controller m)
target_compile_options(firmware.elf PRIVATE -std=c99 -O2 -ffunction-sections -fdata-sections -fno-math-errno
    -Wall -Wextra -Wpedantic -Wconversion -Wshadow -Wdouble-promotion -Werror)
target_link_options(firmware.elf PRIVATE -T ${CMAKE_CURRENT_SOURCE_DIR}/stm32f303vc.ld -nostartfiles
    -specs=nano.specs -specs=nosys.specs -Wl,--gc-sections)
