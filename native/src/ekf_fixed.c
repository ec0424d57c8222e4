#include "suitlink/ekf_fixed.h"

#include <string.h>

#define ONE ((int64_t)1 << 30)
#define PI_Q30 ((int64_t)3373259426)      /* round(pi 2^30) */
#define HALF_PI_Q30 ((int64_t)1686629713) /* round(pi/2 2^30) */
#define ANGLE_UNIT_BITS 10
#define BIAS_UNIT_BITS 13

typedef int64_t i64;

/* floor(x / 2^n) without relying on how the compiler shifts a negative value */
static i64 asr(i64 x, int n) { return x < 0 ? ~(~x >> n) : x >> n; }

/* x * 2^n for n >= 0 (a left shift of a negative value is undefined in C) */
static i64 lsl(i64 x, int n) { return x * ((i64)1 << n); }

i64 sl_fx_rshift(i64 x, int n)
{
    if (n <= 0) {
        return lsl(x, -n);
    }
    return asr(x + ((i64)1 << (n - 1)), n);
}

#define RS sl_fx_rshift

static i64 mul_shift(i64 a, i64 b, int n) { return RS(a * b, n); }

/* (a b) >> 30 rounded, for 0 <= a < 2^31 and b >= 0 whose product may exceed int64: b is split
 * at bit 30, exact wherever the result fits (fusion/fixed.py mul_shift_wide) */
static i64 mul_shift_wide(i64 a, i64 b) { return a * (b >> 30) + RS(a * (b & (ONE - 1)), 30); }

static i64 abs64(i64 x) { return x < 0 ? -x : x; }
static i64 min64(i64 a, i64 b) { return a < b ? a : b; }
static i64 max64(i64 a, i64 b) { return a > b ? a : b; }
static i64 clip64(i64 x, i64 lo, i64 hi) { return x < lo ? lo : x > hi ? hi : x; }

i64 sl_fx_div_round(i64 a, i64 b)
{
    i64 q = (abs64(a) + abs64(b) / 2) / abs64(b);
    return ((a < 0) != (b < 0)) ? -q : q;
}

#define DIVR sl_fx_div_round

static int bit_length(i64 x) /* significant bits of x > 0, by halving (as a CLZ would give) */
{
    int n = 1, step;
    for (step = 32; step > 0; step >>= 1) {
        if ((x >> step) > 0) {
            x >>= step;
            n += step;
        }
    }
    return n;
}

/* rounded right shift by n >= 0 (n = 0: unchanged) */
static i64 rshift_var(i64 x, int n) { return n > 0 ? asr(x + ((i64)1 << (n - 1)), n) : x; }

i64 sl_fx_inv_sqrt_q30(i64 x)
{
    int k, half, it;
    i64 m, y;
    if (x <= 0) {
        return 0;
    }
    k = 32 - bit_length(x);
    k -= (int)((unsigned)k & 1u); /* even shift: x 2^k in [2^30, 2^32) */
    m = k >= 0 ? x << k : x >> -k;
    /* start through (1, 1), (2, 1/sqrt 2) and (4, 1/2); then Newton-Raphson y(3 - m y^2)/2 */
    y = m < ((i64)2 << 30) ? 1388233523 - mul_shift(314491699, m, 30)
                           : 981629338 - mul_shift(111189606, m, 30);
    for (it = 0; it < 4; it++) {
        i64 y2 = mul_shift(y, y, 30);
        i64 t = mul_shift(m, y2, 30);
        y = mul_shift(y, 3 * ONE - t, 31);
    }
    half = k / 2; /* k is even */
    return half >= 0 ? lsl(y, half) : rshift_var(y, -half);
}

static i64 sqrt_q30(i64 x) { return mul_shift(x, sl_fx_inv_sqrt_q30(x), 30); }

i64 sl_fx_sqrt_wide_q30(i64 x)
{
    int over = bit_length(max64(x, 1)) - 36, s;
    if (over < 0) {
        over = 0;
    }
    s = (over + 1) >> 1;
    return lsl(sqrt_q30(rshift_var(x, 2 * s)), s);
}

/* atan(t) ~ t sum c_k t^2k on [0, 1], Q30 (fusion/fixed.py) */
static const i64 ATAN_Q30[7] = {1073738163, -357760146, 212850988, -142745074,
                                86718439,   -37165329,  7678650};

