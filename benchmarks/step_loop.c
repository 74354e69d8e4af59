/* The generated step in a plain C loop: isolates what the generated arithmetic costs
 * (against benchmarks/paper_floor.c) from what the engines add around it.
 * Linked with the artifacts' C file (generated/plasma_torch/plasma_torch.c) by
 * benchmarks/run.py; w and nz are the precomputed grids the engines use. */
typedef long long int casadi_int;
int plasma_torch_step_adaptive(const double **arg, double **res, casadi_int *iw, double *w, int mem);

int step_loop_run(const double *p, const double *x0, const double *xc0, const double *W, const double *NZ,
                  int N, double dt, double *X, double *LOG) {
    double xc[2][3];
    int i, k;
    for (i = 0; i < 3; ++i) { X[i] = x0[i]; xc[0][i] = xc0[i]; }
    for (k = 0; k < N; ++k) {
        const double *arg[6];
        double *res[3];
        arg[0] = X + 3 * (long)k; arg[1] = xc[k & 1]; arg[2] = p; arg[3] = W + 3 * (long)k;
        arg[4] = NZ + 3 * (long)k; arg[5] = &dt;
        res[0] = X + 3 * (long)(k + 1); res[1] = xc[(k + 1) & 1]; res[2] = LOG + 7 * (long)k;
        if (plasma_torch_step_adaptive(arg, res, 0, 0, 0)) return k;
    }
    return N;
}
