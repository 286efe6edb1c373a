#include "fw.h"
#include "fw_bus.h"
#include "fw_ctrl.h"

/* Field by field: a struct assignment is a memcpy call for the compiler, and the firmware's
 * objects reference no libc symbol at all (tests/test_firmware_c.py checks with nm). */
static void copy_config(fw_config_t *dst, const fw_config_t *src)
{
    dst->kp_nm_per_rad = src->kp_nm_per_rad;
    dst->kv_nms_per_rad = src->kv_nms_per_rad;
    dst->torque_limit_nm = src->torque_limit_nm;
    dst->theta_min_rad = src->theta_min_rad;
    dst->theta_max_rad = src->theta_max_rad;
    dst->theta_margin_rad = src->theta_margin_rad;
    dst->max_hub_velocity_rad_s = src->max_hub_velocity_rad_s;
    dst->encoder_step_rad = src->encoder_step_rad;
    dst->theta_f_rad = src->theta_f_rad;
    dst->max_input_age_s = src->max_input_age_s;
    dst->channel_fade_s = src->channel_fade_s;
    dst->channel_recover_s = src->channel_recover_s;
    dst->driver_ready_timeout_s = src->driver_ready_timeout_s;
    dst->zero_max_velocity_rad_s = src->zero_max_velocity_rad_s;
    dst->zero_ticks = src->zero_ticks;
    dst->drift_ticks = src->drift_ticks < 1u ? 1u : src->drift_ticks;
    dst->overrun_fault_count = src->overrun_fault_count;
    dst->bus_fault_ticks = src->bus_fault_ticks;
    dst->has_torque_limit = src->has_torque_limit;
    dst->accumulation = src->accumulation;
    dst->n_channels = src->n_channels < FW_MAX_CHANNELS ? src->n_channels : (uint8_t)FW_MAX_CHANNELS;
    for (unsigned i = 0u; i < FW_MAX_CHANNELS; i++) {
        dst->channels[i].kf = src->channels[i].kf;
        dst->channels[i].range_f = src->channels[i].range_f;
        dst->channels[i].scale = src->channels[i].scale;
        dst->channels[i].source = src->channels[i].source;
        dst->channels[i].has_status = src->channels[i].has_status;
        dst->channels[i].zero_max_offset_f = src->channels[i].zero_max_offset_f;
        dst->channels[i].zero_max_spread_f = src->channels[i].zero_max_spread_f;
        dst->channels[i].drift_warn_f = src->channels[i].drift_warn_f;
        dst->channels[i].drift_limit_f = src->channels[i].drift_limit_f;
    }
}

void fw_init(fw_t *fw, const fw_config_t *cfg)
{
    copy_config(&fw->cfg, cfg);
    fw_ctrl_init(fw);
    fw_bus_init(fw);
}

void fw_boot(fw_t *fw)
{
    fw_ctrl_boot(fw);
}

/* One tick, in the order firmware_model.loop.Loop runs it. */
size_t fw_tick(fw_t *fw, fw_time_t t, fw_time_t period, const fw_frame_t *rx, size_t n_rx, fw_frame_t *tx, size_t max_tx)
{
    fw_bus_read(fw, t, rx, n_rx);        /* E2E, decode, operator requests; then the inputs and their ages */
    fw_ctrl_update(fw, t, period);       /* checks -> channel health -> state machine -> law */
    return fw_bus_write(fw, t, tx, max_tx); /* TorqueCommand, then the status messages due */
}

void fw_view(const fw_t *fw, fw_view_t *v)
{
    bool out_ok = fw->has_out && fw->out.valid;
    v->kp_nm_per_rad = fw->cfg.kp_nm_per_rad;
    v->kv_nms_per_rad = fw->cfg.kv_nms_per_rad;
    v->ch_active = 0u;
    for (unsigned i = 0u; i < FW_MAX_CHANNELS; i++) {
        v->kf[i] = fw->cfg.channels[i].kf;
        v->integrals[i] = fw->law.integrals[i];
        v->ch_active = (uint8_t)(v->ch_active | (fw->ch_active[i] ? 1u << i : 0u));
    }
    v->theta_f_rad = fw->cfg.theta_f_rad;
    v->v_ctrl = out_ok ? fw->out.v_ctrl : FW_REAL(0.0);
    v->dt_margin = out_ok ? fw->out.dt_margin : FW_REAL(0.0);
    v->tau_nm = fw->last_tau;
    v->theta_rad = fw->last_theta_wide;
    v->theta_seen = fw->last_theta_seen;
    const fw_reason_t *src[2] = {&fw->fault_reason, &fw->refusal_reason};
    fw_reason_t *dst[2] = {&v->fault_reason, &v->refusal_reason};
    for (unsigned i = 0u; i < 2u; i++) { /* field by field: no memcpy */
        dst[i]->a = src[i]->a;
        dst[i]->b = src[i]->b;
        dst[i]->c = src[i]->c;
        dst[i]->kind = src[i]->kind;
    }
    v->out_ok = out_ok;
    v->zero_state = fw->zero.state;
    v->has_running_since = fw->has_running_since;
    v->running_since = fw->running_since;
    for (unsigned i = 0u; i < FW_MAX_CHANNELS; i++) {
        v->zero_offsets[i] = fw->zero.offsets[i];
    }
    v->refusal_zreason.kind = fw->refusal_zreason.kind;
    v->refusal_zreason.channel = fw->refusal_zreason.channel;
    v->refusal_zreason.value = fw->refusal_zreason.value;
    v->refusal_theta = fw->refusal_theta;
    v->refusal_theta_seen = fw->refusal_theta_seen;
    v->joint_seen = fw->joint_port.seen;
    v->driver_status = fw->joint_msg.driver_status;
    v->overruns = fw->overruns;
    v->requests = fw->requests;
    v->faults = fw->faults;
    v->channel_flags = fw->channel_flags;
    v->refusal_flags = fw->refusal_flags;
    v->state = fw->state;
    v->last_result = fw->last_result;
    v->active_channels = fw_active_channels(fw);
    v->refusal = fw->refusal;
    v->op_counter_echo = fw->op_counter_echo;
}

const fw_record_t *fw_last_record(const fw_t *fw)
{
    return &fw->rec;
}

const fw_e2e_stats_t *fw_e2e_stats(const fw_t *fw)
{
    return &fw->e2e;
}

void fw_read(fw_t *fw, fw_time_t t, const fw_frame_t *rx, size_t n_rx)
{
    fw_bus_read(fw, t, rx, n_rx);
}

size_t fw_abi_size(int which)
{
    switch (which) {
    case 0: return sizeof(fw_t);
    case 1: return sizeof(fw_config_t);
    case 2: return sizeof(fw_frame_t);
    case 3: return sizeof(fw_record_t);
    case 4: return sizeof(fw_e2e_stats_t);
    case 5: return sizeof(fw_real_t);
    case 6: return sizeof(fw_view_t);
    default: return 0u;
    }
}
