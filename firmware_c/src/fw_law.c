#include "fw_law.h"

void fw_law_zero(fw_law_state_t *st)
{
    for (unsigned i = 0u; i < FW_MAX_CHANNELS; i++) {
        st->integrals[i] = FW_REAL(0.0);
        st->prev_f[i] = FW_REAL(0.0);
        st->terms[i] = FW_REAL(0.0);
        st->active[i] = true;
    }
    st->prev_theta = FW_REAL(0.0);
    st->prev_thetadot = FW_REAL(0.0);
    st->primed = false;
}

static void invalid(fw_law_out_t *out)
{
    out->tau_raw_nm = FW_REAL(0.0);
    out->tau_nm = FW_REAL(0.0);
    out->v_ctrl = FW_REAL(0.0); /* the model's NaN: never shown (valid is false) */
    out->dt_margin = FW_REAL(0.0);
    out->saturated = false;
    out->valid = false;
}

void fw_law_step(fw_law_state_t *st, const fw_law_params_t *p, fw_real_t theta, fw_real_t thetadot, const fw_real_t *f,
                 const bool *active, const fw_real_t *fade, fw_law_out_t *out)
{
    if (!(fw_isfinite(theta) && fw_isfinite(thetadot))) {
        invalid(out);
        return;
    }
    for (unsigned i = 0u; i < p->n; i++) {
        if (active[i] && !fw_isfinite(f[i])) {
            invalid(out);
            return;
        }
    }
    fw_real_t step = FW_REAL(0.0);
    if (st->primed) {
        /* increment: I[k] = I[k-1] + f[k-1] (theta[k] - theta[k-1]), the exact discrete identity */
        step = p->accumulation == FW_ACC_INCREMENT ? theta - st->prev_theta : st->prev_thetadot * p->dt;
    }
    fw_real_t e = theta - p->theta_f;
    fw_real_t strain_term = FW_REAL(0.0), v_int = FW_REAL(0.0), curv = FW_REAL(0.0);
    fw_real_t integrals[FW_MAX_CHANNELS], terms[FW_MAX_CHANNELS], f_used[FW_MAX_CHANNELS];
    for (unsigned i = 0u; i < p->n; i++) {
        fw_real_t k = p->kf[i], I = st->integrals[i], fi, term;
        if (active[i]) {
            I = st->active[i] ? I + st->prev_f[i] * step : FW_REAL(0.0); /* back in service: restart from I = 0 */
            fi = f[i];
            term = k * fi * I;
            curv += k * fi * fi;
            strain_term += term;
        } else {
            fi = FW_REAL(0.0);
            term = st->terms[i]; /* frozen at its last value while out of service */
            strain_term += term * fade[i];
        }
        v_int += k * I * I;
        integrals[i] = I;
        terms[i] = term;
        f_used[i] = fi;
    }
    fw_real_t tau_raw = -p->kp * e - p->kv * thetadot - strain_term;
    if (!fw_isfinite(tau_raw)) { /* e.g. an accumulator driven to overflow: refuse, never output it */
        invalid(out);
        return;
    }
    /* Python's max(x, -lim) then min(., lim): the second argument wins only when strictly beyond */
    fw_real_t tau = (-p->torque_limit > tau_raw) ? -p->torque_limit : tau_raw;
    tau = (p->torque_limit < tau) ? p->torque_limit : tau;
    out->tau_raw_nm = tau_raw;
    out->tau_nm = tau;
    out->v_ctrl = FW_REAL(0.5) * p->kp * e * e + FW_REAL(0.5) * v_int;
    out->dt_margin = FW_REAL(1.0) - p->dt * (p->kp + curv) / (FW_REAL(2.0) * p->kv);
    out->saturated = tau != tau_raw;
    out->valid = true;
    for (unsigned i = 0u; i < p->n; i++) {
        st->integrals[i] = integrals[i];
        st->terms[i] = terms[i];
        st->prev_f[i] = f_used[i];
        st->active[i] = active[i];
    }
    st->prev_theta = theta;
    st->prev_thetadot = thetadot;
    st->primed = true;
}
