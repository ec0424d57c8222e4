/* The C core timed alone (no Python): one 17-sensor step of each filter and the decode of one
 * 17-sensor RAW_FRAME, best of several runs, in ns. With an argument ("ekf", "fixed" or
 * "decode") it runs that operation `count` times and nothing else, for valgrind --tool=callgrind
 * to count its instructions. Build: see benchmarks/native_core.py. */
#define _POSIX_C_SOURCE 199309L
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "suitlink/ekf.h"
#include "suitlink/ekf_fixed.h"
#include "suitlink/frame.h"
#include "suitlink/messages.h"

#define N 17
#define STEPS 2000

static double now(void)
{
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (double)t.tv_sec + 1e-9 * (double)t.tv_nsec;
}

static double gyr[STEPS][N][3], acc[STEPS][N][3], mag[STEPS][N][3];
static int16_t gc[STEPS][N][3], ac[STEPS][N][3], mc[STEPS][N][3];

static void inputs(void)
{
    int k, i, j;
    for (k = 0; k < STEPS; k++) {
        for (i = 0; i < N; i++) {
            double t = k * 1e-3 + i * 0.37;
            double w[3] = {sin(t), cos(0.7 * t), 0.5 * sin(0.3 * t)};
            double a[3] = {0.3 * sin(t), 0.2 * cos(t), 9.80665};
            double m[3] = {20 * cos(0.1 * t), 20 * sin(0.1 * t), -40};
            for (j = 0; j < 3; j++) {
                gyr[k][i][j] = w[j];
                acc[k][i][j] = a[j];
                mag[k][i][j] = m[j];
                gc[k][i][j] = (int16_t)lrint(w[j] / (2000.0 / 32768 * 3.14159265358979 / 180));
                ac[k][i][j] = (int16_t)lrint(a[j] / 9.80665 / (16.0 / 32768));
                mc[k][i][j] = (int16_t)lrint(m[j] / (4900.0 / 32768));
            }
        }
    }
}

static double q[N][4], bias[N][3], p[N][36], nref[N], dref[N], dist[N], rest[N], lp[N][3], age[N];
static uint8_t init_[N], known[N], disturbed[N], at_rest[N], reacq[N], cal[N];
static sl_fx_word fq[N][4], fb[N][3], fp[N][36], flp[N][3], fn[N], fd[N], fdu[N], fru[N], fc[N][6];
static uint8_t fi[N], fk[N], fdi[N], fr[N];

static void frame_cb(void *ctx, const sl_header *h, const uint8_t *payload, size_t len, size_t w)
{
    sl_raw_entry e[32];
    uint32_t mask;
    (void)h;
    (void)w;
    *(long *)ctx += sl_raw_decode(payload, len, &mask, e);
}

int main(int argc, char **argv)
{
    sl_ekf_params prm;
    sl_ekf_state s = {q, bias, p, init_, nref, dref, known, dist, rest, lp, disturbed, at_rest, reacq,
                      age};
    sl_fixed_coef c;
    sl_fixed_state fs = {fq, fb, fp, flp, fn, fd, fdu, fru, fc, fi, fk, fdi, fr, NULL};
    static uint8_t stream[1 << 20];
    static sl_decoder dec;
    size_t len = 0, frame_len = 0;
    long got = 0;
    int k, i, rep, count = argc > 2 ? atoi(argv[2]) : 1000;
    double best;
    sl_ekf_params_default(&prm);
    sl_fixed_coef_default(&c);
    inputs();
    for (i = 0; i < N; i++) {
        q[i][0] = 1;
        fq[i][0] = 1 << 30;
    }
    /* a stream of 17-sensor RAW_FRAMEs */
    for (k = 0; len + SL_MAX_ENCODED < sizeof stream; k++) {
        sl_raw_entry e[N];
        uint8_t payload[SL_MAX_PAYLOAD];
        sl_header h = {SL_PROTOCOL_VERSION, SL_RAW_FRAME, 0, 0, 0, 0};
        size_t pl;
        for (i = 0; i < N; i++) {
            memcpy(e[i].acc, ac[k % STEPS][i], sizeof e[i].acc);
            memcpy(e[i].gyr, gc[k % STEPS][i], sizeof e[i].gyr);
            memcpy(e[i].mag, mc[k % STEPS][i], sizeof e[i].mag);
            e[i].status = 0;
        }
        h.seq = (uint16_t)k;
        h.time_us = (uint32_t)(k * 1000);
        pl = sl_raw_encode((1u << N) - 1u, e, payload);
        frame_len = sl_frame_encode(&h, payload, pl, stream + len);
        len += frame_len;
    }
    sl_decoder_init(&dec);
    if (argc > 1) { /* one operation only, for callgrind */
        if (!strcmp(argv[1], "ekf")) {
            for (k = 0; k < count; k++)
                sl_ekf_step(&prm, &s, N, gyr[k % STEPS][0], acc[k % STEPS][0], mag[k % STEPS][0],
                            1e-3, NULL, cal);
        } else if (!strcmp(argv[1], "fixed")) {
            for (k = 0; k < count; k++)
                sl_fixed_step(&c, &fs, N, gc[k % STEPS][0], ac[k % STEPS][0], mc[k % STEPS][0], 1000);
        } else if (!strcmp(argv[1], "decode")) {
            for (k = 0; k < count; k++) {
                size_t at = ((size_t)k * frame_len) % (len - frame_len);
                at -= at % frame_len;
                sl_decoder_feed(&dec, stream + at, frame_len, frame_cb, &got);
            }
        } else if (strcmp(argv[1], "none")) {
            fprintf(stderr, "unknown operation %s\n", argv[1]);
            return 2;
        }
        printf("%ld\n", got);
        return 0;
    }
    best = 1e9;
    for (rep = 0; rep < 5; rep++) {
        double t0 = now();
        for (k = 0; k < STEPS; k++)
            sl_ekf_step(&prm, &s, N, gyr[k][0], acc[k][0], mag[k][0], 1e-3, NULL, cal);
        best = fmin(best, (now() - t0) / STEPS);
    }
    printf("float_step_ns %.0f\n", best * 1e9);
    best = 1e9;
    for (rep = 0; rep < 5; rep++) {
        double t0 = now();
        for (k = 0; k < STEPS; k++)
            sl_fixed_step(&c, &fs, N, gc[k][0], ac[k][0], mc[k][0], 1000);
        best = fmin(best, (now() - t0) / STEPS);
    }
    printf("fixed_step_ns %.0f\n", best * 1e9);
    best = 1e9;
    for (rep = 0; rep < 5; rep++) {
        double t0 = now();
        got = 0;
        sl_decoder_feed(&dec, stream, len, frame_cb, &got);
        best = fmin(best, (now() - t0) / (double)(len / frame_len));
    }
    printf("decode_frame_ns %.1f\n", best * 1e9);
    printf("frames %ld frame_bytes %zu\n", got / N, frame_len);
    return 0;
}
