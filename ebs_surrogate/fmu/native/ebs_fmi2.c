/* FMI 2.0 co-simulation wrapper of an ebs-surrogate model (C99 + libm, no other dependency).
 *
 * Variables (value references, the same as the pythonfmu FMU of the same model):
 *   0 .. NU-1                 Real inputs, sampled at each sample instant
 *   NU .. NU+NY-1             Real outputs
 *   NU+NY                     Boolean output `extrapolating`
 *   NU+NY+1                   Boolean parameter `clamp_inputs`
 *   NU+NY+2 .. NU+2NY+1       Real parameters `<output>_initial`
 *
 * Rules (the FMU contract of ebs-surrogate, see the README):
 *   * Sample clock: doStep(t, h) advances over every instant t0 + k Ts in (t, t + h]; an instant
 *     counts as reached when (t + h - t0) / Ts is within clock_tolerance(k, t0) samples of it, so a
 *     host summing t += h gets the same samples as one computing t = k h. Each sample holds the
 *     inputs in force at its first instant (set at the last communication point at or before
 *     it); a step that ends between two instants latches them in the core (held, held_on).
 *   * Every illegal call (wrong state, unknown or wrong-typed value reference, setting an output
 *     or a fixed parameter after initialisation, negative, non-finite or discontinuous steps, a
 *     step of more than EBS_MAX_STEP_SAMPLES samples, a step past the stop time that
 *     fmi2SetupExperiment defined, a state of another FMU) is answered with
 *     fmi2Error and a log message, and changes nothing: the instance stays usable.
 *   * A step with a non-finite input, or whose outputs would end non-finite or runaway, returns
 *     fmi2Discard; the model state is rolled back to the start of the step.
 *
 * Part of ebs-surrogate (MIT licence).
 */
#pragma STDC FP_CONTRACT OFF

#include <math.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"
#include "ebs_freerun.h"

#define EBS_MAX_STEP_SAMPLES 100000
#define VR_OUT EBS_NU
#define VR_EXT (EBS_NU + EBS_NY)
#define VR_CLAMP (VR_EXT + 1)
#define VR_INIT (VR_CLAMP + 1)
#define N_VARS (VR_INIT + EBS_NY)

#define INSTANCE_MAGIC 0x45425331u     /* "EBS1" */
#define STATE_MAGIC 0x45425353544154ULL /* "EBSSTAT" */

enum { M_INSTANTIATED, M_INITIALIZING, M_STEPPING, M_TERMINATED };
static const char *const MODE_NAMES[] = {"instantiated", "initialization", "step", "terminated"};

/* Everything an FMU state saves. */
typedef struct {
    int32_t mode;
    int32_t clamp;
    int32_t extrapolating;
    int32_t excursion;
    int32_t held_on; /* the sample under way began before the last step ended: held */
    int64_t k;   /* sample instants advanced since t0 */
    double t0;
    double t_end; /* end of the last communication step */
    double real[N_VARS]; /* Real values by value reference (other slots unused) */
    double held[EBS_NU_ALLOC]; /* the inputs in force when the sample under way began */
    ebs_run run;
} ebs_core;

typedef struct {
    uint32_t magic;
    int logging_on;
    int discarded; /* the last fmi2DoStep returned fmi2Discard (fmi2Terminated) */
    int stop_defined; /* fmi2SetupExperiment defined a stop time (not part of an FMU state) */
    double stop_time;
    ebs_core core;
    fmi2CallbackFunctions cb;
    char name[128];
} ebs_instance;

typedef struct {
    uint64_t magic;
    char guid[64];
    ebs_core core;
} ebs_state;

/* ---- logging ------------------------------------------------------------------------------ */

static void logf_(const ebs_instance *inst, fmi2Status status, const char *fmt, ...)
{
    char raw[512], msg[1024];
    const char *category;
    size_t i, o;
    va_list ap;
    if (inst == NULL || inst->cb.logger == NULL) return;
    if (status == fmi2OK && !inst->logging_on) return;
    va_start(ap, fmt);
    vsnprintf(raw, sizeof raw, fmt, ap);
    va_end(ap);
    /* the logger treats the message as a printf format: double every '%' */
    for (i = 0, o = 0; raw[i] != '\0' && o + 2 < sizeof msg; i++) {
        msg[o++] = raw[i];
        if (raw[i] == '%') msg[o++] = '%';
    }
    msg[o] = '\0';
    switch (status) {
    case fmi2Warning: category = "logStatusWarning"; break;
    case fmi2Discard: category = "logStatusDiscard"; break;
    case fmi2Error: category = "logStatusError"; break;
    case fmi2Fatal: category = "logStatusFatal"; break;
    default: category = "logAll"; break;
    }
    inst->cb.logger(inst->cb.componentEnvironment, inst->name, status, category, msg);
}

