#include "fw_ctrl.h"
#include "fw_law.h"
#include "fw_zero.h"

#define FW_TIME_EPS 1e-12 /* the model's tolerance on window ends (firmware.py) */

void fw_ctrl_init(fw_t *fw)
{
    fw->state = FWG_STATE_BOOT;
    fw->last_result = FWG_RESULT_ACCEPTED;
    fw->faults = 0u;
    fw->active_causes = 0u;
    fw->channel_flags = 0u;
    fw->ticked = false;
    fw->all_in_service = true;
    for (unsigned i = 0u; i < FW_MAX_CHANNELS; i++) {
        fw->ch_active[i] = true;
        fw->ch_has_since[i] = false;
        fw->ch_dropped_at[i] = 0.0;
        fw->ch_healthy_since[i] = 0.0;
    }
    fw_law_zero(&fw->law);
    fw->has_out = false;
    fw->last_theta = FW_REAL(0.0);
    fw->last_theta_wide = 0.0;
    fw->last_theta_seen = false;
    fw->joint_prev_seen = false;
    fw->plausible_lo = fw->cfg.theta_min_rad - fw->cfg.theta_margin_rad; /* Limits.plausible_theta_rad */
    fw->plausible_hi = fw->cfg.theta_max_rad + fw->cfg.theta_margin_rad;
    fw->joint_prev_t = 0.0;
    fw->joint_prev_theta = 0.0;
    fw_reason_t *rs[3] = {&fw->enc_reason, &fw->fault_reason, &fw->refusal_reason};
    for (unsigned i = 0u; i < 3u; i++) { /* field by field: a struct copy may be a memcpy call */
        rs[i]->a = rs[i]->b = rs[i]->c = 0.0;
        rs[i]->kind = FW_WHY_NONE;
    }
    fw->last_tau = FW_REAL(0.0);
    fw->has_armed_at = false;
    fw->armed_at = 0.0;
    fw->has_running_since = false;
    fw->running_since = 0.0;
    fw_zero_init(&fw->zero);
    fw->refusal_zreason.kind = FW_ZWHY_NONE;
    fw->refusal_zreason.channel = 0u;
    fw->refusal_zreason.value = 0.0;
    fw->refusal_theta = 0.0;
    fw->refusal_theta_seen = false;
    fw->overruns = 0u;
    fw->refusal = FW_REFUSAL_NONE;
    fw->refusal_flags = 0u;
}

static void copy_reason(fw_reason_t *dst, const fw_reason_t *src)
{
    dst->a = src->a;
    dst->b = src->b;
    dst->c = src->c;
    dst->kind = src->kind;
}

static uint8_t answer(fw_t *fw, uint8_t result)
{
    fw->last_result = result;
    return result;
}

/* next_state() of states.py; false when the event is not allowed in the state */
static bool transition(fw_t *fw, uint8_t event)
{
    uint8_t nxt = fwg_next_state[fw->state][event];
    if (nxt == FWG_NO_STATE) {
        return false;
    }
    fw->state = nxt;
    return true;
}

static uint8_t event(fw_t *fw, uint8_t ev)
{
    if (fwg_next_state[fw->state][ev] == FWG_NO_STATE) {
        return answer(fw, FWG_RESULT_REJECTED_STATE);
    }
    if (ev == FWG_EVENT_ARM) {
        fw_law_zero(&fw->law); /* accumulators reset on arming */
    }
    transition(fw, ev);
    return answer(fw, FWG_RESULT_ACCEPTED);
}

void fw_ctrl_boot(fw_t *fw)
{
    if (fw->state == FWG_STATE_BOOT) {
        transition(fw, FWG_EVENT_BOOTED);
    }
}

/* what in a tick's inputs forbids arming: a latching cause or a channel problem (drift excepted:
 * arming zeroes again) */
static uint16_t unready(const fw_t *fw, uint16_t causes)
{
    return (uint16_t)((causes & FWG_LATCHING) | (fw->channel_flags & (uint16_t)~(FWG_FAULT_DEGRADED | FWG_FAULT_CHANNEL_DRIFT)));
}

