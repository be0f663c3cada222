/* Board layer of the lower controller: STM32F407ZGT6 (the paper's board) and QEMU's netduinoplus2
 * (an STM32F405 with the same Cortex-M4F, USART and SysTick). No HAL: the registers of stm32f4.h.
 *
 *   clock   168 MHz from the 8 MHz crystal through the PLL (HSI if the crystal does not start);
 *           left alone under QEMU, whose clock is fixed at 168 MHz and has no RCC.
 *   USART1  PA9 TX / PA10 RX, 921 600 baud 8N1: the host link. Its interrupt moves bytes between the
 *           data register and two rings; nothing else runs there.
 *   SysTick 1 kHz: the control loop. It hands the received bytes to the core, reads the drives, runs
 *           dp_core_tick, commands the drives and fills the transmit ring from dp_core_tx. Every call
 *           into the core happens here, in one context, so the core needs no locks.
 *   USART2  PA2 TX, 115 200 baud: one diagnostic line per second (tick time, drops); optional wiring.
 *   CRC     the F4's CRC unit checks frames when its self-test passes (QEMU does not model it: there
 *           the core's software table runs).
 *   IWDG    resets the MCU when the 1 kHz loop stops for about 50 ms.
 * docs/firmware.md has the wiring, the flashing and the first bring-up. */

#include <stddef.h>
#include <stdint.h>

#include "board.h"
#include "dp_core.h"
#include "motors.h"
#include "stm32f4.h"

#ifndef DP_HSE_HZ
#define DP_HSE_HZ 8000000u /* the crystal of the F407ZGT6 boards this was written for; 25 MHz on some */
#endif
#ifndef DP_IWDG
#define DP_IWDG 1
#endif
#ifndef DP_HW_CRC
#define DP_HW_CRC 1
#endif

#define WAIT_LOOPS 200000u /* bounded waits on clock flags: ~10 ms at 16 MHz */

board_stats_t board_stats;

static dp_core_t core;

/* --- byte rings between the USART1 interrupt and the tick (single producer, single consumer) ----- */
#define RX_SIZE 1024u /* 11 ms of a full 921 600 baud line; the core buffers frames beyond that */
#define TX_SIZE 2048u
static uint8_t rx_buf[RX_SIZE];
static uint8_t tx_buf[TX_SIZE];
static volatile uint32_t rx_head, rx_tail; /* free-running counts; head written by the ISR */
static volatile uint32_t tx_head, tx_tail; /* head written by the tick, tail by the ISR */

static uint32_t hclk = DP_HCLK_HZ;

/* --- clock tree ----------------------------------------------------------------------------------- */
static int wait_set(volatile uint32_t *reg, uint32_t mask, uint32_t value)
{
    for (uint32_t i = 0; i < WAIT_LOOPS; i++) {
        if ((*reg & mask) == value) {
            return 1;
        }
    }
    return 0;
}

