#include "suitlink/ekf.h"

#include <float.h>
#include <math.h>
#include <string.h>

/* The expressions follow fusion/ekf.py term by term and in its order of evaluation, so that
 * the two round alike; terms that are exact zeros or ones there are left out here. */

#define G SL_GRAVITY_M_S2

void sl_ekf_params_derive(sl_ekf_params *p)
{
    p->gyr_var = p->gyr_noise_rad_s * p->gyr_noise_rad_s;
    p->bias_var = p->bias_walk_rad_s2 * p->bias_walk_rad_s2;
    p->rest_var = p->rest_bias_noise_rad_s * p->rest_bias_noise_rad_s;
    p->init_angle_var = p->init_angle_rad * p->init_angle_rad;
    p->init_bias_var = p->init_bias_rad_s * p->init_bias_rad_s;
}

void sl_ekf_params_default(sl_ekf_params *p)
{
    const double deg = 3.14159265358979323846 / 180.0;
    p->gyr_noise_rad_s = 0.005;
    p->bias_walk_rad_s2 = 2e-5;
    p->acc_noise = 0.05;
    p->acc_dynamic_gain = 0.5;
    p->acc_rate_gain_s = 0.7;
    p->acc_reject = 0.25;
    p->sigma_max = 1.5;
    p->acc_lowpass_tau_s = 3.0;
    p->mag_heading_noise_rad = 1.0;
    p->mag_calibrated_scale = 0.1;
    p->mag_norm_tol = 0.08;
    p->mag_dip_sin_tol = 0.1;
    p->mag_ref_tau_s = 20.0;
    p->mag_accept_after_s = 60.0;
    p->rest_gyr_rad_s = 0.04;
    p->rest_acc_m_s2 = 0.4;
    p->rest_time_s = 1.0;
    p->rest_bias_noise_rad_s = 0.02;
    p->init_angle_rad = 10.0 * deg;
    p->init_bias_rad_s = 1.0 * deg;
    p->max_angle_var = 0.06;
    p->max_bias_var = 3.1e-4;
    p->reacquire_acc_tol = 0.05;
    p->reacquire_rate_rad_s = 3.0;
    p->mag_rate_gain_s = 1.0;
    p->tilt_rate_noise = 0.02;
    sl_ekf_params_derive(p);
}

static double norm3(const double v[3]) { return sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]); }

static int finite3(const double *v) { return isfinite(v[0]) && isfinite(v[1]) && isfinite(v[2]); }

static void cross(const double a[3], const double b[3], double o[3])
{
    double r0 = a[1] * b[2] - a[2] * b[1], r1 = a[2] * b[0] - a[0] * b[2];
    double r2 = a[0] * b[1] - a[1] * b[0];
    o[0] = r0;
    o[1] = r1;
    o[2] = r2;
}

/* q (x) [1, v], then normalised */
/* q <- normalise(q (x) [c, v]): c = 1 for a first-order increment (the correction) */
static void mul_increment_normalise(double q[4], double c, const double v[3])
{
    double r[4], n;
    int i;
    r[0] = q[0] * c + ((-q[1] * v[0] + -q[2] * v[1]) + -q[3] * v[2]);
    r[1] = q[1] * c + ((q[0] * v[0] + -q[3] * v[1]) + q[2] * v[2]);
    r[2] = q[2] * c + ((q[3] * v[0] + q[0] * v[1]) + -q[1] * v[2]);
    r[3] = q[3] * c + ((-q[2] * v[0] + q[1] * v[1]) + q[0] * v[2]);
    n = sqrt(r[0] * r[0] + r[1] * r[1] + r[2] * r[2] + r[3] * r[3]);
    for (i = 0; i < 4; i++) q[i] = r[i] / n;
}

/* q <- normalise(q (x) [1 - |v|^2/2, v (1 - |v|^2/6)]), v = w dt/2: the predict step's turn, its
 * angle right to the fifth order (fusion/ekf.py _turn) */
static void turn_normalise(double q[4], const double v[3])
{
    double w[3], x2 = (v[0] * v[0] + v[1] * v[1]) + v[2] * v[2];
    int i;
    for (i = 0; i < 3; i++) w[i] = v[i] * (1.0 - x2 / 6.0);
    mul_increment_normalise(q, 1.0 - 0.5 * x2, w);
}

