/* smcgen fused engine: the native horizon, the generated sample in a C loop (str.format template) */
#include <math.h>
#include <stdlib.h>

#define SMC_N {n}
#define SMC_M {m}
#define SMC_NC {nc}
#define SMC_NLOG {nlog}
#define SMC_NREF {nref}
#define SMC_NLIM {nlim}

{smc_w}

long smcgen_horizon(const double *x0, const double *xc0, const double *p, const double *theta, const double *amp,
                    const double *freq, const double *NZ, const double *REF, const double *LIM,
                    double dt, long N, double bound, double *X, double *LOG) {{
    casadi_int sz[8];
    smc_work wk;
    const casadi_real **arg;
    casadi_real **res;
    double xc[2][SMC_NC + 1], wb[2][SMC_M], zeros[SMC_N], kf;
    int i;
    long k, failed = -1;
    {sample}_work(sz, sz + 1, sz + 2, sz + 3);
    {wname}_work(sz + 4, sz + 5, sz + 6, sz + 7);
    if (smc_work_open(&wk, sz, 2, 12, 4)) return -2;
    arg = wk.arg;
    res = wk.res;
    for (i = 0; i < SMC_N; ++i) {{ X[i] = x0[i]; zeros[i] = 0.0; }}
    for (i = 0; i < SMC_NC; ++i) xc[0][i] = xc0[i];
    /* w(t_0); every later sample starts from the w its predecessor ended with (the same time) */
    if (smc_w(0.0, theta, amp, freq, smc_unit(amp, freq), wb[0], &wk)) {{
        failed = -3;
        goto done;
    }}
    for (k = 0; k < N; ++k) {{
        const double *x = X + SMC_N * k;
        double *xn = X + SMC_N * (k + 1), *lg = LOG + SMC_NLOG * k;
        int bad = 0;
        kf = (double)k;
        arg[0] = x; arg[1] = xc[k & 1]; arg[2] = p; arg[3] = theta; arg[4] = amp; arg[5] = freq;
        arg[6] = wb[k & 1]; arg[7] = &kf; arg[8] = &dt; arg[9] = NZ ? NZ + (long)SMC_N * k : zeros;
        i = 10;
        if (SMC_NREF) arg[i++] = REF + (long)SMC_NREF * k;
        if (SMC_NLIM) arg[i++] = LIM;
        res[0] = xn; res[1] = xc[(k + 1) & 1]; res[2] = lg; res[3] = wb[(k + 1) & 1];
        if ({sample}(arg, res, wk.iw, wk.w, 0)) {{ failed = -3; goto done; }}
        for (i = 0; i < SMC_NLOG; ++i) if (!isfinite(lg[i])) bad = 1;
        for (i = 0; i < SMC_N; ++i) if (!(fabs(xn[i]) <= bound)) bad = 1;
        if (bad) {{ failed = k; break; }}
    }}
done:
    smc_work_close(&wk);
    return failed;
}}
