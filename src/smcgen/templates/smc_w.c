/* smcgen fused engine: the work arrays and w(t) both C loops share ({wname}: the generated w) */
/* CasADi's generated functions take work arrays; MX functions also use arg and res beyond their inputs */
typedef struct {
    const casadi_real **arg;
    casadi_real **res;
    casadi_int *iw;
    casadi_real *w;
} smc_work;

static void smc_work_close(smc_work *wk) {
    free(wk->arg);
    free(wk->res);
    free(wk->iw);
    free(wk->w);
}

/* work arrays large enough for nfun functions of these sizes, and for n_arg inputs and n_res outputs */
static int smc_work_open(smc_work *wk, const casadi_int *sz, int nfun, casadi_int n_arg, casadi_int n_res) {
    casadi_int s[4] = {n_arg, n_res, 0, 0};
    int f, i;
    for (f = 0; f < nfun; ++f)
        for (i = 0; i < 4; ++i)
            if (sz[4 * f + i] > s[i]) s[i] = sz[4 * f + i];
    wk->arg = (const casadi_real **)malloc(sizeof(casadi_real *) * s[0]);
    wk->res = (casadi_real **)malloc(sizeof(casadi_real *) * s[1]);
    wk->iw = s[2] ? (casadi_int *)malloc(sizeof(casadi_int) * s[2]) : 0;
    wk->w = s[3] ? (casadi_real *)malloc(sizeof(casadi_real) * s[3]) : 0;
    if (!wk->arg || !wk->res || (s[2] && !wk->iw) || (s[3] && !wk->w)) {
        smc_work_close(wk);
        return 1;
    }
    return 0;
}

/* 1 where every amplitude and frequency factor is 1 (then one call of w per time) */
static int smc_unit(const double *amp, const double *freq) {
    int i;
    for (i = 0; i < SMC_M; ++i)
        if (amp[i] != 1.0 || freq[i] != 1.0) return 0;
    return 1;
}

/* amp_i * w(freq_i * t)_i, as the CasADi grid function computes it */
static int smc_w(double t, const double *theta, const double *amp, const double *freq, int unit, double *out,
                 smc_work *wk) {
    const casadi_real **arg = wk->arg;
    casadi_real **res = wk->res;
    double tmp[SMC_M];
    int i;
    arg[1] = theta;
    if (unit) {
        arg[0] = &t;
        res[0] = out;
        for (i = 0; i < SMC_M; ++i) out[i] = 0.0;
        return {wname}(arg, res, wk->iw, wk->w, 0);
    }
    for (i = 0; i < SMC_M; ++i) {
        double ti = freq[i] * t;
        int j;
        for (j = 0; j < SMC_M; ++j) tmp[j] = 0.0;
        arg[0] = &ti;
        res[0] = tmp;
        if ({wname}(arg, res, wk->iw, wk->w, 0)) return 1;
        out[i] = amp[i] * tmp[i];
    }
    return 0;
}
