#include "fw_bus.h"
#include "fw_ctrl.h"
#include "fw_e2e.h"

#define FW_SCHEDULE_EPS 1e-9 /* hal.bus.Schedule.due_now's eps */

void fw_bus_init(fw_t *fw)
{
    fw_port_t none = {0.0, 0u, false};
    fw->joint_port = none;
    fw->strain_port = none;
    fw->accel_port = none;
    fw->staged_kf[0] = FW_REAL(0.0);
    fw->staged_kf[1] = FW_REAL(0.0);
    fw->staged_kf_set = false; /* the model's (nan, nan): a commit with two or more channels is rejected */
    fw->op_counter_echo = 0u;
    fw->requests = 0u;
    fw->failed_ticks = 0u;
    for (unsigned i = 0u; i < FWG_N_STATUS; i++) {
        fw->status_due[i] = 0.0;
        fw->status_cycle_s[i] = (fw_time_t)fwg_status_cycle_ms[i] / 1000.0;
    }
    for (unsigned i = 0u; i < FWG_N_MESSAGES; i++) {
        fw->tx_counter[i] = 0u;
        fw->rx_last[i] = 0u;
        fw->rx_has_last[i] = false;
    }
    fw->e2e.received = fw->e2e.accepted = fw->e2e.ignored = fw->e2e.lost = 0u;
    for (unsigned i = 0u; i < FWG_DROP_COUNT; i++) {
        fw->e2e.dropped[i] = 0u;
    }
    fw->sent = 0u;
}

static void put(fw_port_t *port, fw_time_t t)
{
    port->seen = true;
    port->seen_t = t;
    port->updates++;
}

/* ---- read ---------------------------------------------------------------------------------- */

static void operator_command(fw_t *fw, const uint8_t *data, uint8_t len)
{
    struct flexrig_operator_command_t m;
    flexrig_operator_command_unpack(&m, data, len);
    fw->op_counter_echo = m.alive_counter;
    fw_real_t setpoint = flexrig_operator_command_setpoint_decode(m.setpoint);
    fw_wide_t wide = FWG_OPERATOR_COMMAND_SETPOINT_DECODE_W(m.setpoint);
    switch (m.request) {
    case FWG_REQUEST_ARM: fw_req_arm(fw); break;
    case FWG_REQUEST_DISARM: fw_req_disarm(fw); break;
    case FWG_REQUEST_RESET: fw_req_reset(fw); break; /* the flexrig driver has no errors to clear */
    case FWG_REQUEST_SETPOINT: fw_req_setpoint(fw, setpoint, wide); break;
    case FWG_REQUEST_ZERO: fw_req_zero(fw); break;
    case FWG_REQUEST_NONE: break; /* a no-op: an echo ping */
    default: fw_req_invalid(fw); break; /* a code the DBC does not define: rejected */
    }
}

static void gain_config(fw_t *fw, const uint8_t *data, uint8_t len)
{
    struct flexrig_gain_config_t m;
    flexrig_gain_config_unpack(&m, data, len);
    unsigned n = fw->cfg.n_channels;
    fw_real_t kf[FW_MAX_CHANNELS] = {flexrig_gain_config_kf0_decode(m.kf0), fw->staged_kf[0], fw->staged_kf[1]};
    bool carried[FW_MAX_CHANNELS] = {true, fw->staged_kf_set, fw->staged_kf_set}; /* (unstaged: the model's NaN) */
    for (unsigned i = n; i < FW_MAX_CHANNELS; i++) {
        if (carried[i] && kf[i] != FW_REAL(0.0)) {
            fw_req_invalid(fw); /* a gain for a channel the rig has not fitted: the set is rejected, never dropped */
            return;
        }
    }
    if (n >= 2u && !fw->staged_kf_set) {
        fw_req_invalid(fw); /* kf1 is the model's NaN: Channel(kf=nan) is a ConfigError */
        return;
    }
    fw_req_gains(fw, flexrig_gain_config_kp_decode(m.kp), flexrig_gain_config_kv_decode(m.kv), kf, n);
}

