/* smcgen export: the FMI 2.0 functions common to both FMUs (smcgen/apps/export_fmu.py appends them to the model part) */
typedef struct {
    smcgen_model m;
    fmi2CallbackFunctions cb;
    fmi2String name;
    double start;
    long k;
    int fresh;   /* the outputs are those of the current inputs, parameters and state */
    int touched; /* an input or a parameter was set since the last fmi2DoStep (or there was none yet) */
    int failed;
} smcgen_inst;

static void smcgen_log(const smcgen_inst *s, fmi2Status st, const char *msg) {
    if (s->cb.logger != NULL) {
        s->cb.logger(s->cb.componentEnvironment, s->name, st, "smcgen", msg);
    }
}

FMI2_Export const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
FMI2_Export const char *fmi2GetVersion(void) { return fmi2Version; }

FMI2_Export fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cats[]) {
    (void)c; (void)on; (void)n; (void)cats;
    return fmi2OK;
}

FMI2_Export fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid, fmi2String location,
                                          const fmi2CallbackFunctions *cb, fmi2Boolean visible, fmi2Boolean logging) {
    smcgen_inst *s = NULL;
    (void)location; (void)visible; (void)logging;
    if ((cb != NULL) && (cb->allocateMemory != NULL) && (cb->freeMemory != NULL)) {
        if ((type != fmi2CoSimulation) || (guid == NULL) || (strcmp(guid, SMCGEN_GUID) != 0)) {
            if (cb->logger != NULL) {
                cb->logger(cb->componentEnvironment, name, fmi2Error, "smcgen",
                           "fmi2Instantiate: co-simulation only, and the GUID of this FMU's modelDescription");
            }
        } else {
            s = (smcgen_inst *)cb->allocateMemory(1u, sizeof(smcgen_inst));
            if (s != NULL) {
                s->cb = *cb;
                s->name = name;
                s->start = 0.0;
                s->k = 0;
                s->fresh = 0;
                s->touched = 1;
                s->failed = 0;
                model_init(&s->m);
            }
        }
    }
    return s;
}

FMI2_Export void fmi2FreeInstance(fmi2Component c) {
    smcgen_inst *s = (smcgen_inst *)c;
    if (s != NULL) {
        s->cb.freeMemory(s);
    }
}

FMI2_Export fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean tolDef, fmi2Real tol, fmi2Real start,
                                           fmi2Boolean stopDef, fmi2Real stop) {
    (void)tolDef; (void)tol; (void)stopDef; (void)stop;
    ((smcgen_inst *)c)->start = start;
    return fmi2OK;
}

FMI2_Export fmi2Status fmi2EnterInitializationMode(fmi2Component c) { (void)c; return fmi2OK; }
FMI2_Export fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    ((smcgen_inst *)c)->fresh = 0;
    ((smcgen_inst *)c)->touched = 1;
    return fmi2OK;
}
FMI2_Export fmi2Status fmi2Terminate(fmi2Component c) { (void)c; return fmi2OK; }

FMI2_Export fmi2Status fmi2Reset(fmi2Component c) {
    smcgen_inst *s = (smcgen_inst *)c;
    model_init(&s->m);
    s->k = 0;
    s->fresh = 0;
    s->touched = 1;
    s->failed = 0;
    return fmi2OK;
}

/* the outputs for fmi2GetReal: evaluated where stale; with SMCGEN_HOLD, after a step and before any input
 * or parameter is set, the outputs of that step are held (u_k over [t_k, t_k+1], zero-order hold) */
static fmi2Status smcgen_outputs(smcgen_inst *s);

static fmi2Status smcgen_eval(smcgen_inst *s) {
    fmi2Status rc = fmi2OK;
    if (s->fresh == 0) {
        if (model_eval(&s->m, s->k, s->start) != 0) {
            s->failed = 1;
            smcgen_log(s, fmi2Error, "the controller failed at this sample (a non-finite value, a singular gain)");
            rc = fmi2Error;
        } else {
            s->fresh = 1;
        }
    }
    return rc;
}

static fmi2Status smcgen_outputs(smcgen_inst *s) {
    fmi2Status rc = fmi2OK;
    if ((SMCGEN_HOLD == 0) || (s->touched != 0)) {
        rc = smcgen_eval(s);
    }
    return rc;
}

FMI2_Export fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[]) {
    smcgen_inst *s = (smcgen_inst *)c;
    fmi2Status rc = fmi2OK;
    size_t i;
    for (i = 0u; (i < nvr) && (rc == fmi2OK); ++i) {
        if (vr[i] >= SMCGEN_NVR) {
            rc = fmi2Error;
        } else {
            if ((vr[i] >= SMCGEN_FIRST_COMPUTED) && (vr[i] < SMCGEN_FIRST_PARAMETER)) {
                rc = smcgen_outputs(s);
            }
            if (rc == fmi2OK) {
                value[i] = model_get(&s->m, vr[i]);
            }
        }
    }
    return rc;
}