i64 sl_fx_atan2_q30(i64 y, i64 x)
{
    i64 ax = abs64(x), ay = abs64(y), num, den, t, t2, acc, a;
    int swap = ay > ax, i;
    num = swap ? ax : ay;
    den = swap ? ay : ax;
    t = den > 0 ? DIVR(lsl(num, 30), den) : 0;
    t2 = mul_shift(t, t, 30);
    acc = ATAN_Q30[6];
    for (i = 5; i >= 0; i--) {
        acc = mul_shift(acc, t2, 30) + ATAN_Q30[i];
    }
    a = mul_shift(acc, t, 30);
    if (swap) a = HALF_PI_Q30 - a;
    if (x < 0) a = PI_Q30 - a;
    return y < 0 ? -a : a;
}

/* -- small vector algebra on one sensor --------------------------------------------------- */

static void qmul(const i64 a[4], const i64 b[4], i64 out[4])
{
    i64 r[4];
    r[0] = RS(a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3], 30);
    r[1] = RS(a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2], 30);
    r[2] = RS(a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1], 30);
    r[3] = RS(a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0], 30);
    memcpy(out, r, sizeof r);
}

static void unit4(i64 v[4]) /* also the quaternion renormalisation */
{
    i64 n2 = RS(v[0] * v[0] + v[1] * v[1] + v[2] * v[2] + v[3] * v[3], 30);
    i64 inv = sl_fx_inv_sqrt_q30(n2);
    int i;
    for (i = 0; i < 4; i++) v[i] = mul_shift(v[i], inv, 30);
}

static void unit3(i64 v[3]) /* v / |v| for three Q30 components below 4 (as _unit4) */
{
    i64 n2 = RS(v[0] * v[0] + v[1] * v[1] + v[2] * v[2], 30);
    i64 inv = sl_fx_inv_sqrt_q30(n2);
    int i;
    for (i = 0; i < 3; i++) v[i] = mul_shift(v[i], inv, 30);
}

static void matrix(const i64 q[4], i64 r[3][3])
{
    i64 w = q[0], x = q[1], y = q[2], z = q[3];
#define PR(a, b) RS((a) * (b), 29)
    r[0][0] = ONE - PR(y, y) - PR(z, z);
    r[0][1] = PR(x, y) - PR(w, z);
    r[0][2] = PR(x, z) + PR(w, y);
    r[1][0] = PR(x, y) + PR(w, z);
    r[1][1] = ONE - PR(x, x) - PR(z, z);
    r[1][2] = PR(y, z) - PR(w, x);
    r[2][0] = PR(x, z) - PR(w, y);
    r[2][1] = PR(y, z) + PR(w, x);
    r[2][2] = ONE - PR(x, x) - PR(y, y);
#undef PR
}

static void apply(i64 r[3][3], const i64 v[3], i64 out[3])
{
    i64 o[3];
    int i;
    for (i = 0; i < 3; i++) o[i] = RS(r[i][0] * v[0] + r[i][1] * v[1] + r[i][2] * v[2], 30);
    memcpy(out, o, sizeof o);
}

static void apply_t(i64 r[3][3], const i64 v[3], i64 out[3])
{
    i64 o[3];
    int i;
    for (i = 0; i < 3; i++) o[i] = RS(r[0][i] * v[0] + r[1][i] * v[1] + r[2][i] * v[2], 30);
    memcpy(out, o, sizeof o);
}

static void cross(const i64 a[3], const i64 b[3], int n, i64 out[3])
{
    i64 o[3];
    o[0] = RS(a[1] * b[2] - a[2] * b[1], n);
    o[1] = RS(a[2] * b[0] - a[0] * b[2], n);
    o[2] = RS(a[0] * b[1] - a[1] * b[0], n);
    memcpy(out, o, sizeof o);
}

static void unit_q(const i64 v[3], int q_in, i64 out[3]) /* v / |v| in Q30 */
{
    i64 n2 = RS(v[0] * v[0] + v[1] * v[1] + v[2] * v[2], 2 * q_in - 30);
    i64 inv = sl_fx_inv_sqrt_q30(n2);
    int i;
    for (i = 0; i < 3; i++) out[i] = RS(v[i] * inv, q_in);
}