/* The instance behind c, or NULL (no logging possible) if c is not one. */
static ebs_instance *as_instance(fmi2Component c)
{
    ebs_instance *inst = (ebs_instance *)c;
    if (inst == NULL || inst->magic != INSTANCE_MAGIC) return NULL;
    return inst;
}

static fmi2Status wrong_state(ebs_instance *inst, const char *call)
{
    logf_(inst, fmi2Error, "%s is not allowed in the %s state; ignored", call,
          MODE_NAMES[inst->core.mode]);
    return fmi2Error;
}

/* ---- variables ---------------------------------------------------------------------------- */

static int is_real(fmi2ValueReference vr)
{
    return vr < (fmi2ValueReference)VR_EXT || (vr >= (fmi2ValueReference)VR_INIT &&
                                                vr < (fmi2ValueReference)N_VARS);
}

static int is_boolean(fmi2ValueReference vr)
{
    return vr == (fmi2ValueReference)VR_EXT || vr == (fmi2ValueReference)VR_CLAMP;
}

static const char *var_name(fmi2ValueReference vr)
{
    if (vr < (fmi2ValueReference)EBS_NU) return ebs_input_names[vr];
    if (vr < (fmi2ValueReference)VR_EXT) return ebs_output_names[vr - VR_OUT];
    if (vr == (fmi2ValueReference)VR_EXT) return "extrapolating";
    if (vr == (fmi2ValueReference)VR_CLAMP) return "clamp_inputs";
    if (vr < (fmi2ValueReference)N_VARS) return ebs_initial_names[vr - VR_INIT];
    return "?";
}

static const char *type_name(fmi2ValueReference vr)
{
    return is_real(vr) ? "Real" : is_boolean(vr) ? "Boolean" : "no variable";
}

/* Log why vr cannot be accessed by `call` (of `type`) and return fmi2Error. */
static fmi2Status bad_reference(ebs_instance *inst, const char *call, fmi2ValueReference vr,
                                const char *type, int setting)
{
    if (vr >= (fmi2ValueReference)N_VARS)
        logf_(inst, fmi2Error, "%s: value reference %u: no such value reference; nothing done",
              call, (unsigned)vr);
    else if (strcmp(type_name(vr), type) != 0)
        logf_(inst, fmi2Error, "%s: value reference %u: `%s` is a %s, not a %s; nothing done",
              call, (unsigned)vr, var_name(vr), type_name(vr), type);
    else if (setting)
        logf_(inst, fmi2Error,
              "%s: value reference %u: `%s` cannot be set in the %s state; nothing done", call,
              (unsigned)vr, var_name(vr), MODE_NAMES[inst->core.mode]);
    return fmi2Error;
}

static int settable(const ebs_instance *inst, fmi2ValueReference vr)
{
    const int mode = inst->core.mode;
    if (vr < (fmi2ValueReference)EBS_NU) return mode != M_TERMINATED; /* inputs */
    if (vr == (fmi2ValueReference)VR_CLAMP ||
        (vr >= (fmi2ValueReference)VR_INIT && vr < (fmi2ValueReference)N_VARS))
        return mode == M_INSTANTIATED || mode == M_INITIALIZING; /* parameters */
    return 0;
}

static void set_defaults(ebs_core *core)
{
    int j;
    memset(core, 0, sizeof *core);
    core->mode = M_INSTANTIATED;
    for (j = 0; j < EBS_NU; j++) core->real[j] = ebs_input_start[j];
    for (j = 0; j < EBS_NY; j++) {
        core->real[VR_OUT + j] = ebs_initial_outputs[j];
        core->real[VR_INIT + j] = ebs_initial_outputs[j];
    }
    ebs_run_reset(&core->run, ebs_initial_outputs);
}

/* ---- sample clock ------------------------------------------------------------------------- */

/* Tolerance in samples within which a step end reaches instant k of a run that started at t0:
 * 1e-6 + 2^-49 k (k + |t0| / Ts), at most 0.1.  The second term is the rounding drift of a
 * host summing t += h from t0: each of the k additions rounds by up to half an ulp of t, about
 * (|t0| + k Ts) 2^-53, with a safety factor 16 (the Python runtime's rule). */
static double clock_tolerance(double k, double t0)
{
    const double tol = 1e-6 + 1.7763568394002505e-15 * k * (k + fabs(t0) / EBS_SAMPLE_TIME);
    return tol < 0.1 ? tol : 0.1;
}

/* Whether a step ending at t_end computes past the stop time (FMI 2.0.5, 2.1.6: fmi2Error).
 * Within the clock tolerance of instant k, or 1e-9 |stop| (math.isclose's default, with which
 * hosts such as fmpy decide they have reached the stop time), it ends at the stop time (the
 * Python runtime's rule). */
static int past_stop(double t_end, double stop, double k, double t0)
{
    const double a = clock_tolerance(k, t0) * EBS_SAMPLE_TIME, b = 1e-9 * fabs(stop);
    return t_end - stop > (a > b ? a : b);
}

