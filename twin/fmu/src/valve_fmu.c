/*
 * ValveBench twin FMU: variables, checks, initialisation and stepping (see valve_fmu.h).
 *
 * Semantics (docs/fmu.md):
 * - leaving initialisation mode puts the twin at rest at the initial inputs and lets it
 *   settle for settle_s (twin/solver.py Twin.reset);
 * - doStep(t, h) integrates from t to exactly t + h in ceil(h / step_us) equal internal
 *   steps (none longer than step_us); an input set before doStep applies from t and is
 *   held to t + h (a zero-order hold, as a DAC holds its sample and as FMI
 *   co-simulation without input interpolation defines it: the kernel's hold mode);
 * - a tunable parameter or the circuit changed between steps takes effect at once, the
 *   state carrying over (Twin.set_valve, Twin.set_circuit).
 */
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <string.h>

#include "valve_fmu.h"
#include "fmu_config.h"

/* SI to the outputs' units: multiplications (a division costs more in every get) */
#define TO_BAR 1e-5
#define TO_LPM 60000.0
#define VM_BAR 1e5

const char *const FMU_TOKEN = CFG_TOKEN;

static const char *const CIRCUIT_NAMES[FMU_NCIRCUIT] = {"isolated", "flow", "blocked",
                                                        "leakage", "load"};

/* ---- logging --------------------------------------------------------------------------- */

void fmu_log(fmu_instance *f, int status, const char *category, const char *fmt, ...) {
    va_list ap;
    size_t i, j;
    if (!f->logger || (status == FMU_OK && !f->log_events))
        return;
    va_start(ap, fmt);
    vsnprintf(f->message, sizeof f->message, fmt, ap);
    va_end(ap);
    if (!f->printf_logger) {
        f->logger(f->logger_env, f->name, status, category, f->message);
        return;
    }
    /* FMI 2: the logger's message is a format string, a literal % is written %% */
    for (i = 0, j = 0; f->message[i] && j + 2 < sizeof f->escaped; i++) {
        if (f->message[i] == '%')
            f->escaped[j++] = '%';
        f->escaped[j++] = f->message[i];
    }
    f->escaped[j] = '\0';
    f->logger(f->logger_env, f->name, status, category, f->escaped);
}

static int log_error(fmu_instance *f, const char *fmt, const char *a, const char *b) {
    fmu_log(f, FMU_ERROR, "logStatusError", fmt, a, b);
    return FMU_ERROR;
}

int fmu_unsupported(fmu_instance *f, const char *function) {
    if (f)
        fmu_log(f, FMU_ERROR, "logStatusError", "%s is not supported by this FMU", function);
    return FMU_ERROR;
}

/* ---- the twin behind the variables ----------------------------------------------------- */

static double clampd(double x, double lo, double hi) { return x < lo ? lo : (x > hi ? hi : x); }

static int kernel_circuit(int c) {
    switch (c) {
    case 1:
        return VM_FLOW;
    case 3:
        return VM_LEAKAGE;
    case 4:
        return VM_LOAD;
    default: /* 0 isolated and 2 blocked: A and B closed on the manifold volumes */
        return VM_BLOCKED;
    }
}

static double dt_of(const fmu_instance *f) { return f->step_us * 1e-6; }

/* the command, relative (-1..1) and saturated; twin/io.py SignalRange.to_relative */
static double u_relative(const fmu_instance *f) {
    double rel = (f->u_signal - CFG_U_MIN) / (0.5 * (CFG_U_MAX - CFG_U_MIN)) - 1.0;
    return clampd(rel, -1.0, 1.0);
}

static double supply_pa(const fmu_instance *f) {
    double pt = clampd(f->tank_bar, 0.0, CFG_TANK_MAX_BAR) * VM_BAR;
    return f->circuit == FMU_ISOLATED ? pt : clampd(f->supply_bar, 0.0, CFG_SUPPLY_MAX_BAR) * VM_BAR;
}

static double tank_pa(const fmu_instance *f) {
    return clampd(f->tank_bar, 0.0, CFG_TANK_MAX_BAR) * VM_BAR;
}

/* the kernel's parameters for the present parameters, circuit and faults; the load
 * restriction keeps its opening (Twin._repack) */
static void repack(fmu_instance *f) {
    double opening = f->P.load_open;
    vm_pack(&f->params, kernel_circuit(f->circuit), &f->P);
    vm_set_step(&f->P, dt_of(f));
    f->P.load_open = opening;
    f->P.hold = 1;
    if (f->stuck)
        f->P.vmax = 0.0; /* devices/twin.py: a stuck spool has no velocity */
}

