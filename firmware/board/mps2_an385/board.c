/* The board layer (fw/board.h) for QEMU's mps2-an385: a Cortex-M3 with CMSDK UARTs and timers
 * and an SMSC LAN9118 Ethernet controller, addresses and interrupts as in QEMU's hw/arm/mps2.c.
 *
 *   host link   UART0 (0x40004000), receive by interrupt into a ring, transmit by polling with
 *               the TX interrupt to wake the sleep when the transmitter is busy
 *   radio       the LAN9118 (0x40200000): one Ethernet frame per radio packet, EtherType 0x88B5
 *               (IEEE 802 local experimental); the sensor model on the other end sends them
 *   clock       TIMER1 free-running at the 25 MHz peripheral clock, extended to 64 bits
 *   sleep       TIMER0 as a one-shot alarm, then WFI
 *   watchdog    the CMSDK watchdog (0x40008000): interrupt after 1 s without a kick, reset of
 *               the board after 2 s
 * A port to a real router replaces this file (docs/firmware.md). */
#include <stdint.h>

#include "fw/board.h"

#define REG(a) (*(volatile uint32_t *)(a))
#define PCLK_HZ 25000000u

#define UART0 0x40004000u
#define UART_DATA 0x00u
#define UART_STATE 0x04u   /* bit 0 TX full, bit 1 RX full */
#define UART_CTRL 0x08u    /* bit 0 TX enable, 1 RX enable, 2 TX interrupt, 3 RX interrupt */
#define UART_INT 0x0Cu     /* bit 0 TX, bit 1 RX; write 1 to clear */
#define UART_BAUDDIV 0x10u

#define TIMER0 0x40000000u
#define TIMER1 0x40001000u
#define TIMER_CTRL 0x00u   /* bit 0 enable, bit 3 interrupt enable */
#define TIMER_VALUE 0x04u
#define TIMER_RELOAD 0x08u
#define TIMER_INT 0x0Cu

#define WDOG 0x40008000u
#define WDOG_LOAD 0x000u
#define WDOG_CTRL 0x008u   /* bit 0 interrupt enable, bit 1 reset enable */
#define WDOG_INTCLR 0x00Cu
#define WDOG_LOCK 0xC00u
#define WDOG_UNLOCK 0x1ACCE551u

#define ETH 0x40200000u
#define ETH_RX_DATA 0x00u
#define ETH_TX_DATA 0x20u
#define ETH_RX_STATUS 0x40u
#define ETH_IRQ_CFG 0x54u
#define ETH_INT_STS 0x58u
#define ETH_INT_EN 0x5Cu
#define ETH_TX_CFG 0x70u
#define ETH_RX_FIFO_INF 0x7Cu
#define ETH_TX_FIFO_INF 0x80u
#define ETH_MAC_CMD 0xA4u
#define ETH_MAC_DATA 0xA8u
#define MAC_CR 1u
#define MAC_CR_RXEN 0x04u
#define MAC_CR_TXEN 0x08u
#define MAC_CR_PRMS 0x40000u
#define ETH_RSFL_INT 0x08u
#define ETHERTYPE 0x88B5u

#define NVIC_ISER REG(0xE000E100u)
#define IRQ_UART0_RX 0u
#define IRQ_UART0_TX 1u
#define IRQ_TIMER0 8u
#define IRQ_ETHERNET 13u

#define RX_RING 512u

static volatile uint8_t rx_ring[RX_RING];
static volatile uint32_t rx_head, rx_tail;
static volatile uint32_t rx_overrun;
static uint32_t clock_last;
static uint64_t clock_ticks;

static void uart_start(void)
{
    REG(UART0 + UART_BAUDDIV) = 16u;
    REG(UART0 + UART_CTRL) = 0x1u | 0x2u | 0x8u; /* TX, RX, RX interrupt */
}

void board_uart0_irq(void)
{
    REG(UART0 + UART_INT) = 0x3u;
    REG(UART0 + UART_CTRL) &= ~0x4u; /* the transmitter is free again: TX interrupt off */
    while (REG(UART0 + UART_STATE) & 0x2u) {
        uint8_t c = (uint8_t)REG(UART0 + UART_DATA);
        if (rx_head - rx_tail < RX_RING) {
            rx_ring[rx_head % RX_RING] = c;
            rx_head++;
        } else {
            rx_overrun++;
        }
    }
}

void board_timer0_irq(void)
{
    REG(TIMER0 + TIMER_INT) = 1u;
    REG(TIMER0 + TIMER_CTRL) = 0u;
}

void board_ethernet_irq(void)
{
    REG(ETH + ETH_INT_STS) = ETH_RSFL_INT; /* the main loop drains the FIFO after waking */
}

void board_nmi(void)
{
    /* The watchdog's first timeout. Nothing is kicked here: if the main loop is really stuck,
     * the second timeout resets the board. */
}

static void mac_write(uint32_t index, uint32_t value)
{
    REG(ETH + ETH_MAC_DATA) = value;
    REG(ETH + ETH_MAC_CMD) = 0x80000000u | index;
    while (REG(ETH + ETH_MAC_CMD) & 0x80000000u) {
    }
}

