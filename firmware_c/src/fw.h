/* The strain-feedback firmware in C: the same firmware as firmware_model/ (the specification)
 * with its bus side (hal/firmware_io.py, hal/codec.py, the flexrig driver profile), unit for
 * unit, tested back to back against it (tests/test_firmware_c.py).
 *
 * One struct holds all state (no heap, no statics, fixed-size arrays); one tick function runs
 * read -> update -> write over the frames received since the last tick and produces the frames
 * to send.  The loop's clock is outside: the caller passes the loop time t and the sample
 * interval period as firmware_model.loop.Loop does. */
#ifndef FW_H
#define FW_H

#include "fw_types.h"
#include "fw_gen.h"

#define FW_MAX_CHANNELS 3u /* FwAccum carries three accumulators, GainConfig(Kf) three gains */
#define FW_MAX_TX 8u       /* frames one tick can send: the torque and the three status messages */

/* Where a channel's f comes from (the rig's wiring, hal.ports.ChannelSource). */
enum { FW_SRC_STRAIN0 = 0, FW_SRC_STRAIN1 = 1, FW_SRC_TIP_ACCEL = 2, FW_SRC_COUNT };
enum { FW_ACC_INCREMENT = 0, FW_ACC_RECTANGULAR = 1 };

typedef struct {
    fw_real_t kf;      /* N m / (rad unit(f)^2) */
    fw_wide_t range_f; /* |f| beyond this is out of range (may be +inf: none) */
    fw_wide_t scale;   /* f = signal value * scale (SI units of f) */
    fw_wide_t zero_max_offset_f; /* tare refused beyond this offset (f units) */
    fw_wide_t zero_max_spread_f; /* tare refused beyond this standard deviation */
    fw_wide_t drift_warn_f;      /* RUNNING and still: a settled mean beyond this is CHANNEL_DRIFT */
    fw_wide_t drift_limit_f;     /* beyond this the channel leaves service until the next tare */
    uint8_t source;    /* FW_SRC_* */
    uint8_t has_status;/* the device's status signal must read OK */
} fw_channel_cfg_t;

/* firmware_model.config.FirmwareConfig, every field in the unit its name says. */
typedef struct {
    fw_real_t kp_nm_per_rad;
    fw_real_t kv_nms_per_rad;
    fw_real_t torque_limit_nm; /* used when has_torque_limit */
    fw_real_t theta_f_rad;
    fw_wide_t theta_min_rad;
    fw_wide_t theta_max_rad;
    fw_wide_t theta_margin_rad;       /* a hub sample beyond the limits by more than this is implausible */
    fw_wide_t max_hub_velocity_rad_s; /* the fastest the hub can turn */
    fw_wide_t encoder_step_rad;       /* one count of the joint encoder (the angle-step check's slack) */
    fw_time_t max_input_age_s;
    fw_time_t channel_fade_s;
    fw_time_t channel_recover_s;
    fw_time_t driver_ready_timeout_s;
    fw_wide_t zero_max_velocity_rad_s; /* the hub counts as still below this (tare, drift watch) */
    uint32_t zero_ticks;  /* samples in the tare window (0: no zeroing); FirmwareConfig.zero_ticks */
    uint32_t drift_ticks; /* samples in a drift block: max(1, round(drift_window_s rate_hz)) */
    uint32_t overrun_fault_count;
    uint32_t bus_fault_ticks; /* hal.firmware_io.FirmwareBus.bus_fault_ticks */
    uint8_t has_torque_limit;
    uint8_t accumulation; /* FW_ACC_* */
    uint8_t n_channels;
    fw_channel_cfg_t channels[FW_MAX_CHANNELS];
} fw_config_t;

/* Why a tare was refused (zeroing.py's reason, as a code and its numbers). */
enum { FW_ZWHY_NONE = 0, FW_ZWHY_MOVING = 1, FW_ZWHY_NO_SAMPLE = 2, FW_ZWHY_SPREAD = 3, FW_ZWHY_OFFSET = 4,
       FW_ZWHY_ARM_REFUSED = 5, FW_ZWHY_INTERRUPTED = 6, FW_ZWHY_NO_HUB = 7 };
