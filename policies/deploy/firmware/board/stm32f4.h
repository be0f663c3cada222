/* The few STM32F4 / Cortex-M4 registers the board layer touches, from RM0090 (STM32F405/407 reference
 * manual) and the Cortex-M4 generic user guide. No HAL, no CMSIS: the addresses and bits are named here
 * and nowhere else. */
#ifndef DP_STM32F4_H
#define DP_STM32F4_H

#include <stdint.h>

#define DP_REG(addr) (*(volatile uint32_t *)(uintptr_t)(addr))
#define DP_REG8(addr) (*(volatile uint8_t *)(uintptr_t)(addr))

/* --- Cortex-M4 system control space ------------------------------------------------------------ */
#define SCB_VTOR DP_REG(0xE000ED08u)
#define SCB_AIRCR DP_REG(0xE000ED0Cu)
#define SCB_SHPR3 DP_REG(0xE000ED20u) /* bits 31:24 SysTick priority */
#define SCB_CPACR DP_REG(0xE000ED88u) /* bits 23:20 CP10/CP11 access: 0xF = full (the FPU) */
#define FPU_FPCCR DP_REG(0xE000EF34u)

#define SYST_CSR DP_REG(0xE000E010u)
#define SYST_RVR DP_REG(0xE000E014u)
#define SYST_CVR DP_REG(0xE000E018u)
#define SYST_CSR_ENABLE (1u << 0)
#define SYST_CSR_TICKINT (1u << 1)
#define SYST_CSR_CLKSOURCE (1u << 2) /* 1: the processor clock (HCLK) */
#define SYST_CSR_COUNTFLAG (1u << 16)

#define NVIC_ISER(n) DP_REG(0xE000E100u + 4u * (n))
#define NVIC_IPR8(irq) DP_REG8(0xE000E400u + (irq)) /* one priority byte per IRQ, upper 4 bits used */

#define DBGMCU_APB1_FZ DP_REG(0xE0042008u)
#define DBGMCU_APB1_FZ_IWDG_STOP (1u << 12)

/* --- RCC (RM0090 section 7.3) -------------------------------------------------------------------- */
#define RCC_BASE 0x40023800u
#define RCC_CR DP_REG(RCC_BASE + 0x00u)
#define RCC_PLLCFGR DP_REG(RCC_BASE + 0x04u)
#define RCC_CFGR DP_REG(RCC_BASE + 0x08u)
#define RCC_AHB1ENR DP_REG(RCC_BASE + 0x30u)
#define RCC_APB1ENR DP_REG(RCC_BASE + 0x40u)
#define RCC_APB2ENR DP_REG(RCC_BASE + 0x44u)
#define RCC_CR_HSIRDY (1u << 1)
#define RCC_CR_HSEON (1u << 16)
#define RCC_CR_HSERDY (1u << 17)
#define RCC_CR_PLLON (1u << 24)
#define RCC_CR_PLLRDY (1u << 25)
#define RCC_PLLCFGR_SRC_HSE (1u << 22)
#define RCC_CFGR_SW_PLL 2u
#define RCC_CFGR_SWS_MASK (3u << 2)
#define RCC_CFGR_SWS_PLL (2u << 2)
#define RCC_CFGR_PPRE1_DIV4 (5u << 10)
#define RCC_CFGR_PPRE2_DIV2 (4u << 13)
#define RCC_AHB1ENR_GPIOA (1u << 0)
#define RCC_AHB1ENR_CRC (1u << 12)
#define RCC_APB1ENR_USART2 (1u << 17)
#define RCC_APB2ENR_USART1 (1u << 4)

#define FLASH_ACR DP_REG(0x40023C00u)
#define FLASH_ACR_LATENCY_5WS 5u
#define FLASH_ACR_PRFTEN (1u << 8)
#define FLASH_ACR_ICEN (1u << 9)
#define FLASH_ACR_DCEN (1u << 10)

/* --- GPIO (RM0090 section 8.4) ------------------------------------------------------------------- */
#define GPIOA_BASE 0x40020000u
#define GPIO_MODER(b) DP_REG((b) + 0x00u)
#define GPIO_OSPEEDR(b) DP_REG((b) + 0x08u)
#define GPIO_PUPDR(b) DP_REG((b) + 0x0Cu)
#define GPIO_AFRL(b) DP_REG((b) + 0x20u)
#define GPIO_AFRH(b) DP_REG((b) + 0x24u)

/* --- USART (RM0090 section 30.6) ----------------------------------------------------------------- */
#define USART1_BASE 0x40011000u /* APB2; QEMU's netduinoplus2 wires its first -serial here */
#define USART2_BASE 0x40004400u /* APB1; the second -serial */
#define USART1_IRQn 37u
#define USART_SR(b) DP_REG((b) + 0x00u)
#define USART_DR(b) DP_REG((b) + 0x04u)
#define USART_BRR(b) DP_REG((b) + 0x08u)
#define USART_CR1(b) DP_REG((b) + 0x0Cu)
#define USART_CR2(b) DP_REG((b) + 0x10u)
#define USART_CR3(b) DP_REG((b) + 0x14u)
#define USART_SR_ORE (1u << 3)
#define USART_SR_RXNE (1u << 5)
#define USART_SR_TXE (1u << 7)
#define USART_CR1_RE (1u << 2)
#define USART_CR1_TE (1u << 3)
#define USART_CR1_RXNEIE (1u << 5)
#define USART_CR1_TXEIE (1u << 7)
#define USART_CR1_UE (1u << 13)

/* --- CRC unit (RM0090 section 4): CRC-32/MPEG-2 over 32-bit words, MSB first --------------------- */
#define CRC_DR DP_REG(0x40023000u)
#define CRC_CR DP_REG(0x40023008u)
#define CRC_CR_RESET 1u

/* --- Independent watchdog (RM0090 section 19), clocked by the ~32 kHz LSI ------------------------ */
#define IWDG_KR DP_REG(0x40003000u)
#define IWDG_PR DP_REG(0x40003004u)
#define IWDG_RLR DP_REG(0x40003008u)

#endif /* DP_STM32F4_H */
