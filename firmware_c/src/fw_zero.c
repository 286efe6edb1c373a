#include "fw_zero.h"

static fw_wide_t wabs(fw_wide_t x)
{
    return x < 0.0 ? -x : x;
}

static void reset_sums(fw_zeroing_t *z)
{
    for (unsigned i = 0u; i < FW_MAX_CHANNELS; i++) {
        z->sum[i] = z->sq[i] = 0.0;
    }
    z->count = 0u;
}

static void reset_drift(fw_zeroing_t *z)
{
    for (unsigned i = 0u; i < FW_MAX_CHANNELS; i++) {
        z->drift_sum[i] = 0.0;
    }
    z->drift_count = 0u;
}

static void set_offsets(fw_zeroing_t *z, const fw_wide_t *offsets)
{
    z->shift = false;
    for (unsigned i = 0u; i < FW_MAX_CHANNELS; i++) {
        z->offsets[i] = offsets[i];
        z->shift = z->shift || offsets[i] != 0.0; /* the healthy tick skips the subtraction when there is none */
    }
}

static void refuse(fw_zeroing_t *z, uint8_t state, uint8_t why, uint8_t channel, fw_wide_t value)
{
    z->state = state; /* the offsets of the last good tare stay */
    z->reason.kind = why;
    z->reason.channel = channel;
    z->reason.value = value;
    reset_sums(z);
}

void fw_zero_init(fw_zeroing_t *z)
{
    const fw_wide_t zero[FW_MAX_CHANNELS] = {0.0, 0.0, 0.0};
    set_offsets(z, zero);
    z->state = FWG_ZERO_NONE;
    z->reason.kind = FW_ZWHY_NONE;
    z->reason.channel = 0u;
    z->reason.value = 0.0;
    for (unsigned i = 0u; i < FW_MAX_CHANNELS; i++) {
        z->drift[i] = FWG_DRIFT_OK;
    }
    reset_sums(z);
    reset_drift(z);
}

void fw_zero_start(fw_zeroing_t *z, const fw_config_t *cfg)
{
    reset_sums(z);
    z->state = cfg->zero_ticks > 0u ? FWG_ZERO_ZEROING : FWG_ZERO_ZEROED;
    z->reason.kind = FW_ZWHY_NONE;
    for (unsigned i = 0u; i < FW_MAX_CHANNELS; i++) {
        z->drift[i] = FWG_DRIFT_OK; /* a drifted channel is back with the new offsets */
    }
    reset_drift(z);
    if (cfg->zero_ticks == 0u) {
        const fw_wide_t zero[FW_MAX_CHANNELS] = {0.0, 0.0, 0.0};
        set_offsets(z, zero);
    }
}

bool fw_zero_busy(const fw_zeroing_t *z)
{
    return z->state == FWG_ZERO_ZEROING;
}

static void finish(fw_zeroing_t *z, const fw_config_t *cfg)
{
    fw_wide_t n = (fw_wide_t)z->count;
    fw_wide_t offsets[FW_MAX_CHANNELS] = {0.0, 0.0, 0.0};
    for (unsigned i = 0u; i < cfg->n_channels; i++) {
        const fw_channel_cfg_t *c = &cfg->channels[i];
        fw_wide_t mean = z->sum[i] / n;
        fw_wide_t var = z->sq[i] / n - mean * mean;
        fw_wide_t spread = fw_sqrt_wide(var > 0.0 ? var : 0.0); /* max(0.0, var) */
        if (spread > c->zero_max_spread_f) {
            refuse(z, FWG_ZERO_REFUSED_SPREAD, FW_ZWHY_SPREAD, (uint8_t)i, spread);
            return;
        }
        if (wabs(mean) > c->zero_max_offset_f) {
            refuse(z, FWG_ZERO_REFUSED_OFFSET, FW_ZWHY_OFFSET, (uint8_t)i, mean);
            return;
        }
        offsets[i] = mean;
    }
    set_offsets(z, offsets);
    z->state = FWG_ZERO_ZEROED;
}

