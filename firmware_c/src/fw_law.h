/* The control law of Lemma 1 (equation (10)) in discrete time: firmware_model/law.py's
 * control_step, operation for operation (the host build is compared byte for byte). Pure. */
#ifndef FW_LAW_H
#define FW_LAW_H

#include "fw.h"

typedef struct {
    fw_real_t kp, kv, torque_limit, theta_f, dt;
    const fw_real_t *kf;   /* [n] */
    uint8_t n;
    uint8_t accumulation;  /* FW_ACC_* */
} fw_law_params_t;

/* One tick.  active[i] false: channel i out of service (its f unused, its accumulator frozen,
 * its last term applied scaled by fade[i]).  On an invalid input the state is left as it was
 * and out->valid is false. */
void fw_law_step(fw_law_state_t *st, const fw_law_params_t *p, fw_real_t theta, fw_real_t thetadot, const fw_real_t *f,
                 const bool *active, const fw_real_t *fade, fw_law_out_t *out);

void fw_law_zero(fw_law_state_t *st);

#endif
