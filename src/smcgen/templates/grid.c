/* smcgen fused engine: the disturbance grid, the generated w in a C loop (str.format template) */
#include <math.h>
#include <stdlib.h>

#define SMC_M {m}

{smc_w}

long smcgen_grid(const double *t, long L, const double *theta, const double *amp, const double *freq,
                 double *out) {{
    casadi_int sz[4];
    smc_work wk;
    int unit = smc_unit(amp, freq);
    long l, failed = -1;
    {wname}_work(sz, sz + 1, sz + 2, sz + 3);
    if (smc_work_open(&wk, sz, 1, 2, 1)) return -2;
    for (l = 0; l < L; ++l) {{
        if (smc_w(t[l], theta, amp, freq, unit, out + (long)SMC_M * l, &wk)) {{
            failed = -3;
            break;
        }}
    }}
    smc_work_close(&wk);
    return failed;
}}