static void dispatch(fw_t *fw, fw_time_t t, int msg, const fw_frame_t *fr)
{
    switch (msg) {
    case FWG_MSG_MOTOR_FEEDBACK:
        flexrig_motor_feedback_unpack(&fw->joint_msg, fr->data, fr->len);
        put(&fw->joint_port, t);
        return;
    case FWG_MSG_STRAIN_SAMPLE:
        flexrig_strain_sample_unpack(&fw->strain_msg, fr->data, fr->len);
        put(&fw->strain_port, t);
        return;
    case FWG_MSG_TIP_ACCEL:
        flexrig_tip_accel_unpack(&fw->accel_msg, fr->data, fr->len);
        put(&fw->accel_port, t);
        return;
    default:
        break;
    }
    fw->requests++;
    if (msg == FWG_MSG_E_STOP) {
        struct flexrig_e_stop_t m;
        flexrig_e_stop_unpack(&m, fr->data, fr->len);
        if (m.e_stop_active) {
            fw_req_estop(fw);
        }
    } else if (msg == FWG_MSG_OPERATOR_COMMAND) {
        operator_command(fw, fr->data, fr->len);
    } else if (msg == FWG_MSG_GAIN_CONFIG_KF) {
        struct flexrig_gain_config_kf_t m;
        flexrig_gain_config_kf_unpack(&m, fr->data, fr->len);
        fw->staged_kf[0] = flexrig_gain_config_kf_kf1_decode(m.kf1);
        fw->staged_kf[1] = flexrig_gain_config_kf_kf2_decode(m.kf2);
        fw->staged_kf_set = true;
    } else if (msg == FWG_MSG_GAIN_CONFIG) {
        gain_config(fw, fr->data, fr->len);
    } else if (msg == FWG_MSG_EXPERIMENT_REQUEST) {
        fw_req_unsupported(fw); /* identification experiments (issue 18) run in the Python model only: refused by name */
    }
}

void fw_receive(fw_t *fw, fw_time_t t, const fw_frame_t *frame)
{
    int msg = fw_e2e_receive(fw, frame);
    if (msg >= 0) {
        dispatch(fw, t, msg, frame);
    }
}

/* One channel's sample from its device's port (FirmwareBus.read). */
static void channel_input(fw_t *fw, fw_time_t t, unsigned i)
{
    const fw_channel_cfg_t *c = &fw->cfg.channels[i];
    const fw_port_t *port = c->source == FW_SRC_TIP_ACCEL ? &fw->accel_port : &fw->strain_port;
    fw_real_t v = FW_REAL(0.0);
    fw_wide_t w = 0.0;
    bool ok = true;
    if (c->source == FW_SRC_STRAIN0) {
        v = flexrig_strain_sample_strain0_decode(fw->strain_msg.strain0);
        w = FWG_STRAIN_SAMPLE_STRAIN0_DECODE_W(fw->strain_msg.strain0);
        ok = fw->strain_msg.amp_status == FWG_AMP_STATUS_OK;
    } else if (c->source == FW_SRC_STRAIN1) {
        v = flexrig_strain_sample_strain1_decode(fw->strain_msg.strain1);
        w = FWG_STRAIN_SAMPLE_STRAIN1_DECODE_W(fw->strain_msg.strain1);
        ok = fw->strain_msg.amp_status == FWG_AMP_STATUS_OK;
    } else {
        v = flexrig_tip_accel_tip_acceleration_decode(fw->accel_msg.tip_acceleration);
        w = FWG_TIP_ACCEL_TIP_ACCELERATION_DECODE_W(fw->accel_msg.tip_acceleration);
        ok = fw->accel_msg.accel_status == FWG_ACCEL_STATUS_OK;
    }
    fw->in.f_seen[i] = port->seen;
    (void)v; /* f is the model's double value (it decides the range, the tare and the drift), the law's f its rounding */
    fw->in.f_wide[i] = port->seen ? w * c->scale : 0.0;
    fw->in.f[i] = (fw_real_t)fw->in.f_wide[i];
    fw->in.f_age_s[i] = port->seen ? t - port->seen_t : 0.0;
    fw->in.f_valid[i] = !c->has_status || !port->seen || ok; /* no sample yet reads as status 0 */
}

void fw_bus_read(fw_t *fw, fw_time_t t, const fw_frame_t *rx, size_t n_rx)
{
    for (size_t k = 0u; k < n_rx; k++) {
        fw_receive(fw, t, &rx[k]);
    }
    fw_inputs_t *in = &fw->in;
    const fw_port_t *jp = &fw->joint_port;
    in->joint_seen = jp->seen;
    in->theta_rad = jp->seen ? flexrig_motor_feedback_encoder_angle_decode(fw->joint_msg.encoder_angle) : FW_REAL(0.0);
    in->thetadot_rad_s = jp->seen ? flexrig_motor_feedback_hub_velocity_decode(fw->joint_msg.hub_velocity) : FW_REAL(0.0);
    in->theta_wide = FWG_MOTOR_FEEDBACK_ENCODER_ANGLE_DECODE_W(fw->joint_msg.encoder_angle);
    in->thetadot_wide = FWG_MOTOR_FEEDBACK_HUB_VELOCITY_DECODE_W(fw->joint_msg.hub_velocity);
    in->joint_age_s = jp->seen ? t - jp->seen_t : 0.0;
    in->driver_fault = jp->seen && !FWG_DRIVER_HEALTHY_STATUS(fw->joint_msg.driver_status);
    in->driver_ready = true; /* the flexrig driver applies torque whenever enabled */
    for (unsigned i = 0u; i < fw->cfg.n_channels; i++) {
        channel_input(fw, t, i);
    }
    in->bus_fault = fw->failed_ticks >= fw->cfg.bus_fault_ticks;
}

