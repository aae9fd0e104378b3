/*
 * ValveBench twin FMU: the FMI 2.0 co-simulation interface around valve_fmu.c.
 * Model exchange and the optional capabilities (FMU state, directional derivatives,
 * input derivatives, asynchronous steps) are not supported: they log and return an error.
 */
#include <string.h>

#include "fmi2Functions.h"
#include "valve_fmu.h"

typedef struct {
    fmu_instance f; /* first: the component pointer is the instance */
    fmi2CallbackFunctions cb;
} fmi2_instance;

#define INST(c) (&((fmi2_instance *)(c))->f)
#define CHECK(c)                                                                             \
    do {                                                                                     \
        if (!(c))                                                                            \
            return fmi2Error;                                                                \
    } while (0)

static void logger2(void *env, const char *instance, int status, const char *category,
                 const char *message) {
    fmi2_instance *w = (fmi2_instance *)env;
    w->cb.logger(w->cb.componentEnvironment, instance, (fmi2Status)status, category, message);
}

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }

const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[]) {
    size_t i;
    CHECK(c);
    /* errors and warnings are always logged; this switches the event messages */
    INST(c)->log_events = loggingOn != 0;
    for (i = 0; loggingOn && i < nCategories; i++)
        if (categories[i] && strcmp(categories[i], "logEvents") != 0 &&
            strcmp(categories[i], "logStatusError") != 0 &&
            strcmp(categories[i], "logStatusWarning") != 0)
            fmu_log(INST(c), FMU_WARNING, "logStatusWarning", "unknown log category %s",
                    categories[i]);
    return fmi2OK;
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation,
                              const fmi2CallbackFunctions *functions, fmi2Boolean visible,
                              fmi2Boolean loggingOn) {
    fmi2_instance *w;
    (void)fmuResourceLocation; /* no resources: the twin's parameters are compiled in */
    (void)visible;
    if (!functions || !functions->allocateMemory || !functions->freeMemory)
        return NULL;
    if (fmuType != fmi2CoSimulation || !fmuGUID || strcmp(fmuGUID, FMU_TOKEN) != 0) {
        if (functions->logger)
            functions->logger(functions->componentEnvironment, instanceName, fmi2Error,
                              "logStatusError",
                              fmuType != fmi2CoSimulation
                                  ? "this FMU is for co-simulation only"
                                  : "the GUID does not match the one this FMU was built with");
        return NULL;
    }
    w = (fmi2_instance *)functions->allocateMemory(1, sizeof *w);
    if (!w)
        return NULL;
    w->cb = *functions;
    if (fmu_init(&w->f, instanceName, functions->logger ? logger2 : NULL, w, loggingOn) != FMU_OK) {
        functions->freeMemory(w);
        return NULL;
    }
    w->f.printf_logger = 1;
    return w;
}

void fmi2FreeInstance(fmi2Component c) {
    fmi2_instance *w = (fmi2_instance *)c;
    if (w)
        w->cb.freeMemory(w);
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined,
                               fmi2Real tolerance, fmi2Real startTime,
                               fmi2Boolean stopTimeDefined, fmi2Real stopTime) {
    (void)toleranceDefined; /* fixed step: no tolerance */
    (void)tolerance;
    (void)stopTimeDefined;
    (void)stopTime;
    CHECK(c);
    if (INST(c)->mode != MODE_INSTANTIATED)
        return (fmi2Status)fmu_unsupported(INST(c), "fmi2SetupExperiment after instantiation");
    INST(c)->start_time = startTime;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
    CHECK(c);
    return (fmi2Status)fmu_enter_init(INST(c), INST(c)->start_time);
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    CHECK(c);
    return (fmi2Status)fmu_exit_init(INST(c));
}

fmi2Status fmi2Terminate(fmi2Component c) {
    CHECK(c);
    return (fmi2Status)fmu_terminate(INST(c));
}

