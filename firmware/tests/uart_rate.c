/* How fast QEMU's mps2-an385 delivers bytes to a CMSDK UART: the measurement behind the
 * firmware's radio being the board's Ethernet rather than a second UART (docs/firmware.md).
 *
 * UART1..UART4 receive by interrupt (as a router with a UART-attached radio would); each byte
 * is counted, and an 'E' makes that UART answer the count so far as 4 bytes, little-endian.
 * benchmarks/firmware.py pushes bytes into one UART, then four at once, and times the answers.
 * Self-contained: its own vector table, no board layer, no C library. */
#include <stdint.h>

#define REG(a) (*(volatile uint32_t *)(a))
#define NVIC_ISER REG(0xE000E100u)

static const uint32_t UART[4] = {0x40005000u, 0x40006000u, 0x40007000u, 0x40009000u};

extern uint32_t __stack_top;
void rate_reset(void);
void rate_uart_irq(void);

static void rate_hang(void)
{
    for (;;) {
    }
}

typedef void (*vector)(void);
/* UART1 RX is interrupt 2, UART2 RX 4, UART3 RX 18, UART4 RX 20 (hw/arm/mps2.c) */
__attribute__((section(".vectors"), used)) static const struct {
    uint32_t *stack;
    vector handler[15 + 24];
} vectors = {&__stack_top,
             {rate_reset, rate_hang, rate_hang, rate_hang, rate_hang, rate_hang, 0, 0, 0, 0,
              rate_hang, rate_hang, 0, rate_hang, rate_hang, [15 + 2] = rate_uart_irq,
              [15 + 4] = rate_uart_irq, [15 + 18] = rate_uart_irq, [15 + 20] = rate_uart_irq}};

static volatile uint32_t count[4];
static volatile uint32_t answer[4];

void rate_uart_irq(void)
{
    int k;
    for (k = 0; k < 4; k++) {
        uint32_t u = UART[k];
        REG(u + 0x0Cu) = 0x2u; /* clear the RX interrupt */
        while (REG(u + 0x04u) & 0x2u) {
            uint8_t c = (uint8_t)REG(u);
            count[k]++;
            if (c == 'E') answer[k] = 1;
        }
    }
}

void rate_reset(void)
{
    int k, i;
    for (k = 0; k < 4; k++) {
        REG(UART[k] + 0x10u) = 16u;
        REG(UART[k] + 0x08u) = 0x1u | 0x2u | 0x8u; /* TX, RX, RX interrupt */
    }
    NVIC_ISER = 1u << 2 | 1u << 4 | 1u << 18 | 1u << 20;
    for (;;) {
        __asm volatile("cpsid i" ::: "memory");
        if (!(answer[0] | answer[1] | answer[2] | answer[3])) __asm volatile("wfi" ::: "memory");
        __asm volatile("cpsie i" ::: "memory");
        for (k = 0; k < 4; k++) {
            if (!answer[k]) continue;
            answer[k] = 0;
            for (i = 0; i < 4; i++) {
                while (REG(UART[k] + 0x04u) & 0x1u) {
                }
                REG(UART[k]) = (uint8_t)(count[k] >> (8 * i));
            }
            count[k] = 0;
        }
    }
}
