/* The board layer: everything the router firmware needs from the hardware, and all a port to a
 * new router board replaces (docs/firmware.md). board/mps2_an385/board.c is the reference,
 * for the Cortex-M3 board that QEMU emulates. Every function returns at once: nothing blocks
 * but board_sleep. */
#ifndef FW_BOARD_H
#define FW_BOARD_H
#include <stddef.h>
#include <stdint.h>

/* Clocks, UARTs, radio, interrupts; called once, first. */
void board_init(void);

/* Microseconds since power-up, monotonic, 64 bits (never wraps in practice). */
uint64_t board_now_us(void);

/* Host link (the router's USB-serial UART). read: up to max bytes received, 0 if none.
 * write: bytes accepted into the transmitter, 0..n (0 while it is busy). */
size_t board_link_read(uint8_t *buf, size_t max);
size_t board_link_write(const uint8_t *buf, size_t n);
/* Re-initialise the host UART (recovery from a stuck transmitter); pending bytes are dropped. */
void board_link_reset(void);

/* Radio: one received packet into buf (up to max bytes), returning its length, 0 if none.
 * send: queue one packet, returning 0 if the radio cannot take it now. */
size_t board_radio_read(uint8_t *buf, size_t max);
int board_radio_send(const uint8_t *buf, size_t n);

/* Sleep until an interrupt (byte, packet) or until the clock reaches wake_us. */
void board_sleep(uint64_t wake_us);

/* Hardware watchdog: must be kicked more often than its period (about 1 s) or the board resets. */
void board_watchdog_kick(void);

/* The deepest the stack has been since power-up, in bytes (0 if the board cannot tell). */
uint32_t board_stack_used(void);

/* Timer ticks per second of board_ticks(), a free-running counter for the cost counters. */
uint32_t board_tick_hz(void);
uint32_t board_ticks(void);

#endif
