/*
 * fsm_ctrl.c -- fast-steering-mirror controller, one axis (shipped with fsmtune, not generated).
 *
 * Equations: "Improved ADRC With ILC Control of a CCD-Based Tracking Loop for Fast Steering
 * Mirror System" (IEEE Photonics Journal) as written out in fsmtune's docs/controllers.md; the order of
 * operations is that of the Python laws (fsmtune/controllers/adrc.py, pid.py, integrator.py,
 * ilc.py), so that both give the same command to float precision.
 *
 * One ADRC sample (adrc.py, steps 1-8):
 *   1. ESO update with the newest measurement and the oldest stored input (eq. 9, 13);
 *   2. with delay compensation: prediction over the stored inputs;
 *   3. tracking differentiator (eq. 3-6);
 *   4. errors e = v1 - z1, e' = v2 - z2 and the model part F = f0(z1, z2) + z3;
 *   5. feedback: Han's NLSEF (adrc) or the sliding-mode law (eq. 14-18, improved kinds);
 *   6. u = sat((u0 + fh - F) / b0 + u_ff);
 *   7. adaptive gain D-hat (eq. 20, optionally projected onto [0, d_max]);
 *   8. input buffer shift.
 * The ILC (eq. 29) wraps any kind: the call at trial sample t applies c[(t+1) mod N], to the
 * plant input (parallel) or to the reference (serial), and records e[t] = r - y; the update
 * of the learned signal for the next trial is spread over the calls of the trial (see
 * fsm_ilc_record), the call at t = N-1 finishing the few samples that wrap around.
 *
 * C99, float only, no malloc, no recursion.
 */
#include <math.h>
#include <stddef.h>
#include <stdint.h>

#include "fsm_ctrl.h"

/* |u| <= lim (lim is FLT_MAX when the parameter set has no actuator limit) */
static float fsm_sat(float x, float lim)
{
    if (x > lim) {
        return lim;
    }
    if (x < -lim) {
        return -lim;
    }
    return x;
}

#if FSM_IS_ADRC
/* sgn(0) = 0, as in docs/controllers.md */
static float fsm_sgn(float x)
{
    if (x > 0.0f) {
        return 1.0f;
    }
    if (x < 0.0f) {
        return -1.0f;
    }
    return 0.0f;
}

/*
 * Han's fhan(x1, x2, r, h), classic form (eq. 3-6).
 * Guards as in td.py: r = 0 holds the TD still; h = 0 is the continuous bang-bang limit.
 */
static float fsm_fhan(float x1, float x2, float r, float h)
{
    const float d = r * h;
    const float d0 = h * d;
    float f;
    if (!(r > 0.0f)) {
        return 0.0f;
    }
    if (h > 0.0f) {
        const float y = x1 + h * x2;
        const float a0 = sqrtf(d * d + 8.0f * r * fabsf(y));
        float a;
        if (fabsf(y) > d0) {
            a = x2 + (a0 - d) / 2.0f * fsm_sgn(y);
        } else {
            a = x2 + y / h;
        }
        if (fabsf(a) > d) {
            f = -r * fsm_sgn(a);
        } else {
            f = -r * a / d;
        }
    } else {
        f = -r * fsm_sgn(x1 + x2 * fabsf(x2) / (2.0f * r));
    }
    return f;
}

/* Open-loop prediction z <- Ad*z + Bd*u (eso.py eso_predict). */
static void fsm_eso_predict(const fsm_gains_t *g, const float z[3], float u, float out[3])
{
    int i;
    for (i = 0; i < 3; ++i) {
        out[i] = g->eso_ad[i][0] * z[0] + g->eso_ad[i][1] * z[1] + g->eso_ad[i][2] * z[2]
                 + g->eso_bd[i] * u;
    }
}

/*
 * One observer sample (eq. 9, 13; eso.py eso_update), in place.
 * Han's form:     z <- Ad*z + Bd*u - L*(z1 - y)
 * current form:   z- = Ad*z + Bd*u,  z <- z- - L*(z-1 - y)
 * Ad, Bd, L are those of the Euler or the exact-ZOH discretisation, computed by fsmtune.
 */
static void fsm_eso_update(const fsm_gains_t *g, float z[3], float y, float u)
{
    float zn[3];
    int i;
#if FSM_ESO_FORM_CURRENT
    float e1;
    fsm_eso_predict(g, z, u, zn);
    e1 = zn[0] - y;
    for (i = 0; i < 3; ++i) {
        z[i] = zn[i] - g->eso_l[i] * e1;
    }
#else
    const float e1 = z[0] - y;
    for (i = 0; i < 3; ++i) {
        zn[i] = g->eso_ad[i][0] * z[0] + g->eso_ad[i][1] * z[1] + g->eso_ad[i][2] * z[2]
                + g->eso_bd[i] * u - g->eso_l[i] * e1;
    }
    for (i = 0; i < 3; ++i) {
        z[i] = zn[i];
    }
#endif
}

