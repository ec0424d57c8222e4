/* What the C core costs on a Cortex-M3 without FPU, measured under QEMU (mps2-an385).
 *
 * QEMU runs with -icount shift=0: every instruction advances virtual time by exactly 1 ns, and
 * SysTick, clocked by the 25 MHz processor clock, then counts one tick per 40 instructions. The
 * harness times N and 2N repetitions of each operation and prints the difference per operation
 * (the fixed overhead cancels), in instructions, on UART0; then it stops QEMU by semihosting.
 * Board layer: ~40 lines (vectors, reset, UART, SysTick), nothing else. */
#include <stddef.h>
#include <stdint.h>

#include "suitlink/crc32.h"
#include "suitlink/ekf_fixed.h"
#include "suitlink/frame.h"
#include "suitlink/messages.h"

#define N 17
#define REG(a) (*(volatile uint32_t *)(a))
#define UART0_DATA REG(0x40004000u)
#define UART0_STATE REG(0x40004004u)
#define UART0_CTRL REG(0x40004008u)
#define UART0_BAUDDIV REG(0x40004010u)
#define SYST_CSR REG(0xE000E010u)
#define SYST_RVR REG(0xE000E014u)
#define SYST_CVR REG(0xE000E018u)
#define INSTRUCTIONS_PER_TICK 40u /* 25 MHz SysTick, 1 GHz of instructions under icount 0 */

extern uint32_t __bss_start, __bss_end, __stack_top;
int main(void);
void reset_handler(void);
static void fault(void) { for (;;) {} }

__attribute__((section(".vectors"), used)) static void (*const vectors[16])(void) = {
    (void (*)(void))&__stack_top, reset_handler, fault, fault, fault, fault, fault, 0, 0, 0, 0,
    fault, fault, 0, fault, fault};

/* the three C library functions the core calls (no libc is linked) */
void *memcpy(void *d, const void *s, size_t n);
void *memset(void *d, int c, size_t n);
void *memchr(const void *s, int c, size_t n);
void *memchr(const void *s, int c, size_t n)
{
    const uint8_t *p = s;
    for (; n; n--, p++) {
        if (*p == (uint8_t)c) return (void *)(uintptr_t)p;
    }
    return NULL;
}
void *memcpy(void *d, const void *s, size_t n)
{
    uint8_t *o = d;
    const uint8_t *i = s;
    while (n--) *o++ = *i++;
    return d;
}
void *memset(void *d, int c, size_t n)
{
    uint8_t *o = d;
    while (n--) *o++ = (uint8_t)c;
    return d;
}

static void put(const char *s)
{
    while (*s) {
        while (UART0_STATE & 1u) {}
        UART0_DATA = (uint8_t)*s++;
    }
}

static void put_u32(uint32_t v)
{
    char b[11];
    int i = 10;
    b[i] = 0;
    do {
        b[--i] = (char)('0' + v % 10u);
        v /= 10u;
    } while (v);
    put(b + i);
}

static void semihost_exit(void)
{
    /* SYS_EXIT with ADP_Stopped_ApplicationExit */
    register uint32_t r0 __asm__("r0") = 0x18u;
    register uint32_t r1 __asm__("r1") = 0x20026u;
    __asm__ volatile("bkpt 0xab" : : "r"(r0), "r"(r1) : "memory");
}

void reset_handler(void)
{
    uint32_t *p;
    for (p = &__bss_start; p < &__bss_end; p++) *p = 0;
    main();
    semihost_exit();
    for (;;) {}
}

/* -- the workloads ------------------------------------------------------------------------ */

static sl_fx_word q[N][4], bias[N][3], pm[N][36], lp[N][3], nref[N], dref[N], dist[N], rest[N],
    carry[N][6];
static uint8_t init_[N], known[N], disturbed[N], at_rest[N];
static sl_fixed_state st = {q, bias, pm, lp, nref, dref, dist, rest, carry, init_, known, disturbed, at_rest,
                             NULL};
static sl_fixed_coef coef;
static int16_t gyr[N][3], acc[N][3], mag[N][3];
static uint8_t wire[SL_MAX_ENCODED], payload[SL_MAX_PAYLOAD];
static sl_decoder dec;
static volatile uint32_t sink;

static void on_frame(void *ctx, const sl_header *h, const uint8_t *pl, size_t len, size_t w)
{
    sl_raw_entry e[32];
    uint32_t mask;
    (void)ctx;
    (void)h;
    (void)w;
    sink += (uint32_t)sl_raw_decode(pl, len, &mask, e);
}