/* Number of sample instants t0 + k Ts (k >= 1) reached at time t_end. */
/* The last sample instant a step ending at t_end reaches; *on_sample: it ends on that instant. */
static double sample_target(double t_end, double t0, int *on_sample)
{
    const double pos = (t_end - t0) / EBS_SAMPLE_TIME;
    const double k = nearbyint(pos);
    *on_sample = fabs(pos - k) <= clock_tolerance(k, t0);
    if (*on_sample) return k;
    return floor(pos);
}

/* ---- FMI functions: inquiry, instantiation ------------------------------------------------- */

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }

const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[])
{
    static const char *const known[] = {"logStatusWarning", "logStatusDiscard",
                                        "logStatusError", "logStatusFatal", "logAll"};
    ebs_instance *inst = as_instance(c);
    size_t i;
    int k, found;
    if (inst == NULL) return fmi2Error;
    if (nCategories > 0 && categories == NULL) {
        logf_(inst, fmi2Error, "fmi2SetDebugLogging: categories is NULL; nothing done");
        return fmi2Error;
    }
    for (i = 0; i < nCategories; i++) {
        found = 0;
        for (k = 0; k < 5; k++)
            if (categories[i] != NULL && strcmp(categories[i], known[k]) == 0) found = 1;
        if (!found) {
            logf_(inst, fmi2Error, "fmi2SetDebugLogging: unknown log category `%s`",
                  categories[i] ? categories[i] : "(null)");
            return fmi2Error;
        }
    }
    inst->logging_on = loggingOn ? 1 : 0;
    return fmi2OK;
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation,
                              const fmi2CallbackFunctions *functions, fmi2Boolean visible,
                              fmi2Boolean loggingOn)
{
    ebs_instance tmp, *inst;
    (void)fmuResourceLocation;
    (void)visible;
    memset(&tmp, 0, sizeof tmp);
    tmp.magic = INSTANCE_MAGIC;
    if (functions != NULL) tmp.cb = *functions;
    snprintf(tmp.name, sizeof tmp.name, "%s", instanceName ? instanceName : "");
    if (functions == NULL) return NULL;
    if (fmuType != fmi2CoSimulation) {
        logf_(&tmp, fmi2Error, "fmi2Instantiate: %s supports co-simulation only",
              EBS_MODEL_IDENTIFIER);
        return NULL;
    }
    if (fmuGUID == NULL || strcmp(fmuGUID, EBS_GUID) != 0) {
        logf_(&tmp, fmi2Error, "fmi2Instantiate: GUID %s does not match this FMU (%s)",
              fmuGUID ? fmuGUID : "(null)", EBS_GUID);
        return NULL;
    }
    inst = (ebs_instance *)calloc(1, sizeof *inst);
    if (inst == NULL) {
        logf_(&tmp, fmi2Error, "fmi2Instantiate: out of memory");
        return NULL;
    }
    *inst = tmp;
    inst->logging_on = loggingOn ? 1 : 0;
    set_defaults(&inst->core);
    return inst;
}

void fmi2FreeInstance(fmi2Component c)
{
    ebs_instance *inst = as_instance(c);
    if (inst == NULL) return;
    /* volatile: a store just before free() is otherwise dropped by the optimiser, and a second
     * fmi2FreeInstance would find the tag intact (best effort: the memory is freed after it) */
    *(volatile uint32_t *)&inst->magic = 0;
    free(inst);
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined,
                               fmi2Real tolerance, fmi2Real startTime,
                               fmi2Boolean stopTimeDefined, fmi2Real stopTime)
{
    ebs_instance *inst = as_instance(c);
    (void)toleranceDefined;
    (void)tolerance;
    if (inst == NULL) return fmi2Error;
    if (inst->core.mode != M_INSTANTIATED) return wrong_state(inst, "fmi2SetupExperiment");
    if (!isfinite(startTime)) {
        logf_(inst, fmi2Error, "fmi2SetupExperiment: start time %g is not finite; ignored",
              startTime);
        return fmi2Error;
    }
    if (stopTimeDefined && !(stopTime >= startTime)) {
        logf_(inst, fmi2Error, "fmi2SetupExperiment: stop time %.17g before start time %.17g",
              stopTime, startTime);
        return fmi2Error;
    }
    inst->core.t0 = inst->core.t_end = startTime;
    inst->stop_defined = stopTimeDefined ? 1 : 0;
    inst->stop_time = stopTime;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c)
{
    ebs_instance *inst = as_instance(c);
    if (inst == NULL) return fmi2Error;
    if (inst->core.mode != M_INSTANTIATED)
        return wrong_state(inst, "fmi2EnterInitializationMode");
    inst->core.mode = M_INITIALIZING;
    return fmi2OK;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c)
{
    ebs_instance *inst = as_instance(c);
    ebs_core *core;
    int j;
    if (inst == NULL) return fmi2Error;
    core = &inst->core;
    if (core->mode != M_INITIALIZING) return wrong_state(inst, "fmi2ExitInitializationMode");
    ebs_run_reset(&core->run, &core->real[VR_INIT]);
    for (j = 0; j < EBS_NY; j++) core->real[VR_OUT + j] = core->real[VR_INIT + j];
    core->extrapolating = 0;
    core->excursion = 0;
    core->mode = M_STEPPING;
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component c)
{
    ebs_instance *inst = as_instance(c);
    if (inst == NULL) return fmi2Error;
    if (inst->core.mode != M_STEPPING) return wrong_state(inst, "fmi2Terminate");
    inst->core.mode = M_TERMINATED;
    return fmi2OK;
}