static void matrix(const double q[4], double r[3][3])
{
    double w = q[0], x = q[1], y = q[2], z = q[3];
    r[0][0] = w * w + x * x - y * y - z * z;
    r[0][1] = -2 * (w * z) + 2 * (x * y);
    r[0][2] = 2 * (w * y) + 2 * (x * z);
    r[1][0] = 2 * (w * z) + 2 * (x * y);
    r[1][1] = w * w - x * x + y * y - z * z;
    r[1][2] = -2 * (w * x) + 2 * (y * z);
    r[2][0] = -2 * (w * y) + 2 * (x * z);
    r[2][1] = 2 * (w * x) + 2 * (y * z);
    r[2][2] = w * w - x * x - y * y + z * z;
}

static void apply(double r[3][3], const double v[3], double o[3])
{
    int i;
    for (i = 0; i < 3; i++) o[i] = r[i][0] * v[0] + r[i][1] * v[1] + r[i][2] * v[2];
}

static void apply_t(double r[3][3], const double v[3], double o[3])
{
    int i;
    for (i = 0; i < 3; i++) o[i] = r[0][i] * v[0] + r[1][i] * v[1] + r[2][i] * v[2];
}

/* fusion/ekf.py initial_orientation (TRIAD) and quaternion.from_matrix (Shepperd) */
static void initial_orientation(const double a[3], const double m[3], double q[4])
{
    double an = norm3(a), up[3], east[3], north[3], en, rm[3][3], tr, d[4], c[4], qn;
    int i, best = 0;
    for (i = 0; i < 3; i++) up[i] = a[i] / an;
    cross(m, up, east);
    if (norm3(east) < 1e-9) {
        const double y_axis[3] = {0.0, 1.0, 0.0};
        cross(y_axis, up, east);
    }
    en = norm3(east);
    for (i = 0; i < 3; i++) east[i] /= en;
    cross(up, east, north);
    for (i = 0; i < 3; i++) {
        rm[0][i] = east[i];
        rm[1][i] = north[i];
        rm[2][i] = up[i];
    }
    tr = rm[0][0] + rm[1][1] + rm[2][2];
    d[0] = tr;
    d[1] = rm[0][0];
    d[2] = rm[1][1];
    d[3] = rm[2][2];
    for (i = 1; i < 4; i++) {
        if (d[i] > d[best]) best = i;
    }
    switch (best) {
    case 0:
        c[0] = 1 + tr; c[1] = rm[2][1] - rm[1][2]; c[2] = rm[0][2] - rm[2][0];
        c[3] = rm[1][0] - rm[0][1];
        break;
    case 1:
        c[0] = rm[2][1] - rm[1][2]; c[1] = 1 + 2 * rm[0][0] - tr; c[2] = rm[0][1] + rm[1][0];
        c[3] = rm[0][2] + rm[2][0];
        break;
    case 2:
        c[0] = rm[0][2] - rm[2][0]; c[1] = rm[0][1] + rm[1][0]; c[2] = 1 + 2 * rm[1][1] - tr;
        c[3] = rm[1][2] + rm[2][1];
        break;
    default:
        c[0] = rm[1][0] - rm[0][1]; c[1] = rm[0][2] + rm[2][0]; c[2] = rm[1][2] + rm[2][1];
        c[3] = 1 + 2 * rm[2][2] - tr;
        break;
    }
    qn = sqrt(c[0] * c[0] + c[1] * c[1] + c[2] * c[2] + c[3] * c[3]);
    for (i = 0; i < 4; i++) q[i] = c[i] / qn;
    if (q[0] < 0) {
        for (i = 0; i < 4; i++) q[i] = -q[i];
    }
}

/* fusion/ekf.py Ekf._init for sensor i; no_field: take the sensor's y axis (or x) as north */
static void init_sensor(const sl_ekf_params *p, sl_ekf_state *s, int i, const double acc[3],
                        const double *mag, int no_field)
{
    double m[3], t[3], ct[3], *q = s->q[i];
    const double *u = q + 1;
    int j;
    if (no_field) {
        double an = norm3(acc), up_y = acc[1] / an;
        m[0] = fabs(up_y) < 0.9 ? 0.0 : 1.0;
        m[1] = fabs(up_y) < 0.9 ? 1.0 : 0.0;
        m[2] = 0.0;
    } else {
        memcpy(m, mag, sizeof m);
    }
    initial_orientation(acc, m, q);
    for (j = 0; j < 3; j++) s->bias[i][j] = 0.0;
    memset(s->p[i], 0, sizeof s->p[i]);
    for (j = 0; j < 3; j++) {
        s->p[i][7 * j] = p->init_angle_var;
        s->p[i][7 * (j + 3)] = p->init_bias_var;
    }
    /* acc_lp = rotate(q, acc): v + w t + u x t with t = 2 (u x v) */
    cross(u, acc, t);
    for (j = 0; j < 3; j++) t[j] *= 2.0;
    cross(u, t, ct);
    for (j = 0; j < 3; j++) s->acc_lp_earth[i][j] = acc[j] + q[0] * t[j] + ct[j];
    s->acc_lp_age_s[i] = p->acc_lowpass_tau_s; /* a first start: the low-pass as it always is */
    s->initialised[i] = 1;
}