/* at rest at the present inputs, then settle_s of holding them (Twin.reset) */
static void settle(fmu_instance *f) {
    double dt = dt_of(f), u = u_relative(f), ps = supply_pa(f), pt = tank_pa(f);
    long long n = 0, k;
    vm_pack(&f->params, kernel_circuit(f->circuit), &f->P);
    vm_set_step(&f->P, dt);
    f->P.load_open = clampd(f->load, 0.0, 1.0);
    f->P.hold = 1;
    if (f->stuck)
        f->P.vmax = 0.0;
    vm_reset(&f->S, &f->P, u, ps, pt);
    if (f->settle_s > 0.0) {
        n = (long long)nearbyint(f->settle_s / dt);
        if (n < 1)
            n = 1;
    }
    for (k = 0; k < n; k++)
        vm_step(&f->S, &f->P, u, ps, pt);
    f->steps = 0;
    f->now = f->start_time;
    f->settled = 1;
}

static void ensure_settled(fmu_instance *f) {
    if (!f->settled && (f->mode == MODE_INSTANTIATED || f->mode == MODE_INIT))
        settle(f);
}

static void set_defaults(fmu_instance *f) {
    int i;
    f->u_signal = CFG_START_U;
    f->supply_bar = CFG_START_SUPPLY_BAR;
    f->tank_bar = CFG_START_TANK_BAR;
    f->load = CFG_START_LOAD;
    f->circuit = CFG_START_CIRCUIT;
    f->dropout = 0;
    f->stuck = 0;
    for (i = 0; i < VM_NPARAM; i++)
        f->params.p[i] = CFG_PARAM_START[i];
    f->params.n_curve = CFG_CURVE_N;
    for (i = 0; i < VM_MAX_CURVE; i++) {
        f->params.curve_signal_pct[i] = CFG_CURVE_SIGNAL_PCT[i];
        f->params.curve_flow_pct[i] = CFG_CURVE_FLOW_PCT[i];
    }
    f->step_us = CFG_START_STEP_US;
    f->settle_s = CFG_START_SETTLE_S;
    f->start_time = 0.0;
    f->now = 0.0;
    f->steps = 0;
    f->settled = 0;
    f->mode = MODE_INSTANTIATED;
    memset(&f->S, 0, sizeof f->S);
    memset(&f->P, 0, sizeof f->P);
}

int fmu_init(fmu_instance *f, const char *name, fmu_logger logger, void *env, int logging_on) {
    int i;
    memset(f, 0, sizeof *f);
    strncpy(f->name, name ? name : "", sizeof f->name - 1);
    f->logger = logger;
    f->logger_env = env;
    f->log_events = logging_on;
    for (i = 0; i < VM_NPARAM; i++)
        if (!CFG_PARAM_NAME[i])
            return log_error(f, "parameter %s%s has no variable (broken fmu_config.h)", "", "");
    set_defaults(f);
    return FMU_OK;
}

int fmu_reset(fmu_instance *f) {
    set_defaults(f);
    return FMU_OK;
}

int fmu_enter_init(fmu_instance *f, double start_time) {
    if (f->mode != MODE_INSTANTIATED)
        return log_error(f, "enter initialization mode: %s%s", "not in the instantiated state", "");
    if (!isfinite(start_time))
        return log_error(f, "start time is %s%s", "not finite", "");
    f->start_time = start_time;
    f->now = start_time;
    f->mode = MODE_INIT;
    return FMU_OK;
}

int fmu_exit_init(fmu_instance *f) {
    if (f->mode != MODE_INIT)
        return log_error(f, "exit initialization mode: %s%s", "not in initialization mode", "");
    settle(f);
    f->mode = MODE_STEP;
    fmu_log(f, FMU_OK, "logEvents",
            "settled for %g s at u = %g, circuit %s; internal step %g us", f->settle_s,
            f->u_signal, CIRCUIT_NAMES[f->circuit], f->step_us);
    return FMU_OK;
}

int fmu_terminate(fmu_instance *f) {
    f->mode = MODE_TERMINATED;
    return FMU_OK;
}

static int state_finite(const vm_state *S) {
    return isfinite(S->y) && isfinite(S->v) && isfinite(S->pa) && isfinite(S->pb) &&
           isfinite(S->qm) && isfinite(S->qt) && isfinite(S->z) && isfinite(S->e) &&
           isfinite(S->ue);
}