void board_clock_init(void)
{
    /* Out of reset every STM32F4 runs from the HSI with HSIRDY set. A machine whose RCC reads 0 has no
     * RCC at all: QEMU's netduinoplus2, clocked at a fixed 168 MHz. Leave it alone. */
    if ((RCC_CR & RCC_CR_HSIRDY) == 0u) {
        board_stats.emulated = 1u;
        hclk = DP_HCLK_HZ;
        return;
    }
    RCC_CR |= RCC_CR_HSEON;
    uint32_t src_hz = 16000000u;
    uint32_t src = 0u;
    if (wait_set(&RCC_CR, RCC_CR_HSERDY, RCC_CR_HSERDY)) {
        src_hz = DP_HSE_HZ;
        src = RCC_PLLCFGR_SRC_HSE;
        board_stats.hse = 1u;
    } else {
        RCC_CR &= ~RCC_CR_HSEON;
    }
    /* VCO input 1 MHz (M = source in MHz), VCO 336 MHz (N), SYSCLK = VCO / 2 = 168 MHz (P = 2),
     * 48 MHz for USB (Q = 7); AHB / 1, APB1 / 4 = 42 MHz, APB2 / 2 = 84 MHz; 5 flash wait states. */
    FLASH_ACR = FLASH_ACR_LATENCY_5WS | FLASH_ACR_PRFTEN | FLASH_ACR_ICEN | FLASH_ACR_DCEN;
    RCC_PLLCFGR = (src_hz / 1000000u) | (336u << 6) | (0u << 16) | src | (7u << 24);
    RCC_CR |= RCC_CR_PLLON;
    if (!wait_set(&RCC_CR, RCC_CR_PLLRDY, RCC_CR_PLLRDY)) {
        hclk = 16000000u; /* stay on the HSI, all buses at 16 MHz: slower, still correct */
        return;
    }
    RCC_CFGR = (RCC_CFGR & ~0xFCF3u) | RCC_CFGR_PPRE1_DIV4 | RCC_CFGR_PPRE2_DIV2;
    RCC_CFGR = (RCC_CFGR & ~3u) | RCC_CFGR_SW_PLL;
    if (wait_set(&RCC_CFGR, RCC_CFGR_SWS_MASK, RCC_CFGR_SWS_PLL)) {
        hclk = DP_HCLK_HZ;
    } else {
        RCC_CFGR &= ~(3u | RCC_CFGR_PPRE1_DIV4 | RCC_CFGR_PPRE2_DIV2);
        hclk = 16000000u;
    }
}

/* APB clocks follow the prescalers set above (1 on the HSI fallback). */
static uint32_t pclk2(void)
{
    return hclk == DP_HCLK_HZ ? hclk / 2u : hclk;
}

static uint32_t pclk1(void)
{
    return hclk == DP_HCLK_HZ ? hclk / 4u : hclk;
}

/* --- USARTs ------------------------------------------------------------------------------------ */
static void gpio_af7(uint32_t pin, int pull_up)
{
    GPIO_MODER(GPIOA_BASE) = (GPIO_MODER(GPIOA_BASE) & ~(3u << (2u * pin))) | (2u << (2u * pin));
    GPIO_OSPEEDR(GPIOA_BASE) |= 3u << (2u * pin);
    GPIO_PUPDR(GPIOA_BASE) = (GPIO_PUPDR(GPIOA_BASE) & ~(3u << (2u * pin))) | ((pull_up ? 1u : 0u) << (2u * pin));
    if (pin < 8u) {
        GPIO_AFRL(GPIOA_BASE) = (GPIO_AFRL(GPIOA_BASE) & ~(0xFu << (4u * pin))) | (7u << (4u * pin));
    } else {
        GPIO_AFRH(GPIOA_BASE) = (GPIO_AFRH(GPIOA_BASE) & ~(0xFu << (4u * (pin - 8u)))) | (7u << (4u * (pin - 8u)));
    }
}

void board_usart_init(void)
{
    RCC_AHB1ENR |= RCC_AHB1ENR_GPIOA;
    RCC_APB2ENR |= RCC_APB2ENR_USART1;
    RCC_APB1ENR |= RCC_APB1ENR_USART2;
    (void)RCC_APB1ENR; /* the enable takes effect before the first register access */
    gpio_af7(9u, 0);   /* USART1 TX */
    gpio_af7(10u, 1);  /* USART1 RX, pulled up: an unplugged adapter reads idle, not a stream of 0x00 */
    gpio_af7(2u, 0);   /* USART2 TX, diagnostics */

    /* Oversampling by 16: BRR = f_pclk / baud (mantissa.fraction in sixteenths). 84 MHz / 921 600
     * gives 91 = 5 + 11/16: 923 077 baud, 0.16 % fast, well inside the UART's tolerance. */
    USART_BRR(USART1_BASE) = (pclk2() + DP_BAUD / 2u) / DP_BAUD;
    USART_CR2(USART1_BASE) = 0u;
    USART_CR3(USART1_BASE) = 0u;
    USART_CR1(USART1_BASE) = USART_CR1_UE | USART_CR1_TE | USART_CR1_RE | USART_CR1_RXNEIE;

    USART_BRR(USART2_BASE) = (pclk1() + DP_DIAG_BAUD / 2u) / DP_DIAG_BAUD;
    USART_CR1(USART2_BASE) = USART_CR1_UE | USART_CR1_TE;

    /* USART1 above SysTick (lower number = more urgent): at 921 600 baud a byte arrives every 10.9 us
     * and the data register holds one, so reception must preempt a long tick. */
    NVIC_IPR8(USART1_IRQn) = 0x40u;
    NVIC_ISER(USART1_IRQn / 32u) = 1u << (USART1_IRQn % 32u);
}

