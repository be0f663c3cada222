"""The STM32F407 firmware: the portable C99 core (core/), the board layer (board/), their builds (Makefile,
c_core in the emulator) and QEMU (qemu.py); docs/firmware.md."""