fmi2Status fmi2Reset(fmi2Component c) {
    CHECK(c);
    return (fmi2Status)fmu_reset(INST(c));
}

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                       fmi2Real value[]) {
    CHECK(c);
    return (fmi2Status)fmu_get_real(INST(c), vr, nvr, value);
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          fmi2Integer value[]) {
    size_t i;
    long x;
    CHECK(c);
    for (i = 0; i < nvr; i++) {
        if (fmu_get_integer(INST(c), vr[i], &x) != FMU_OK)
            return fmi2Error;
        value[i] = (fmi2Integer)x;
    }
    return fmi2OK;
}

fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          fmi2Boolean value[]) {
    size_t i;
    int x;
    CHECK(c);
    for (i = 0; i < nvr; i++) {
        if (fmu_get_boolean(INST(c), vr[i], &x) != FMU_OK)
            return fmi2Error;
        value[i] = x ? fmi2True : fmi2False;
    }
    return fmi2OK;
}

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                         fmi2String value[]) {
    (void)vr;
    (void)value;
    CHECK(c);
    return nvr ? (fmi2Status)fmu_unsupported(INST(c), "fmi2GetString (no String variables)")
               : fmi2OK;
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                       const fmi2Real value[]) {
    CHECK(c);
    return (fmi2Status)fmu_set_real(INST(c), vr, nvr, value);
}

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          const fmi2Integer value[]) {
    size_t i;
    CHECK(c);
    for (i = 0; i < nvr; i++) /* all or nothing: check every value before setting one */
        if (fmu_check_integer(INST(c), vr[i], value[i]) != FMU_OK)
            return fmi2Error;
    for (i = 0; i < nvr; i++)
        fmu_apply_integer(INST(c), vr[i], value[i]);
    return fmi2OK;
}

fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          const fmi2Boolean value[]) {
    size_t i;
    CHECK(c);
    for (i = 0; i < nvr; i++) /* all or nothing: check every value before setting one */
        if (fmu_check_boolean(INST(c), vr[i]) != FMU_OK)
            return fmi2Error;
    for (i = 0; i < nvr; i++)
        fmu_apply_boolean(INST(c), vr[i], value[i]);
    return fmi2OK;
}

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                         const fmi2String value[]) {
    (void)vr;
    (void)value;
    CHECK(c);
    return nvr ? (fmi2Status)fmu_unsupported(INST(c), "fmi2SetString (no String variables)")
               : fmi2OK;
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint,
                      fmi2Real communicationStepSize, fmi2Boolean noSetFMUStatePriorToCurrentPoint) {
    (void)noSetFMUStatePriorToCurrentPoint;
    CHECK(c);
    return (fmi2Status)fmu_do_step(INST(c), currentCommunicationPoint, communicationStepSize);
}

fmi2Status fmi2CancelStep(fmi2Component c) {
    CHECK(c);
    return (fmi2Status)fmu_unsupported(INST(c), "fmi2CancelStep (doStep never returns pending)");
}

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value) {
    (void)s;
    (void)value;
    CHECK(c);
    return (fmi2Status)fmu_unsupported(INST(c), "fmi2GetStatus");
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value) {
    CHECK(c);
    if (s == fmi2LastSuccessfulTime) {
        double t;
        unsigned time_vr = 0; /* the table's first variable is the time */
        fmu_get_real(INST(c), &time_vr, 1, &t);
        *value = t;
        return fmi2OK;
    }
    return (fmi2Status)fmu_unsupported(INST(c), "fmi2GetRealStatus (but fmi2LastSuccessfulTime)");
}

fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value) {
    (void)s;
    (void)value;
    CHECK(c);
    return (fmi2Status)fmu_unsupported(INST(c), "fmi2GetIntegerStatus");
}

fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value) {
    CHECK(c);
    if (s == fmi2Terminated) {
        *value = fmi2False;
        return fmi2OK;
    }
    return (fmi2Status)fmu_unsupported(INST(c), "fmi2GetBooleanStatus (but fmi2Terminated)");
}

fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value) {
    (void)s;
    (void)value;
    CHECK(c);
    return (fmi2Status)fmu_unsupported(INST(c), "fmi2GetStringStatus");
}

/* ---- not supported (capability flags false in modelDescription.xml) ------------------------ */