/* Move bytes from the transmit ring into the data register while it is empty: at most two on the chip
 * (data register + shift register), then the TXE interrupt calls again; all of them under QEMU, whose
 * USART sends synchronously and keeps TXE set. Caller: the USART1 interrupt, or the tick with
 * interrupts masked. */
static void tx_pump(void)
{
    uint32_t tail = tx_tail;
    while (tail != tx_head && (USART_SR(USART1_BASE) & USART_SR_TXE)) {
        USART_DR(USART1_BASE) = tx_buf[tail % TX_SIZE];
        tail++;
        board_stats.tx_bytes++;
    }
    tx_tail = tail;
    if (tail == tx_head) {
        USART_CR1(USART1_BASE) &= ~USART_CR1_TXEIE;
    } else {
        USART_CR1(USART1_BASE) |= USART_CR1_TXEIE;
    }
}

void USART1_IRQHandler(void)
{
    uint32_t sr = USART_SR(USART1_BASE);
    if (sr & (USART_SR_RXNE | USART_SR_ORE)) {
        uint8_t b = (uint8_t)USART_DR(USART1_BASE); /* SR then DR: clears RXNE and ORE */
        if (sr & USART_SR_ORE) {
            board_stats.rx_dropped++;
        }
        board_stats.rx_bytes++;
        uint32_t head = rx_head;
        if (head - rx_tail < RX_SIZE) {
            rx_buf[head % RX_SIZE] = b;
            rx_head = head + 1u;
        } else {
            board_stats.rx_dropped++;
        }
    }
    if (USART_CR1(USART1_BASE) & USART_CR1_TXEIE) {
        tx_pump();
    }
}

/* --- CRC unit ------------------------------------------------------------------------------------ */
#if DP_HW_CRC
/* CRC-32/MPEG-2 on the F4's unit. It takes 32-bit words and shifts each in from bit 31, so a word
 * built big-endian from four bytes equals the byte-wise CRC (docs/protocol.md, section 3). Valid
 * bodies are whole words; the 1-3 bytes of a malformed chunk continue bit by bit from the unit's
 * result, so the answer is right for every length. Called only from the tick. */
static uint32_t crc_hw(const uint8_t *data, size_t n)
{
    CRC_CR = CRC_CR_RESET;
    size_t i = 0;
    for (; i + 4u <= n; i += 4u) {
        CRC_DR = (uint32_t)data[i] << 24 | (uint32_t)data[i + 1u] << 16 | (uint32_t)data[i + 2u] << 8 |
                 (uint32_t)data[i + 3u];
    }
    uint32_t crc = CRC_DR;
    for (; i < n; i++) {
        crc ^= (uint32_t)data[i] << 24;
        for (int b = 0; b < 8; b++) {
            crc = (crc & 0x80000000u) ? (crc << 1) ^ 0x04C11DB7u : crc << 1;
        }
    }
    return crc;
}

/* The unit is used only if it gives the check values of docs/protocol.md (QEMU's reads 0). */
static dp_crc_fn crc_select(void)
{
    static const uint8_t check[9] = {'1', '2', '3', '4', '5', '6', '7', '8', '9'};
    RCC_AHB1ENR |= RCC_AHB1ENR_CRC;
    (void)RCC_AHB1ENR;
    if (crc_hw(check, 8u) == 0x49E3C2FBu && crc_hw(check, 9u) == 0x0376E6E7u && crc_hw(check, 0u) == 0xFFFFFFFFu) {
        board_stats.hw_crc = 1u;
        return crc_hw;
    }
    RCC_AHB1ENR &= ~RCC_AHB1ENR_CRC;
    return NULL;
}
#else
static dp_crc_fn crc_select(void)
{
    return NULL;
}
#endif