static void from_matrix(i64 r[3][3], i64 q[4]) /* Shepperd, w >= 0 */
{
    i64 tr = r[0][0] + r[1][1] + r[2][2], d[4], c[4];
    int best = 0, i;
    d[0] = tr;
    d[1] = r[0][0];
    d[2] = r[1][1];
    d[3] = r[2][2];
    for (i = 1; i < 4; i++) {
        if (d[i] > d[best]) best = i;
    }
    switch (best) {
    case 0:
        c[0] = ONE + tr; c[1] = r[2][1] - r[1][2]; c[2] = r[0][2] - r[2][0]; c[3] = r[1][0] - r[0][1];
        break;
    case 1:
        c[0] = r[2][1] - r[1][2]; c[1] = ONE + 2 * r[0][0] - tr; c[2] = r[0][1] + r[1][0];
        c[3] = r[0][2] + r[2][0];
        break;
    case 2:
        c[0] = r[0][2] - r[2][0]; c[1] = r[0][1] + r[1][0]; c[2] = ONE + 2 * r[1][1] - tr;
        c[3] = r[1][2] + r[2][1];
        break;
    default:
        c[0] = r[1][0] - r[0][1]; c[1] = r[0][2] + r[2][0]; c[2] = r[1][2] + r[2][1];
        c[3] = ONE + 2 * r[2][2] - tr;
        break;
    }
    for (i = 0; i < 4; i++) q[i] = asr(c[i], 2);
    unit4(q);
    if (q[0] < 0) {
        for (i = 0; i < 4; i++) q[i] = -q[i];
    }
}

static void initial(const i64 acc[3], const i64 mag[3], i64 q[4])
{
    i64 up[3], m[3], east[4], north[3], r[3][3];
    int i;
    unit_q(acc, 26, up);
    unit_q(mag, 18, m);
    cross(m, up, 30, east);
    if (RS(east[0] * east[0] + east[1] * east[1] + east[2] * east[2], 30) < ((i64)1 << 10)) {
        i64 alt[3] = {0, 0, 0};
        if (abs64(up[1]) < (9 * ONE) / 10) alt[1] = ONE; else alt[0] = ONE;
        cross(alt, up, 30, east);
    }
    unit3(east);
    cross(up, east, 30, north);
    for (i = 0; i < 3; i++) {
        r[0][i] = east[i];
        r[1][i] = north[i];
        r[2][i] = up[i];
    }
    from_matrix(r, q);
}

static i64 sat32(i64 x) { return x > INT32_MAX ? INT32_MAX : x < INT32_MIN ? INT32_MIN : x; }

static sl_fx_word word(i64 x)
{
#ifdef SL_FIXED_STATE_INT32
    return (sl_fx_word)sat32(x);
#else
    return x;
#endif
}

/* One scalar measurement: h (Q30 per state unit), innovation y (Q30), variance r (Q23). With
 * about (a sensor-frame axis, Q30) the gain only rotates about that axis and leaves the bias
 * alone (the heading); with level it never rotates about that axis (the inclination). Either
 * way P takes the Joseph form. */