void board_init(void)
{
    uart_start();
    REG(TIMER1 + TIMER_RELOAD) = 0xFFFFFFFFu;
    REG(TIMER1 + TIMER_VALUE) = 0xFFFFFFFFu;
    REG(TIMER1 + TIMER_CTRL) = 1u;
    clock_last = 0xFFFFFFFFu;
    clock_ticks = 0;
    mac_write(MAC_CR, MAC_CR_RXEN | MAC_CR_TXEN | MAC_CR_PRMS);
    REG(ETH + ETH_TX_CFG) = 0x2u;                   /* TX_ON */
    REG(ETH + ETH_IRQ_CFG) = 0x100u | 0x10u | 0x1u; /* enabled, active high, push-pull */
    REG(ETH + ETH_INT_EN) = ETH_RSFL_INT;
    REG(WDOG + WDOG_LOCK) = WDOG_UNLOCK;
    REG(WDOG + WDOG_LOAD) = PCLK_HZ;                /* 1 s */
    REG(WDOG + WDOG_CTRL) = 0x3u;
    REG(WDOG + WDOG_LOCK) = 0u;
    NVIC_ISER = 1u << IRQ_UART0_RX | 1u << IRQ_UART0_TX | 1u << IRQ_TIMER0 | 1u << IRQ_ETHERNET;
}

uint32_t board_tick_hz(void)
{
    return PCLK_HZ;
}

uint32_t board_ticks(void)
{
    return ~REG(TIMER1 + TIMER_VALUE); /* counts up */
}

uint64_t board_now_us(void)
{
    uint32_t now = REG(TIMER1 + TIMER_VALUE);
    clock_ticks += (uint32_t)(clock_last - now); /* called at least every 171 s */
    clock_last = now;
    return clock_ticks / (PCLK_HZ / 1000000u);
}

size_t board_link_read(uint8_t *buf, size_t max)
{
    size_t n = 0;
    while (n < max && rx_tail != rx_head) {
        buf[n++] = rx_ring[rx_tail % RX_RING];
        rx_tail++;
    }
    return n;
}

size_t board_link_write(const uint8_t *buf, size_t n)
{
    size_t k = 0;
    while (k < n && !(REG(UART0 + UART_STATE) & 0x1u)) REG(UART0 + UART_DATA) = buf[k++];
    if (k < n) REG(UART0 + UART_CTRL) |= 0x4u; /* wake when the transmitter frees */
    return k;
}

void board_link_reset(void)
{
    REG(UART0 + UART_CTRL) = 0u;
    rx_tail = rx_head;
    uart_start();
}

size_t board_radio_read(uint8_t *buf, size_t max)
{
    static uint8_t frame[1536];
    while ((REG(ETH + ETH_RX_FIFO_INF) >> 16) & 0xFFu) {
        uint32_t status = REG(ETH + ETH_RX_STATUS);
        uint32_t len = (status >> 16) & 0x3FFFu; /* with the 4-byte FCS */
        uint32_t words = (len + 3u) / 4u, i, b;
        size_t n;
        for (i = 0; i < words; i++) {
            uint32_t w = REG(ETH + ETH_RX_DATA);
            for (b = 0; b < 4u; b++) {
                if (i * 4u + b < sizeof frame) frame[i * 4u + b] = (uint8_t)(w >> (8u * b));
            }
        }
        if (len < 18u || len > sizeof frame) continue;
        if (((uint32_t)frame[12] << 8 | frame[13]) != ETHERTYPE) continue; /* not a radio packet */
        n = len - 18u;
        if (n > max) continue;
        for (i = 0; i < n; i++) buf[i] = frame[14u + i];
        return n;
    }
    return 0;
}

int board_radio_send(const uint8_t *buf, size_t n)
{
    uint8_t frame[64];
    size_t len = 14u + n, i;
    uint32_t w;
    if (len > sizeof frame || ((REG(ETH + ETH_TX_FIFO_INF) & 0xFFFFu) < len + 8u)) return 0;
    for (i = 0; i < 12u; i++) frame[i] = 0xFFu; /* broadcast, from the board's own address */
    frame[12] = (uint8_t)(ETHERTYPE >> 8);
    frame[13] = (uint8_t)ETHERTYPE;
    for (i = 0; i < n; i++) frame[14u + i] = buf[i];
    REG(ETH + ETH_TX_DATA) = 0x3000u | (uint32_t)len; /* command A: first and last segment */
    REG(ETH + ETH_TX_DATA) = (uint32_t)len;           /* command B: packet length */
    for (i = 0; i < len; i += 4u) {
        size_t b;
        w = 0;
        for (b = 0; b < 4u && i + b < len; b++) w |= (uint32_t)frame[i + b] << (8u * b);
        REG(ETH + ETH_TX_DATA) = w;
    }
    return 1;
}

void board_sleep(uint64_t wake_us)
{
    uint64_t now = board_now_us();
    uint64_t ticks;
    if (wake_us <= now) return;
    ticks = (wake_us - now) * (PCLK_HZ / 1000000u);
    if (ticks > 0x7FFFFFFFu) ticks = 0x7FFFFFFFu;
    REG(TIMER0 + TIMER_CTRL) = 0u;
    REG(TIMER0 + TIMER_INT) = 1u;
    REG(TIMER0 + TIMER_RELOAD) = (uint32_t)ticks;
    REG(TIMER0 + TIMER_VALUE) = (uint32_t)ticks;
    REG(TIMER0 + TIMER_CTRL) = 1u | 8u;
    __asm volatile("cpsid i" ::: "memory");
    if (rx_tail == rx_head && !((REG(ETH + ETH_RX_FIFO_INF) >> 16) & 0xFFu)) {
        __asm volatile("wfi" ::: "memory");
    }
    __asm volatile("cpsie i" ::: "memory");
}

void board_watchdog_kick(void)
{
    REG(WDOG + WDOG_LOCK) = WDOG_UNLOCK;
    REG(WDOG + WDOG_INTCLR) = 1u;
    REG(WDOG + WDOG_LOCK) = 0u;
}