/* --- the 1 kHz control loop ------------------------------------------------------------------------ */
void SysTick_Handler(void)
{
    uint32_t start = SYST_CVR; /* counts down from SYST_RVR, one count per HCLK cycle */
    (void)SYST_CSR;            /* reading clears COUNTFLAG: set again at the end means the tick overran */

    uint32_t head = rx_head;
    while (rx_tail != head) {
        uint32_t tail = rx_tail;
        uint32_t at = tail % RX_SIZE;
        uint32_t n = head - tail;
        if (n > RX_SIZE - at) {
            n = RX_SIZE - at;
        }
        dp_core_rx(&core, &rx_buf[at], n);
        rx_tail = tail + n;
    }

    float q[DP_N_JOINTS], qd[DP_N_JOINTS], tau[DP_N_JOINTS];
    motors_read(q, qd, tau);
    dp_core_feedback(&core, q, qd, tau);
    dp_core_drive_faults(&core, motors_faults());
    dp_core_tick(&core);
    dp_core_setpoint(&core, q, qd);
    motors_command(q, qd);

    for (;;) {
        uint32_t h = tx_head;
        uint32_t room = TX_SIZE - (h - tx_tail);
        uint32_t at = h % TX_SIZE;
        if (room > TX_SIZE - at) {
            room = TX_SIZE - at;
        }
        if (room == 0u) {
            break; /* the core keeps what does not fit until the next tick */
        }
        size_t n = dp_core_tx(&core, &tx_buf[at], room);
        if (n == 0u) {
            break;
        }
        tx_head = h + (uint32_t)n;
    }
    /* Start the transmission here, not by enabling TXEIE alone: QEMU 7.2's USART model raises no TXE
     * interrupt (only RXNE), so the tick sends what it can and the interrupt (on the chip) the rest. */
    __asm volatile("cpsid i" ::: "memory");
    tx_pump();
    __asm volatile("cpsie i" ::: "memory");

#if DP_IWDG
    IWDG_KR = 0xAAAAu;
#endif
    /* Cycles from this handler's first instruction to its last (the USART interrupts that preempted
     * it included; add the 12-cycle exception entry). A reload in between (COUNTFLAG) means the tick
     * ran into the next one: an overrun. */
    uint32_t end = SYST_CVR;
    uint32_t used = start - end;
    if (SYST_CSR & SYST_CSR_COUNTFLAG) {
        board_stats.overruns++;
        used = start + (SYST_RVR + 1u - end);
    }
    board_stats.tick_last = used;
    if (used > board_stats.tick_max) {
        board_stats.tick_max = used;
    }
    if (used > board_stats.tick_max_window) {
        board_stats.tick_max_window = used;
    }
    board_stats.ticks++;
}

static void systick_init(void)
{
    SYST_RVR = hclk / DP_TICK_HZ - 1u;
    SYST_CVR = 0u;
    SCB_SHPR3 = (SCB_SHPR3 & 0x00FFFFFFu) | (0x80u << 24); /* below USART1 */
    SYST_CSR = SYST_CSR_CLKSOURCE | SYST_CSR_TICKINT | SYST_CSR_ENABLE;
}

static void iwdg_init(void)
{
#if DP_IWDG
    DBGMCU_APB1_FZ |= DBGMCU_APB1_FZ_IWDG_STOP; /* a debugger's halt does not reset the board */
    IWDG_KR = 0xCCCCu;                          /* start (cannot be stopped again until reset) */
    IWDG_KR = 0x5555u;                          /* unlock PR and RLR */
    IWDG_PR = 1u;                               /* LSI / 8: 4 kHz at the nominal 32 kHz */
    IWDG_RLR = 199u;                            /* 50 ms nominal (34..94 ms over the LSI's 17..47 kHz) */
    IWDG_KR = 0xAAAAu;
#endif
}