FMI2_Export fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[]) {
    smcgen_inst *s = (smcgen_inst *)c;
    fmi2Status rc = fmi2OK;
    size_t i;
    for (i = 0u; (i < nvr) && (rc == fmi2OK); ++i) {
        if (model_set(&s->m, vr[i], value[i]) != 0) {
            smcgen_log(s, fmi2Error, "fmi2SetReal: not an input or a parameter");
            rc = fmi2Error;
        }
    }
    s->fresh = 0;
    s->touched = 1;
    return rc;
}

FMI2_Export fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Integer v[]) {
    (void)c; (void)vr; (void)v;
    return (n == 0u) ? fmi2OK : fmi2Error;
}
FMI2_Export fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Boolean v[]) {
    (void)c; (void)vr; (void)v;
    return (n == 0u) ? fmi2OK : fmi2Error;
}
FMI2_Export fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2String v[]) {
    (void)c; (void)vr; (void)v;
    return (n == 0u) ? fmi2OK : fmi2Error;
}
FMI2_Export fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer v[]) {
    (void)c; (void)vr; (void)v;
    return (n == 0u) ? fmi2OK : fmi2Error;
}
FMI2_Export fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Boolean v[]) {
    (void)c; (void)vr; (void)v;
    return (n == 0u) ? fmi2OK : fmi2Error;
}
FMI2_Export fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2String v[]) {
    (void)c; (void)vr; (void)v;
    return (n == 0u) ? fmi2OK : fmi2Error;
}

/* not supported (canGetAndSetFMUstate, canSerializeFMUstate, providesDirectionalDerivative are false) */
FMI2_Export fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *st) { (void)c; (void)st; return fmi2Error; }
FMI2_Export fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate st) { (void)c; (void)st; return fmi2Error; }
FMI2_Export fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *st) { (void)c; (void)st; return fmi2Error; }
FMI2_Export fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate st, size_t *n) {
    (void)c; (void)st; (void)n;
    return fmi2Error;
}
FMI2_Export fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate st, fmi2Byte b[], size_t n) {
    (void)c; (void)st; (void)b; (void)n;
    return fmi2Error;
}
FMI2_Export fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte b[], size_t n, fmi2FMUstate *st) {
    (void)c; (void)b; (void)n; (void)st;
    return fmi2Error;
}
FMI2_Export fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference u[], size_t nu,
                                                    const fmi2ValueReference z[], size_t nz, const fmi2Real du[],
                                                    fmi2Real dz[]) {
    (void)c; (void)u; (void)nu; (void)z; (void)nz; (void)du; (void)dz;
    return fmi2Error;
}
FMI2_Export fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                                   const fmi2Integer order[], const fmi2Real value[]) {
    (void)c; (void)vr; (void)n; (void)order; (void)value;
    return fmi2Error;
}
FMI2_Export fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                                    const fmi2Integer order[], fmi2Real value[]) {
    (void)c; (void)vr; (void)n; (void)order; (void)value;
    return fmi2Error;
}

FMI2_Export fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean noSetPrior) {
    smcgen_inst *s = (smcgen_inst *)c;
    double dt = model_dt(&s->m);
    fmi2Status rc;
    (void)t; (void)noSetPrior;
    if (s->failed != 0) {
        rc = fmi2Error;
    } else if (!(fabs(h - dt) <= (1e-9 * dt))) {
        smcgen_log(s, fmi2Error, "fmi2DoStep: the communication step must be the controller's sample time dt");
        rc = fmi2Error;
    } else {
        rc = smcgen_eval(s);
        if (rc == fmi2OK) {
            model_commit(&s->m);
            s->k += 1;
            s->fresh = 0;
            s->touched = 0;
        }
    }
    return rc;
}

FMI2_Export fmi2Status fmi2CancelStep(fmi2Component c) { (void)c; return fmi2Error; }
FMI2_Export fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind k, fmi2Status *v) {
    (void)c; (void)k; (void)v;
    return fmi2Discard;
}
FMI2_Export fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind k, fmi2Real *v) {
    const smcgen_inst *s = (const smcgen_inst *)c;
    fmi2Status rc = fmi2Discard;
    if (k == fmi2LastSuccessfulTime) {
        *v = s->start + ((double)s->k * model_dt(&s->m));
        rc = fmi2OK;
    }
    return rc;
}
FMI2_Export fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind k, fmi2Integer *v) {
    (void)c; (void)k; (void)v;
    return fmi2Discard;
}
FMI2_Export fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind k, fmi2Boolean *v) {
    (void)c; (void)k; (void)v;
    return fmi2Discard;
}
FMI2_Export fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind k, fmi2String *v) {
    (void)c; (void)k; (void)v;
    return fmi2Discard;
}
