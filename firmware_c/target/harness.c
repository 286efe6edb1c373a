/* The C firmware (float build) on the emulated Cortex-M4F, fed the recorded vectors over
 * semihosting; each tick's frames, record and SysTick count go back the same way.
 *
 * Instruction counting: QEMU runs with -icount shift=0 (virtual time advances 1 ns per
 * instruction) and SysTick counts the processor clock in that virtual time, so SysTick counts
 * are instructions times a fixed ratio; the ratio is measured on a loop of known instruction
 * count at start (calibration), and the floor of an empty measurement window beside it. */
#include "fw.h"
#include "semihost.h"

#define RX_MAX 64u
#define FRAME_BYTES 16u /* id, len, flags, 2 pad, 8 data: the DBC's frames are 8 bytes at most */

typedef struct {
    uint8_t n_tx, state, has_out, pad0;
    uint16_t faults, pad1;
    uint32_t counts;
    uint8_t tx[FW_MAX_TX][FRAME_BYTES];
    float theta, thetadot, tau_raw, tau, v_ctrl, dt_margin, integrals[FW_MAX_CHANNELS], f[FW_MAX_CHANNELS];
} out_tick_t;

static fw_t fw;
static fw_frame_t rx[RX_MAX];
static fw_frame_t tx[FW_MAX_TX];
static uint8_t rx_raw[RX_MAX * FRAME_BYTES];
static out_tick_t out[64];

#define SYST_CSR (*(volatile uint32_t *)0xE000E010u)
#define SYST_RVR (*(volatile uint32_t *)0xE000E014u)
#define SYST_CVR (*(volatile uint32_t *)0xE000E018u)

static uint32_t u32(const uint8_t *p) { return (uint32_t)p[0] | (uint32_t)p[1] << 8 | (uint32_t)p[2] << 16 | (uint32_t)p[3] << 24; }
static double f64(const uint8_t *p)
{
    union { uint64_t u; double d; } v;
    v.u = (uint64_t)u32(p) | (uint64_t)u32(p + 4) << 32;
    return v.d;
}

static uint32_t elapsed(uint32_t start, uint32_t end) { return (start - end) & 0x00ffffffu; } /* SysTick counts down */

static uint32_t calibrate(uint32_t iterations)
{
    uint32_t s = SYST_CVR;
    __asm__ volatile("1: subs %0, %0, #1\n bne 1b" : "+r"(iterations) : : "cc");
    return elapsed(s, SYST_CVR);
}

static int fail(int code) { return code; }