#if !FSM_IS_SMC
/* Han's fal(x, alpha, delta); dpow = delta^(1 - alpha) (nlsef.py). */
static float fsm_fal(float x, float alpha, float delta, float dpow)
{
    const float ax = fabsf(x);
    if (ax <= delta) {
        return x / dpow;
    }
    return powf(fmaxf(ax, delta), alpha) * fsm_sgn(x);
}
#endif

static float fsm_adrc_step(fsm_ctrl_t *st, float r, float y, float u_ff)
{
    const fsm_gains_t *g = st->g;
    float zh[3];
    float fh, v1n, v2n, e, edot, f_hat, u0, u;
    int i;
#if FSM_IS_SMC
    float s;
#endif
    /* 1. ESO on the newest measurement, fed the oldest stored (applied) command */
    fsm_eso_update(g, st->z, y, st->ubuf[0]);
    /* 2. delay compensation: predict FSM_ESO_NB - 1 samples ahead with the stored commands */
    zh[0] = st->z[0];
    zh[1] = st->z[1];
    zh[2] = st->z[2];
    for (i = 1; i < FSM_ESO_NB; ++i) {
        float zp[3];
        fsm_eso_predict(g, zh, st->ubuf[i], zp);
        zh[0] = zp[0];
        zh[1] = zp[1];
        zh[2] = zp[2];
    }
    /* 3. tracking differentiator (eq. 3-6): fh from the current (v1, v2), v1 with the old v2 */
    fh = fsm_fhan(st->v1 - r, st->v2, g->td_r, g->td_h);
    v1n = st->v1 + g->ts * st->v2;
    v2n = st->v2 + g->ts * fh;
    st->v1 = v1n;
    st->v2 = v2n;
    /* 4. errors and the model part F = f0(z1, z2) + z3 = m1*z1 + m2*z2 + m3*z3 */
    e = v1n - zh[0];
    edot = v2n - zh[1];
    f_hat = g->ctl_m[0] * zh[0] + g->ctl_m[1] * zh[1] + g->ctl_m[2] * zh[2];
    /* 5. feedback */
#if FSM_IS_SMC
    /* sliding surface s = c*e + e' (eq. 14); reaching law with sig(s)^(q1/p1) (eq. 15-18) */
    s = g->smc_c * e + edot;
    u0 = g->smc_c * edot + g->smc_lambda1 * s
         + g->smc_mu1 * (powf(fabsf(s), g->smc_q_over_p) * fsm_sgn(s))
         + st->dhat * fsm_sgn(s);
#else
    /* Han's NLSEF: u0 = beta1*fal(e, alpha1, delta) + beta2*fal(e', alpha2, delta) */
    u0 = g->nlsef_beta1 * fsm_fal(e, g->nlsef_alpha1, g->nlsef_delta, g->nlsef_dpow1)
         + g->nlsef_beta2 * fsm_fal(edot, g->nlsef_alpha2, g->nlsef_delta, g->nlsef_dpow2);
#endif
    /* 6. u = (u0 + fh - f0 - z3)/b0 (eq. 18 / Han's law), plus feed-forward, saturated */
    u = fsm_sat((u0 + fh - f_hat) * g->ctl_inv_b + u_ff, g->u_max);
#if FSM_IS_SMC
    /* 7. adaptive gain from s[k] (eq. 20): D[k+1] = D[k] + Ts*gamma1*|s[k]| */
    {
        float dn = st->dhat + g->ts * g->smc_gamma1 * fabsf(s);
#if FSM_ADAPTIVE_BOUNDED
        dn = fminf(fmaxf(dn, 0.0f), g->smc_d_max); /* projection onto [0, d_max] */
#endif
        st->dhat = dn;
    }
#endif
    /* 8. input buffer: the applied command, for the observer */
    for (i = 0; i + 1 < FSM_ESO_NB; ++i) {
        st->ubuf[i] = st->ubuf[i + 1];
    }
    st->ubuf[FSM_ESO_NB - 1] = u;
    return u;
}
#endif /* FSM_IS_ADRC */

#if FSM_KIND == FSM_KIND_PID
/* Discrete PID with filtered derivative and back-calculation anti-windup (pid.py). */
static float fsm_pid_step(fsm_ctrl_t *st, float r, float y, float u_ff)
{
    const fsm_gains_t *g = st->g;
    const float e = r - y;
    float v, u;
    st->d = g->pid_d_pole * st->d + g->pid_d_gain * (e - st->e_prev);
    v = g->pid_kp * e + st->i + st->d + u_ff;
    u = fsm_sat(v, g->u_max);
    st->i = st->i + g->ts * (g->pid_ki * e + g->pid_kaw * (u - v));
    st->e_prev = e;
    return u;
}
#endif

