/* The closed loop of twsbgen's ClosedLoop, written by hand in plain C: the baseline of
 * benchmarks/tune_bench.py.
 *
 * Plant: examples/paper_sim.toml, q = [phi1, phi2, alpha] (left wheel, right wheel, pitch),
 * written from its derived M(q), C(q, q'), G(q) (eqs. (19)-(21) with ERRATA 3: M33 = 7/3 Mc h^2):
 *     M = [[a, b, c cos(alpha)], [b, a, c cos(alpha)], [c cos(alpha), c cos(alpha), d]]
 *         a = R^2 (8 M + Mc) / 4, b = Mc R^2 / 4, c = Mc R h / 2, d = 7 Mc h^2 / 3
 *     C q' = [-c sin(alpha) alpha'^2, -c sin(alpha) alpha'^2, 0]
 *     G = [0, 0, -Mc g h sin(alpha)]
 *     M q'' = [Ml, Mr, xi3] - C q' - G, solved by Cramer's rule.
 * Law: the cascaded ANPD of twsbgen/controllers.py (Han's fal in both loops, model compensation
 * J q''_d + F q'_d + G mapped onto the wheels), then the guards of ClosedLoop.period_function:
 * cut to zero once |pitch| > fall_limit (latched), clamp to +-torque_limit. The command is held
 * over `substeps` classical RK4 steps of length dt.
 *
 * Single-threaded, no allocation. Build: gcc -O2 -shared -fPIC closed_loop.c -o closed_loop.so -lm
 */

#include <math.h>

typedef struct {
    double M, R, Mc, h, g;          /* kg, m, kg, m, m/s^2 */
} plant_t;

typedef struct {
    double kp1, kd1, kp2, kd2;      /* position loop, pitch loop */
    double c1, c2, delta1, delta2;  /* exponents and thresholds */
    double pitch_ref_limit, torque_limit, fall_limit;   /* rad, N m, rad */
    double position_scale, angle_scale, output_scale;
} gains_t;

/* q'' of the plant at state x = [q, q'] under wheel torques u and pitch disturbance xi3. */
static void dynamics(const plant_t *p, const double x[6], const double u[2], double xi3,
                     double xdot[6])
{
    const double ca = cos(x[2]), sa = sin(x[2]);
    const double a = p->R * p->R * (8.0 * p->M + p->Mc) / 4.0;
    const double b = p->Mc * p->R * p->R / 4.0;
    const double c = p->Mc * p->R * p->h / 2.0 * ca;
    const double d = 7.0 * p->Mc * p->h * p->h / 3.0;
    const double centripetal = p->Mc * p->R * p->h / 2.0 * sa * x[5] * x[5];
    const double r0 = u[0] + centripetal;
    const double r1 = u[1] + centripetal;
    const double r2 = xi3 + p->Mc * p->g * p->h * sa;
    /* Cramer's rule on the symmetric 3x3 [[a b c] [b a c] [c c d]]. */
    const double det = a * (a * d - c * c) - b * (b * d - c * c) + c * (b * c - a * c);
    const double q0 = (r0 * (a * d - c * c) - b * (r1 * d - c * r2) + c * (r1 * c - a * r2)) / det;
    const double q1 = (a * (r1 * d - c * r2) - r0 * (b * d - c * c) + c * (b * r2 - r1 * c)) / det;
    const double q2 = (a * (a * r2 - r1 * c) - b * (b * r2 - r1 * c) + r0 * (b * c - a * c)) / det;
    xdot[0] = x[3];
    xdot[1] = x[4];
    xdot[2] = x[5];
    xdot[3] = q0;
    xdot[4] = q1;
    xdot[5] = q2;
}

static void rk4(const plant_t *p, double x[6], const double u[2], double xi3, double dt)
{
    double k1[6], k2[6], k3[6], k4[6], t[6];
    int i;
    dynamics(p, x, u, xi3, k1);
    for (i = 0; i < 6; i++) t[i] = x[i] + dt / 2.0 * k1[i];
    dynamics(p, t, u, xi3, k2);
    for (i = 0; i < 6; i++) t[i] = x[i] + dt / 2.0 * k2[i];
    dynamics(p, t, u, xi3, k3);
    for (i = 0; i < 6; i++) t[i] = x[i] + dt * k3[i];
    dynamics(p, t, u, xi3, k4);
    for (i = 0; i < 6; i++) x[i] += dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
}

