/* The firmware's scalar and frame types.
 *
 * fw_real_t is the type of every measured and computed value: double on the host (so the
 * back-to-back test can demand byte-identical frames against the Python model, which computes
 * in double) and float on the Cortex-M4F target (its FPU is single precision).  Every literal
 * in the real domain goes through FW_REAL() so that -Wdouble-promotion catches any double that
 * would otherwise reach the single-precision FPU unseen.
 *
 * fw_time_t is the loop's clock (s).  It stays double on both builds: the model's discrete
 * decisions (input ages against max_input_age_s, fade and recovery windows, the status cycle)
 * are comparisons of double-precision times, and the same states on the target need the same
 * comparisons.  It is a handful of operations a tick (soft double on the M4F, measured in the
 * instruction count). */
#ifndef FW_TYPES_H
#define FW_TYPES_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#ifdef FW_REAL_FLOAT
typedef float fw_real_t;
#define FW_REAL(x) (x##f)
#else
typedef double fw_real_t;
#define FW_REAL(x) (x)
#endif

typedef double fw_time_t;

/* fw_wide_t: double on both builds, for the few values that decide a discrete outcome by
 * comparison with a configured threshold (a setpoint against the joint limits, a channel's f
 * against its range_f).  Computed from the raw signal as the model computes it, so the target
 * takes the model's decisions at the boundaries too and its states and flags are the model's,
 * tick by tick. */
typedef double fw_wide_t;

static inline bool fw_isfinite_wide(fw_wide_t x)
{
    fw_wide_t d = x - x;
    return d == d;
}

/* Finite test without libm: inf - inf and nan - nan are nan, and nan != nan.  Valid without
 * -ffast-math, which the build never uses. */
static inline bool fw_isfinite(fw_real_t x)
{
    fw_real_t d = x - x;
    return d == d;
}

static inline bool fw_isfinite_time(fw_time_t x)
{
    fw_time_t d = x - x;
    return d == d;
}

#define FW_FRAME_MAX_DATA 64u /* room for a CAN FD frame: its length is checked, never trusted */

enum {
    FW_FRAME_EXTENDED = 1u << 0,
    FW_FRAME_REMOTE = 1u << 1,
    FW_FRAME_ERROR = 1u << 2,
    FW_FRAME_FD = 1u << 3,
};

/* One CAN frame as a controller's mailbox holds it. */
typedef struct {
    uint32_t id;
    uint8_t len;   /* bytes in data[] */
    uint8_t flags; /* FW_FRAME_* */
    uint8_t data[FW_FRAME_MAX_DATA];
} fw_frame_t;

#endif