typedef struct {
    fw_wide_t value; /* MOVING: velocity; SPREAD: spread; OFFSET: mean */
    uint8_t kind;    /* FW_ZWHY_* */
    uint8_t channel; /* NO_SAMPLE, SPREAD, OFFSET: the channel; INTERRUPTED: the state */
} fw_zreason_t;

/* firmware_model.zeroing.Zeroing */
typedef struct {
    fw_wide_t offsets[FW_MAX_CHANNELS]; /* removed from each channel's samples since the last tare */
    fw_wide_t sum[FW_MAX_CHANNELS], sq[FW_MAX_CHANNELS], drift_sum[FW_MAX_CHANNELS];
    uint32_t count, drift_count;
    fw_zreason_t reason;
    uint8_t state; /* FWG_ZERO_* */
    uint8_t drift[FW_MAX_CHANNELS]; /* FWG_DRIFT_* */
    bool shift;    /* any offset is not 0 */
} fw_zeroing_t;

/* firmware_model.law.LawState */
typedef struct {
    fw_real_t integrals[FW_MAX_CHANNELS];
    fw_real_t prev_f[FW_MAX_CHANNELS];
    fw_real_t terms[FW_MAX_CHANNELS]; /* kf_i f_i I_i of the previous tick */
    fw_real_t prev_theta;
    fw_real_t prev_thetadot;
    bool active[FW_MAX_CHANNELS]; /* in service on the previous tick */
    bool primed;
} fw_law_state_t;

/* firmware_model.law.LawOutput */
typedef struct {
    fw_real_t tau_raw_nm;
    fw_real_t tau_nm;
    fw_real_t v_ctrl;
    fw_real_t dt_margin;
    bool saturated;
    bool valid;
} fw_law_out_t;

/* firmware_model.firmware.Inputs: the latest samples and their ages at the tick's start. */
typedef struct {
    fw_real_t theta_rad;
    fw_real_t thetadot_rad_s;
    fw_wide_t theta_wide; /* the same hub sample in double, for the plausibility checks */
    fw_wide_t thetadot_wide;
    fw_real_t f[FW_MAX_CHANNELS];
    fw_wide_t f_wide[FW_MAX_CHANNELS]; /* the same f in double, for the range check */
    fw_time_t joint_age_s;
    fw_time_t f_age_s[FW_MAX_CHANNELS];
    bool joint_seen; /* false: never received (the model's NaN) */
    bool f_seen[FW_MAX_CHANNELS];
    bool f_valid[FW_MAX_CHANNELS];
    bool driver_fault;
    bool driver_ready;
    bool bus_fault;
} fw_inputs_t;

/* hal.ports.SensorPort: the latest sample of one device and the loop time it was first seen. */
typedef struct {
    fw_time_t seen_t;
    uint32_t updates;
    bool seen;
} fw_port_t;

/* hal.codec.E2EStats (dropped[] indexed by FWG_DROP_*) */
typedef struct {
    uint32_t received;
    uint32_t accepted;
    uint32_t ignored;
    uint32_t lost;
    uint32_t dropped[FWG_DROP_COUNT];
} fw_e2e_stats_t;

/* Why the last arm request was refused (firmware_model's Firmware.refusal, as a code). */
enum { FW_REFUSAL_NONE = 0, FW_REFUSAL_NO_TORQUE_LIMIT = 1, FW_REFUSAL_INPUTS = 2, FW_REFUSAL_DRIVER_TIMEOUT = 3, FW_REFUSAL_OUTSIDE_LIMITS = 4,
       FW_REFUSAL_ZEROING = 5 };

/* Why ENCODER_INVALID was raised (firmware_model's cause_reasons, as a code and its numbers;
 * the host binding words it as the model does). */
