/* Reset and the vector table of the STM32F407 (16 Cortex-M4 exceptions + 82 interrupts, RM0090
 * table 61). Reset enables the FPU before any float instruction can run, copies .data, clears .bss
 * and calls main(). Every vector the board does not use lands in a handler that stops the drives. */

#include <stdint.h>

#include "board.h"
#include "stm32f4.h"

extern uint32_t _sidata, _sdata, _edata, _sbss, _ebss, _estack;
extern int main(void);

void Reset_Handler(void);
void Default_Handler(void);
void HardFault_Handler(void);
void SysTick_Handler(void);
void USART1_IRQHandler(void);

#define N_IRQ 82

typedef void (*vector_t)(void);

__attribute__((section(".isr_vector"), used)) static const vector_t vectors[16 + N_IRQ] = {
    [0] = (vector_t)(uintptr_t)&_estack, /* initial main stack pointer: top of the stack at the bottom of SRAM */
    [1] = Reset_Handler,
    [2] = Default_Handler,   /* NMI */
    [3] = HardFault_Handler, /* HardFault */
    [4] = HardFault_Handler, /* MemManage (escalates to HardFault unless enabled) */
    [5] = HardFault_Handler, /* BusFault */
    [6] = HardFault_Handler, /* UsageFault */
    [11] = Default_Handler,  /* SVCall */
    [12] = Default_Handler,  /* DebugMonitor */
    [14] = Default_Handler,  /* PendSV */
    [15] = SysTick_Handler,
    [16 + USART1_IRQn] = USART1_IRQHandler,
};

/* Interrupts nobody enabled: treat as a fault of the firmware itself. */
void Default_Handler(void)
{
    HardFault_Handler();
}

/* A fault of the firmware: the drives are told to hold and the CPU stops here. The independent
 * watchdog (board.c) then resets the MCU, which comes back waiting for a HANDSHAKE: the host has seen
 * its telemetry go stale and stopped, and the drives keep their last position (see docs/firmware.md). */
void HardFault_Handler(void)
{
    __asm volatile("cpsid i" ::: "memory");
    board_fault_stop();
    for (;;) {
    }
}

void Reset_Handler(void)
{
    /* CP10 and CP11 full access: the FPU. Before anything else, since with -mfloat-abi=hard the
     * compiler may use FPU registers anywhere (even in memcpy); DSB/ISB so the next instruction sees it. */
    SCB_CPACR |= 0xFu << 20;
    __asm volatile("dsb\n\tisb" ::: "memory");

    for (uint32_t *src = &_sidata, *dst = &_sdata; dst < &_edata;) {
        *dst++ = *src++;
    }
    for (uint32_t *dst = &_sbss; dst < &_ebss;) {
        *dst++ = 0u;
    }
    SCB_VTOR = (uint32_t)(uintptr_t)vectors;
    (void)main();
    for (;;) {
    }
}