/* ---- write --------------------------------------------------------------------------------- */

/* The encoding rule of cantools' Python encoder, which the model's frames carry: a value outside
 * the signal's DBC range is clipped to it (hal.codec.Codec.encode), then raw = round((value -
 * offset) / scale) with Python's round, half to even.  The generated C *_encode truncates
 * toward zero (and --use-round calls libm's round, half away from zero), so neither gives the
 * model's bytes on a tie; this computes the raw value by the Python rule and the generated
 * *_pack places it. */
static int32_t encode(fw_real_t v, fw_real_t scale, fw_real_t offset, fw_real_t lo, fw_real_t hi)
{
    if (!(lo <= v && v <= hi)) {
        v = v < lo ? lo : hi;
    }
    fw_real_t x = (v - offset) / scale;
    int32_t i = (int32_t)x; /* toward zero; |x| < 2^31 after the clip */
    fw_real_t fl = (fw_real_t)i;
    if (fl > x) { /* floor */
        i -= 1;
        fl -= FW_REAL(1.0);
    }
    fw_real_t frac = x - fl; /* exact: x and its floor are within one unit */
    if (frac > FW_REAL(0.5) || (frac == FW_REAL(0.5) && (i & 1))) {
        i += 1;
    }
    return i;
}

#define ENCODE(MSG, SIG, v) encode((v), FWG_##MSG##_##SIG##_SCALE, FWG_##MSG##_##SIG##_OFFSET, FWG_##MSG##_##SIG##_MIN, FWG_##MSG##_##SIG##_MAX)

/* A status value the firmware reports but does not bound (hal.codec.Codec.encode with
 * mark_out_of_range): a value that does not exist (the model's NaN: `exists` false, or not a
 * number) goes out as the signal's NOT_AVAILABLE entry, one that does not fit as OUT_OF_RANGE. */
static int32_t encode_marked(bool exists, fw_real_t v, fw_real_t scale, fw_real_t offset, fw_real_t lo, fw_real_t hi, int has_oor, int32_t oor,
                             int has_na, int32_t na)
{
    bool nan = !exists || v != v;
    if (!nan && lo <= v && v <= hi) {
        return encode(v, scale, offset, lo, hi);
    }
    if (nan && has_na) {
        return na;
    }
    return has_oor ? oor : encode(v, scale, offset, lo, hi); /* (every marked signal here has OUT_OF_RANGE) */
}