static uint8_t refuse(fw_t *fw, uint8_t why, uint16_t flags)
{
    fw->refusal = why;
    fw->refusal_flags = flags;
    copy_reason(&fw->refusal_reason, &fw->enc_reason); /* the words of a refusal are those of its tick */
    fw->refusal_theta = fw->last_theta_wide;
    fw->refusal_theta_seen = fw->last_theta_seen;
    return answer(fw, FWG_RESULT_REJECTED_NOT_READY);
}

/* Arming needs the hub inside the joint limits (its last plausible angle). */
static bool outside_limits(const fw_t *fw)
{
    return !fw->last_theta_seen || !(fw->cfg.theta_min_rad <= fw->last_theta_wide && fw->last_theta_wide <= fw->cfg.theta_max_rad);
}

uint8_t fw_req_arm(fw_t *fw)
{
    if (fw->state != FWG_STATE_IDLE) {
        return answer(fw, FWG_RESULT_REJECTED_STATE);
    }
    if (!fw->cfg.has_torque_limit) {
        return refuse(fw, FW_REFUSAL_NO_TORQUE_LIMIT, 0u);
    }
    if (fw->ticked) { /* nothing read yet: the first tick in ARMED decides */
        uint16_t bad = unready(fw, fw->active_causes);
        if (bad) {
            return refuse(fw, FW_REFUSAL_INPUTS, bad);
        }
        if (outside_limits(fw)) {
            return refuse(fw, FW_REFUSAL_OUTSIDE_LIMITS, 0u);
        }
    }
    fw->refusal = FW_REFUSAL_NONE;
    fw->refusal_flags = 0u;
    fw->has_armed_at = fw->has_running_since = false;
    uint8_t result = event(fw, FWG_EVENT_ARM);
    fw_zero_start(&fw->zero, &fw->cfg); /* the tare of this arm; RUNNING once it completes */
    return result;
}

uint8_t fw_req_zero(fw_t *fw)
{
    if (fw->state != FWG_STATE_IDLE) { /* offsets never change while RUNNING */
        return answer(fw, FWG_RESULT_REJECTED_STATE);
    }
    fw_zero_start(&fw->zero, &fw->cfg);
    return answer(fw, FWG_RESULT_ACCEPTED);
}

uint8_t fw_req_disarm(fw_t *fw)
{
    return event(fw, FWG_EVENT_DISARM);
}

uint8_t fw_req_estop(fw_t *fw)
{
    fw->faults |= FWG_FAULT_ESTOP;
    return event(fw, FWG_EVENT_ESTOP);
}

uint8_t fw_req_reset(fw_t *fw)
{
    /* a reset also clears the driver's own errors, so a driver fault does not block it */
    const uint16_t clearable = FWG_FAULT_DRIVER_FAULT;
    if (fw->state == FWG_STATE_IDLE && (fw->active_causes & clearable)) {
        return answer(fw, FWG_RESULT_ACCEPTED);
    }
    if (fw->state != FWG_STATE_FAULT && fw->state != FWG_STATE_ESTOP) {
        return answer(fw, FWG_RESULT_REJECTED_STATE);
    }
    if (fw->faults & fw->active_causes & FWG_LATCHING & (uint16_t)~clearable) {
        return answer(fw, FWG_RESULT_REJECTED_CAUSE_PRESENT);
    }
    fw->faults = 0u;
    fw->fault_reason.kind = FW_WHY_NONE;
    return event(fw, FWG_EVENT_RESET);
}

uint8_t fw_req_setpoint(fw_t *fw, fw_real_t theta_f, fw_wide_t wide)
{
    if (fw->state != FWG_STATE_IDLE && fw->state != FWG_STATE_ARMED && fw->state != FWG_STATE_RUNNING) {
        return answer(fw, FWG_RESULT_REJECTED_STATE);
    }
    /* Limits.check_setpoint */
    if (!fw_isfinite_wide(wide) || !(fw->cfg.theta_min_rad <= wide && wide <= fw->cfg.theta_max_rad)) {
        return answer(fw, FWG_RESULT_REJECTED_VALUE);
    }
    fw->cfg.theta_f_rad = theta_f;
    return answer(fw, FWG_RESULT_ACCEPTED);
}