static void update(i64 p[36], i64 dx[6], const i64 h[6], i64 y, i64 r, const i64 *about,
                   const i64 *level)
{
    i64 ph[6], k[6], kk[6], kp[36], sk[6], ss = 0, hdx = 0, innov;
    int i, j, nz[6], nnz = 0;
    for (j = 0; j < 6; j++) {
        if (h[j] != 0) nz[nnz++] = j; /* integer sums: leaving out zero terms changes nothing */
    }
    for (i = 0; i < 6; i++) {
        i64 acc = 0;
        for (j = 0; j < nnz; j++) acc += p[6 * i + nz[j]] * h[nz[j]];
        ph[i] = RS(acc, 30);
    }
    for (i = 0; i < 6; i++) ss += h[i] * ph[i];
    ss = max64(RS(ss, 22) + r, 1);
    for (i = 0; i < 6; i++) k[i] = DIVR(lsl(ph[i], 23), ss);
    for (i = 0; i < 6; i++) hdx += h[i] * dx[i];
    innov = y - RS(hdx, 15);
    if (about != NULL) {
        i64 proj = RS(about[0] * k[0] + about[1] * k[1] + about[2] * k[2], 30);
        for (i = 0; i < 3; i++) kk[i] = RS(about[i] * proj, 30);
        for (i = 3; i < 6; i++) kk[i] = 0;
    } else if (level != NULL) {
        i64 proj = RS(level[0] * k[0] + level[1] * k[1] + level[2] * k[2], 30);
        for (i = 0; i < 3; i++) kk[i] = k[i] - RS(level[i] * proj, 30);
        for (i = 3; i < 6; i++) kk[i] = k[i];
    } else {
        for (i = 0; i < 6; i++) dx[i] += RS(k[i] * innov, 30);
        for (i = 0; i < 6; i++) {
            for (j = 0; j < 6; j++) p[6 * i + j] -= RS(k[i] * ph[j], 15);
        }
        return;
    }
    for (i = 0; i < 6; i++) dx[i] += RS(kk[i] * innov, 30);
    for (i = 0; i < 6; i++) {
        for (j = 0; j < 6; j++) kp[6 * i + j] = RS(kk[i] * ph[j], 15);
    }
    for (i = 0; i < 6; i++) sk[i] = RS(ss * kk[i], 23);
    /* P - K ph^T - ph K^T + S K K^T */
    for (i = 0; i < 6; i++) {
        for (j = 0; j < 6; j++) {
            p[6 * i + j] = p[6 * i + j] - kp[6 * i + j] - kp[6 * j + i] + RS(sk[i] * kk[j], 15);
        }
    }
}

void sl_fixed_reset(sl_fixed_state *s, int i)
{
    int k;
    for (k = 0; k < 4; k++) s->q[i][k] = k == 0 ? (sl_fx_word)ONE : 0;
    for (k = 0; k < 3; k++) s->bias[i][k] = s->acc_lp[i][k] = 0;
    for (k = 0; k < 36; k++) s->p[i][k] = 0;
    for (k = 0; k < 6; k++) s->q_carry[i][k] = 0;
    s->mag_norm_ref[i] = s->mag_dip_ref[i] = s->mag_disturbed_us[i] = s->rest_us[i] = 0;
    s->initialised[i] = s->mag_ref_known[i] = s->mag_disturbed[i] = s->at_rest[i] = 0;
}

/* The heading update of one sensor (fusion/ekf_fixed.py EkfFixed._heading). */
void sl_fixed_relearn(const sl_fixed_coef *c, sl_fixed_state *s, int i)
{
    i64 q[4], r[3][3], uu[3][3], t[3][3], tp[3][3], aa[3][3], ab[3][3];
    int a, b, j;
    for (a = 0; a < 4; a++) q[a] = s->q[i][a];
    matrix(q, r); /* its last row: earth-up in the sensor frame */
    for (a = 0; a < 3; a++) {
        for (b = 0; b < 3; b++) {
            uu[a][b] = RS(r[2][a] * r[2][b], 30);
            t[a][b] = (a == b ? ONE : 0) - uu[a][b];
        }
    }
    for (a = 0; a < 3; a++) { /* T P_aa, T P_ab: each sum of three products, then one shift */
        for (b = 0; b < 3; b++) {
            i64 sa = 0, sb = 0;
            for (j = 0; j < 3; j++) {
                sa += t[a][j] * (i64)s->p[i][6 * j + b];
                sb += t[a][j] * (i64)s->p[i][6 * j + 3 + b];
            }
            tp[a][b] = RS(sa, 30);
            ab[a][b] = RS(sb, 30);
        }
    }
    for (a = 0; a < 3; a++) { /* (T P_aa) Tᵀ + cap u uᵀ */
        for (b = 0; b < 3; b++) {
            i64 sum = 0;
            for (j = 0; j < 3; j++) sum += tp[a][j] * t[b][j];
            aa[a][b] = RS(sum, 30) + mul_shift(c->max_angle_var_q15, uu[a][b], 30);
        }
    }
    for (a = 0; a < 3; a++) {
        for (b = 0; b < 3; b++) {
            s->p[i][6 * a + b] = word(RS(aa[a][b] + aa[b][a], 1)); /* symmetric again */
            s->p[i][6 * a + 3 + b] = word(ab[a][b]);
            s->p[i][6 * (3 + b) + a] = word(ab[a][b]);
        }
    }
    s->mag_ref_known[i] = 0;
    s->mag_disturbed_us[i] = 0;
}

