/*
 * ValveBench twin FMU: one instance of the twin behind its FMU variables, independent of
 * the FMI version (fmi2_cs.c and fmi3_cs.c are thin wrappers around it).
 *
 * Variables are addressed by value reference = index into CFG_VARS (fmu_config.h,
 * generated at export from twin/fmu/variables.py). Every setter checks its values first
 * and applies none of them if one is wrong (error status, a message through the logger):
 * the instance stays as it was and usable. No allocation here: the instance is one block
 * the wrapper allocates at instantiation.
 */
#ifndef VALVE_FMU_H
#define VALVE_FMU_H

#include <stddef.h>

#include "valve_model.h"

/* FMI status codes (the same numbers in FMI 2 and FMI 3) */
enum { FMU_OK = 0, FMU_WARNING = 1, FMU_DISCARD = 2, FMU_ERROR = 3, FMU_FATAL = 4 };

enum fmu_type { FMU_REAL = 0, FMU_INTEGER = 1, FMU_BOOLEAN = 2 };

/* what a variable is; R_PARAM variables carry their vm_param index */
enum fmu_role {
    R_TIME,
    R_U,
    R_CIRCUIT,
    R_SUPPLY,
    R_TANK,
    R_LOAD,
    R_STUCK,
    R_DROPOUT,
    R_X_S,
    R_Q_A,
    R_Q_T,
    R_P_A,
    R_P_B,
    R_P_P,
    R_P_T,
    R_X_S_SIGNAL,
    R_Q_A_SIGNAL,
    R_P_A_SIGNAL,
    R_P_B_SIGNAL,
    R_PARAM,
    R_STEP_US,
    R_SETTLE_S
};

typedef struct {
    unsigned char type, role;
    short index;
    const char *name;
} fmu_var;

/* the FMU's circuit codes (docs/fmu.md): 0 isolated, 1 flow, 2 blocked, 3 leakage, 4 load */
enum { FMU_ISOLATED = 0, FMU_NCIRCUIT = 5 };

/* sensors with a *_signal output, in the order of CFG_SENSOR and of the dropout bits */
enum { S_X_S, S_Q_A, S_P_A, S_P_B, S_NSENSOR };

/* the most internal steps one doStep takes (about 0.1 s of CPU time); a longer
 * communication step is an error (docs/fmu.md) */
#define FMU_MAX_STEPS_PER_DOSTEP 1000000.0

enum fmu_mode { MODE_INSTANTIATED, MODE_INIT, MODE_STEP, MODE_TERMINATED };

typedef void (*fmu_logger)(void *env, const char *instance, int status, const char *category,
                           const char *message);

typedef struct {
    char name[128];
    fmu_logger logger;
    void *logger_env;
    int log_events;
    int printf_logger; /* FMI 2: the logger's message is a format string */
    int mode;
    /* inputs, as set */
    double u_signal, supply_bar, tank_bar, load;
    int circuit, dropout, stuck;
    /* parameters */
    vm_params params;
    double step_us, settle_s;
    /* the twin */
    vm_packed P;
    vm_state S, saved;
    double start_time;
    double now; /* the FMU's time: where the last doStep ended [s] */
    long long steps;
    int settled; /* 0: the state does not yet reflect the initial inputs and parameters */
    char message[512], escaped[1024];
} fmu_instance;

/* start values, mode "instantiated"; FMU_ERROR if the generated configuration is broken */
int fmu_init(fmu_instance *f, const char *name, fmu_logger logger, void *env, int logging_on);
int fmu_reset(fmu_instance *f);
int fmu_enter_init(fmu_instance *f, double start_time);
int fmu_exit_init(fmu_instance *f);
int fmu_terminate(fmu_instance *f);
int fmu_do_step(fmu_instance *f, double t, double h);

int fmu_set_real(fmu_instance *f, const unsigned *vr, size_t n, const double *value);
int fmu_get_real(fmu_instance *f, const unsigned *vr, size_t n, double *value);
/* integer and boolean setters in two passes, so that a call applies all its values or
 * none: check every value (logs, changes nothing), then apply them */
int fmu_check_integer(fmu_instance *f, unsigned vr, long value);
void fmu_apply_integer(fmu_instance *f, unsigned vr, long value);
int fmu_get_integer(fmu_instance *f, unsigned vr, long *value);
int fmu_check_boolean(fmu_instance *f, unsigned vr);
void fmu_apply_boolean(fmu_instance *f, unsigned vr, int value);
int fmu_get_boolean(fmu_instance *f, unsigned vr, int *value);

/* log through the importer's logger: errors and warnings always, events if enabled */
void fmu_log(fmu_instance *f, int status, const char *category, const char *fmt, ...);
/* an unsupported function of the FMI interface: logs and returns FMU_ERROR */
int fmu_unsupported(fmu_instance *f, const char *function);

extern const char *const FMU_TOKEN;

#endif
