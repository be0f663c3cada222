/* STM32F407ZGT6: 1 MB flash at 0x08000000, 192 KB RAM = 128 KB SRAM (SRAM1 112 KB + SRAM2 16 KB,
 * contiguous) at 0x20000000 + 64 KB core-coupled memory (CCM, CPU only, no DMA) at 0x10000000.
 * Layout: code and constants in flash; the main stack at the bottom of SRAM, then .data and .bss: a
 * stack overflow runs below 0x20000000 into unmapped space and faults at once instead of quietly
 * overwriting the core's state. CCM is declared but unused: QEMU 7.2's netduinoplus2 does not map it
 * (its SRAM is one 192 KB block at 0x20000000), and one image runs on both. */

ENTRY(Reset_Handler)

MEMORY
{
    FLASH (rx)  : ORIGIN = 0x08000000, LENGTH = 1024K
    SRAM  (rwx) : ORIGIN = 0x20000000, LENGTH = 128K
    CCM   (rw)  : ORIGIN = 0x10000000, LENGTH = 64K
}

/* Reserved for the main stack (interrupts and the control loop share it): the linker checks that it
 * and the data fit; the build reports each function's frame (-fstack-usage, *.su). */
_stack_size = 16K;

SECTIONS
{
    .isr_vector : ALIGN(4)
    {
        KEEP(*(.isr_vector))
    } > FLASH

    .text : ALIGN(4)
    {
        *(.text .text.*)
        *(.rodata .rodata.*)
        *(.glue_7) *(.glue_7t) *(.eh_frame)
        KEEP(*(.init)) KEEP(*(.fini))
        . = ALIGN(4);
    } > FLASH

    .ARM.exidx : ALIGN(4)
    {
        *(.ARM.exidx* .gnu.linkonce.armexidx.*)
    } > FLASH

    .stack (NOLOAD) : ALIGN(8)
    {
        _sstack = .;
        . = . + _stack_size;
        . = ALIGN(8);
        _estack = .;
    } > SRAM

    _sidata = LOADADDR(.data);

    .data : ALIGN(4)
    {
        _sdata = .;
        *(.data .data.*)
        . = ALIGN(4);
        _edata = .;
    } > SRAM AT > FLASH

    .bss (NOLOAD) : ALIGN(4)
    {
        _sbss = .;
        *(.bss .bss.*)
        *(COMMON)
        . = ALIGN(4);
        _ebss = .;
    } > SRAM

    /DISCARD/ : { *(.note.GNU-stack) *(.gnu_debuglink) *(.ARM.attributes.discard) }
}