static void heading(const sl_fixed_coef *c, sl_fixed_state *s, int i, const i64 mag[3],
                    i64 rot[3][3], const i64 up_s[3], int live, i64 dt, i64 w_norm, i64 p[36],
                    i64 dx[6])
{
    i64 m2 = RS(mag[0] * mag[0] + mag[1] * mag[1] + mag[2] * mag[2], 6), inv, norm16, m_e[3];
    i64 dip, ratio, alpha, norm_ref = s->mag_norm_ref[i], dip_ref = s->mag_dip_ref[i];
    i64 dist_us = s->mag_disturbed_us[i], h2, horiz16, psi, h[6], ratio_nh, ratio_cap, sig, noise;
    int ok = live && m2 > 0, known = s->mag_ref_known[i], disturbed, accept_new, learn, use, j;
    inv = sl_fx_inv_sqrt_q30(max64(m2, 1));
    norm16 = DIVR((i64)1 << 46, max64(inv, 1));
    apply(rot, mag, m_e);
    dip = -RS(m_e[2] * inv, 18);
    ratio = DIVR(lsl(norm16, 30), max64(norm_ref, 1));
    disturbed = known && (abs64(ratio - ONE) > c->mag_norm_tol_q30 ||
                          abs64(dip - dip_ref) > c->mag_dip_tol_q30);
    dist_us = ok && disturbed ? dist_us + dt : 0;
#ifdef SL_FIXED_STATE_INT32
    dist_us = min64(dist_us, INT32_MAX);
#endif
    accept_new = dist_us > c->mag_accept_us;
    alpha = min64(ONE, DIVR(lsl(dt, 30), c->mag_tau_us));
    learn = ok && (!known || !disturbed);
    if (!known && ok) {
        norm_ref = norm16;
        dip_ref = dip;
    } else if (learn) {
        norm_ref += RS((norm16 - norm_ref) * alpha, 30);
        dip_ref += RS((dip - dip_ref) * alpha, 30);
    }
    if (accept_new) {
        norm_ref = norm16;
        dip_ref = dip;
        dist_us = 0;
    }
    s->mag_norm_ref[i] = word(norm_ref);
    s->mag_dip_ref[i] = word(dip_ref);
    s->mag_disturbed_us[i] = word(dist_us);
    s->mag_ref_known[i] = (uint8_t)(known || ok);
    s->mag_disturbed[i] = (uint8_t)(disturbed && !accept_new);
    use = ok && !s->mag_disturbed[i];
    h2 = RS(m_e[0] * m_e[0] + m_e[1] * m_e[1], 6);
    horiz16 = DIVR((i64)1 << 46, max64(sl_fx_inv_sqrt_q30(max64(h2, 1)), 1));
    use = use && horiz16 * 20 > norm16;
    if (!use) {
        return;
    }
    psi = sl_fx_atan2_q30(m_e[0], m_e[1]);
    for (j = 0; j < 3; j++) {
        h[j] = -RS(up_s[j], ANGLE_UNIT_BITS);
        h[3 + j] = 0;
    }
    ratio_nh = DIVR(lsl(norm16, 30), max64(horiz16, 1));
    /* a calibrated magnetometer's σ: small at rest, growing with the rate (capped first) */
    noise = s->mag_calibrated != NULL && s->mag_calibrated[i]
                ? min64(c->mag_cal_noise_q30 + mul_shift_wide(c->mag_rate_gain_q30, w_norm),
                        c->sigma_max_q30)
                : c->mag_noise_q30;
    ratio_cap = lsl(c->sigma_max_q30, 30) / max64(noise, 1) + 1;
    sig = min64(mul_shift(noise, min64(ratio_nh, ratio_cap), 30), c->sigma_max_q30);
    update(p, dx, h, -psi, RS(sig * sig, 37), up_s, NULL);
}

