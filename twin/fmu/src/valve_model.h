/*
 * ValveBench twin: the valve-and-circuit equations in C99 (twin/model.py, the numba
 * kernel, is the other implementation of the same equations; CI holds them together,
 * see docs/fmu.md).
 *
 * Units: parameters as named (vm_params, the docs/architecture.md section 5 names);
 * everything in vm_packed and vm_state is SI (Pa, m^3/s, s), positions relative to the
 * stroke (-1..1). No allocation, no I/O: libm only.
 */
#ifndef VALVE_MODEL_H
#define VALVE_MODEL_H

/* the physical parameters, in the order of twin/fmu/variables.py PARAMETERS */
enum vm_param {
    VM_NATURAL_FREQUENCY_HZ,
    VM_DAMPING,
    VM_STROKE_TIME_MS,
    VM_RATED_FLOW_LPM,
    VM_RATED_DP_BAR,
    VM_OVERLAP_PA_PCT,
    VM_OVERLAP_AT_PCT,
    VM_OVERLAP_PB_PCT,
    VM_OVERLAP_BT_PCT,
    VM_NULL_BIAS_PCT,
    VM_HYSTERESIS_PCT,
    VM_THRESHOLD_PCT,
    VM_LEAKAGE_LPM,
    VM_LEAKAGE_AT_BAR,
    VM_PILOT_FLOW_LPM,
    VM_FLOW_RATIO_B,
    VM_TRANSITION_PRESSURE_BAR,
    VM_BULK_MODULUS_MPA,
    VM_LINE_VOLUME_CM3,
    VM_MANIFOLD_VOLUME_CM3,
    VM_METER_DP_BAR_AT_100LPM,
    VM_METER_LAG_MS,
    VM_TANK_METER_LAG_MS,
    VM_NPARAM
};

#define VM_MAX_CURVE 16

/* the kernel's circuit codes (twin/circuits.py Circuit.code) */
enum vm_circuit { VM_FLOW = 0, VM_BLOCKED = 1, VM_LEAKAGE = 2, VM_LOAD = 3 };

/* parameters as the user sets them; the flow curve in % (signal, flow), without the
 * origin, ending at (100, 100); n_curve = 0: linear */
typedef struct {
    double p[VM_NPARAM];
    int n_curve;
    double curve_signal_pct[VM_MAX_CURVE];
    double curve_flow_pct[VM_MAX_CURVE];
} vm_params;

/* the kernel's parameters in SI: twin/model.py pack() */
typedef struct {
    double omega, zeta, vmax, bias, play, soft, soft_lambda;
    double o_pa, o_at, o_pb, o_bt;
    double b_a, b_b, ptr2, leak_d0;
    double ln_pa, ln_at, ln_pb, ln_bt;
    double pilot;
    int circuit;
    double c_a, c_b, g_m, tau_m, tau_t;
    int n_curve;
    double cx[VM_MAX_CURVE], cy[VM_MAX_CURVE];
    double b_l, load_open;
    /* 0: the command of a step is reached at its end, ramped from the previous one
     * (first-order hold); 1: it applies from the step's start, held (zero-order hold, a
     * DAC's output: model.HOLD) */
    int hold;
    /* per step of dt (vm_set_step): the same expressions the Python kernel evaluates in
     * every step, evaluated once */
    double dt, h, half_h, h6, ca, cb, am, at, one_m_am, one_p_am, one_m_at, one_p_at;
    int n_sub;
} vm_packed;

/* the state: twin/model.py S (same meaning, same update order) */
typedef struct {
    double y, v, pa, pb, qm, qt; /* spool, chambers [Pa], meters [m^3/s] */
    double z, e, ue;             /* hard-play output, soft-play offset, effective command */
    double ps, pt;               /* supply and tank pressure of the last step [Pa] */
    double qmi, qti;             /* instantaneous meter and tank flow of the last step */
    double uc;                   /* the last command (relative) */
} vm_state;

/* the derived parameters: B from the rated flow, leakage area, SI conversions */
void vm_pack(const vm_params *vp, int circuit, vm_packed *P);

/* the step-size-dependent constants of P for steps of dt [s] (after vm_pack) */
void vm_set_step(vm_packed *P, double dt);

/* at rest at command u (relative), chambers at (ps + pt)/2 (twin/solver.py Twin.reset
 * before its settling hold) */
void vm_reset(vm_state *S, const vm_packed *P, double u, double ps, double pt);

/* the instantaneous flows of the state (after the parameters changed) */
void vm_refresh(vm_state *S, const vm_packed *P);

/* one fixed step of P->dt (vm_set_step) to the command u (relative) and pressures ps, pt
 * [Pa] at its end */
void vm_step(vm_state *S, const vm_packed *P, double u, double ps, double pt);

#endif