int fmu_do_step(fmu_instance *f, double t, double h) {
    double dt = dt_of(f), u, ps, pt, span, steps, step;
    long long n, k;
    int off;
    if (f->mode != MODE_STEP)
        return log_error(f, "doStep: %s%s", "not in step mode (initialize first)", "");
    if (!isfinite(t) || !isfinite(h) || h < 0.0)
        return log_error(f, "doStep: %s%s",
                         "the communication point and step size must be finite, the step >= 0",
                         "");
    /* the importer's time and ours agree but for its rounding; more is a confused caller,
     * who is told and integrated from where the FMU is to t + h */
    off = fabs(t - f->now) > 1e-6 * dt + 1e-12 * fabs(t);
    if (off)
        fmu_log(f, FMU_WARNING, "logStatusWarning",
                "doStep at t = %.9g s, but the FMU is at %.9g s (reset it to start over)", t,
                f->now);
    span = off ? t + h - f->now : h;
    /* equal internal steps, none longer than step_us, landing on t + h: an input changes
     * only at a communication point, so every held input is held exactly */
    steps = span > 0.0 ? ceil(span / dt - 1e-6) : 0.0;
    if (steps > FMU_MAX_STEPS_PER_DOSTEP)
        return log_error(f, "doStep: %s%s",
                         "the communication step is more than 1000000 internal steps (100 s "
                         "at step_us = 100); split it into several doSteps",
                         "");
    n = (long long)steps;
    if (n <= 0)
        return off ? FMU_WARNING : FMU_OK;
    step = n == 1 ? span : span / (double)n;
    if (step != f->P.dt)
        vm_set_step(&f->P, step);
    u = u_relative(f);
    ps = supply_pa(f);
    pt = tank_pa(f);
    f->P.load_open = clampd(f->load, 0.0, 1.0);
    f->saved = f->S;
    for (k = 0; k < n; k++)
        vm_step(&f->S, &f->P, u, ps, pt);
    if (!state_finite(&f->S)) {
        f->S = f->saved; /* never hand out a NaN: back to the state before this step */
        fmu_log(f, FMU_ERROR, "logStatusError",
                "doStep at t = %g s: the twin's state became non-finite; state restored", t);
        return FMU_ERROR;
    }
    f->steps += n;
    f->now = t + h;
    return off ? FMU_WARNING : FMU_OK;
}

/* ---- setters and getters ----------------------------------------------------------------- */

static const fmu_var *lookup(fmu_instance *f, unsigned vr, int type) {
    static const char *const TYPE_NAMES[] = {"Real/Float64", "Integer/Int32", "Boolean"};
    if (vr >= CFG_NVARS) {
        fmu_log(f, FMU_ERROR, "logStatusError", "no variable has value reference %u", vr);
        return NULL;
    }
    if (CFG_VARS[vr].type != type) {
        fmu_log(f, FMU_ERROR, "logStatusError", "%s (value reference %u) is not of type %s",
                CFG_VARS[vr].name, vr, TYPE_NAMES[type]);
        return NULL;
    }
    return &CFG_VARS[vr];
}

static int is_input(int role) { return role >= R_U && role <= R_DROPOUT; }

/* whether variable v may be set now; logs why not */
static int settable(fmu_instance *f, const fmu_var *v) {
    int tunable = is_input(v->role) || (v->role == R_PARAM && CFG_PARAM_TUNABLE[v->index]);
    if (!is_input(v->role) && v->role != R_PARAM && v->role != R_STEP_US &&
        v->role != R_SETTLE_S) {
        log_error(f, "%s is %s and cannot be set", v->name,
                  v->role == R_TIME ? "the independent variable" : "an output");
        return 0;
    }
    if (f->mode == MODE_TERMINATED) {
        log_error(f, "%s cannot be set after %s", v->name, "terminate (reset first)");
        return 0;
    }
    if (f->mode == MODE_STEP && !tunable) {
        log_error(f, "%s is a fixed parameter: set it before %s", v->name,
                  "leaving initialization mode");
        return 0;
    }
    return 1;
}

