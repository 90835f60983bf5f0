/*
 * fsm_ctrl.h -- fast-steering-mirror controller, one axis (shipped with fsmtune, not generated).
 *
 * The controller kind, its options and every constant come from the generated fsm_gains.h
 * (`fsmtune export params.json --c-dir DIR`); this file and fsm_ctrl.c are the same for every
 * parameter set. C99, single-precision float only, no malloc, no recursion. The whole state is
 * in fsm_ctrl_t, so a caller can place it statically:
 *
 *     static fsm_ctrl_t ctl;
 *     fsm_ctrl_init(&ctl, &FSM_GAINS);                   once, at start-up
 *     u = fsm_ctrl_step(&ctl, reference, measurement);   once per sample, every FSM_TS_S seconds
 *
 * Units: reference and measurement in the plant output unit, the command in the actuator unit
 * (see the comment at the top of fsm_gains.h). The measurement is the newest camera/sensor
 * value available at the sample; the gains were designed for FSM_DELAY_FRAMES frames of delay.
 * The algorithm is that of fsmtune's Python laws (fsmtune/controllers/), operation for
 * operation, so that the two agree to float precision (fsmtune's tests check this).
 *
 * Timing: with ILC, the update of the learned signal is spread over the trial: each call
 * computes at most two values of the next trial's signal (a Q-filter output each,
 * FSM_ILC_Q_LEN multiplications), and the call that ends a trial (every FSM_ILC_TRIAL_LEN-th)
 * the at most 2*FSM_ILC_Q_LEN + 1 values that need the trial's last error, whatever the trial
 * length (benchmarks/bench_c_step.py measures both). Memory: the state holds 2 float arrays of
 * the trial length.
 */
#ifndef FSM_CTRL_H
#define FSM_CTRL_H

#include <stdint.h>

#include "fsm_gains.h"

/* Families of kinds (FSM_KIND is set by fsm_gains.h). */
#define FSM_IS_ADRC (FSM_KIND == FSM_KIND_ADRC || FSM_KIND == FSM_KIND_IMPROVED_ADRC \
                     || FSM_KIND == FSM_KIND_IMPROVED_ADRC_ILC)
#define FSM_IS_SMC (FSM_KIND == FSM_KIND_IMPROVED_ADRC || FSM_KIND == FSM_KIND_IMPROVED_ADRC_ILC)

#if !FSM_IS_ADRC && FSM_KIND != FSM_KIND_PID && FSM_KIND != FSM_KIND_INTEGRATOR
#error "fsm_gains.h names no controller kind this file knows"
#endif

/* The controller state: everything that changes from one sample to the next. */
typedef struct {
    const fsm_gains_t *g;           /* the gains (not copied; must outlive the state) */
#if FSM_IS_ADRC
    float v1, v2;                   /* tracking differentiator: smoothed reference, its rate */
    float z[3];                     /* ESO estimate [x, x', total disturbance] (eq. 9, 13) */
    float ubuf[FSM_ESO_NB];         /* applied commands, oldest first; ubuf[NB-1] = u[k-1] */
#if FSM_IS_SMC
    float dhat;                     /* adaptive switching gain D-hat (eq. 20) */
#endif
#elif FSM_KIND == FSM_KIND_PID
    float i;                        /* integral term */
    float d;                        /* filtered derivative term */
    float e_prev;                   /* previous error */
#elif FSM_KIND == FSM_KIND_INTEGRATOR
    float u_prev;                   /* previous (saturated) command */
    float i2;                       /* second integrator */
#endif
#if FSM_ILC_TRIAL_LEN > 0
    float ilc_c[FSM_ILC_TRIAL_LEN]; /* learned signal c_j (eq. 29); c_{j+1}[t] replaces c_j[t]
                                       during the trial, once c_j[t] is applied */
#if FSM_ILC_Q_LEN > 1
    float ilc_w[FSM_ILC_TRIAL_LEN]; /* the update before the Q-filter, filled in as errors arrive */
    float ilc_e0;                   /* error r - y at trial sample 0 */
    float ilc_e1;                   /* error r - y of the previous call */
#else
    float ilc_e[FSM_ILC_TRIAL_LEN]; /* error r - y recorded in the current trial */
#endif
    uint32_t ilc_t;                 /* sample index inside the trial, 0..FSM_ILC_TRIAL_LEN-1 */
    uint32_t ilc_trial;             /* trial number j, from 1 */
#endif
} fsm_ctrl_t;

/* Bind the gains and reset the state. g must not be NULL. */
void fsm_ctrl_init(fsm_ctrl_t *st, const fsm_gains_t *g);

/* Zero the whole state (observer, filters, adaptive gain and the learned ILC signal); the
 * gains stay bound. The next step starts a new ILC trial 1. */
void fsm_ctrl_reset(fsm_ctrl_t *st);

/* One sample: returns the saturated actuator command |u| <= u_max. */
float fsm_ctrl_step(fsm_ctrl_t *st, float reference, float measurement);

#endif /* FSM_CTRL_H */