uint8_t fw_req_gains(fw_t *fw, fw_real_t kp, fw_real_t kv, const fw_real_t *kf, unsigned n_kf)
{
    if (n_kf != fw->cfg.n_channels) {
        return answer(fw, FWG_RESULT_REJECTED_VALUE);
    }
    /* Channel and Gains validation: kf finite >= 0, kp and kv finite > 0 */
    for (unsigned i = 0u; i < n_kf; i++) {
        if (!fw_isfinite(kf[i]) || kf[i] < FW_REAL(0.0)) {
            return answer(fw, FWG_RESULT_REJECTED_VALUE);
        }
    }
    if (!fw_isfinite(kp) || !(kp > FW_REAL(0.0)) || !fw_isfinite(kv) || !(kv > FW_REAL(0.0))) {
        return answer(fw, FWG_RESULT_REJECTED_VALUE);
    }
    if (fw->state != FWG_STATE_IDLE) {
        return answer(fw, FWG_RESULT_REJECTED_STATE);
    }
    fw->cfg.kp_nm_per_rad = kp;
    fw->cfg.kv_nms_per_rad = kv;
    for (unsigned i = 0u; i < n_kf; i++) {
        fw->cfg.channels[i].kf = kf[i];
    }
    return answer(fw, FWG_RESULT_ACCEPTED);
}

uint8_t fw_req_invalid(fw_t *fw)
{
    return answer(fw, FWG_RESULT_REJECTED_VALUE);
}

uint8_t fw_req_unsupported(fw_t *fw)
{
    if (fw->state != FWG_STATE_IDLE) {
        return answer(fw, FWG_RESULT_REJECTED_STATE); /* the model's first rule: experiments in IDLE only */
    }
    return answer(fw, FWG_RESULT_REJECTED_UNSUPPORTED);
}

uint16_t fw_shown_faults(const fw_t *fw)
{
    return (uint16_t)(fw->faults | fw->channel_flags);
}

uint8_t fw_active_channels(const fw_t *fw)
{
    uint8_t bits = 0u;
    for (unsigned i = 0u; i < fw->cfg.n_channels; i++) {
        if (fw->cfg.channels[i].kf > FW_REAL(0.0) && fw->ch_active[i]) {
            bits = (uint8_t)(bits | (1u << i));
        }
    }
    return bits;
}

/* ---- the tick ------------------------------------------------------------------------------ */

static void reason(fw_reason_t *r, uint8_t kind, fw_wide_t a, fw_wide_t b, fw_wide_t c)
{
    r->kind = kind;
    r->a = a;
    r->b = b;
    r->c = c;
}

static fw_wide_t wabs(fw_wide_t x)
{
    return x < 0.0 ? -x : x;
}

/* Whether a finite hub sample cannot be true (Firmware._implausible_joint): outside the joint
 * limits plus the margin, faster than the hub turns, or a jump from the previous sample beyond
 * max velocity x (elapsed + one period) + one count.  Every finite sample becomes the reference
 * for the next.  The plausibility checks of the hub live here, one rule each. */
static bool implausible_joint(fw_t *fw, fw_time_t t, fw_time_t period)
{
    const fw_inputs_t *in = &fw->in;
    const fw_config_t *c = &fw->cfg;
    fw_wide_t th = in->theta_wide, thd = in->thetadot_wide, vmax = c->max_hub_velocity_rad_s;
    fw_wide_t lo = fw->plausible_lo, hi = fw->plausible_hi;
    fw_time_t sample_t = t - in->joint_age_s;
    bool had = fw->joint_prev_seen;
    fw_time_t prev_t = fw->joint_prev_t;
    fw_wide_t prev_th = fw->joint_prev_theta;
    fw->joint_prev_seen = true;
    fw->joint_prev_t = sample_t;
    fw->joint_prev_theta = th;
    if (!(lo <= th && th <= hi)) {
        reason(&fw->enc_reason, FW_WHY_OUTSIDE_LIMITS, th, 0.0, 0.0);
        return true;
    }
    if (wabs(thd) > vmax) {
        reason(&fw->enc_reason, FW_WHY_TOO_FAST, thd, 0.0, 0.0);
        return true;
    }
    if (had && sample_t != prev_t) {
        fw_time_t elapsed = sample_t - prev_t;
        fw_wide_t bound = vmax * (elapsed + period) + c->encoder_step_rad;
        if (!(wabs(th - prev_th) <= bound)) {
            reason(&fw->enc_reason, FW_WHY_JUMP, th - prev_th, elapsed, bound);
            return true;
        }
    }
    return false;
}