void board_fault_stop(void)
{
    motors_hold();
    USART_CR1(USART1_BASE) &= ~(USART_CR1_RXNEIE | USART_CR1_TXEIE);
}

/* --- stack high-water mark: the unused stack keeps a pattern painted before interrupts start ------ */
#define STACK_PAINT 0xA5C3A5C3u
extern uint32_t _sstack, _estack;

static void stack_paint(void)
{
    uint32_t *sp;
    __asm volatile("mov %0, sp" : "=r"(sp));
    for (uint32_t *w = &_sstack; w < sp - 16; w++) {
        *w = STACK_PAINT;
    }
}

static uint32_t stack_used(void)
{
    const uint32_t *w = &_sstack;
    while (w < &_estack && *w == STACK_PAINT) {
        w++;
    }
    return (uint32_t)((uintptr_t)&_estack - (uintptr_t)w);
}

/* --- diagnostics on USART2, from the idle loop (polled, never from an interrupt) ------------------ */
void board_diag_put(const char *s)
{
    for (; *s; s++) {
        for (uint32_t i = 0; i < 100000u && !(USART_SR(USART2_BASE) & USART_SR_TXE); i++) {
        }
        USART_DR(USART2_BASE) = (uint8_t)*s;
    }
}

void board_diag_num(const char *key, uint32_t v)
{
    char buf[12];
    int i = (int)sizeof buf - 1;
    buf[i] = '\0';
    do {
        buf[--i] = (char)('0' + v % 10u);
        v /= 10u;
    } while (v != 0u && i > 0);
    board_diag_put(key);
    board_diag_put(&buf[i]);
}

static void diag_line(void)
{
    uint32_t window = board_stats.tick_max_window;
    board_stats.tick_max_window = 0u;
    board_diag_num("dpfw ticks=", board_stats.ticks);
    board_diag_num(" tick_max_cycles=", board_stats.tick_max);
    board_diag_num(" tick_max_1s=", window);
    board_diag_num(" overruns=", board_stats.overruns);
    board_diag_num(" rx=", board_stats.rx_bytes);
    board_diag_num(" rx_dropped=", board_stats.rx_dropped);
    board_diag_num(" tx=", board_stats.tx_bytes);
    const dp_stats_t *st = dp_core_stats(&core);
    board_diag_num(" frames=", st->rx[DP_RX_FRAMES]);
    board_diag_num(" crc_errors=", st->rx[DP_RX_CRC_ERROR]);
    board_diag_num(" tx_frames_dropped=", st->tx_dropped);
    board_diag_num(" state=", dp_core_state(&core));
    board_diag_num(" faults=", dp_core_faults(&core));
    board_stats.stack_used = stack_used();
    board_diag_num(" stack_used=", board_stats.stack_used);
    board_diag_num(" hclk_mhz=", hclk / 1000000u);
    board_diag_put(board_stats.hw_crc ? " crc=hw" : " crc=sw");
    board_diag_put(board_stats.emulated ? " emulated\r\n" : board_stats.hse ? " hse\r\n" : " hsi\r\n");
}

/* Weak: the tick benchmark's image (bench/tick_bench_target.c) brings its own. */
__attribute__((weak)) int main(void)
{
    stack_paint();
    board_clock_init();
    motors_init();
    dp_core_init(&core, crc_select());
    {
        float q[DP_N_JOINTS], qd[DP_N_JOINTS], tau[DP_N_JOINTS];
        motors_read(q, qd, tau);
        (void)dp_core_set_hold(&core, q); /* the resting setpoint: where the drives stand */
    }
    board_usart_init();
    iwdg_init();
    systick_init();
    __asm volatile("cpsie i" ::: "memory");

    uint32_t next = DP_TICK_HZ;
    for (;;) {
        __asm volatile("wfi");
        if ((int32_t)(board_stats.ticks - next) >= 0) {
            next += DP_TICK_HZ;
            diag_line();
        }
    }
}