enum { FW_WHY_NONE = 0, FW_WHY_NOT_FINITE = 1, FW_WHY_OUTSIDE_LIMITS = 2, FW_WHY_TOO_FAST = 3, FW_WHY_JUMP = 4 };
typedef struct {
    fw_wide_t a, b, c; /* OUTSIDE_LIMITS: angle; TOO_FAST: velocity; JUMP: step, elapsed, bound */
    uint8_t kind;      /* FW_WHY_* */
} fw_reason_t;

/* The last tick as firmware_model.telemetry.TickRecord has it. */
typedef struct {
    fw_time_t t_s;
    fw_real_t theta_rad;
    fw_real_t thetadot_rad_s;
    fw_real_t f[FW_MAX_CHANNELS];
    fw_real_t integrals[FW_MAX_CHANNELS];
    fw_real_t tau_raw_nm;
    fw_real_t tau_nm;
    fw_real_t v_ctrl;
    fw_real_t dt_margin;
    fw_real_t setpoint_rad;
    uint16_t faults;
    uint8_t state;
    uint8_t has_out;    /* the law ran (else tau_raw 0, v_ctrl and dt_margin are the model's NaN) */
    uint8_t joint_seen; /* else theta, thetadot are the model's NaN */
    uint8_t f_seen;     /* bit i: f[i] is a number (else NaN) */
    uint8_t active;     /* bit i: channel i in service after this tick's health check */
} fw_record_t;

typedef struct {
    fw_config_t cfg; /* the gains in it change with an accepted GainConfig */

    /* the controller (firmware_model.firmware.Firmware) */
    uint8_t state;       /* FWG_STATE_* */
    uint8_t last_result; /* FWG_RESULT_* */
    uint16_t faults;     /* latched flags */
    uint16_t active_causes;
    uint16_t channel_flags;
    bool ticked;
    bool all_in_service;
    bool ch_active[FW_MAX_CHANNELS];
    bool ch_has_since[FW_MAX_CHANNELS];
    fw_time_t ch_dropped_at[FW_MAX_CHANNELS];
    fw_time_t ch_healthy_since[FW_MAX_CHANNELS];
    fw_law_state_t law;
    fw_law_out_t out;
    bool has_out;
    fw_real_t last_theta;  /* the last plausible hub angle (what the status reports) */
    fw_wide_t last_theta_wide;
    bool last_theta_seen;
    bool joint_prev_seen;  /* the last finite hub sample: (sample time, angle) */
    fw_time_t joint_prev_t;
    fw_wide_t joint_prev_theta;
    fw_wide_t plausible_lo, plausible_hi; /* the joint limits widened by the margin (computed once) */
    fw_reason_t enc_reason;     /* this tick's ENCODER_INVALID cause */
    fw_reason_t fault_reason;   /* why ENCODER_INVALID latched (cleared by reset) */
    fw_reason_t refusal_reason; /* the cause behind the last refusal */
    fw_real_t last_tau;
    bool has_armed_at;
    fw_time_t armed_at;
    bool has_running_since; /* the first RUNNING tick since the last arm */
    fw_time_t running_since;
    fw_zeroing_t zero;
    fw_zreason_t refusal_zreason; /* a refusal by the tare: its words */
    fw_wide_t refusal_theta;      /* the hub angle a refusal outside the joint limits names */
    bool refusal_theta_seen;
    uint32_t overruns;
    uint8_t refusal; /* FW_REFUSAL_* */
    uint16_t refusal_flags;

    /* the bus side (hal.firmware_io.FirmwareBus with the flexrig driver profile) */
    fw_port_t joint_port, strain_port, accel_port;
    struct flexrig_motor_feedback_t joint_msg;
    struct flexrig_strain_sample_t strain_msg;
    struct flexrig_tip_accel_t accel_msg;
    fw_real_t staged_kf[2];
    bool staged_kf_set;
    uint8_t op_counter_echo;
    uint32_t requests;
    uint32_t failed_ticks;
    fw_time_t status_due[FWG_N_STATUS];
    fw_time_t status_cycle_s[FWG_N_STATUS]; /* the DBC's cycle times, ms / 1000.0 as hal.codec computes them, once */
    uint8_t tx_counter[FWG_N_MESSAGES];
    uint8_t rx_last[FWG_N_MESSAGES];
    bool rx_has_last[FWG_N_MESSAGES];
    fw_e2e_stats_t e2e;
    uint32_t sent;

    fw_inputs_t in;
    fw_record_t rec;
} fw_t;