/* what is wrong with value x for real variable v, or NULL */
static int real_ok(fmu_instance *f, const fmu_var *v, double x) {
    double lo, hi;
    int open, bad;
    if (!isfinite(x)) {
        fmu_log(f, FMU_ERROR, "logStatusError", "%s = %g: not a finite number; value not set",
                v->name, x);
        return 0;
    }
    if (v->role == R_PARAM) {
        lo = CFG_PARAM_MIN[v->index];
        hi = CFG_PARAM_MAX[v->index];
        open = CFG_PARAM_OPEN[v->index];
        bad = ((open & 1) ? x <= lo : x < lo) || ((open & 2) ? x >= hi : x > hi);
        if (bad) {
            fmu_log(f, FMU_ERROR, "logStatusError",
                    "%s = %g is outside %g %s %s %s %g %s; value not set", v->name, x, lo,
                    (open & 1) ? "<" : "<=", v->name, (open & 2) ? "<" : "<=", hi,
                    CFG_PARAM_UNIT[v->index]);
            return 0;
        }
    } else if (v->role == R_STEP_US && !(x >= 1.0 && x <= 10000.0)) {
        fmu_log(f, FMU_ERROR, "logStatusError",
                "step_us = %g is outside 1 <= step_us <= 10000 us; value not set", x);
        return 0;
    } else if (v->role == R_SETTLE_S && !(x >= 0.0 && x <= 10.0)) {
        fmu_log(f, FMU_ERROR, "logStatusError",
                "settle_s = %g is outside 0 <= settle_s <= 10 s; value not set", x);
        return 0;
    }
    return 1;
}

int fmu_set_real(fmu_instance *f, const unsigned *vr, size_t n, const double *value) {
    size_t i;
    int params_changed = 0;
    double threshold = f->params.p[VM_THRESHOLD_PCT], hysteresis = f->params.p[VM_HYSTERESIS_PCT];
    const fmu_var *v;
    /* check everything first: a call either applies all its values or none */
    for (i = 0; i < n; i++) {
        v = lookup(f, vr[i], FMU_REAL);
        if (!v || !settable(f, v) || !real_ok(f, v, value[i]))
            return FMU_ERROR;
        if (v->role == R_PARAM && v->index == VM_THRESHOLD_PCT)
            threshold = value[i];
        if (v->role == R_PARAM && v->index == VM_HYSTERESIS_PCT)
            hysteresis = value[i];
    }
    if (threshold > hysteresis) {
        fmu_log(f, FMU_ERROR, "logStatusError",
                "threshold_pct = %g exceeds hysteresis_pct = %g: a reversal threshold makes an "
                "input loop at least as wide as itself (set both in one call, or hysteresis "
                "first); values not set",
                threshold, hysteresis);
        return FMU_ERROR;
    }
    for (i = 0; i < n; i++) {
        v = &CFG_VARS[vr[i]];
        switch (v->role) {
        case R_U:
            f->u_signal = value[i];
            break;
        case R_SUPPLY:
            f->supply_bar = value[i];
            break;
        case R_TANK:
            f->tank_bar = value[i];
            break;
        case R_LOAD:
            f->load = value[i];
            break;
        case R_STEP_US:
            f->step_us = value[i];
            break;
        case R_SETTLE_S:
            f->settle_s = value[i];
            break;
        case R_PARAM:
            params_changed |= f->params.p[v->index] != value[i];
            f->params.p[v->index] = value[i];
            break;
        default:
            break;
        }
    }
    if (f->mode == MODE_STEP) {
        if (params_changed) { /* Twin.set_valve: repack, the state carries over */
            repack(f);
            vm_refresh(&f->S, &f->P);
        }
    } else {
        f->settled = 0;
    }
    return FMU_OK;
}

static double emit(int sensor, double x, int dropout) {
    const double *s = CFG_SENSOR[sensor]; /* low, high, signal min, signal max */
    if (dropout & (1 << sensor))
        return 0.0; /* a broken wire: no signal at all (devices/twin.py sensor_dropout) */
    return clampd(s[2] + (x - s[0]) / (s[1] - s[0]) * (s[3] - s[2]), s[2], s[3]);
}