fmi2Status fmi2Reset(fmi2Component c)
{
    ebs_instance *inst = as_instance(c);
    if (inst == NULL) return fmi2Error;
    set_defaults(&inst->core);
    inst->discarded = 0;
    inst->stop_defined = 0;
    return fmi2OK;
}

/* ---- getters and setters ------------------------------------------------------------------ */

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                       fmi2Real value[])
{
    ebs_instance *inst = as_instance(c);
    size_t i;
    if (inst == NULL) return fmi2Error;
    if (nvr > 0 && (vr == NULL || value == NULL)) {
        logf_(inst, fmi2Error, "fmi2GetReal: NULL array");
        return fmi2Error;
    }
    for (i = 0; i < nvr; i++)
        if (!is_real(vr[i])) return bad_reference(inst, "fmi2GetReal", vr[i], "Real", 0);
    for (i = 0; i < nvr; i++) value[i] = inst->core.real[vr[i]];
    return fmi2OK;
}

fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          fmi2Boolean value[])
{
    ebs_instance *inst = as_instance(c);
    size_t i;
    if (inst == NULL) return fmi2Error;
    if (nvr > 0 && (vr == NULL || value == NULL)) {
        logf_(inst, fmi2Error, "fmi2GetBoolean: NULL array");
        return fmi2Error;
    }
    for (i = 0; i < nvr; i++)
        if (!is_boolean(vr[i])) return bad_reference(inst, "fmi2GetBoolean", vr[i], "Boolean", 0);
    for (i = 0; i < nvr; i++)
        value[i] = (vr[i] == (fmi2ValueReference)VR_EXT ? inst->core.extrapolating
                                                        : inst->core.clamp) ? fmi2True
                                                                            : fmi2False;
    return fmi2OK;
}

static fmi2Status no_variables(ebs_instance *inst, const char *call, const char *type,
                               const fmi2ValueReference vr[], size_t nvr)
{
    if (inst == NULL) return fmi2Error;
    if (nvr == 0) return fmi2OK;
    if (vr == NULL) {
        logf_(inst, fmi2Error, "%s: NULL array", call);
        return fmi2Error;
    }
    return bad_reference(inst, call, vr[0], type, 0);
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          fmi2Integer value[])
{
    (void)value;
    return no_variables(as_instance(c), "fmi2GetInteger", "Integer", vr, nvr);
}

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                         fmi2String value[])
{
    (void)value;
    return no_variables(as_instance(c), "fmi2GetString", "String", vr, nvr);
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                       const fmi2Real value[])
{
    ebs_instance *inst = as_instance(c);
    ebs_core *core;
    size_t i;
    int j;
    if (inst == NULL) return fmi2Error;
    core = &inst->core;
    if (nvr > 0 && (vr == NULL || value == NULL)) {
        logf_(inst, fmi2Error, "fmi2SetReal: NULL array");
        return fmi2Error;
    }
    for (i = 0; i < nvr; i++) {
        if (!is_real(vr[i]) || !settable(inst, vr[i]))
            return bad_reference(inst, "fmi2SetReal", vr[i], "Real", 1);
        if (vr[i] >= (fmi2ValueReference)VR_INIT && !isfinite(value[i])) {
            logf_(inst, fmi2Error, "fmi2SetReal: `%s` = %g is not finite; nothing done",
                  var_name(vr[i]), value[i]);
            return fmi2Error;
        }
    }
    for (i = 0; i < nvr; i++) core->real[vr[i]] = value[i];
    if (core->mode != M_STEPPING) /* before the first step the outputs follow `*_initial` */
        for (j = 0; j < EBS_NY; j++) core->real[VR_OUT + j] = core->real[VR_INIT + j];
    return fmi2OK;
}

fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          const fmi2Boolean value[])
{
    ebs_instance *inst = as_instance(c);
    size_t i;
    if (inst == NULL) return fmi2Error;
    if (nvr > 0 && (vr == NULL || value == NULL)) {
        logf_(inst, fmi2Error, "fmi2SetBoolean: NULL array");
        return fmi2Error;
    }
    for (i = 0; i < nvr; i++)
        if (!is_boolean(vr[i]) || !settable(inst, vr[i]))
            return bad_reference(inst, "fmi2SetBoolean", vr[i], "Boolean", 1);
    for (i = 0; i < nvr; i++) inst->core.clamp = value[i] ? 1 : 0;
    return fmi2OK;
}

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          const fmi2Integer value[])
{
    (void)value;
    return no_variables(as_instance(c), "fmi2SetInteger", "Integer", vr, nvr);
}

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                         const fmi2String value[])
{
    (void)value;
    return no_variables(as_instance(c), "fmi2SetString", "String", vr, nvr);
}

/* ---- stepping ----------------------------------------------------------------------------- */

static void warn_excursion(ebs_instance *inst, double t, const double *u)
{
    char what[256] = "";
    char named[EBS_NU_ALLOC] = {0}; /* each input once, with the first term range it leaves */
    size_t used = 0;
    int i;
    for (i = 0; i < EBS_NX && used < sizeof what; i++) {
        const int col = ebs_plan_column[i];
        if (!ebs_plan_is_input[i] || ebs_extra_count[i] > 0 || named[col]) continue;
        if (u[col] < ebs_x_lower[i] || u[col] > ebs_x_upper[i]) {
            named[col] = 1;
            used += (size_t)snprintf(what + used, sizeof what - used, "%s%s=%g (range [%g, %g])",
                                     used ? ", " : "", ebs_input_names[col], u[col],
                                     ebs_x_lower[i], ebs_x_upper[i]);
        }
    }
    logf_(inst, fmi2Warning, "t=%g: %s outside the training range; %s", t,
          used ? what : "regressors", inst->core.clamp ? "clamped" : "extrapolating");
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h,
                      fmi2Boolean noSetFMUStatePriorToCurrentPoint)
{
    ebs_instance *inst = as_instance(c);
    ebs_core *core;
    ebs_run saved;
    double target, n, u[EBS_NU_ALLOC];
    const double *us;
    int j, any_ext = 0, excursion, on_sample;
    int64_t s;
    (void)noSetFMUStatePriorToCurrentPoint;
    if (inst == NULL) return fmi2Error;
    core = &inst->core;
    inst->discarded = 0;
    if (core->mode != M_STEPPING) {
        logf_(inst, fmi2Error, "fmi2DoStep(t=%.17g, h=%.17g) refused: not allowed in the %s state",
              t, h, MODE_NAMES[core->mode]);
        return fmi2Error;
    }
    if (!isfinite(t) || !isfinite(h) || h < 0.0) {
        logf_(inst, fmi2Error, "fmi2DoStep(t=%.17g, h=%.17g) refused: %s", t, h,
              h < 0.0 ? "negative step size" : "the time and step size must be finite");
        return fmi2Error;
    }
    if (fabs(t - core->t_end) > clock_tolerance((double)core->k, core->t0) * EBS_SAMPLE_TIME) {
        logf_(inst, fmi2Error,
              "fmi2DoStep(t=%.17g, h=%.17g) refused: the communication point does not "
              "continue from the end of the last step (t=%.17g)", t, h, core->t_end);
        return fmi2Error;
    }
    if (inst->stop_defined && past_stop(t + h, inst->stop_time, (double)core->k, core->t0)) {
        logf_(inst, fmi2Error,
              "fmi2DoStep(t=%.17g, h=%.17g) refused: t + h = %.17g is past the stop time "
              "%.17g that fmi2SetupExperiment defined", t, h, t + h, inst->stop_time);
        return fmi2Error;
    }
    target = sample_target(t + h, core->t0, &on_sample);
    n = target - (double)core->k;
    if (n > EBS_MAX_STEP_SAMPLES) {
        logf_(inst, fmi2Error,
              "fmi2DoStep(t=%.17g, h=%.17g) refused: %.0f samples in one step (at most %d); "
              "use shorter communication steps", t, h, n, EBS_MAX_STEP_SAMPLES);
        return fmi2Error;
    }
    if (n >= 1.0 || (!on_sample && !core->held_on)) {
        /* the present inputs are used, or latched for the sample under way (where a NaN would
         * refuse every later step): they must be finite */
        for (j = 0; j < EBS_NU; j++) {
            if (!isfinite(core->real[j])) {
                logf_(inst, fmi2Discard,
                      "input `%s` is %g at t=%.17g; step discarded, outputs unchanged",
                      ebs_input_names[j], core->real[j], t);
                inst->discarded = 1;
                return fmi2Discard;
            }
        }
    }
    if (n >= 1.0) {
        for (j = 0; j < EBS_NU; j++) {
            u[j] = core->real[j];
            if (core->held_on && !isfinite(core->held[j])) {
                logf_(inst, fmi2Discard,
                      "input `%s` was %g when the sample under way began; step at t=%.17g "
                      "discarded, outputs unchanged", ebs_input_names[j], core->held[j], t);
                inst->discarded = 1;
                return fmi2Discard;
            }
        }
        saved = core->run;
        excursion = core->excursion;
        for (s = 0; s < (int64_t)n; s++) {
            /* each sample holds the inputs in force at its first instant */
            us = (s == 0 && core->held_on) ? core->held : u;
            ebs_run_step(&core->run, us, core->clamp);
            if (core->run.extrapolating) {
                any_ext = 1;
                if (!core->excursion) {
                    core->excursion = 1;
                    warn_excursion(inst, t, us);
                }
            } else {
                core->excursion = 0;
            }
        }
        for (j = 0; j < EBS_NY; j++) {
            const double v = core->run.y[j];
            if (!(v >= ebs_y_runaway_lower[j] && v <= ebs_y_runaway_upper[j])) {
                core->run = saved;
                core->excursion = excursion;
                logf_(inst, fmi2Discard,
                      "output `%s` would be %g (%s) after t=%.17g; step discarded, state and "
                      "outputs unchanged", ebs_output_names[j], v,
                      isfinite(v) ? "runaway" : "not finite", t);
                inst->discarded = 1;
                return fmi2Discard;
            }
        }
        for (j = 0; j < EBS_NY; j++) core->real[VR_OUT + j] = core->run.y[j];
        core->extrapolating = any_ext;
        core->k = (int64_t)target;
        core->held_on = 0; /* the sample under way (if any) began inside this step */
    }
    if (!on_sample && !core->held_on) {
        /* the step ends between two instants: the present inputs hold over the sample under
         * way (a sample that began before this step keeps what it latched) */
        for (j = 0; j < EBS_NU; j++) core->held[j] = core->real[j];
        core->held_on = 1;
    }
    if (on_sample) core->held_on = 0;
    core->t_end = t + h;
    return fmi2OK;
}

