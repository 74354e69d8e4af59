/* smcgen: a generated step rolled over a horizon in a C loop, called through its CasADi C API (verify's trajectories) */
#include <stdlib.h>

typedef long long int smc_int;
typedef int (*smc_eval)(const double **arg, double **res, smc_int *iw, double *w, int mem);
typedef int (*smc_work_sizes)(smc_int *sz_arg, smc_int *sz_res, smc_int *sz_iw, smc_int *sz_w);
typedef int (*smc_checkout)(void);
typedef void (*smc_release)(int mem);

/* x_{k+1}, xc_{k+1}, log = f(x_k, xc_k, p, W[k], 0, dt) for k = 0..N-1 from the rows 0 of X and XC: the rows
   1..N written (X: (N+1) x n, XC: (N+1) x nc, W: N x mw, row-major; nlog the log's length). Returns 0; -1 where
   there is no memory for the work arrays; -2 where the step reports an error (the rows after it unwritten). */
long smcgen_roll(smc_eval f, smc_work_sizes work, smc_checkout checkout, smc_release release, long N, long n,
                 long nc, long mw, long nlog, const double *p, const double *W, double dt, double *X, double *XC) {
    smc_int sz_arg = 0, sz_res = 0, sz_iw = 0, sz_w = 0;
    const double **arg;
    double **res, *w, *nz, *logb;
    smc_int *iw;
    long k, rc = 0;
    int mem = 0;
    if (work(&sz_arg, &sz_res, &sz_iw, &sz_w)) return -1;
    arg = malloc(sizeof(double *) * (size_t)(sz_arg > 6 ? sz_arg : 6));
    res = malloc(sizeof(double *) * (size_t)(sz_res > 3 ? sz_res : 3));
    iw = malloc(sizeof(smc_int) * (size_t)(sz_iw + 1));
    w = malloc(sizeof(double) * (size_t)(sz_w + 1));
    nz = calloc((size_t)(n + 1), sizeof(double));
    logb = malloc(sizeof(double) * (size_t)(nlog + 1));
    if (!arg || !res || !iw || !w || !nz || !logb) {
        rc = -1;
        goto done;
    }
    if (checkout) mem = checkout();
    for (k = 0; k < N; ++k) {
        arg[0] = X + k * n;
        arg[1] = XC + k * nc;
        arg[2] = p;
        arg[3] = W + k * mw;
        arg[4] = nz;
        arg[5] = &dt;
        res[0] = X + (k + 1) * n;
        res[1] = XC + (k + 1) * nc;
        res[2] = logb;
        if (f(arg, res, iw, w, mem)) {
            rc = -2;
            break;
        }
    }
    if (release) release(mem);
done:
    free(arg);
    free(res);
    free(iw);
    free(w);
    free(nz);
    free(logb);
    return rc;
}