void fw_init(fw_t *fw, const fw_config_t *cfg);
void fw_boot(fw_t *fw);

/* read -> update -> write: returns the number of frames written to tx (at most max_tx). */
size_t fw_tick(fw_t *fw, fw_time_t t, fw_time_t period, const fw_frame_t *rx, size_t n_rx, fw_frame_t *tx, size_t max_tx);

/* The read phase alone: for one frame (cross-process lockstep takes frames between ticks), or
 * for a batch, then the inputs (a host that reads the bus in its own read step calls this, then
 * fw_tick with no frames: the same tick). */
void fw_receive(fw_t *fw, fw_time_t t, const fw_frame_t *frame);
void fw_read(fw_t *fw, fw_time_t t, const fw_frame_t *rx, size_t n_rx);

/* After the tick's frames were handed to the bus: did the torque frame (tx[0]) go out? */
void fw_tx_result(fw_t *fw, bool torque_sent);

/* The loop owner's overrun notice (firmware_model Firmware.note_overruns). */
void fw_note_overruns(fw_t *fw, uint32_t consecutive);

/* Zero torque, drive disabled, three times (FlexrigDriver.safe_stop); returns frames written. */
size_t fw_safe_stop(fw_t *fw, fw_frame_t *tx, size_t max_tx);

/* Frames seen per sensor port (the lockstep pacing counts updates). */
uint32_t fw_port_updates(const fw_t *fw, int which);

/* What the host binding reads after a tick (firmware_model's Firmware and Status fields). */
typedef struct {
    fw_real_t kp_nm_per_rad;
    fw_real_t kv_nms_per_rad;
    fw_real_t kf[FW_MAX_CHANNELS];
    fw_real_t theta_f_rad;
    fw_real_t integrals[FW_MAX_CHANNELS];
    fw_real_t v_ctrl;    /* 0 unless the law ran and was valid (Status) */
    fw_real_t dt_margin; /* likewise */
    fw_real_t tau_nm;
    fw_wide_t theta_rad; /* the last plausible hub angle, valid when theta_seen */
    fw_reason_t fault_reason;
    fw_reason_t refusal_reason;
    fw_wide_t zero_offsets[FW_MAX_CHANNELS];
    fw_time_t running_since;
    fw_zreason_t refusal_zreason;
    fw_wide_t refusal_theta;
    uint32_t overruns;
    uint32_t requests;
    uint16_t faults;        /* latched */
    uint16_t channel_flags; /* now */
    uint16_t refusal_flags;
    uint8_t state;
    uint8_t last_result;
    uint8_t active_channels;
    uint8_t refusal;
    uint8_t op_counter_echo;
    uint8_t theta_seen;
    uint8_t ch_active; /* bit i: channel i in service */
    uint8_t out_ok;    /* the law ran and was valid on the last tick (else v_ctrl, dt_margin are NaN) */
    uint8_t zero_state;
    uint8_t has_running_since;
    uint8_t refusal_theta_seen;
    uint8_t joint_seen;
    uint8_t driver_status;
} fw_view_t;

void fw_view(const fw_t *fw, fw_view_t *v);
const fw_record_t *fw_last_record(const fw_t *fw);
const fw_e2e_stats_t *fw_e2e_stats(const fw_t *fw);

/* sizeof of the ABI structs, for the host binding's layout check. */
size_t fw_abi_size(int which);

#endif