fmi2Status fmi2CancelStep(fmi2Component c)
{
    ebs_instance *inst = as_instance(c);
    if (inst == NULL) return fmi2Error;
    logf_(inst, fmi2Error, "fmi2CancelStep: doStep never runs asynchronously");
    return fmi2Error;
}

static fmi2Status no_status(fmi2Component c, const char *call)
{
    ebs_instance *inst = as_instance(c);
    if (inst == NULL) return fmi2Error;
    /* FMI 2.0.5, 4.2.3: fmi2Discard when the information is not available; logged with the
     * status it returns */
    logf_(inst, fmi2Discard, "%s: doStep never returns fmi2Pending; no status to report", call);
    return fmi2Discard;
}

/* A NULL value pointer is an invalid argument, not information that is unavailable. */
static fmi2Status null_status_value(fmi2Component c, const char *call)
{
    ebs_instance *inst = as_instance(c);
    if (inst == NULL) return fmi2Error;
    logf_(inst, fmi2Error, "%s: NULL value pointer; nothing done", call);
    return fmi2Error;
}

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value)
{
    (void)s;
    if (value == NULL) return null_status_value(c, "fmi2GetStatus");
    return no_status(c, "fmi2GetStatus");
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value)
{
    ebs_instance *inst = as_instance(c);
    if (value == NULL) return null_status_value(c, "fmi2GetRealStatus");
    if (inst != NULL && s == fmi2LastSuccessfulTime) {
        *value = inst->core.t_end;
        return fmi2OK;
    }
    return no_status(c, "fmi2GetRealStatus");
}

fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value)
{
    (void)s;
    if (value == NULL) return null_status_value(c, "fmi2GetIntegerStatus");
    return no_status(c, "fmi2GetIntegerStatus");
}

fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value)
{
    /* fmi2Terminated, asked after a discarded step (FMI 2.0.5, 4.2.3): the host should end the
     * run at fmi2LastSuccessfulTime, as the pythonfmu FMU answers too; the instance itself
     * stays usable. */
    ebs_instance *inst = as_instance(c);
    if (value == NULL) return null_status_value(c, "fmi2GetBooleanStatus");
    if (inst != NULL && s == fmi2Terminated) {
        *value = inst->discarded ? fmi2True : fmi2False;
        return fmi2OK;
    }
    return no_status(c, "fmi2GetBooleanStatus");
}

fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value)
{
    (void)s;
    if (value == NULL) return null_status_value(c, "fmi2GetStringStatus");
    return no_status(c, "fmi2GetStringStatus");
}

/* ---- FMU state ---------------------------------------------------------------------------- */

