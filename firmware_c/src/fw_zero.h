/* Sensor zeroing (tare) and drift watch: firmware_model/zeroing.py's Zeroing, running sums only.
 * Sums, means and thresholds are fw_wide_t (double on both builds): they decide a tare's outcome
 * and a channel's drift level, so the target decides as the model does. */
#ifndef FW_ZERO_H
#define FW_ZERO_H

#include "fw.h"

void fw_zero_init(fw_zeroing_t *z);
void fw_zero_start(fw_zeroing_t *z, const fw_config_t *cfg);
bool fw_zero_busy(const fw_zeroing_t *z);
/* One sample into the tare window (f: the channels' samples before zeroing). */
void fw_zero_add(fw_zeroing_t *z, const fw_config_t *cfg, fw_wide_t thetadot, const fw_wide_t *f, const bool *usable);
/* A tare in progress ends without new offsets (REFUSED_CHANNEL, for the reason given). */
void fw_zero_abort(fw_zeroing_t *z, uint8_t why, uint8_t state);
/* One RUNNING sample (zeroed f) into the drift block. */
void fw_zero_watch(fw_zeroing_t *z, const fw_config_t *cfg, fw_wide_t thetadot, const fw_wide_t *f, bool usable);
bool fw_zero_drifted(const fw_zeroing_t *z, unsigned n);

/* The correctly rounded square root of x >= 0 (Python's math.sqrt), in integer arithmetic: the
 * target has no double FPU and the firmware calls no libm. */
fw_wide_t fw_sqrt_wide(fw_wide_t x);

#endif