void fw_zero_add(fw_zeroing_t *z, const fw_config_t *cfg, fw_wide_t thetadot, const fw_wide_t *f, const bool *usable)
{
    if (wabs(thetadot) > cfg->zero_max_velocity_rad_s) {
        refuse(z, FWG_ZERO_REFUSED_MOVING, FW_ZWHY_MOVING, 0u, thetadot);
        return;
    }
    for (unsigned i = 0u; i < cfg->n_channels; i++) {
        if (!usable[i]) {
            refuse(z, FWG_ZERO_REFUSED_CHANNEL, FW_ZWHY_NO_SAMPLE, (uint8_t)i, 0.0);
            return;
        }
    }
    for (unsigned i = 0u; i < cfg->n_channels; i++) {
        z->sum[i] += f[i];
        z->sq[i] += f[i] * f[i];
    }
    z->count++;
    if (z->count >= cfg->zero_ticks) {
        finish(z, cfg);
    }
}

void fw_zero_abort(fw_zeroing_t *z, uint8_t why, uint8_t state)
{
    if (fw_zero_busy(z)) {
        refuse(z, FWG_ZERO_REFUSED_CHANNEL, why, state, 0.0);
    }
}

void fw_zero_watch(fw_zeroing_t *z, const fw_config_t *cfg, fw_wide_t thetadot, const fw_wide_t *f, bool usable)
{
    if (!usable || wabs(thetadot) > cfg->zero_max_velocity_rad_s) {
        if (z->drift_count) { /* a moving hub or an unusable sample discards the block */
            reset_drift(z);
        }
        return;
    }
    for (unsigned i = 0u; i < cfg->n_channels; i++) {
        z->drift_sum[i] += f[i];
    }
    z->drift_count++;
    if (z->drift_count < cfg->drift_ticks) {
        return;
    }
    for (unsigned i = 0u; i < cfg->n_channels; i++) {
        const fw_channel_cfg_t *c = &cfg->channels[i];
        fw_wide_t mean = wabs(z->drift_sum[i] / (fw_wide_t)z->drift_count);
        uint8_t level = mean > c->drift_limit_f ? FWG_DRIFT_LIMIT : mean > c->drift_warn_f ? FWG_DRIFT_WARN : FWG_DRIFT_OK;
        if (z->drift[i] != FWG_DRIFT_LIMIT) { /* beyond the limit it stays out until the next tare */
            z->drift[i] = level;
        }
    }
    reset_drift(z);
}

bool fw_zero_drifted(const fw_zeroing_t *z, unsigned n)
{
    bool any = false;
    for (unsigned i = 0u; i < n; i++) {
        any = any || z->drift[i] != FWG_DRIFT_OK;
    }
    return any;
}

/* sqrt by the digit-by-digit method on the significand: x = m 2^e with m < 2^54 and e even,
 * sqrt(x) = isqrt(m 2^54) 2^(e/2 - 27) with 54 result bits (53 and a rounding bit) and the
 * remainder as sticky bit, rounded to nearest even.  Exact for every finite x >= 0. */
fw_wide_t fw_sqrt_wide(fw_wide_t x)
{
    union { fw_wide_t d; uint64_t u; } v;
    v.d = x;
    if (!(x > 0.0) || !fw_isfinite_wide(x)) {
        return x; /* 0, -0, inf, nan (the caller passes max(0, .): never negative) */
    }
    int e = (int)((v.u >> 52) & 0x7ffu);
    uint64_t m = v.u & ((1ull << 52) - 1u);
    if (e == 0) { /* subnormal: normalize */
        e = 1;
        while (!(m & (1ull << 52))) {
            m <<= 1;
            e--;
        }
    } else {
        m |= 1ull << 52;
    }
    int E = e - 1075; /* x = m 2^E */
    if (E & 1) {
        m <<= 1;
        E -= 1;
    }
    /* integer square root of N = m << 54 (108 bits), two bits of N a step from the top */
    uint64_t res = 0u, rem = 0u;
    for (int i = 53; i >= 0; i--) {
        int pos = 2 * i - 54; /* the pair's position in m (N's bits below 54 are zero) */
        uint64_t pair = pos >= 0 ? (m >> pos) & 3u : 0u;
        rem = (rem << 2) | pair;
        uint64_t trial = (res << 2) | 1u;
        res <<= 1;
        if (rem >= trial) {
            rem -= trial;
            res |= 1u;
        }
    }
    uint64_t r = res >> 1; /* 53 bits */
    if ((res & 1u) && (rem != 0u || (r & 1u))) {
        r++;
    }
    int exp = E / 2 + 1049;
    if (r >> 53) {
        r >>= 1;
        exp++;
    }
    v.u = ((uint64_t)exp << 52) | (r & ((1ull << 52) - 1u));
    return v.d;
}
