/* The fixed-point orientation filter: fusion/ekf_fixed.py in C99, bit for bit. Integers only
 * (int32 state words, int64 products), no FPU, no division by a variable in the hot path other
 * than the gain's rounding division, no allocation, no global state.
 *
 * Q formats (value = integer / 2^n), as in fusion/ekf_fixed.py:
 *   q Q1.30 (w x y z, sensor -> ENU); bias and rates Q6.25 rad/s; acc Q5.26 g; mag Q13.18 µT;
 *   field norm reference Q15.16 µT; sine of dip Q1.30; P Q16.15 over an error state in units of
 *   2^-10 rad (angle) and 2^-13 rad/s (bias); S and R Q8.23; gains Q16.15; dt Q0.31 s; timers µs.
 * Every right shift rounds half up (on any compiler: the shifts are written to be portable, not
 * left to the implementation-defined shift of a negative value); divisions round to nearest.
 *
 * State is structure-of-arrays over n sensors, in arrays the caller owns (static arrays on a
 * router, numpy arrays on the host). A word is sl_fx_word: int64_t by default (the host binding
 * works on the Python twin's arrays in place), int32_t with -DSL_FIXED_STATE_INT32 (a
 * microcontroller: every word fits; the two timers saturate at INT32_MAX there, after 35 minutes
 * of stillness, where the host's keep counting; nothing else differs). */
#ifndef SUITLINK_EKF_FIXED_H
#define SUITLINK_EKF_FIXED_H

#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

#ifdef SL_FIXED_STATE_INT32
typedef int32_t sl_fx_word;
#else
typedef int64_t sl_fx_word;
#endif

/* Every number the filter uses, as integers (fusion/ekf_fixed.py FixedCoefficients derives them
 * from the float tuning once; a firmware port takes these numbers, not the floats). */
typedef struct {
    int64_t acc_lsb_q26, gyr_lsb_q25, mag_lsb_q18;
    int64_t gyr_var_q50, bias_var_q56;
    int64_t acc_noise_q30, acc_dynamic_gain_q30, acc_rate_gain_q30, acc_reject_q30;
    int64_t acc_tau_us, sigma_max_q30;
    int64_t mag_noise_q30, mag_norm_tol_q30, mag_dip_tol_q30, mag_tau_us, mag_accept_us;
    int64_t rest_gyr_sq_q30, rest_acc_q30, rest_us, rest_var_q23;
    int64_t init_angle_var_q15, init_bias_var_q15, max_angle_var_q15, max_bias_var_q15;
    int64_t mag_cal_noise_q30, mag_rate_gain_q30; /* a calibrated magnetometer's heading σ */
    int64_t tilt_var_q34; /* the tilt's process noise per (rad/s)^2 of rate, Q14 of (2^-10 rad)^2 s */
} sl_fixed_coef;

/* The coefficients of the default tuning (fusion/ekf.py EkfParams()) for the default scales
 * (±16 g, ±2000 °/s, ±4900 µT over int16), as fusion/ekf_fixed.py derives them. */
void sl_fixed_coef_default(sl_fixed_coef *c);

typedef struct {
    sl_fx_word (*q)[4];        /* Q1.30 */
    sl_fx_word (*bias)[3];     /* Q6.25 rad/s */
    sl_fx_word (*p)[36];       /* Q16.15, row-major 6 x 6 */
    sl_fx_word (*acc_lp)[3];   /* Q5.26 g, earth frame */
    sl_fx_word *mag_norm_ref;  /* Q15.16 µT */
    sl_fx_word *mag_dip_ref;   /* Q1.30 */
    sl_fx_word *mag_disturbed_us;
    sl_fx_word *rest_us;
    sl_fx_word (*q_carry)[6];  /* Q30 residue of process noise not yet in P */
    uint8_t *initialised, *mag_ref_known, *mag_disturbed, *at_rest; /* 0 or 1 */
    /* 0 or 1 per sensor, read only: its magnetometer is calibrated (trusted more at rest, less
     * in motion); NULL: none is */
    const uint8_t *mag_calibrated;
} sl_fixed_state;

/* Put sensor i in its power-on state (not initialised, q identity, everything else zero). */
void sl_fixed_reset(sl_fixed_state *s, int i);

/* Sensor i's magnetometer was just calibrated (or its calibration cleared): the field reference
 * is forgotten and the heading's variance, only the heading's, opened to its cap (P's angle
 * block projected off earth-up, T P Tᵀ + cap u uᵀ, T = I − u uᵀ); bit for bit the Python
 * twin's EkfFixed.relearn_field. */
void sl_fixed_relearn(const sl_fixed_coef *c, sl_fixed_state *s, int i);

/* One sample of int16 counts for n sensors: gyr, acc, mag are n x 3 (mag NULL: no
 * magnetometer this sample); dt_us in 1..999999. Returns 0, or -1 if dt_us is out of range
 * (nothing is changed then). */
int sl_fixed_step(const sl_fixed_coef *c, sl_fixed_state *s, int n, const int16_t *gyr,
                  const int16_t *acc, const int16_t *mag, int32_t dt_us);

/* The integer arithmetic, exported for tests and for ports that reuse it. */
int64_t sl_fx_rshift(int64_t x, int n);
int64_t sl_fx_inv_sqrt_q30(int64_t x);
int64_t sl_fx_sqrt_wide_q30(int64_t x);
int64_t sl_fx_atan2_q30(int64_t y, int64_t x);
int64_t sl_fx_div_round(int64_t a, int64_t b);

#ifdef __cplusplus
}
#endif
#endif