/* One scalar measurement row: h, innovation y, variance r (fusion/ekf.py scalar_update), its
 * gain held off the optimum along a sensor-frame axis: for the heading it only rotates about
 * that axis and leaves the bias alone; otherwise (the inclination) it never rotates about it.
 * P takes the Joseph form. */
static void update(double p[36], double dx[6], const double h[6], double y, double r,
                   const double axis[3], int heading)
{
    double ph[6], kk[6], ss = 0, gain, hdx = 0, innov, np_[36];
    int i, j;
    for (i = 0; i < 6; i++) {
        double a = 0;
        for (j = 0; j < 6; j++) a += p[6 * i + j] * h[j];
        ph[i] = a;
    }
    for (i = 0; i < 6; i++) ss += h[i] * ph[i];
    ss += r;
    gain = 1.0 / ss;
    for (i = 0; i < 6; i++) hdx += h[i] * dx[i];
    innov = y - hdx;
    if (heading) {
        double proj = (axis[0] * ph[0] + axis[1] * ph[1] + axis[2] * ph[2]) * gain;
        for (i = 0; i < 3; i++) kk[i] = axis[i] * proj;
        for (i = 3; i < 6; i++) kk[i] = 0.0;
    } else {
        double proj;
        for (i = 0; i < 6; i++) kk[i] = ph[i] * gain;
        proj = axis[0] * kk[0] + axis[1] * kk[1] + axis[2] * kk[2];
        for (i = 0; i < 3; i++) kk[i] -= axis[i] * proj;
    }
    for (i = 0; i < 6; i++) dx[i] += kk[i] * innov;
    /* P - K ph^T - ph K^T + S K K^T */
    for (i = 0; i < 6; i++) {
        for (j = 0; j < 6; j++) {
            np_[6 * i + j] = p[6 * i + j] - kk[i] * ph[j] - kk[j] * ph[i] + ss * kk[i] * kk[j];
        }
    }
    memcpy(p, np_, sizeof np_);
}

static double nan_to_num(double x)
{
    if (isnan(x)) return 0.0;
    if (isinf(x)) return x > 0 ? DBL_MAX : -DBL_MAX;
    return x;
}

/* a sample whose accelerometer can set an orientation: finite and above 0.1 g */
static int acc_usable(const double a[3]) { return finite3(a) && norm3(a) > 0.1 * G; }

/* sensor i saturated earlier and this sample is quiet enough to take its orientation again
 * (fusion/ekf.py: reacquire_acc_tol, reacquire_rate_rad_s) */
static int quiet_again(const sl_ekf_params *p, const sl_ekf_state *s, int i, const double *acc,
                       const double *gyr, const uint8_t *saturated)
{
    const double *a = acc + 3 * i, *g = gyr + 3 * i;
    double w[3];
    int j;
    if (!s->reacquire[i] || saturated[i] || !acc_usable(a)) return 0;
    for (j = 0; j < 3; j++) w[j] = nan_to_num(g[j]) - s->bias[i][j];
    return fabs(norm3(a) * (1 / G) - 1.0) < p->reacquire_acc_tol &&
           norm3(w) < p->reacquire_rate_rad_s;
}