static void inputs(uint32_t k)
{
    int i, j;
    for (i = 0; i < N; i++) {
        for (j = 0; j < 3; j++) {
            /* a slow tumble with noise, as counts of a ±2000 °/s, ±16 g, ±4900 µT sensor */
            gyr[i][j] = (int16_t)(((k * 37u + (uint32_t)(i * 11 + j * 5)) % 401u) - 200);
            acc[i][j] = (int16_t)(j == 2 ? 2048 : (int)((k * 13u + (uint32_t)i) % 61u) - 30);
            mag[i][j] = (int16_t)(j == 0 ? 20 : j == 1 ? 140 : -270);
        }
    }
}

static uint32_t encode_frame(uint32_t k)
{
    sl_raw_entry e[N];
    sl_header h = {SL_PROTOCOL_VERSION, SL_RAW_FRAME, 0, 0, 0, 0};
    int i, j;
    for (i = 0; i < N; i++) {
        for (j = 0; j < 3; j++) {
            e[i].acc[j] = acc[i][j];
            e[i].gyr[j] = gyr[i][j];
            e[i].mag[j] = mag[i][j];
        }
        e[i].status = 0;
    }
    h.seq = (uint16_t)k;
    h.time_us = k * 1000u;
    return (uint32_t)sl_frame_encode(&h, payload, sl_raw_encode((1u << N) - 1u, e, payload), wire);
}

static uint32_t ticks(void (*work)(uint32_t), uint32_t reps)
{
    uint32_t k, t0, t1;
    SYST_CVR = 0;
    t0 = SYST_CVR;
    for (k = 0; k < reps; k++) work(k);
    t1 = SYST_CVR;
    return (t0 - t1) & 0xFFFFFFu; /* counts down */
}

static void op_fixed_mag(uint32_t k) { inputs(k); sl_fixed_step(&coef, &st, N, gyr[0], acc[0], mag[0], 1000); }
static void op_fixed_6(uint32_t k) { inputs(k); sl_fixed_step(&coef, &st, N, gyr[0], acc[0], NULL, 1000); }
static void op_inputs(uint32_t k) { inputs(k); }
static void op_encode(uint32_t k) { inputs(0); sink += encode_frame(k); }
static void op_encode_base(uint32_t k) { inputs(0); (void)k; }
static uint32_t frame_len;
static void op_decode(uint32_t k) { (void)k; sl_decoder_feed(&dec, wire, frame_len, on_frame, NULL); }

static void op_known(uint32_t k) /* exactly 2000 instructions: 1000 x (subs, bne) */
{
    register uint32_t n __asm__("r0") = 1000u;
    (void)k;
    __asm__ volatile("1: subs %0, #1\n bne 1b" : "+r"(n) : : "cc");
}
static void op_none(uint32_t k) { (void)k; }

static void report(const char *name, void (*work)(uint32_t), void (*base)(uint32_t), uint32_t reps)
{
    uint32_t a = ticks(work, reps), b = ticks(work, 2 * reps);
    uint32_t c = ticks(base, reps), d = ticks(base, 2 * reps);
    uint32_t per = ((b - a) - (d - c)) * INSTRUCTIONS_PER_TICK / reps;
    put(name);
    put(" ");
    put_u32(per);
    put("\n");
}

int main(void)
{
    int i;
    UART0_BAUDDIV = 16;
    UART0_CTRL = 1; /* TX */
    SYST_RVR = 0xFFFFFFu;
    SYST_CVR = 0;
    SYST_CSR = 5; /* enable, processor clock */
    sl_fixed_coef_default(&coef);
    for (i = 0; i < N; i++) sl_fixed_reset(&st, i);
    for (i = 0; i < 50; i++) op_fixed_mag((uint32_t)i); /* initialised, references learned */
    put("suitlink cortex-m3 cost, instructions per operation\n");
    report("calibration_2000", op_known, op_none, 50);
    report("fixed_step_17_9axis", op_fixed_mag, op_inputs, 20);
    report("fixed_step_17_6axis", op_fixed_6, op_inputs, 20);
    report("raw_frame_encode_17", op_encode, op_encode_base, 50);
    sl_decoder_init(&dec);
    frame_len = encode_frame(1);
    report("raw_frame_decode_17", op_decode, op_encode_base, 50);
    put("sink ");
    put_u32(sink & 1u);
    put("\ndone\n");
    return 0;
}