/* The core of a state that this FMU made, or NULL (logged). */
static const ebs_core *state_core(ebs_instance *inst, const char *call, const ebs_state *st)
{
    if (st == NULL || st->magic != STATE_MAGIC || strncmp(st->guid, EBS_GUID, sizeof st->guid)) {
        logf_(inst, fmi2Error, "%s: not an FMU state of this FMU (%s); nothing restored", call,
              EBS_MODEL_IDENTIFIER);
        return NULL;
    }
    return &st->core;
}

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *state)
{
    ebs_instance *inst = as_instance(c);
    ebs_state *st;
    if (inst == NULL) return fmi2Error;
    if (state == NULL) {
        logf_(inst, fmi2Error, "fmi2GetFMUstate: NULL state pointer");
        return fmi2Error;
    }
    st = (ebs_state *)*state;
    if (st != NULL && state_core(inst, "fmi2GetFMUstate", st) == NULL) return fmi2Error;
    if (st == NULL) {
        st = (ebs_state *)calloc(1, sizeof *st);
        if (st == NULL) {
            logf_(inst, fmi2Error, "fmi2GetFMUstate: out of memory");
            return fmi2Error;
        }
        st->magic = STATE_MAGIC;
        snprintf(st->guid, sizeof st->guid, "%s", EBS_GUID);
    }
    st->core = inst->core;
    *state = st;
    return fmi2OK;
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate state)
{
    ebs_instance *inst = as_instance(c);
    const ebs_core *core;
    if (inst == NULL) return fmi2Error;
    core = state_core(inst, "fmi2SetFMUstate", (const ebs_state *)state);
    if (core == NULL) return fmi2Error;
    inst->core = *core;
    return fmi2OK;
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *state)
{
    ebs_instance *inst = as_instance(c);
    if (inst == NULL) return fmi2Error;
    if (state == NULL || *state == NULL) return fmi2OK;
    if (state_core(inst, "fmi2FreeFMUstate", (const ebs_state *)*state) == NULL) return fmi2Error;
    *(volatile uint64_t *)&((ebs_state *)*state)->magic = 0; /* kept: see fmi2FreeInstance */
    free(*state);
    *state = NULL;
    return fmi2OK;
}

/* Serialized layout: the whole ebs_state struct followed by its 64-bit FNV-1a checksum. */
static uint64_t fnv1a(const unsigned char *p, size_t n)
{
    uint64_t h = 1469598103934665603ULL;
    size_t i;
    for (i = 0; i < n; i++) h = (h ^ p[i]) * 1099511628211ULL;
    return h;
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate state, size_t *size)
{
    ebs_instance *inst = as_instance(c);
    if (inst == NULL) return fmi2Error;
    if (state_core(inst, "fmi2SerializedFMUstateSize", (const ebs_state *)state) == NULL)
        return fmi2Error;
    if (size == NULL) {
        logf_(inst, fmi2Error, "fmi2SerializedFMUstateSize: NULL size pointer");
        return fmi2Error;
    }
    *size = sizeof(ebs_state) + sizeof(uint64_t);
    return fmi2OK;
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate state, fmi2Byte bytes[],
                                 size_t size)
{
    ebs_instance *inst = as_instance(c);
    uint64_t sum;
    if (inst == NULL) return fmi2Error;
    if (state_core(inst, "fmi2SerializeFMUstate", (const ebs_state *)state) == NULL)
        return fmi2Error;
    /* size is the length of the host's buffer (FMI 2.0.5, 2.1.8): a larger one takes the state
     * in its first fmi2SerializedFMUstateSize bytes */
    if (bytes == NULL || size < sizeof(ebs_state) + sizeof(uint64_t)) {
        logf_(inst, fmi2Error, "fmi2SerializeFMUstate: buffer of %lu bytes, need %lu",
              (unsigned long)size, (unsigned long)(sizeof(ebs_state) + sizeof(uint64_t)));
        return fmi2Error;
    }
    memcpy(bytes, state, sizeof(ebs_state));
    sum = fnv1a((const unsigned char *)bytes, sizeof(ebs_state));
    memcpy(bytes + sizeof(ebs_state), &sum, sizeof sum);
    return fmi2OK;
}