int sl_fixed_step(const sl_fixed_coef *c, sl_fixed_state *s, int n, const int16_t *gyr_counts,
                  const int16_t *acc_counts, const int16_t *mag_counts, int32_t dt_us)
{
    const i64 dt = dt_us;
    i64 dt_q31, k_lp = 0, qn[6], hi[6];
    int i, j, l;
    if (dt_us < 1 || dt_us > 999999) {
        return -1;
    }
    dt_q31 = (dt * ((i64)1 << 31) + 500000) / 1000000;
    if (c->acc_tau_us > 0) {
        k_lp = min64(ONE, DIVR(lsl(dt, 30), c->acc_tau_us));
    }
    /* process noise per step, floor((var dt) / 2^31) without an int64 overflow at long dt */
    for (j = 0; j < 6; j++) {
        i64 var = j < 3 ? c->gyr_var_q50 : c->bias_var_q56;
        qn[j] = (var >> 31) * dt_q31 + (((var & 0x7FFFFFFF) * dt_q31) >> 31);
        hi[j] = j < 3 ? c->max_angle_var_q15 : c->max_bias_var_q15;
    }
    for (i = 0; i < n; i++) {
        i64 gyr[3], acc[3], mag[3], q[4], bias[3], p[36], lp[3], omega[3], dx[6] = {0};
        i64 rot[3][3], a_n2, a_norm, w2, w_norm, tmp[36], up_s[3];
        int acc_ok, live, use_acc, still;
        for (j = 0; j < 3; j++) {
            gyr[j] = gyr_counts[3 * i + j] * c->gyr_lsb_q25;
            acc[j] = acc_counts[3 * i + j] * c->acc_lsb_q26;
            mag[j] = mag_counts ? mag_counts[3 * i + j] * c->mag_lsb_q18 : 0;
        }
        a_n2 = RS(acc[0] * acc[0] + acc[1] * acc[1] + acc[2] * acc[2], 22);
        acc_ok = a_n2 > ONE / 100;
        if (!s->initialised[i] && acc_ok) {
            i64 m0[3] = {0, (i64)1 << 18, 0}, qi[4], ri[3][3], e[3];
            initial(acc, mag_counts ? mag : m0, qi);
            for (j = 0; j < 4; j++) s->q[i][j] = word(qi[j]);
            for (j = 0; j < 3; j++) s->bias[i][j] = 0;
            for (j = 0; j < 36; j++) s->p[i][j] = 0;
            for (j = 0; j < 3; j++) {
                s->p[i][7 * j] = word(c->init_angle_var_q15);
                s->p[i][7 * (3 + j)] = word(c->init_bias_var_q15);
            }
            matrix(qi, ri);
            apply(ri, acc, e);
            for (j = 0; j < 3; j++) s->acc_lp[i][j] = word(e[j]);
            s->initialised[i] = 1;
        }
        live = s->initialised[i];
        for (j = 0; j < 4; j++) q[j] = s->q[i][j];
        for (j = 0; j < 3; j++) bias[j] = s->bias[i][j];
        for (j = 0; j < 3; j++) lp[j] = s->acc_lp[i][j];
        for (j = 0; j < 36; j++) p[j] = s->p[i][j];

        /* -- 1. predict -------------------------------------------------------------------- */
        for (j = 0; j < 3; j++) omega[j] = gyr[j] - bias[j];
        if (live) {
            i64 inc[4], x2;
            /* clipped to +-0.25 (and w dt to +-0.5 rad: 50 rad/s at 100 Hz): a long period at a
             * high rate cannot take the products out of int64 (as fusion/ekf_fixed.py) */
            for (j = 0; j < 3; j++) {
                inc[1 + j] = clip64(RS(omega[j] * dt_q31, 27), -(ONE >> 2), ONE >> 2);
            }
            /* [1 - |v|^2/2, v (1 - |v|^2/6)]: the turn's angle right to the fifth order */
            x2 = RS(inc[1] * inc[1] + inc[2] * inc[2] + inc[3] * inc[3], 30);
            inc[0] = ONE - RS(x2, 1);
            for (j = 0; j < 3; j++) inc[1 + j] = mul_shift(inc[1 + j], ONE - x2 / 6, 30);
            qmul(q, inc, q);
            unit4(q);
        }
        {
            /* D = [-[wdt x], -dt 2^-3 I; 0, 0]: P + D P, then (P + D P) + (.) D^T. Only D's
             * non-zero terms are summed (exact in integers); its zero rows add RS(0) = 0. */
            i64 wdt[3], cb = -RS(dt_q31, 1 + 3), d3[3][3];
            for (j = 0; j < 3; j++) wdt[j] = clip64(RS(omega[j] * dt_q31, 26), -(ONE >> 1), ONE >> 1);
            d3[0][0] = 0;       d3[0][1] = wdt[2];  d3[0][2] = -wdt[1];
            d3[1][0] = -wdt[2]; d3[1][1] = 0;       d3[1][2] = wdt[0];
            d3[2][0] = wdt[1];  d3[2][1] = -wdt[0]; d3[2][2] = 0;
            memcpy(tmp, p, sizeof tmp);
            for (j = 0; j < 3; j++) {
                for (l = 0; l < 6; l++) {
                    i64 acc2 = d3[j][0] * p[l] + d3[j][1] * p[6 + l] + d3[j][2] * p[12 + l] +
                               cb * p[6 * (3 + j) + l];
                    tmp[6 * j + l] += RS(acc2, 30);
                }
            }
            memcpy(p, tmp, sizeof tmp);
            for (j = 0; j < 6; j++) {
                for (l = 0; l < 3; l++) {
                    i64 acc2 = tmp[6 * j] * d3[l][0] + tmp[6 * j + 1] * d3[l][1] +
                               tmp[6 * j + 2] * d3[l][2] + tmp[6 * j + 3 + l] * cb;
                    p[6 * j + l] += RS(acc2, 30);
                }
            }
        }
        for (j = 0; j < 6; j++) {
            i64 carry = (i64)s->q_carry[i][j] + qn[j], add = asr(carry, 15);
            s->q_carry[i][j] = word(carry - lsl(add, 15));
            p[7 * j] += add;
        }
        matrix(q, rot);
        w2 = RS(omega[0] * omega[0] + omega[1] * omega[1] + omega[2] * omega[2], 20);
        if (c->tilt_var_q34 > 0) {
            /* (k |w|)^2 dt (I - u u^T) on the tilt axes, u = earth-up in the sensor frame; the
             * variance capped at the angle's cap first, so the products stay in int64 */
            i64 var = min64(mul_shift_wide(c->tilt_var_q34, mul_shift_wide(dt_q31, w2)),
                            c->max_angle_var_q15);
            for (j = 0; j < 3; j++) {
                for (l = 0; l < 3; l++) {
                    i64 m = (j == l ? ONE : 0) - RS(rot[2][j] * rot[2][l], 30);
                    p[6 * j + l] += RS(var * m, 30);
                }
            }
        }

        /* -- 2. inclination ---------------------------------------------------------------- */
        a_norm = sl_fx_sqrt_wide_q30(a_n2);
        {
            i64 g_s[3], g_n2, g_inv, g_norm, z[3], sigma, r_acc, z_e[3], h[6];
            if (c->acc_tau_us > 0) {
                i64 a_e[3];
                apply(rot, acc, a_e);
                if (acc_ok && live) {
                    for (j = 0; j < 3; j++) lp[j] += RS((a_e[j] - lp[j]) * k_lp, 30);
                }
                apply_t(rot, lp, g_s);
            } else {
                memcpy(g_s, acc, sizeof g_s);
            }
            g_n2 = max64(RS(g_s[0] * g_s[0] + g_s[1] * g_s[1] + g_s[2] * g_s[2], 22), 1);
            g_inv = sl_fx_inv_sqrt_q30(g_n2);
            g_norm = DIVR((i64)1 << 60, max64(g_inv, 1));
            use_acc = acc_ok && live && abs64(g_norm - ONE) < c->acc_reject_q30;
            for (j = 0; j < 3; j++) z[j] = RS(g_s[j] * g_inv, 26);
            for (j = 0; j < 3; j++) up_s[j] = rot[2][j];
            w_norm = sl_fx_sqrt_wide_q30(w2);
            /* wide products: a saturated accelerometer (27 g) or gyroscope would leave int64 */
            sigma = c->acc_noise_q30 + mul_shift_wide(c->acc_dynamic_gain_q30, abs64(a_norm - ONE)) +
                    mul_shift_wide(c->acc_rate_gain_q30, w_norm);
            sigma = min64(sigma, c->sigma_max_q30);
            r_acc = RS(sigma * sigma, 37);
            if (use_acc) {
                apply(rot, z, z_e);
                for (j = 0; j < 3; j++) {
                    h[j] = -RS(rot[1][j], ANGLE_UNIT_BITS);
                    h[3 + j] = 0;
                }
                update(p, dx, h, z_e[0], r_acc, NULL, up_s);
                for (j = 0; j < 3; j++) h[j] = RS(rot[0][j], ANGLE_UNIT_BITS);
                update(p, dx, h, z_e[1], r_acc, NULL, up_s);
            }
        }

        /* -- 3. heading -------------------------------------------------------------------- */
        if (mag_counts) {
            heading(c, s, i, mag, rot, up_s, live, dt, w_norm, p, dx);
        }

        /* -- 4. rest ----------------------------------------------------------------------- */
        still = acc_ok && live && w2 < c->rest_gyr_sq_q30 && abs64(a_norm - ONE) < c->rest_acc_q30;
        {
            i64 rest = still ? (i64)s->rest_us[i] + dt : 0;
#ifdef SL_FIXED_STATE_INT32
            rest = min64(rest, INT32_MAX);
#endif
            s->rest_us[i] = word(rest);
            s->at_rest[i] = (uint8_t)(rest >= c->rest_us);
        }
        if (s->at_rest[i]) {
            for (j = 0; j < 3; j++) {
                i64 h[6] = {0, 0, 0, 0, 0, 0};
                h[3 + j] = ONE >> BIAS_UNIT_BITS;
                update(p, dx, h, lsl(gyr[j] - bias[j], 5), c->rest_var_q23, NULL, NULL);
            }
        }

        /* -- inject and tidy --------------------------------------------------------------- */
        if (c->acc_tau_us > 0) {
            i64 e[3], v[3], cr[3];
            for (j = 0; j < 3; j++) v[j] = lsl(dx[j], 30 - 15 - ANGLE_UNIT_BITS);
            apply(rot, v, e);
            cross(e, lp, 30, cr);
            for (j = 0; j < 3; j++) lp[j] += cr[j];
        }
        if (live) {
            i64 corr[4];
            corr[0] = ONE;
            for (j = 0; j < 3; j++) corr[1 + j] = lsl(dx[j], 30 - 15 - ANGLE_UNIT_BITS - 1);
            qmul(q, corr, q);
            unit4(q);
        }
        for (j = 0; j < 3; j++) {
            bias[j] = sat32(bias[j] + RS(dx[3 + j], 15 + BIAS_UNIT_BITS - 25));
        }
        for (j = 0; j < 6; j++) {
            for (l = j; l < 6; l++) {
                i64 v = sat32(RS(p[6 * j + l] + p[6 * l + j], 1));
                p[6 * j + l] = p[6 * l + j] = v;
            }
        }
        {
            /* a variance above its cap: its row and column scaled together (D P D, as
             * fusion/ekf_fixed.py), so P stays positive */
            i64 sc[6];
            int over = 0;
            for (j = 0; j < 6; j++) {
                int o = p[7 * j] > hi[j];
                sc[j] = o ? sl_fx_sqrt_wide_q30(DIVR(lsl(hi[j], 30), max64(p[7 * j], 1))) : ONE;
                over |= o;
            }
            if (over) {
                for (j = 0; j < 6; j++) {
                    for (l = 0; l < 6; l++) {
                        p[6 * j + l] = mul_shift(mul_shift(p[6 * j + l], sc[j], 30), sc[l], 30);
                    }
                }
            }
        }
        for (j = 0; j < 6; j++) p[7 * j] = p[7 * j] < 1 ? 1 : p[7 * j] > hi[j] ? hi[j] : p[7 * j];
        for (j = 0; j < 4; j++) s->q[i][j] = word(q[j]);
        for (j = 0; j < 3; j++) s->bias[i][j] = word(bias[j]);
        for (j = 0; j < 3; j++) s->acc_lp[i][j] = word(lp[j]);
        for (j = 0; j < 36; j++) s->p[i][j] = word(p[j]);
    }
    return 0;
}

void sl_fixed_coef_default(sl_fixed_coef *c)
{
#include "ekf_fixed_default.h"
}