int sl_ekf_step(const sl_ekf_params *p, sl_ekf_state *s, int n, const double *gyr,
                const double *acc, const double *mag, double dt, const uint8_t *saturated,
                const uint8_t *mag_calibrated)
{
    const double inv_g = 1 / G;
    const double cap[6] = {p->max_angle_var, p->max_angle_var, p->max_angle_var,
                           p->max_bias_var, p->max_bias_var, p->max_bias_var};
    const double alpha_tau = fmin(1.0, dt / p->mag_ref_tau_s);
    int i, j, l, all_gyr_finite = 1, fresh_no_field = mag == NULL, again_no_field = mag == NULL;
    if (!(dt > 0)) {
        return -1;
    }
    for (i = 0; i < 3 * n; i++) {
        if (!isfinite(gyr[i])) all_gyr_finite = 0;
    }
    /* the initialisations, whose "no field" choice is made over every sensor started at once */
    for (i = 0; i < n; i++) {
        if (!s->initialised[i] && acc_usable(acc + 3 * i) && mag != NULL && !finite3(mag + 3 * i))
            fresh_no_field = 1;
    }
    for (i = 0; i < n; i++) {
        if (!s->initialised[i] && acc_usable(acc + 3 * i)) {
            init_sensor(p, s, i, acc + 3 * i, mag ? mag + 3 * i : NULL, fresh_no_field);
        }
    }
    if (saturated != NULL) {
        /* re-acquisitions: the "no field" choice is made over every sensor re-acquired at once,
         * so the quiet ones are found first (each from its state before any re-start) */
        for (i = 0; i < n; i++) {
            if (mag != NULL && !finite3(mag + 3 * i) && quiet_again(p, s, i, acc, gyr, saturated))
                again_no_field = 1;
        }
        for (i = 0; i < n; i++) {
            if (quiet_again(p, s, i, acc, gyr, saturated)) {
                double keep[3];
                memcpy(keep, s->bias[i], sizeof keep);
                init_sensor(p, s, i, acc + 3 * i, mag ? mag + 3 * i : NULL, again_no_field);
                s->acc_lp_age_s[i] = 0.0; /* the low-pass a running mean until its tau */
                memcpy(s->bias[i], keep, sizeof keep);
                s->reacquire[i] = 0;
            }
            s->reacquire[i] = (uint8_t)(s->reacquire[i] || saturated[i]);
        }
    }
    for (i = 0; i < n; i++) {
        const double *graw = gyr + 3 * i, *araw = acc + 3 * i;
        const double *mraw = mag ? mag + 3 * i : NULL;
        double g[3], a[3], omega[3], v[3], *q = s->q[i], *pp = s->p[i], rot[3][3], dx[6] = {0};
        double a_norm, w2, w_norm, tmp[36], up_s[3], h[6];
        int live = s->initialised[i], acc_fin = finite3(araw), acc_ok, gyr_ok, upd, still;
        for (j = 0; j < 3; j++) a[j] = acc_fin ? araw[j] : 0.0;
        a_norm = norm3(a);
        acc_ok = acc_fin && a_norm > 0.1 * G;
        gyr_ok = live && finite3(graw);
        for (j = 0; j < 3; j++) g[j] = (all_gyr_finite || gyr_ok) ? graw[j] : 0.0;

        /* -- 1. predict ------------------------------------------------------------------ */
        for (j = 0; j < 3; j++) omega[j] = g[j] - s->bias[i][j];
        for (j = 0; j < 3; j++) v[j] = (0.5 * dt) * omega[j];
        turn_normalise(q, v);
        matrix(q, rot);
        w2 = omega[0] * omega[0] + omega[1] * omega[1] + omega[2] * omega[2];
        {
            /* P <- Phi P Phi^T with Phi = [I - [w dt x], -dt I; 0, I] */
            double w[3], A[3][3];
            for (j = 0; j < 3; j++) w[j] = omega[j] * dt;
            A[0][0] = 1.0; A[0][1] = w[2]; A[0][2] = -w[1];
            A[1][0] = -w[2]; A[1][1] = 1.0; A[1][2] = w[0];
            A[2][0] = w[1]; A[2][1] = -w[0]; A[2][2] = 1.0;
            for (j = 0; j < 3; j++) {
                for (l = 0; l < 6; l++) {
                    tmp[6 * j + l] = A[j][0] * pp[l] + A[j][1] * pp[6 + l] + A[j][2] * pp[12 + l] +
                                     -dt * pp[6 * (3 + j) + l];
                }
            }
            memcpy(tmp + 18, pp + 18, 18 * sizeof(double));
            for (j = 0; j < 6; j++) {
                for (l = 0; l < 3; l++) {
                    pp[6 * j + l] = tmp[6 * j] * A[l][0] + tmp[6 * j + 1] * A[l][1] +
                                    tmp[6 * j + 2] * A[l][2] + tmp[6 * j + 3 + l] * -dt;
                }
                for (l = 3; l < 6; l++) pp[6 * j + l] = tmp[6 * j + l];
            }
            for (j = 0; j < 3; j++) {
                pp[7 * j] += p->gyr_var * dt;
                pp[7 * (j + 3)] += p->bias_var * dt;
            }
            if (p->tilt_rate_noise > 0) {
                /* (k |w|)^2 dt (I - u u^T), u = earth-up in the sensor frame: the tilt axes */
                double var = (p->tilt_rate_noise * p->tilt_rate_noise * dt) * w2;
                for (j = 0; j < 3; j++) {
                    for (l = 0; l < 3; l++) {
                        pp[6 * j + l] += var * ((j == l ? 1.0 : 0.0) - rot[2][j] * rot[2][l]);
                    }
                }
            }
            if (saturated != NULL && saturated[i]) {
                for (j = 0; j < 3; j++) pp[7 * j] = p->max_angle_var;
            }
        }

        /* -- 2. inclination -------------------------------------------------------------- */
        upd = acc_ok && live;
        {
            double g_s[3], g_norm, z[3], sigma, r_acc;
            int use_acc;
            if (p->acc_lowpass_tau_s > 0) {
                double a_e[3];
                apply(rot, a, a_e);
                if (upd) {
                    /* the mean of the samples since a re-acquisition, then the low-pass */
                    double age = fmin(s->acc_lp_age_s[i] + dt, p->acc_lowpass_tau_s), k_lp;
                    s->acc_lp_age_s[i] = age;
                    k_lp = fmin(1.0, dt / fmax(age, dt));
                    for (j = 0; j < 3; j++) {
                        s->acc_lp_earth[i][j] += k_lp * (a_e[j] - s->acc_lp_earth[i][j]);
                    }
                }
                apply_t(rot, s->acc_lp_earth[i], g_s);
            } else {
                memcpy(g_s, a, sizeof g_s);
            }
            g_norm = norm3(g_s);
            use_acc = upd && fabs(g_norm - G) < p->acc_reject * G;
            for (j = 0; j < 3; j++) z[j] = g_s[j] / fmax(g_norm, 1e-9);
            for (j = 0; j < 3; j++) up_s[j] = rot[2][j];
            w_norm = sqrt(w2);
            sigma = p->acc_noise + p->acc_dynamic_gain * fabs(a_norm * inv_g - 1.0) +
                    p->acc_rate_gain_s * w_norm;
            r_acc = fmin(sigma, p->sigma_max);
            r_acc *= r_acc;
            if (use_acc) {
                double z_e[3];
                apply(rot, z, z_e);
                for (j = 0; j < 3; j++) {
                    h[j] = -rot[1][j];
                    h[3 + j] = 0.0;
                }
                update(pp, dx, h, z_e[0], r_acc, up_s, 0);
                for (j = 0; j < 3; j++) h[j] = rot[0][j];
                update(pp, dx, h, z_e[1], r_acc, up_s, 0);
            }
        }

        /* -- 3. heading ------------------------------------------------------------------ */
        if (mraw != NULL) {
            double mm[3], norm, m_e[3], inv_norm, dip, alpha, horiz, psi, sigma, r;
            int fin = finite3(mraw), ok, known = s->mag_ref_known[i], disturbed, accept, use;
            for (j = 0; j < 3; j++) mm[j] = fin ? mraw[j] : 0.0;
            norm = norm3(mm);
            ok = fin && live && norm > 1e-6;
            apply(rot, mm, m_e);
            inv_norm = 1.0 / fmax(norm, 1e-9);
            dip = -m_e[2] * inv_norm;
            disturbed = known &&
                (fabs(norm / fmax(s->mag_norm_ref[i], 1e-9) - 1.0) > p->mag_norm_tol ||
                 fabs(dip - s->mag_dip_ref[i]) > p->mag_dip_sin_tol);
            s->mag_disturbed_s[i] = (s->mag_disturbed_s[i] + dt) * (double)(ok && disturbed);
            alpha = alpha_tau * (double)(ok && !disturbed) + (double)(ok && !known);
            alpha = fmin(alpha, 1.0);
            s->mag_norm_ref[i] = s->mag_norm_ref[i] + alpha * (norm - s->mag_norm_ref[i]);
            s->mag_dip_ref[i] = s->mag_dip_ref[i] + alpha * (dip - s->mag_dip_ref[i]);
            accept = s->mag_disturbed_s[i] > p->mag_accept_after_s;
            if (accept) {
                s->mag_norm_ref[i] = norm;
                s->mag_dip_ref[i] = dip;
                s->mag_disturbed_s[i] = 0.0;
            }
            s->mag_ref_known[i] = (uint8_t)(known || ok);
            s->mag_disturbed[i] = (uint8_t)(disturbed && !accept);
            horiz = hypot(m_e[0], m_e[1]);
            use = ok && !s->mag_disturbed[i] && horiz > 0.05 * norm;
            if (use) {
                psi = atan2(m_e[0], m_e[1]);
                for (j = 0; j < 3; j++) {
                    h[j] = -up_s[j];
                    h[3 + j] = 0.0;
                }
                /* a calibrated magnetometer: small σ at rest, growing with the rate (in motion
                 * the heading is only as good as the tilt it is levelled with) */
                sigma = mag_calibrated != NULL && mag_calibrated[i]
                            ? p->mag_heading_noise_rad * p->mag_calibrated_scale +
                                  p->mag_rate_gain_s * w_norm
                            : p->mag_heading_noise_rad;
                r = fmin(sigma * norm / fmax(horiz, 1e-9), p->sigma_max);
                update(pp, dx, h, -psi, r * r, up_s, 1);
            }
        }

        /* -- 4. rest --------------------------------------------------------------------- */
        still = gyr_ok && acc_ok && w_norm < p->rest_gyr_rad_s && fabs(a_norm - G) < p->rest_acc_m_s2;
        s->rest_s[i] = (s->rest_s[i] + dt) * (double)still;
        s->at_rest[i] = (uint8_t)(s->rest_s[i] >= p->rest_time_s);
        if (s->at_rest[i]) {
            for (j = 3; j < 6; j++) {
                double ph[6], gain, k[6], y = g[j - 3] - s->bias[i][j - 3];
                for (l = 0; l < 6; l++) ph[l] = pp[6 * l + j];
                gain = 1.0 / (ph[j] + p->rest_var);
                for (l = 0; l < 6; l++) k[l] = ph[l] * gain;
                {
                    double innov = y - dx[j];
                    for (l = 0; l < 6; l++) dx[l] += k[l] * innov;
                }
                for (l = 0; l < 6; l++) {
                    int c;
                    for (c = 0; c < 6; c++) pp[6 * l + c] -= k[l] * ph[c];
                }
            }
        }

        /* -- inject and tidy ------------------------------------------------------------- */
        if (p->acc_lowpass_tau_s > 0) {
            double e[3], *lp = s->acc_lp_earth[i], o[3];
            apply(rot, dx, e);
            o[0] = -e[2] * lp[1] + e[1] * lp[2];
            o[1] = e[2] * lp[0] + -e[0] * lp[2];
            o[2] = -e[1] * lp[0] + e[0] * lp[1];
            for (j = 0; j < 3; j++) lp[j] = lp[j] + o[j];
        }
        for (j = 0; j < 3; j++) v[j] = 0.5 * dx[j];
        mul_increment_normalise(q, 1.0, v);
        for (j = 0; j < 3; j++) s->bias[i][j] = s->bias[i][j] + dx[3 + j];
        {
            /* symmetrise; a variance above its cap scales its row and column down together
             * (D P D), so P stays positive definite (fusion/ekf.py) */
            double sc[6];
            int over = 0;
            for (j = 0; j < 6; j++) {
                for (l = j + 1; l < 6; l++) {
                    double m = 0.5 * (pp[6 * j + l] + pp[6 * l + j]);
                    pp[6 * j + l] = pp[6 * l + j] = m;
                }
                sc[j] = pp[7 * j] > cap[j] ? sqrt(cap[j] / pp[7 * j]) : 1.0;
                over |= pp[7 * j] > cap[j];
            }
            if (over) {
                for (j = 0; j < 6; j++) {
                    for (l = 0; l < 6; l++) pp[6 * j + l] *= sc[j] * sc[l];
                }
            }
            for (j = 0; j < 6; j++) {
                double dv = pp[7 * j] < 1e-12 ? 1e-12 : pp[7 * j];
                pp[7 * j] = dv > cap[j] ? cap[j] : dv;
            }
        }
    }
    return 0;
}