/* Latching causes of the joint side, and each channel's problem (0: healthy). */
static uint16_t check(fw_t *fw, fw_time_t t, fw_time_t period, uint16_t *problems)
{
    const fw_inputs_t *in = &fw->in;
    uint16_t causes = 0u;
    fw->enc_reason.kind = FW_WHY_NONE;
    if (!in->joint_seen || !(fw_isfinite(in->theta_rad) && fw_isfinite(in->thetadot_rad_s))) {
        causes |= FWG_FAULT_ENCODER_INVALID;
        reason(&fw->enc_reason, FW_WHY_NOT_FINITE, 0.0, 0.0, 0.0);
    } else if (implausible_joint(fw, t, period)) {
        causes |= FWG_FAULT_ENCODER_INVALID;
    }
    if (!in->joint_seen || !(in->joint_age_s <= fw->cfg.max_input_age_s)) {
        causes |= FWG_FAULT_ENCODER_STALE;
    }
    if (in->driver_fault) {
        causes |= FWG_FAULT_DRIVER_FAULT;
    }
    if (in->bus_fault) {
        causes |= FWG_FAULT_BUS_ERROR;
    }
    for (unsigned i = 0u; i < fw->cfg.n_channels; i++) {
        const fw_channel_cfg_t *c = &fw->cfg.channels[i];
        fw_wide_t v = in->f_wide[i];
        uint16_t p = 0u;
        if (!in->f_seen[i] || !(in->f_age_s[i] <= fw->cfg.max_input_age_s)) {
            p |= FWG_FAULT_CHANNEL_STALE;
        }
        fw_wide_t mag = v < 0.0 ? -v : v;
        if (!in->f_seen[i] || !(fw_isfinite_wide(v) && mag <= c->range_f) || !in->f_valid[i]) {
            p |= FWG_FAULT_CHANNEL_INVALID;
        }
        problems[i] = p;
    }
    return causes;
}

/* Take failing channels out of service, return healthy ones after channel_recover_s; fade[i]
 * is 1 in service, falling to 0 over channel_fade_s. */
static void channel_health(fw_t *fw, fw_time_t t, const uint16_t *problems, fw_real_t *fade)
{
    unsigned n = fw->cfg.n_channels;
    bool any = false;
    for (unsigned i = 0u; i < n; i++) {
        any = any || problems[i] != 0u;
    }
    if (fw->all_in_service && !any) { /* the healthy tick: nothing to change */
        fw->channel_flags = 0u;
        for (unsigned i = 0u; i < n; i++) {
            fade[i] = FW_REAL(1.0);
        }
        return;
    }
    uint16_t flags = 0u;
    bool degraded = false, all = true;
    for (unsigned i = 0u; i < n; i++) {
        if (problems[i]) {
            flags |= problems[i];
            if (fw->ch_active[i]) {
                fw->ch_active[i] = false;
                fw->ch_dropped_at[i] = t;
            }
            fw->ch_has_since[i] = false;
        } else if (!fw->ch_active[i]) {
            if (!fw->ch_has_since[i]) {
                fw->ch_has_since[i] = true;
                fw->ch_healthy_since[i] = t;
            }
            if (t - fw->ch_healthy_since[i] >= fw->cfg.channel_recover_s - FW_TIME_EPS) {
                fw->ch_active[i] = true;
            }
        }
        if (fw->ch_active[i]) {
            fade[i] = FW_REAL(1.0);
        } else {
            fw_time_t x = 1.0 - (t - fw->ch_dropped_at[i]) / fw->cfg.channel_fade_s;
            fade[i] = (fw_real_t)(x > 0.0 ? x : 0.0); /* max(0.0, x) */
        }
    }
    for (unsigned i = 0u; i < n; i++) {
        degraded = degraded || (!fw->ch_active[i] && fw->cfg.channels[i].kf > FW_REAL(0.0));
        all = all && fw->ch_active[i];
    }
    if (degraded) {
        flags |= FWG_FAULT_DEGRADED;
    }
    fw->channel_flags = flags;
    fw->all_in_service = all;
}

static void fault(fw_t *fw, uint16_t flags)
{
    if ((flags & FWG_FAULT_ENCODER_INVALID) && !(fw->faults & FWG_FAULT_ENCODER_INVALID) && fw->enc_reason.kind != FW_WHY_NONE) {
        copy_reason(&fw->fault_reason, &fw->enc_reason); /* why it latched, kept until a reset */
    }
    fw->faults |= flags;
    if (fw->state != FWG_STATE_ESTOP) {
        transition(fw, FWG_EVENT_FAULT);
    }
}

