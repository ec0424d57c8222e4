/* Start-up code of the mps2-an385 (Cortex-M3) board: the vector table, the reset handler that
 * copies .data from flash and zeroes .bss, and the C library functions the firmware needs (no
 * libc is linked). */
#include <stddef.h>
#include <stdint.h>
#include <string.h>

extern uint32_t __data_load, __data_start, __data_end, __bss_start, __bss_end, __stack_bottom,
    __stack_top;
int main(void);
void reset_handler(void);
void board_uart0_irq(void);
void board_timer0_irq(void);
void board_ethernet_irq(void);
void board_nmi(void);

#define STACK_PAINT 0xA5A5A5A5u

uint32_t board_stack_used(void)
{
    const uint32_t *p = &__stack_bottom;
    while ((uintptr_t)p < (uintptr_t)&__stack_top && *p == STACK_PAINT) p++;
    return (uint32_t)((uintptr_t)&__stack_top - (uintptr_t)p);
}

static void hang(void)
{
    for (;;) {
    }
}

/* 16 system exceptions, then the board's interrupts: UART0 RX 0 and TX 1, timer 0 at 8,
 * Ethernet at 13 (hw/arm/mps2.c in QEMU; the AN385 application note for the FPGA image). */
typedef void (*vector)(void);
__attribute__((section(".vectors"), used)) static const struct {
    uint32_t *stack;
    vector handler[15 + 32];
} vectors = {&__stack_top,
             {reset_handler, board_nmi, hang, hang, hang, hang, 0, 0, 0, 0, hang, hang, 0, hang,
              hang, [15 + 0] = board_uart0_irq, [15 + 1] = board_uart0_irq,
              [15 + 8] = board_timer0_irq, [15 + 13] = board_ethernet_irq}};

void reset_handler(void)
{
    uint32_t *src = &__data_load, *dst = &__data_start;
    while (dst < &__data_end) *dst++ = *src++;
    for (dst = &__bss_start; dst < &__bss_end;) *dst++ = 0;
    /* paint the stack (all but the top 64 bytes, in use right now) so that its high-water mark
     * can be read later: board_stack_used() */
    for (dst = &__stack_bottom; (uintptr_t)dst < (uintptr_t)&__stack_top - 64u;) {
        *dst++ = STACK_PAINT;
    }
    main();
    hang();
}

void *memcpy(void *d, const void *s, size_t n)
{
    uint8_t *o = d;
    const uint8_t *i = s;
    while (n--) *o++ = *i++;
    return d;
}

void *memmove(void *d, const void *s, size_t n)
{
    uint8_t *o = d;
    const uint8_t *i = s;
    if (o < i) {
        while (n--) *o++ = *i++;
    } else {
        while (n--) o[n] = i[n];
    }
    return d;
}

void *memset(void *d, int c, size_t n)
{
    uint8_t *o = d;
    while (n--) *o++ = (uint8_t)c;
    return d;
}

void *memchr(const void *s, int c, size_t n)
{
    const uint8_t *p = s;
    for (; n; n--, p++) {
        if (*p == (uint8_t)c) return (void *)(uintptr_t)p;
    }
    return NULL;
}

size_t strlen(const char *s)
{
    size_t n = 0;
    while (s[n]) n++;
    return n;
}
