/* The board layer's own interface: what startup.c and the motor seam need from board.c, and the
 * run-time numbers a debugger (or the diagnostic line on USART2) can read. */
#ifndef DP_BOARD_H
#define DP_BOARD_H

#include <stdint.h>

/* HCLK of the control loop: 168 MHz on the F407ZGT6 after clock_init(), and QEMU's fixed netduinoplus2
 * clock. SysTick counts this clock, so the tick is 168 000 counts and every count is one CPU cycle. */
#define DP_HCLK_HZ 168000000u
#define DP_TICK_HZ 1000u
#define DP_SYSTICK_RELOAD (DP_HCLK_HZ / DP_TICK_HZ - 1u)

/* Host link baud rate (docs/protocol.md, section 1) and the diagnostic port's. */
#ifndef DP_BAUD
#define DP_BAUD 921600u
#endif
#ifndef DP_DIAG_BAUD
#define DP_DIAG_BAUD 115200u
#endif

typedef struct {
    volatile uint32_t ticks;          /* SysTick interrupts served */
    volatile uint32_t tick_max;       /* longest tick since reset: HCLK cycles inside SysTick_Handler */
    volatile uint32_t tick_max_window;/* longest in the current diagnostic window (one second) */
    volatile uint32_t tick_last;      /* the previous tick's cycles */
    volatile uint32_t overruns;       /* ticks that ran past the next SysTick reload (1 ms) */
    volatile uint32_t rx_bytes;       /* bytes received on USART1 */
    volatile uint32_t rx_dropped;     /* bytes lost: receive ring full or USART overrun */
    volatile uint32_t tx_bytes;       /* bytes sent on USART1 */
    uint32_t stack_used;              /* deepest stack use since reset [bytes] (painted at start-up) */
    uint32_t emulated;                /* 1: no RCC answered (QEMU), the clock tree was left alone */
    uint32_t hse;                     /* 1: the PLL runs from the crystal, 0: from the 16 MHz HSI */
    uint32_t hw_crc;                  /* 1: frames are checked by the CRC unit, 0: the software table */
} board_stats_t;

extern board_stats_t board_stats;

/* Stop the drives from a fault handler: no core, no interrupts, no return expected. */
void board_fault_stop(void);

/* Pieces of main(), also used by the tick benchmark's image (bench/tick_bench_target.c). */
void board_clock_init(void);  /* 168 MHz (left alone under QEMU) */
void board_usart_init(void);  /* USART1 (host link, RX interrupt enabled) and USART2 (diagnostics) */
void board_diag_put(const char *s);           /* polled write on USART2 */
void board_diag_num(const char *key, uint32_t v); /* key then v in decimal */

#endif /* DP_BOARD_H */