static double real_value(fmu_instance *f, const fmu_var *v) {
    const vm_state *S = &f->S;
    switch (v->role) {
    case R_TIME:
        return f->now;
    case R_U:
        return f->u_signal;
    case R_SUPPLY:
        return f->supply_bar;
    case R_TANK:
        return f->tank_bar;
    case R_LOAD:
        return f->load;
    case R_X_S:
        return 100.0 * S->y;
    case R_Q_A:
        return S->qm * TO_LPM;
    case R_Q_T:
        return S->qt * TO_LPM;
    case R_P_A:
        return S->pa * TO_BAR;
    case R_P_B:
        return S->pb * TO_BAR;
    case R_P_P:
        return S->ps * TO_BAR;
    case R_P_T:
        return S->pt * TO_BAR;
    case R_X_S_SIGNAL:
        return emit(S_X_S, S->y, f->dropout);
    case R_Q_A_SIGNAL:
        return emit(S_Q_A, S->qm * TO_LPM, f->dropout);
    case R_P_A_SIGNAL:
        return emit(S_P_A, S->pa * TO_BAR, f->dropout);
    case R_P_B_SIGNAL:
        return emit(S_P_B, S->pb * TO_BAR, f->dropout);
    case R_PARAM:
        return f->params.p[v->index];
    case R_STEP_US:
        return f->step_us;
    case R_SETTLE_S:
        return f->settle_s;
    default:
        return 0.0;
    }
}

int fmu_get_real(fmu_instance *f, const unsigned *vr, size_t n, double *value) {
    size_t i;
    const fmu_var *v;
    for (i = 0; i < n; i++)
        if (!lookup(f, vr[i], FMU_REAL))
            return FMU_ERROR;
    ensure_settled(f);
    for (i = 0; i < n; i++) {
        v = &CFG_VARS[vr[i]];
        value[i] = real_value(f, v);
    }
    return FMU_OK;
}

/* whether integer variable vr may be set to value now; logs why not, changes nothing */
int fmu_check_integer(fmu_instance *f, unsigned vr, long value) {
    const fmu_var *v = lookup(f, vr, FMU_INTEGER);
    if (!v || !settable(f, v))
        return FMU_ERROR;
    if (v->role == R_CIRCUIT && (value < 0 || value >= FMU_NCIRCUIT)) {
        fmu_log(f, FMU_ERROR, "logStatusError",
                "circuit = %ld: must be 0 isolated, 1 flow, 2 blocked, 3 leakage or 4 load; "
                "value not set",
                value);
        return FMU_ERROR;
    }
    if (v->role == R_DROPOUT && (value < 0 || value > 15)) {
        fmu_log(f, FMU_ERROR, "logStatusError",
                "fault_sensor_dropout = %ld: a sum of 1 x_s, 2 Q_a, 4 p_A, 8 p_B (0..15); "
                "value not set",
                value);
        return FMU_ERROR;
    }
    return FMU_OK;
}

/* sets a value fmu_check_integer accepted */
void fmu_apply_integer(fmu_instance *f, unsigned vr, long value) {
    const fmu_var *v = &CFG_VARS[vr];
    if (v->role == R_CIRCUIT) {
        if (value != f->circuit) {
            fmu_log(f, FMU_OK, "logEvents", "circuit %s -> %s", CIRCUIT_NAMES[f->circuit],
                    CIRCUIT_NAMES[value]);
            f->circuit = (int)value;
            if (f->mode == MODE_STEP) { /* Twin.set_circuit: the state carries over */
                repack(f);
                vm_refresh(&f->S, &f->P);
            } else {
                f->settled = 0;
            }
        }
    } else if (v->role == R_DROPOUT) {
        f->dropout = (int)value;
    }
}

int fmu_get_integer(fmu_instance *f, unsigned vr, long *value) {
    const fmu_var *v = lookup(f, vr, FMU_INTEGER);
    if (!v)
        return FMU_ERROR;
    *value = v->role == R_CIRCUIT ? f->circuit : f->dropout;
    return FMU_OK;
}

/* whether boolean variable vr may be set now; logs why not, changes nothing */
int fmu_check_boolean(fmu_instance *f, unsigned vr) {
    const fmu_var *v = lookup(f, vr, FMU_BOOLEAN);
    return v && settable(f, v) ? FMU_OK : FMU_ERROR;
}

/* sets a value fmu_check_boolean accepted */
void fmu_apply_boolean(fmu_instance *f, unsigned vr, int value) {
    int stuck = value != 0;
    (void)vr; /* the one boolean variable: fault_spool_stuck */
    if (stuck != f->stuck) {
        fmu_log(f, FMU_OK, "logEvents", "fault_spool_stuck %s", stuck ? "on" : "off");
        f->stuck = stuck;
        if (f->mode == MODE_STEP) {
            repack(f);
            if (stuck)
                f->S.v = 0.0;
        } else {
            f->settled = 0;
        }
    }
}

int fmu_get_boolean(fmu_instance *f, unsigned vr, int *value) {
    if (!lookup(f, vr, FMU_BOOLEAN))
        return FMU_ERROR;
    *value = f->stuck;
    return FMU_OK;
}