#if FSM_KIND == FSM_KIND_INTEGRATOR
/* Adaptive-optics tip/tilt integrator, optionally double and leaky (integrator.py). */
static float fsm_integrator_step(fsm_ctrl_t *st, float r, float y, float u_ff)
{
    const fsm_gains_t *g = st->g;
    const float e = r - y;
    float u;
    st->i2 = st->i2 + g->int_g2 * e * g->int_inv_k;
    u = fsm_sat(g->int_leak * st->u_prev + g->int_g * e * g->int_inv_k + st->i2 + u_ff, g->u_max);
    st->u_prev = u; /* the saturated value is stored: anti-windup */
    return u;
}
#endif

/* The feedback law of the kind: r is the reference it follows, u_ff is added before saturation. */
static float fsm_law_step(fsm_ctrl_t *st, float r, float y, float u_ff)
{
#if FSM_IS_ADRC
    return fsm_adrc_step(st, r, y, u_ff);
#elif FSM_KIND == FSM_KIND_PID
    return fsm_pid_step(st, r, y, u_ff);
#else
    return fsm_integrator_step(st, r, y, u_ff);
#endif
}

#if FSM_ILC_TRIAL_LEN > 0
/*
 * The learning update of eq. 29 (ilc.py ilc_update), all indices modulo N:
 *   w[t]      = (1 - phi(j))*c_j[t] + phi(j)*c_1[t] + P*e_j[t+l] + (Gamma/Ts)*(e_j[t+l] - e_j[t+l-1])
 *   c_{j+1}   = Q*w  (zero-phase FIR of half-width m, applied circularly; none when m = 0)
 * The learned signal of trial 1 is zero (learning starts from nothing), so phi*c_1 = 0.
 *
 * The update is spread over the trial, each value computed once with the operations of a
 * whole-trial update, in the same order (so with the same result):
 * - w[t] needs e[t+l] and e[t+l-1]: the call at s >= 1 computes w[s-l], and the call at N-1
 *   also w[-l] (from e[0] and e[N-1]). So the w arrive one per call, in circular order from
 *   w[1-l] to w[-l], the last two (w[-l-1], w[-l]) at the call at N-1;
 * - c_{j+1}[t] needs its window w[t-m..t+m], and may overwrite c_j[t] only after c_j[t] has
 *   been applied (by the call at t-1; c_j[0] by the call at N-1). So the call at s computes
 *   c_{j+1}[s-l-m], whose window the new w[s-l] completed, or, if c_j[s-l-m] is still to be
 *   applied (s-l-m wrapped around to the end of the trial), leaves it to the call that applies it;
 * - the 2m+2 windows containing w[-l-1] or w[-l], t = -l-1-m .. m-l, and c_{j+1}[0] are left
 *   to the call at N-1: the trial end costs O(m^2), whatever N.
 * Without a Q-filter (m = 0) w[t] is c_{j+1}[t] itself: it is computed from the stored errors
 * when it is due by the same rules, so no w are stored.
 */
#define FSM_ILC_N ((uint32_t)FSM_ILC_TRIAL_LEN)
#define FSM_ILC_L ((uint32_t)FSM_ILC_LEAD % FSM_ILC_N)
#define FSM_ILC_M ((uint32_t)FSM_ILC_Q_LEN - 1u)

/* (1 - phi(j)) * c_j[t] + P*el + (Gamma/Ts)*(el - el1), with el = e[t+l], el1 = e[t+l-1] */
static float fsm_ilc_prefilter(const fsm_ctrl_t *st, uint32_t t, float el, float el1)
{
    const fsm_gains_t *g = st->g;
    float phi;
#if FSM_ILC_FORGET == FSM_ILC_FORGET_PAPER
    {
        const float j = (float)st->ilc_trial;
        phi = 1.0f / (j * j * j); /* phi(j) = 1/j^3 */
    }
#elif FSM_ILC_FORGET == FSM_ILC_FORGET_CONST
    phi = g->ilc_phi;
#else
    phi = 0.0f;
#endif
    return (1.0f - phi) * st->ilc_c[t] + g->ilc_p * el + g->ilc_gamma_ts * (el - el1);
}