/* Whether a deserialized core is one this FMU can continue from. */
static int core_valid(const ebs_core *core)
{
    int i, l;
    if (core->mode < M_INSTANTIATED || core->mode > M_TERMINATED) return 0;
    if (core->held_on != 0 && core->held_on != 1) return 0;
    if (core->k < 0 || !isfinite(core->t0) || !isfinite(core->t_end)) return 0;
    for (i = 0; i < N_VARS; i++)
        if (i >= EBS_NU && !isfinite(core->real[i])) return 0;
    for (i = 0; i < EBS_NY; i++) {
        if (!isfinite(core->run.y[i])) return 0;
        for (l = 0; l < EBS_LAG; l++)
            if (!isfinite(core->run.yh[l][i])) return 0;
    }
    for (l = 0; l < EBS_LAG; l++)
        for (i = 0; i < EBS_NU; i++)
            if (!isfinite(core->run.uh[l][i])) return 0;
    return 1;
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte bytes[], size_t size,
                                   fmi2FMUstate *state)
{
    ebs_instance *inst = as_instance(c);
    ebs_state *st;
    uint64_t sum;
    if (inst == NULL) return fmi2Error;
    if (state == NULL || bytes == NULL || size != sizeof(ebs_state) + sizeof(uint64_t)) {
        logf_(inst, fmi2Error, "fmi2DeSerializeFMUstate: %lu bytes are not a serialized state "
              "of this FMU (%lu bytes)", (unsigned long)size,
              (unsigned long)(sizeof(ebs_state) + sizeof(uint64_t)));
        return fmi2Error;
    }
    memcpy(&sum, bytes + sizeof(ebs_state), sizeof sum);
    st = (ebs_state *)calloc(1, sizeof *st);
    if (st == NULL) {
        logf_(inst, fmi2Error, "fmi2DeSerializeFMUstate: out of memory");
        return fmi2Error;
    }
    memcpy(st, bytes, sizeof *st);
    if (sum != fnv1a((const unsigned char *)bytes, sizeof(ebs_state)) ||
        st->magic != STATE_MAGIC || strncmp(st->guid, EBS_GUID, sizeof st->guid) != 0 ||
        !core_valid(&st->core)) {
        free(st);
        logf_(inst, fmi2Error, "fmi2DeSerializeFMUstate: the bytes are not a serialized state "
              "of this FMU (%s)", EBS_MODEL_IDENTIFIER);
        return fmi2Error;
    }
    *state = st; /* a new state, whatever *state held before */
    return fmi2OK;
}

/* ---- not supported: derivatives and model exchange ---------------------------------------- */

static fmi2Status unsupported(fmi2Component c, const char *call)
{
    ebs_instance *inst = as_instance(c);
    if (inst == NULL) return fmi2Error;
    logf_(inst, fmi2Error, "%s is not supported by this co-simulation FMU", call);
    return fmi2Error;
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown[],
                                        size_t nUnknown, const fmi2ValueReference vKnown[],
                                        size_t nKnown, const fmi2Real dvKnown[],
                                        fmi2Real dvUnknown[])
{
    (void)vUnknown, (void)nUnknown, (void)vKnown, (void)nKnown, (void)dvKnown, (void)dvUnknown;
    return unsupported(c, "fmi2GetDirectionalDerivative");
}

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[],
                                       size_t nvr, const fmi2Integer order[],
                                       const fmi2Real value[])
{
    (void)vr, (void)nvr, (void)order, (void)value;
    return unsupported(c, "fmi2SetRealInputDerivatives");
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[],
                                        size_t nvr, const fmi2Integer order[], fmi2Real value[])
{
    (void)vr, (void)nvr, (void)order, (void)value;
    return unsupported(c, "fmi2GetRealOutputDerivatives");
}

fmi2Status fmi2EnterEventMode(fmi2Component c) { return unsupported(c, "fmi2EnterEventMode"); }

fmi2Status fmi2NewDiscreteStates(fmi2Component c, fmi2EventInfo *info)
{
    (void)info;
    return unsupported(c, "fmi2NewDiscreteStates");
}

fmi2Status fmi2EnterContinuousTimeMode(fmi2Component c)
{
    return unsupported(c, "fmi2EnterContinuousTimeMode");
}

fmi2Status fmi2CompletedIntegratorStep(fmi2Component c, fmi2Boolean noSetFMUStatePrior,
                                       fmi2Boolean *enterEventMode, fmi2Boolean *terminate)
{
    (void)noSetFMUStatePrior, (void)enterEventMode, (void)terminate;
    return unsupported(c, "fmi2CompletedIntegratorStep");
}

fmi2Status fmi2SetTime(fmi2Component c, fmi2Real time)
{
    (void)time;
    return unsupported(c, "fmi2SetTime");
}

fmi2Status fmi2SetContinuousStates(fmi2Component c, const fmi2Real x[], size_t nx)
{
    (void)x, (void)nx;
    return unsupported(c, "fmi2SetContinuousStates");
}

fmi2Status fmi2GetDerivatives(fmi2Component c, fmi2Real derivatives[], size_t nx)
{
    (void)derivatives, (void)nx;
    return unsupported(c, "fmi2GetDerivatives");
}

fmi2Status fmi2GetEventIndicators(fmi2Component c, fmi2Real eventIndicators[], size_t ni)
{
    (void)eventIndicators, (void)ni;
    return unsupported(c, "fmi2GetEventIndicators");
}

fmi2Status fmi2GetContinuousStates(fmi2Component c, fmi2Real x[], size_t nx)
{
    (void)x, (void)nx;
    return unsupported(c, "fmi2GetContinuousStates");
}

fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component c, fmi2Real x_nominal[], size_t nx)
{
    (void)x_nominal, (void)nx;
    return unsupported(c, "fmi2GetNominalsOfContinuousStates");
}
