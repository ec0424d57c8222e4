/* The float orientation filter: one step of fusion/ekf.py's multiplicative EKF for n sensors
 * in C99 doubles, for the host (the router runs ekf_fixed.h). Same algorithm, same order of
 * updates, same handling of non-finite samples, saturation and re-acquisition; results agree
 * with the Python reference to rounding (the tests hold them to 1e-12 relative).
 *
 * State is structure-of-arrays in caller-owned arrays (the Python state's numpy arrays, used in
 * place). Needs <math.h> (sqrt, hypot, atan2). No allocation, no global state. */
#ifndef SUITLINK_EKF_H
#define SUITLINK_EKF_H

#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

/* fusion/ekf.py EkfParams, in the same units */
typedef struct {
    double gyr_noise_rad_s, bias_walk_rad_s2, acc_noise, acc_dynamic_gain, acc_rate_gain_s;
    double acc_reject, sigma_max, acc_lowpass_tau_s, mag_heading_noise_rad;
    double mag_calibrated_scale, mag_norm_tol, mag_dip_sin_tol, mag_ref_tau_s;
    double mag_accept_after_s, rest_gyr_rad_s, rest_acc_m_s2, rest_time_s;
    double rest_bias_noise_rad_s, init_angle_rad, init_bias_rad_s, max_angle_var, max_bias_var;
    double reacquire_acc_tol, reacquire_rate_rad_s, mag_rate_gain_s, tilt_rate_noise;
    /* derived: the squares of gyr_noise_rad_s, bias_walk_rad_s2, rest_bias_noise_rad_s,
     * init_angle_rad and init_bias_rad_s (sl_ekf_params_derive fills them) */
    double gyr_var, bias_var, rest_var, init_angle_var, init_bias_var;
} sl_ekf_params;

/* The defaults of fusion/ekf.py EkfParams(), derived values included. */
void sl_ekf_params_default(sl_ekf_params *p);
void sl_ekf_params_derive(sl_ekf_params *p);

typedef struct {
    double (*q)[4];            /* sensor -> ENU, w x y z */
    double (*bias)[3];         /* rad/s */
    double (*p)[36];           /* 6 x 6 row-major over [dtheta, db] */
    uint8_t *initialised;
    double *mag_norm_ref, *mag_dip_ref;
    uint8_t *mag_ref_known;
    double *mag_disturbed_s, *rest_s;
    double (*acc_lp_earth)[3]; /* m/s^2 */
    uint8_t *mag_disturbed, *at_rest, *reacquire;
    double *acc_lp_age_s;      /* s the low-pass has averaged since a re-acquisition (to tau) */
} sl_ekf_state;

#define SL_GRAVITY_M_S2 9.80665

/* One sample for n sensors: gyr rad/s, acc m/s^2, mag any unit (NULL: 6-axis), each n x 3;
 * rows with a non-finite value are skipped for that sensor kind. saturated (n, or NULL) marks
 * samples at full scale; mag_calibrated (n, or NULL) the sensors whose magnetometer is
 * calibrated. Returns 0, or -1 if dt_s is not > 0 (nothing changed). */
int sl_ekf_step(const sl_ekf_params *p, sl_ekf_state *s, int n, const double *gyr,
                const double *acc, const double *mag, double dt_s, const uint8_t *saturated,
                const uint8_t *mag_calibrated);

#ifdef __cplusplus
}
#endif
#endif