void fw_note_overruns(fw_t *fw, uint32_t consecutive)
{
    fw->overruns++;
    bool live = fw->state == FWG_STATE_ARMED || fw->state == FWG_STATE_RUNNING; /* no torque out: only counted */
    if (live && consecutive >= fw->cfg.overrun_fault_count) {
        fault(fw, FWG_FAULT_OVERRUN);
    }
}

/* This tick's sample into the tare window (an unusable hub sample refuses the tare). */
static void zero_sample(fw_t *fw, uint16_t causes, const uint16_t *problems)
{
    if (fw->state != FWG_STATE_IDLE && fw->state != FWG_STATE_ARMED) {
        fw_zero_abort(&fw->zero, FW_ZWHY_INTERRUPTED, fw->state);
        return;
    }
    if (causes & (FWG_FAULT_ENCODER_STALE | FWG_FAULT_ENCODER_INVALID)) {
        fw_zero_abort(&fw->zero, FW_ZWHY_NO_HUB, 0u);
        return;
    }
    bool usable[FW_MAX_CHANNELS];
    for (unsigned i = 0u; i < FW_MAX_CHANNELS; i++) {
        usable[i] = problems[i] == 0u;
    }
    fw_zero_add(&fw->zero, &fw->cfg, fw->in.thetadot_wide, fw->in.f_wide, usable);
}

/* ARMED -> RUNNING once the tare is done, with good inputs and the driver ready; -> IDLE (refused,
 * nothing latched) on a bad input, a refused tare or a driver not ready in time.  The tick that
 * completes the tare still outputs no torque: RUNNING starts on the next. */
static void verify_arming(fw_t *fw, fw_time_t t, uint16_t causes, const uint16_t *problems)
{
    uint16_t bad = unready(fw, causes);
    bool outside = !bad && outside_limits(fw);
    if (bad || outside) {
        fw_zero_abort(&fw->zero, FW_ZWHY_ARM_REFUSED, 0u);
        transition(fw, FWG_EVENT_DISARM);
        refuse(fw, bad ? FW_REFUSAL_INPUTS : FW_REFUSAL_OUTSIDE_LIMITS, bad);
        return;
    }
    if (!fw->has_armed_at) {
        fw->has_armed_at = true;
        fw->armed_at = t;
    }
    if (fw_zero_busy(&fw->zero)) {
        zero_sample(fw, causes, problems);
        if (fw->zero.state != FWG_ZERO_ZEROING && fw->zero.state != FWG_ZERO_ZEROED) {
            transition(fw, FWG_EVENT_DISARM);
            refuse(fw, FW_REFUSAL_ZEROING, 0u);
            fw->refusal_zreason.kind = fw->zero.reason.kind;
            fw->refusal_zreason.channel = fw->zero.reason.channel;
            fw->refusal_zreason.value = fw->zero.reason.value;
        }
        return;
    }
    if (fw->in.driver_ready) {
        transition(fw, FWG_EVENT_READY); /* this tick is the first sample */
        fw->has_running_since = true;
        fw->running_since = t;
    } else if (t - fw->armed_at >= fw->cfg.driver_ready_timeout_s - FW_TIME_EPS) {
        transition(fw, FWG_EVENT_DISARM);
        refuse(fw, FW_REFUSAL_DRIVER_TIMEOUT, 0u);
    }
}

static void record(fw_t *fw, fw_time_t t)
{
    fw_record_t *r = &fw->rec;
    r->t_s = t;
    r->state = fw->state;
    r->faults = fw_shown_faults(fw);
    r->joint_seen = fw->in.joint_seen;
    r->theta_rad = fw->in.theta_rad;
    r->thetadot_rad_s = fw->in.thetadot_rad_s;
    r->f_seen = 0u;
    r->active = 0u;
    for (unsigned i = 0u; i < fw->cfg.n_channels; i++) {
        r->f[i] = fw->in.f[i];
        r->f_seen = (uint8_t)(r->f_seen | (fw->in.f_seen[i] ? 1u << i : 0u));
        r->integrals[i] = fw->law.integrals[i];
        r->active = (uint8_t)(r->active | (fw->ch_active[i] ? 1u << i : 0u));
    }
    r->has_out = fw->has_out ? (fw->out.valid ? 1u : 2u) : 0u;
    r->tau_raw_nm = fw->has_out ? fw->out.tau_raw_nm : FW_REAL(0.0);
    r->tau_nm = fw->last_tau;
    r->v_ctrl = fw->out.v_ctrl;
    r->dt_margin = fw->out.dt_margin;
    r->setpoint_rad = fw->cfg.theta_f_rad;
}

