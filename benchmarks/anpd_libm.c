/*
 * The baseline of benchmarks/codegen_bench.py: the ANPD cascade of twsbgen/controllers.py for
 * examples/paper_sim.toml written the plain way, by hand: every |e|^c through powf, the band
 * gains k delta^(c-1) recomputed with powf in every step, the exponents as run-time floats.
 * Same guards and the same API as the generated twsb_controller.c, so it runs in the same
 * QEMU harness (main_qemu.c) and is compared with the same reference.
 *
 * It uses the generated twsb_controller.h (types, TWSB_EXPONENT_C1/C2) and takes
 * twsb_default_params from the generated object; the bench builds that object with the
 * generated init/step renamed out of the way. Fields used: the control parameters and the
 * model parameters M, R, Mc of paper_sim.toml.
 *
 * Law (units as in the header):
 *   x = R (phi_l + phi_r) / 2, v = R (phi_l' + phi_r') / 2
 *   e1 = sx (x_ref - x), e1' = sx (v_ref - v)
 *   pitch_ref = clamp(fal(e1; kp1, c1, delta1) + fal(e1'; kd1, c2, delta2), +-limit) / sa
 *   e2 = sa (pitch_ref - pitch), e2' = -sa pitch_rate
 *   u = -so (fal(e2; kp2, c1, delta1) + fal(e2'; kd2, c2, delta2))
 *   torque = u / 2 + R a_ref (4 M + Mc) / 2   (each wheel; the compensation of paper_sim)
 *   fal(e; k, c, delta) = k |e|^c sign(e) if |e| > delta, else k delta^(c-1) e
 */
#include <math.h>
#include "twsb_controller.h"

static float fal(float e, float k, float c, float delta)
{
    float result;
    if (fabsf(e) > delta) {
        result = k * copysignf(powf(fabsf(e), c), e);
    } else {
        result = k * powf(delta, c - 1.0f) * e;
    }
    return result;
}

static float clamp(float value, float limit, uint32_t *status)
{
    float result = value;
    if (value > limit) {
        result = limit;
        *status |= TWSB_STATUS_SATURATED;
    } else if (value < -limit) {
        result = -limit;
        *status |= TWSB_STATUS_SATURATED;
    }
    return result;
}

uint32_t twsb_controller_init(twsb_controller_t *c, const twsb_params_t *p)
{
    c->params = *p;
    c->fallen = 0u;
    return 0u;   /* the benchmark's params are the defaults: always accepted */
}

void twsb_controller_step(twsb_controller_t *c, const twsb_measurement_t *m,
                          const twsb_reference_t *r, twsb_command_t *out)
{
    const twsb_params_t *p = &c->params;
    const float c1 = TWSB_EXPONENT_C1;
    const float c2 = TWSB_EXPONENT_C2;
    uint32_t status = 0u;
    float left = 0.0f;
    float right = 0.0f;
    int finite = isfinite(m->phi_left) && isfinite(m->phi_right) && isfinite(m->phi_left_dot)
        && isfinite(m->phi_right_dot) && isfinite(m->pitch) && isfinite(m->pitch_rate)
        && isfinite(r->position) && isfinite(r->velocity) && isfinite(r->acceleration);

    if (!finite) {
        status = TWSB_STATUS_INVALID_INPUT | (c->fallen ? TWSB_STATUS_FALLEN : 0u);
    } else if (c->fallen || fabsf(m->pitch) > p->fall_limit) {
        c->fallen = 1u;
        status = TWSB_STATUS_FALLEN;
    } else {
        float x = p->R * (m->phi_left + m->phi_right) / 2.0f;
        float v = p->R * (m->phi_left_dot + m->phi_right_dot) / 2.0f;
        float e1 = p->position_scale * (r->position - x);
        float e1_dot = p->position_scale * (r->velocity - v);
        float outer = fal(e1, p->kp1, c1, p->delta1) + fal(e1_dot, p->kd1, c2, p->delta2);
        float pitch_ref = fminf(fmaxf(outer / p->angle_scale, -p->pitch_ref_limit),
                                p->pitch_ref_limit);
        float e2 = p->angle_scale * (pitch_ref - m->pitch);
        float e2_dot = -p->angle_scale * m->pitch_rate;
        float u = -p->output_scale * (fal(e2, p->kp2, c1, p->delta1)
                                      + fal(e2_dot, p->kd2, c2, p->delta2));
        float ff = p->R * r->acceleration * (4.0f * p->M + p->Mc) / 2.0f;
        float torque_left = u / 2.0f + ff;
        float torque_right = u / 2.0f + ff;
        if (isfinite(torque_left) && isfinite(torque_right)) {
            left = clamp(torque_left, p->torque_limit, &status);
            right = clamp(torque_right, p->torque_limit, &status);
        } else {
            status = TWSB_STATUS_INVALID_INPUT;
        }
    }
    out->torque_left = left;
    out->torque_right = right;
    out->status = status;
}
