/* The floor: the paper scenario written by hand in C, for the speed benchmark.
 *
 * Plasma torch plant (34), x1 = (x, y), x2 = z, with the barrier-function adaptive
 * NTSMC (21)-(24) as sampled-data controller, CONTRACT.md section 3: at sample k the
 * controller sees y_k = x_k (no noise), computes u_k, and one classic RK4 step with
 * u_k held carries the plant to x_(k+1); the disturbance w(t) = amp sin(freq t) is
 * evaluated at t_k, t_k + dt/2 and t_k + dt with t_k = k dt (w(t_k + dt) is kept for
 * the next sample: t_(k+1) = (k + 1) dt is the same number).  Every sample is logged.
 *
 * Written from the paper and the contract, not from smcgen's generated code; the
 * benchmark (benchmarks/run.py) checks that both give the same trajectory.  The numbers
 * come in at run time (a struct), as they do for the generated code.
 *
 * Regular form of (34): A11 = [[0, 1], [0, 0]], A12 = [0; 1], A21 = [a, -b], A22 = -1,
 * B = 1, f = -c x y - x^3.  A12^T P = [P12, P22].  With F = [F1, F2]:
 *   phi = -gamma exp(-(x^2 + y^2) / |x1_ref|^2)                          (5)-(6)
 *   C1 = F - phi A12^T P,  s = C1 x1 + z                                  (4)
 *   dphi = phi (-2 (x y + y z) / |x1_ref|^2)          (d phi / dt along (1))
 *   sigma = s + omega I,  I' = sig(s)^(a/b)                               (12)
 *   u = -((C1 A11 + A21 - dphi A12^T P) x1 + (C1 A12 + A22) z + f
 *         + omega sig(s)^(a/b) + (vhat + mu) sgn(sigma))                  (21)
 *   vhat = v_a (reaching, v_a' = Gamma |sigma|, (23)) or |sigma| / (epsilon - |sigma|)
 *   after the switch at |sigma| <= switch_fraction epsilon (24); guard "readapt".
 */
#include <math.h>

typedef struct {
    double a, b, c;            /* plant (34) */
    double F1, F2;             /* F = [F1 F2] */
    double P12, P22;           /* the second row of P from (3) */
    double gamma, omega, mu, epsilon, Gamma, switch_fraction;
    double x1_ref_sq;          /* |x1_ref|^2 */
    double exponent;           /* a / b of (12), 5/3 */
    double va0;
    double w_amp, w_freq;      /* w(t) = w_amp sin(w_freq t) */
} floor_params;

static double sgn(double z) { return (z > 0) - (z < 0); }

static void rhs(const floor_params *p, const double x[3], double u, double w, double dx[3]) {
    dx[0] = x[1];
    dx[1] = x[2];
    dx[2] = p->a * x[0] - p->b * x[1] - x[2] - p->c * x[0] * x[1] - x[0] * x[0] * x[0] + u + w;
}

/* X: (N + 1) x 3, row k = x_k.  LOG: N x 7, row k = u, s, sigma, vhat, mode, guard, switched.
 * Returns the number of samples computed (N, or the first with a non-finite state + 1). */
int paper_floor_run(const floor_params *p, const double x0[3], int N, double dt, double *X, double *LOG) {
    double x[3] = {x0[0], x0[1], x0[2]};
    double I = 0.0, va = p->va0;
    int mode = 0;
    double w0 = p->w_amp * sin(p->w_freq * 0.0);
    X[0] = x[0]; X[1] = x[1]; X[2] = x[2];
    for (int k = 0; k < N; ++k) {
        /* step 1: sliding variables from y_k = x_k */
        double phi = -p->gamma * exp(-(x[0] * x[0] + x[1] * x[1]) / p->x1_ref_sq);
        double C11 = p->F1 - phi * p->P12, C12 = p->F2 - phi * p->P22;
        double s = C11 * x[0] + C12 * x[1] + x[2];
        double dphi = phi * (-2.0 * (x[0] * x[1] + x[1] * x[2]) / p->x1_ref_sq);
        double sigma = s + p->omega * I;
        double spow = sgn(s) * pow(fabs(s), p->exponent);
        double nsig = fabs(sigma);
        /* step 2: the gain */
        int guard = 0;
        double vhat;
        if (mode == 0) {
            vhat = va;
        } else if (nsig < p->epsilon) {
            vhat = nsig / (p->epsilon - nsig);
        } else {
            guard = 1;
            vhat = va;
        }
        /* step 3: the control (21) */
        double f = -p->c * x[0] * x[1] - x[0] * x[0] * x[0];
        double u = -((p->a - dphi * p->P12) * x[0] + (C11 - p->b - dphi * p->P22) * x[1]
                     + (C12 - 1.0) * x[2] + f + p->omega * spow + (vhat + p->mu) * sgn(sigma));
#ifdef FLOOR_ALL_BRANCHES
        /* what the generated step does: every branch of the runtime switching kind is computed
         * (sat and tanh next to sgn); w_amp * 0 keeps the compiler from dropping them */
        u += p->w_amp * 0.0 * (tanh(sigma / p->epsilon) + fmin(1.0, fmax(-1.0, sigma / p->epsilon)));
#endif
        /* step 4: RK4 with u held */
        double th = ((double)k + 0.5) * dt, t1 = ((double)k + 1.0) * dt;
        double wh = p->w_amp * sin(p->w_freq * th), w1 = p->w_amp * sin(p->w_freq * t1);
        double k1[3], k2[3], k3[3], k4[3], xs[3];
        rhs(p, x, u, w0, k1);
        for (int i = 0; i < 3; ++i) xs[i] = x[i] + dt / 2 * k1[i];
        rhs(p, xs, u, wh, k2);
        for (int i = 0; i < 3; ++i) xs[i] = x[i] + dt / 2 * k2[i];
        rhs(p, xs, u, wh, k3);
        for (int i = 0; i < 3; ++i) xs[i] = x[i] + dt * k3[i];
        rhs(p, xs, u, w1, k4);
        for (int i = 0; i < 3; ++i) x[i] += dt / 6 * (k1[i] + 2 * k2[i] + 2 * k3[i] + k4[i]);
        w0 = w1;
        /* step 5: controller state */
        int switched = 0;
        double *row = LOG + 7 * (long)k;
        row[0] = u; row[1] = s; row[2] = sigma; row[3] = vhat; row[4] = mode; row[5] = guard;
        I += dt * spow;
        if (mode == 0) {
            va += dt * p->Gamma * nsig;
            if (p->switch_fraction > 0 && nsig <= p->switch_fraction * p->epsilon) { mode = 1; switched = 1; }
        } else if (guard) {
            mode = 0;
        }
        row[6] = switched;
        double *xr = X + 3 * (long)(k + 1);
        xr[0] = x[0]; xr[1] = x[1]; xr[2] = x[2];
        if (!(isfinite(x[0]) && isfinite(x[1]) && isfinite(x[2]) && isfinite(u))) return k + 1;
    }
    return N;
}