/* c_{j+1}[t], written over c_j[t] (its window of w is complete and c_j[t] has been applied) */
static void fsm_ilc_learn(fsm_ctrl_t *st, uint32_t t)
{
#if FSM_ILC_Q_LEN > 1
    const fsm_gains_t *g = st->g;
    const float *w = st->ilc_w;
    float acc = g->ilc_q[0] * w[t];
    uint32_t k, a = t, b = t; /* a = t + k, b = t - k, modulo N */
    for (k = 1; k < (uint32_t)FSM_ILC_Q_LEN; ++k) {
        a = a + 1u == FSM_ILC_N ? 0u : a + 1u;
        b = b == 0u ? FSM_ILC_N - 1u : b - 1u;
        acc = acc + g->ilc_q[k] * (w[a] + w[b]);
    }
    st->ilc_c[t] = acc;
#else
    /* no Q-filter: c_{j+1}[t] = w[t], from the recorded errors */
    st->ilc_c[t] = fsm_ilc_prefilter(st, t, st->ilc_e[(t + FSM_ILC_L) % FSM_ILC_N],
                                     st->ilc_e[(t + FSM_ILC_L + FSM_ILC_N - 1u) % FSM_ILC_N]);
#endif
}

/* The call at trial sample s recorded the error e = e[s]: the part of the update it allows. */
static void fsm_ilc_record(fsm_ctrl_t *st, uint32_t s, float e)
{
    const uint32_t n = FSM_ILC_N, l = FSM_ILC_L, m = FSM_ILC_M;
    uint32_t t;
#if FSM_ILC_Q_LEN > 1
    if (s == 0u) {
        st->ilc_e0 = e;
    } else {
        st->ilc_w[(s + n - l) % n] = fsm_ilc_prefilter(st, (s + n - l) % n, e, st->ilc_e1);
    }
    if (s + 1u == n) {
        st->ilc_w[(n - l) % n] = fsm_ilc_prefilter(st, (n - l) % n, st->ilc_e0, e);
    }
    st->ilc_e1 = e;
#else
    st->ilc_e[s] = e;
#endif
    if (s + 1u < n) {
        /* c_{j+1}[s-l-m], if its whole window w[s-l-2m..s-l] is of this trial (from call 1 on)
         * and c_j[s-l-m] has been applied */
        if (s >= 2u * m + 1u) {
            t = (s + n - m - l) % n;
            if (t != 0u && t <= s + 1u) {
                fsm_ilc_learn(st, t);
            }
        }
        /* c_{j+1}[s+1], whose old value this call applied, if its window completed earlier (at
         * the call at s+1+l+m-N < s) */
        if (l + m + 1u < n && s + l >= n + m) {
            fsm_ilc_learn(st, s + 1u);
        }
        return;
    }
    /* end of the trial: the windows that needed e[N-1], and c_{j+1}[0] if not one of them */
    if (2u * m + 2u < n) {
        const uint32_t first = (2u * n - 1u - m - l) % n; /* t = -l-1-m */
        for (t = 0u; t < 2u * m + 2u; ++t) {
            fsm_ilc_learn(st, (first + t) % n);
        }
        if ((n - first) % n >= 2u * m + 2u) {
            fsm_ilc_learn(st, 0u);
        }
    } else {
        for (t = 0u; t < n; ++t) { /* every window wraps around */
            fsm_ilc_learn(st, t);
        }
    }
    if (st->ilc_trial < 1000000u) { /* beyond, phi(j) < 1e-18: the count need not grow */
        st->ilc_trial += 1u;
    }
}
#endif

void fsm_ctrl_reset(fsm_ctrl_t *st)
{
    const fsm_gains_t *g = st->g;
    size_t i;
    unsigned char *p = (unsigned char *)st;
    for (i = 0; i < sizeof(*st); ++i) { /* all-bits-zero is 0.0f for IEEE 754 floats */
        p[i] = 0u;
    }
    st->g = g;
#if FSM_ILC_TRIAL_LEN > 0
    st->ilc_trial = 1u;
#endif
}

void fsm_ctrl_init(fsm_ctrl_t *st, const fsm_gains_t *g)
{
    st->g = g;
    fsm_ctrl_reset(st);
}

float fsm_ctrl_step(fsm_ctrl_t *st, float reference, float measurement)
{
#if FSM_ILC_TRIAL_LEN > 0
    const uint32_t t = st->ilc_t;
    /* the call at trial sample t applies c[(t+1) mod N] (the timing convention of ilc.py) */
    const float c = st->ilc_c[(t + 1u) % (uint32_t)FSM_ILC_TRIAL_LEN];
#if FSM_ILC_ARCH_SERIAL
    const float u = fsm_law_step(st, reference + c, measurement, 0.0f); /* serial: to r */
#else
    const float u = fsm_law_step(st, reference, measurement, c); /* parallel: to the plant input */
#endif
    fsm_ilc_record(st, t, reference - measurement); /* e = r - y, with the original reference */
    st->ilc_t = t + 1u == (uint32_t)FSM_ILC_TRIAL_LEN ? 0u : t + 1u;
    return u;
#else
    return fsm_law_step(st, reference, measurement, 0.0f);
#endif
}