int main(void)
{
    SYST_RVR = 0x00ffffffu;
    SYST_CVR = 0u;
    SYST_CSR = 0x5u; /* enable, processor clock, no interrupt */

    int in = sh_open("vectors.bin", 0), res = sh_open("results.bin", 4);
    if (in < 0 || res < 0) {
        return fail(2);
    }
    uint8_t hdr[8 + 14 * 8 + 20 + FW_MAX_CHANNELS * 64];
    if (sh_read(in, hdr, sizeof hdr) != 0 || u32(hdr) != 0x31565746u) { /* "FWV1" */
        return fail(3);
    }
    uint32_t n_ticks = u32(hdr + 4);
    const uint8_t *p = hdr + 8;
    fw_config_t cfg;
    cfg.kp_nm_per_rad = (fw_real_t)f64(p);
    cfg.kv_nms_per_rad = (fw_real_t)f64(p + 8);
    cfg.torque_limit_nm = (fw_real_t)f64(p + 16);
    cfg.theta_min_rad = f64(p + 24);
    cfg.theta_max_rad = f64(p + 32);
    cfg.theta_margin_rad = f64(p + 40);
    cfg.max_hub_velocity_rad_s = f64(p + 48);
    cfg.encoder_step_rad = f64(p + 56);
    cfg.theta_f_rad = (fw_real_t)f64(p + 64);
    cfg.max_input_age_s = f64(p + 72);
    cfg.channel_fade_s = f64(p + 80);
    cfg.channel_recover_s = f64(p + 88);
    cfg.driver_ready_timeout_s = f64(p + 96);
    cfg.zero_max_velocity_rad_s = f64(p + 104);
    p += 112;
    cfg.zero_ticks = u32(p);
    cfg.drift_ticks = u32(p + 4);
    cfg.overrun_fault_count = u32(p + 8);
    cfg.bus_fault_ticks = u32(p + 12);
    cfg.has_torque_limit = p[16];
    cfg.accumulation = p[17];
    cfg.n_channels = p[18];
    p += 20;
    for (unsigned i = 0u; i < FW_MAX_CHANNELS; i++, p += 64) {
        cfg.channels[i].kf = (fw_real_t)f64(p);
        cfg.channels[i].range_f = f64(p + 8);
        cfg.channels[i].scale = f64(p + 16);
        cfg.channels[i].zero_max_offset_f = f64(p + 24);
        cfg.channels[i].zero_max_spread_f = f64(p + 32);
        cfg.channels[i].drift_warn_f = f64(p + 40);
        cfg.channels[i].drift_limit_f = f64(p + 48);
        cfg.channels[i].source = p[56];
        cfg.channels[i].has_status = p[57];
    }
    fw_init(&fw, &cfg);
    fw_boot(&fw);

    /* calibration: a loop of 2 instructions an iteration, and the empty window */
    uint32_t cal[4];
    cal[0] = 100000u * 2u;
    cal[1] = calibrate(100000u);
    uint32_t s = SYST_CVR;
    cal[2] = elapsed(s, SYST_CVR);
    cal[3] = n_ticks;
    sh_write(res, cal, sizeof cal);

    unsigned k = 0u;
    for (uint32_t tick = 0u; tick < n_ticks; tick++) {
        uint8_t th[24];
        if (sh_read(in, th, sizeof th) != 0) {
            return fail(4);
        }
        double t = f64(th), period = f64(th + 8);
        uint32_t n_rx = u32(th + 20);
        if (n_rx > RX_MAX || sh_read(in, rx_raw, n_rx * FRAME_BYTES) != 0) {
            return fail(5);
        }
        for (uint32_t i = 0u; i < n_rx; i++) {
            const uint8_t *f = rx_raw + i * FRAME_BYTES;
            rx[i].id = u32(f);
            rx[i].len = f[4];
            rx[i].flags = f[5];
            for (unsigned b = 0u; b < 8u; b++) {
                rx[i].data[b] = f[8 + b];
            }
        }
        uint32_t start = SYST_CVR;
        size_t n_tx = fw_tick(&fw, t, period, rx, n_rx, tx, FW_MAX_TX);
        uint32_t counts = elapsed(start, SYST_CVR);
        fw_tx_result(&fw, th[16] != 0u);

        out_tick_t *o = &out[k++];
        const fw_record_t *r = fw_last_record(&fw);
        o->n_tx = (uint8_t)n_tx;
        o->state = r->state;
        o->has_out = r->has_out;
        o->faults = r->faults;
        o->counts = counts;
        for (size_t i = 0u; i < n_tx; i++) {
            uint8_t *d = o->tx[i];
            d[0] = (uint8_t)tx[i].id;
            d[1] = (uint8_t)(tx[i].id >> 8);
            d[2] = d[3] = 0u;
            d[4] = tx[i].len;
            for (unsigned b = 0u; b < 8u; b++) {
                d[8 + b] = b < tx[i].len ? tx[i].data[b] : 0u;
            }
        }
        o->theta = r->theta_rad;
        o->thetadot = r->thetadot_rad_s;
        o->tau_raw = r->tau_raw_nm;
        o->tau = r->tau_nm;
        o->v_ctrl = r->v_ctrl;
        o->dt_margin = r->dt_margin;
        for (unsigned i = 0u; i < FW_MAX_CHANNELS; i++) {
            o->integrals[i] = r->integrals[i];
            o->f[i] = r->f[i];
        }
        if (k == sizeof out / sizeof out[0] || tick + 1u == n_ticks) {
            sh_write(res, out, k * sizeof out[0]);
            k = 0u;
        }
    }
    sh_close(res);
    sh_close(in);
    return 0;
}
