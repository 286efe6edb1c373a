/* The controller role (firmware_model/firmware.py): operator requests between ticks, and the
 * tick's update: checks -> channel health -> state machine -> law -> command. */
#ifndef FW_CTRL_H
#define FW_CTRL_H

#include "fw.h"

void fw_ctrl_init(fw_t *fw);
void fw_ctrl_boot(fw_t *fw);
void fw_ctrl_update(fw_t *fw, fw_time_t t, fw_time_t period);

/* Requests (Firmware.handle); each sets and returns fw->last_result. */
uint8_t fw_req_arm(fw_t *fw);
uint8_t fw_req_disarm(fw_t *fw);
uint8_t fw_req_reset(fw_t *fw);
uint8_t fw_req_estop(fw_t *fw);
/* theta_f: the decoded setpoint; wide: the same value in double, checked against the limits */
uint8_t fw_req_setpoint(fw_t *fw, fw_real_t theta_f, fw_wide_t wide);
uint8_t fw_req_gains(fw_t *fw, fw_real_t kp, fw_real_t kv, const fw_real_t *kf, unsigned n_kf);
uint8_t fw_req_zero(fw_t *fw);
uint8_t fw_req_invalid(fw_t *fw);
uint8_t fw_req_unsupported(fw_t *fw); /* a request this firmware does not implement (an experiment) */

/* faults | channel_flags: what FwStatus shows */
uint16_t fw_shown_faults(const fw_t *fw);
/* ActiveChannels: bit i for a channel with kf > 0 in service */
uint8_t fw_active_channels(const fw_t *fw);

#endif