void fw_ctrl_update(fw_t *fw, fw_time_t t, fw_time_t period)
{
    uint16_t problems[FW_MAX_CHANNELS] = {0u, 0u, 0u};
    fw_real_t fade[FW_MAX_CHANNELS] = {FW_REAL(1.0), FW_REAL(1.0), FW_REAL(1.0)};

    /* checks */
    uint16_t causes = check(fw, t, period, problems);
    fw->active_causes = causes;
    if (!(causes & FWG_FAULT_ENCODER_INVALID)) { /* the status reports the last plausible angle */
        fw->last_theta = fw->in.theta_rad;
        fw->last_theta_wide = fw->in.theta_wide;
        fw->last_theta_seen = true;
    }
    fw_zeroing_t *z = &fw->zero;
    unsigned n = fw->cfg.n_channels;
    bool drifted = fw_zero_drifted(z, n);
    for (unsigned i = 0u; drifted && i < n; i++) { /* beyond its limit a channel leaves service until the next tare */
        if (z->drift[i] == FWG_DRIFT_LIMIT) {
            problems[i] |= FWG_FAULT_CHANNEL_DRIFT;
        }
    }
    channel_health(fw, t, problems, fade);
    if (drifted) {
        fw->channel_flags |= FWG_FAULT_CHANNEL_DRIFT | FWG_FAULT_DEGRADED;
    }
    fw_ctrl_boot(fw);
    fw->ticked = true;

    /* state */
    if (fw->state == FWG_STATE_ARMED) {
        verify_arming(fw, t, causes, problems);
    } else if (fw_zero_busy(z)) {
        zero_sample(fw, causes, problems); /* a tare asked for in IDLE */
    }
    if ((causes & FWG_LATCHING) && fw->state == FWG_STATE_RUNNING) {
        fault(fw, causes & FWG_LATCHING);
    } else if (fw->state == FWG_STATE_RUNNING && !fw->in.driver_ready) {
        fault(fw, FWG_FAULT_DRIVER_FAULT); /* the driver left the torque-applying state on its own */
    }

    /* control: the channels' samples less their offsets */
    fw_wide_t zf[FW_MAX_CHANNELS] = {0.0, 0.0, 0.0};
    bool usable = true;
    for (unsigned i = 0u; i < n; i++) {
        zf[i] = z->shift ? fw->in.f_wide[i] - z->offsets[i] : fw->in.f_wide[i];
        fw->in.f[i] = (fw_real_t)zf[i];
        usable = usable && problems[i] == 0u;
    }
    fw_real_t tau = FW_REAL(0.0);
    fw->has_out = false;
    if (fw->state == FWG_STATE_RUNNING) {
        fw_zero_watch(z, &fw->cfg, fw->in.thetadot_wide, zf, usable);
        fw_real_t kf[FW_MAX_CHANNELS];
        for (unsigned i = 0u; i < fw->cfg.n_channels; i++) {
            kf[i] = fw->cfg.channels[i].kf;
        }
        fw_law_params_t p = {fw->cfg.kp_nm_per_rad, fw->cfg.kv_nms_per_rad, fw->cfg.torque_limit_nm, fw->cfg.theta_f_rad,
                             (fw_real_t)period, kf, fw->cfg.n_channels, fw->cfg.accumulation};
        fw_law_step(&fw->law, &p, fw->in.theta_rad, fw->in.thetadot_rad_s, fw->in.f, fw->ch_active, fade, &fw->out);
        fw->has_out = true;
        if (fw->out.valid) {
            tau = fw->out.tau_nm;
        } else {
            fault(fw, FWG_FAULT_TORQUE_INVALID);
        }
    }

    /* output */
    fw->last_tau = tau;
    record(fw, t);
}