#define UNSUPPORTED(name)                                                                    \
    CHECK(c);                                                                                \
    return (fmi2Status)fmu_unsupported(INST(c), name)

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    (void)FMUstate;
    UNSUPPORTED("fmi2GetFMUstate");
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate) {
    (void)FMUstate;
    UNSUPPORTED("fmi2SetFMUstate");
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    (void)FMUstate;
    UNSUPPORTED("fmi2FreeFMUstate");
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate, size_t *size) {
    (void)FMUstate;
    (void)size;
    UNSUPPORTED("fmi2SerializedFMUstateSize");
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate,
                                 fmi2Byte serializedState[], size_t size) {
    (void)FMUstate;
    (void)serializedState;
    (void)size;
    UNSUPPORTED("fmi2SerializeFMUstate");
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[],
                                   size_t size, fmi2FMUstate *FMUstate) {
    (void)serializedState;
    (void)size;
    (void)FMUstate;
    UNSUPPORTED("fmi2DeSerializeFMUstate");
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown_ref[],
                                        size_t nUnknown, const fmi2ValueReference vKnown_ref[],
                                        size_t nKnown, const fmi2Real dvKnown[],
                                        fmi2Real dvUnknown[]) {
    (void)vUnknown_ref;
    (void)nUnknown;
    (void)vKnown_ref;
    (void)nKnown;
    (void)dvKnown;
    (void)dvUnknown;
    UNSUPPORTED("fmi2GetDirectionalDerivative");
}

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[],
                                       size_t nvr, const fmi2Integer order[],
                                       const fmi2Real value[]) {
    (void)vr;
    (void)nvr;
    (void)order;
    (void)value;
    UNSUPPORTED("fmi2SetRealInputDerivatives");
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[],
                                        size_t nvr, const fmi2Integer order[],
                                        fmi2Real value[]) {
    (void)vr;
    (void)nvr;
    (void)order;
    (void)value;
    UNSUPPORTED("fmi2GetRealOutputDerivatives");
}

fmi2Status fmi2EnterEventMode(fmi2Component c) { UNSUPPORTED("fmi2EnterEventMode (model exchange)"); }

fmi2Status fmi2NewDiscreteStates(fmi2Component c, fmi2EventInfo *eventInfo) {
    (void)eventInfo;
    UNSUPPORTED("fmi2NewDiscreteStates (model exchange)");
}

fmi2Status fmi2EnterContinuousTimeMode(fmi2Component c) {
    UNSUPPORTED("fmi2EnterContinuousTimeMode (model exchange)");
}

fmi2Status fmi2CompletedIntegratorStep(fmi2Component c, fmi2Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi2Boolean *enterEventMode, fmi2Boolean *terminateSimulation) {
    (void)noSetFMUStatePriorToCurrentPoint;
    (void)enterEventMode;
    (void)terminateSimulation;
    UNSUPPORTED("fmi2CompletedIntegratorStep (model exchange)");
}

fmi2Status fmi2SetTime(fmi2Component c, fmi2Real time) {
    (void)time;
    UNSUPPORTED("fmi2SetTime (model exchange)");
}

fmi2Status fmi2SetContinuousStates(fmi2Component c, const fmi2Real x[], size_t nx) {
    (void)x;
    (void)nx;
    UNSUPPORTED("fmi2SetContinuousStates (model exchange)");
}

fmi2Status fmi2GetDerivatives(fmi2Component c, fmi2Real derivatives[], size_t nx) {
    (void)derivatives;
    (void)nx;
    UNSUPPORTED("fmi2GetDerivatives (model exchange)");
}

fmi2Status fmi2GetEventIndicators(fmi2Component c, fmi2Real eventIndicators[], size_t ni) {
    (void)eventIndicators;
    (void)ni;
    UNSUPPORTED("fmi2GetEventIndicators (model exchange)");
}

fmi2Status fmi2GetContinuousStates(fmi2Component c, fmi2Real x[], size_t nx) {
    (void)x;
    (void)nx;
    UNSUPPORTED("fmi2GetContinuousStates (model exchange)");
}

fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component c, fmi2Real x_nominal[], size_t nx) {
    (void)x_nominal;
    (void)nx;
    UNSUPPORTED("fmi2GetNominalsOfContinuousStates (model exchange)");
}
