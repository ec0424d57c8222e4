/* The router firmware's main loop: the board's bytes and packets into the router, the router's
 * frames and reports out, then sleep until the next sample period or an interrupt. */
#include "fw/board.h"
#include "fw/router.h"

#ifndef FW_SERIAL
#define FW_SERIAL 0x5117u
#endif

static sl_router router;
static uint8_t packet[512];

int main(void)
{
    fw_config c;
    uint8_t buf[64];
    board_init();
    c.serial = FW_SERIAL;
    c.rate_hz = 100;
    c.output_mode = 1;
    c.tick_hz = board_tick_hz();
    sl_router_init(&router, &c, board_ticks);
    for (;;) {
        uint64_t now = board_now_us(), next;
        const uint8_t *out;
        size_t n;
        while ((n = board_link_read(buf, sizeof buf)) > 0) sl_router_receive(&router, buf, n, now);
        while ((n = board_radio_read(packet, sizeof packet)) > 0) {
            sl_router_radio(&router, packet, n, now);
        }
        router.counters.stack_used = board_stack_used();
        next = sl_router_advance(&router, now);
        if (sl_router_take_link_reset(&router)) board_link_reset();
        while ((n = sl_router_tx_peek(&router, &out)) > 0) {
            size_t k = board_link_write(out, n);
            sl_router_tx_consume(&router, k, board_now_us());
            if (k < n) break; /* the transmitter is busy: its interrupt wakes the sleep */
        }
        while ((n = sl_router_radio_peek(&router, &out)) > 0 && board_radio_send(out, n)) {
            sl_router_radio_pop(&router);
        }
        if (router.misbehave & FW_MIS_HANG) {
            for (;;) { /* a stuck main loop: only the watchdog gets the board out of here */
            }
        }
        board_watchdog_kick();
        board_sleep(next);
    }
}