#define ENCODE_MARKED(MSG, SIG, exists, v)                                                                                          \
    encode_marked((exists), (v), FWG_##MSG##_##SIG##_SCALE, FWG_##MSG##_##SIG##_OFFSET, FWG_##MSG##_##SIG##_MIN, FWG_##MSG##_##SIG##_MAX, \
                  FWG_##MSG##_##SIG##_HAS_OUT_OF_RANGE, FWG_##MSG##_##SIG##_OUT_OF_RANGE, FWG_##MSG##_##SIG##_HAS_NOT_AVAILABLE,        \
                  FWG_##MSG##_##SIG##_NOT_AVAILABLE)

/* The torque signals have no markers: the rig file's validation (flexrig.rigfile.check_signal_ranges)
 * makes the torque limit fit them, so encode()'s clip is never reached (the model would refuse). */
static void torque_frame(fw_t *fw, fw_frame_t *fr, fw_real_t torque, bool enable)
{
    struct flexrig_torque_command_t m = {0u, 0u, 0u, 0};
    m.alive_counter = fw_e2e_next_counter(fw, FWG_MSG_TORQUE_COMMAND);
    m.drive_enable = enable ? 1u : 0u;
    m.torque_cmd = (int16_t)ENCODE(TORQUE_COMMAND, TORQUE_CMD, torque);
    flexrig_torque_command_pack(fr->data, &m, sizeof fr->data);
    fw_e2e_seal(fr, FWG_MSG_TORQUE_COMMAND);
}

static void status_frame(fw_t *fw, unsigned which, fw_frame_t *fr)
{
    unsigned msg = fwg_status_msg[which];
    uint8_t counter = fw_e2e_next_counter(fw, msg);
    bool out_ok = fw->has_out && fw->out.valid;
    if (which == FWG_STATUS_FW_STATUS) {
        struct flexrig_fw_status_t m = {0u, counter, fw->state, fw_shown_faults(fw), fw->last_result, fw_active_channels(fw),
                                        (uint8_t)(fw->overruns < 255u ? fw->overruns : 255u), 0};
        m.hub_angle_fw = (int16_t)ENCODE_MARKED(FW_STATUS, HUB_ANGLE_FW, fw->last_theta_seen, fw->last_theta);
        flexrig_fw_status_pack(fr->data, &m, sizeof fr->data);
    } else if (which == FWG_STATUS_FW_TELEMETRY) {
        struct flexrig_fw_telemetry_t m = {0u, counter, fw->op_counter_echo, 0, 0u, 0};
        m.torque_fw = (int16_t)ENCODE(FW_TELEMETRY, TORQUE_FW, fw->last_tau);
        m.lyapunov_ctrl = (uint16_t)ENCODE_MARKED(FW_TELEMETRY, LYAPUNOV_CTRL, out_ok, fw->out.v_ctrl);
        m.dt_margin = (int16_t)ENCODE_MARKED(FW_TELEMETRY, DT_MARGIN, out_ok, fw->out.dt_margin);
        flexrig_fw_telemetry_pack(fr->data, &m, sizeof fr->data);
    } else if (which == FWG_STATUS_FW_SETPOINT) {
        struct flexrig_fw_setpoint_t m = {0u, counter, 0};
        m.setpoint_fw = ENCODE_MARKED(FW_SETPOINT, SETPOINT_FW, true, fw->cfg.theta_f_rad);
        flexrig_fw_setpoint_pack(fr->data, &m, sizeof fr->data);
    } else if (which == FWG_STATUS_FW_ZERO) {
        unsigned n = fw->cfg.n_channels; /* a channel not fitted: not available */
        const fw_wide_t *o = fw->zero.offsets;
        struct flexrig_fw_zero_t m = {0u, counter, fw->zero.state, 0, 0, 0};
        m.zero_offset0 = (int16_t)ENCODE_MARKED(FW_ZERO, ZERO_OFFSET0, n > 0u, (fw_real_t)o[0]);
        m.zero_offset1 = (int16_t)ENCODE_MARKED(FW_ZERO, ZERO_OFFSET1, n > 1u, (fw_real_t)o[1]);
        m.zero_offset2 = (int16_t)ENCODE_MARKED(FW_ZERO, ZERO_OFFSET2, n > 2u, (fw_real_t)o[2]);
        flexrig_fw_zero_pack(fr->data, &m, sizeof fr->data);
    } else {
        unsigned n = fw->cfg.n_channels; /* a channel not fitted: not available */
        const fw_real_t *I = fw->law.integrals;
        struct flexrig_fw_accum_t m = {0u, counter, 0, 0, 0};
        m.accum0 = (int16_t)ENCODE_MARKED(FW_ACCUM, ACCUM0, n > 0u, I[0]);
        m.accum1 = (int16_t)ENCODE_MARKED(FW_ACCUM, ACCUM1, n > 1u, I[1]);
        m.accum2 = (int16_t)ENCODE_MARKED(FW_ACCUM, ACCUM2, n > 2u, I[2]);
        flexrig_fw_accum_pack(fr->data, &m, sizeof fr->data);
    }
    fw_e2e_seal(fr, msg);
}

size_t fw_bus_write(fw_t *fw, fw_time_t t, fw_frame_t *tx, size_t max_tx)
{
    size_t n = 0u;
    if (n < max_tx) {
        torque_frame(fw, &tx[n++], fw->last_tau, fw->state == FWG_STATE_RUNNING);
    }
    bool due[FWG_N_STATUS];
    fw_time_t now = t + FW_SCHEDULE_EPS; /* (the model computes this sum per message: the same value) */
    for (unsigned i = 0u; i < FWG_N_STATUS; i++) { /* hal.bus.Schedule.due_now: absolute deadlines, due += cycle */
        due[i] = now >= fw->status_due[i];
        if (due[i]) {
            while (fw->status_due[i] <= now) {
                fw->status_due[i] += fw->status_cycle_s[i];
            }
        }
    }
    for (unsigned i = 0u; i < FWG_N_STATUS && n < max_tx; i++) {
        if (due[i]) {
            status_frame(fw, i, &tx[n++]);
        }
    }
    return n;
}

size_t fw_safe_stop(fw_t *fw, fw_frame_t *tx, size_t max_tx)
{
    size_t n = 0u;
    for (; n < 3u && n < max_tx; n++) {
        torque_frame(fw, &tx[n], FW_REAL(0.0), false);
    }
    return n;
}

void fw_tx_result(fw_t *fw, bool torque_sent)
{
    fw->failed_ticks = torque_sent ? 0u : fw->failed_ticks + 1u;
    fw->sent += torque_sent ? 1u : 0u;
}

uint32_t fw_port_updates(const fw_t *fw, int which)
{
    return which == FW_SRC_TIP_ACCEL ? fw->accel_port.updates : which == FW_SRC_COUNT ? fw->joint_port.updates : fw->strain_port.updates;
}