/* k fal(e, c, delta): k |e|^(c-1) e above the threshold, k delta^(c-1) e inside it. */
static double fal(double e, double k, double band, double c, double delta)
{
    return fabs(e) > delta ? k * e * pow(fabs(e), c - 1.0) : band * e;
}

static double clamp(double v, double limit)
{
    return fmin(fmax(v, -limit), limit);
}

/* One closed-loop run of `steps` control periods.
 * carry0: [x (6), fallen]; ref: [position, velocity, acceleration] per period (3 * steps);
 * xi: the pitch disturbance at each substep (substeps * steps);
 * y: per period [position, pitch, pitch_ref, torque_left, torque_right, cut] (6 * steps),
 * sampled at the start of the period, as ClosedLoop.run_function returns it. */
void closed_loop_run(const plant_t *p, const gains_t *k, int steps, int substeps, double dt,
                     const double carry0[7], const double *ref, const double *xi, double *y)
{
    double x[6];
    double fallen = carry0[6];
    const double kp1_band = k->kp1 * pow(k->delta1, k->c1 - 1.0);
    const double kd1_band = k->kd1 * pow(k->delta2, k->c2 - 1.0);
    const double kp2_band = k->kp2 * pow(k->delta1, k->c1 - 1.0);
    const double kd2_band = k->kd2 * pow(k->delta2, k->c2 - 1.0);
    /* Compensation rows of the wheels: M[0][0] + M[0][1] = R^2 (8 M + 2 Mc) / 4 per a/R;
     * C q'_d and G have no wheel entries when the pitch reference is held. */
    const double wheel_inertia = p->R * p->R * (8.0 * p->M + 2.0 * p->Mc) / 4.0;
    int n, s, i;
    for (i = 0; i < 6; i++) x[i] = carry0[i];
    for (n = 0; n < steps; n++) {
        const double *r = ref + 3 * n;
        const double position = p->R * (x[0] + x[1]) / 2.0;
        const double velocity = p->R * (x[3] + x[4]) / 2.0;
        const double e1 = k->position_scale * (r[0] - position);
        const double e1_dot = k->position_scale * (r[1] - velocity);
        const double outer = fal(e1, k->kp1, kp1_band, k->c1, k->delta1)
                           + fal(e1_dot, k->kd1, kd1_band, k->c2, k->delta2);
        const double pitch_ref = clamp(outer / k->angle_scale, k->pitch_ref_limit);
        const double e2 = k->angle_scale * (pitch_ref - x[2]);
        const double e2_dot = -k->angle_scale * x[5];
        const double command = -k->output_scale * (fal(e2, k->kp2, kp2_band, k->c1, k->delta1)
                                                  + fal(e2_dot, k->kd2, kd2_band, k->c2, k->delta2));
        const double ff = wheel_inertia * (r[2] / p->R);
        const double cut = (fallen > 0.5 || fabs(x[2]) > k->fall_limit) ? 1.0 : 0.0;
        double u[2];
        u[0] = cut > 0.5 ? 0.0 : clamp(command / 2.0 + ff, k->torque_limit);
        u[1] = cut > 0.5 ? 0.0 : clamp(command / 2.0 + ff, k->torque_limit);
        y[6 * n + 0] = position;
        y[6 * n + 1] = x[2];
        y[6 * n + 2] = pitch_ref;
        y[6 * n + 3] = u[0];
        y[6 * n + 4] = u[1];
        y[6 * n + 5] = cut;
        for (s = 0; s < substeps; s++)
            rk4(p, x, u, xi[substeps * n + s], dt);
        fallen = cut;
    }
}

/* `count` runs with the same inputs and different gains (gains[count]), one after the other
 * on this thread; y holds the runs side by side (6 * steps * count). */
void closed_loop_batch(const plant_t *p, const gains_t *gains, int count, int steps, int substeps,
                       double dt, const double carry0[7], const double *ref, const double *xi,
                       double *y)
{
    int i;
    for (i = 0; i < count; i++)
        closed_loop_run(p, gains + i, steps, substeps, dt, carry0, ref, xi, y + (long)6 * steps * i);
}
