/*
 * ValveBench twin: the real-time twin's block kernel in C (twin/ckernel.py loads it).
 *
 * vb_run is twin/model.py run() on the same arrays: the packed parameters P and the
 * state S in the numba kernel's layout (twin/model.py OMEGA ... and Y ... UC), one call
 * for a block of steps, so a served twin steps a whole block without Python (and without
 * the GIL: ctypes releases it for the call). The step itself is valve_model.c's vm_step,
 * the FMU's equations, which repeat the numba kernel's operations in the same order;
 * this file only maps the layouts and writes the numba kernel's output rows. Not part of
 * an exported FMU (twin/fmu/export.py C_SOURCES).
 */
#include <string.h>

#include "valve_model.c"

/* twin/model.py parameter layout */
enum {
    P_OMEGA, P_ZETA, P_VMAX, P_BIAS, P_PLAY, P_SOFT, P_SOFT_LAMBDA,
    P_O_PA, P_O_AT, P_O_PB, P_O_BT,
    P_B_A, P_B_B, P_PTR2, P_LEAK_D0,
    P_LN_PA, P_LN_AT, P_LN_PB, P_LN_BT,
    P_PILOT, P_CIRCUIT, P_C_A, P_C_B, P_G_M, P_TAU_M, P_TAU_T, P_NCURVE,
    P_B_L, P_LOAD_OPEN, P_HOLD
};
#define P_CX 32
#define P_CY 48
/* twin/model.py state layout */
enum { S_Y, S_V, S_PA, S_PB, S_QM, S_QT, S_Z, S_E, S_UE, S_PS, S_PT, S_QMI, S_QTI, S_TIME, S_UC };
#define VB_NOUT 9

/* the layout version: twin/ckernel.py refuses a library whose version differs */
__attribute__((visibility("default"))) int vb_version(void) { return 2; }

/* every field of vm_packed that this file does not map stays 0, its vm_pack default:
 * a field added to the C model must be mapped here too (tests/twin/test_ckernel.py holds
 * the two kernels together) */
static void unpack(const double *p, vm_packed *P) {
    int i;
    memset(P, 0, sizeof *P);
    P->omega = p[P_OMEGA];
    P->zeta = p[P_ZETA];
    P->vmax = p[P_VMAX];
    P->bias = p[P_BIAS];
    P->play = p[P_PLAY];
    P->soft = p[P_SOFT];
    P->soft_lambda = p[P_SOFT_LAMBDA];
    P->o_pa = p[P_O_PA];
    P->o_at = p[P_O_AT];
    P->o_pb = p[P_O_PB];
    P->o_bt = p[P_O_BT];
    P->b_a = p[P_B_A];
    P->b_b = p[P_B_B];
    P->ptr2 = p[P_PTR2];
    P->leak_d0 = p[P_LEAK_D0];
    P->ln_pa = p[P_LN_PA];
    P->ln_at = p[P_LN_AT];
    P->ln_pb = p[P_LN_PB];
    P->ln_bt = p[P_LN_BT];
    P->pilot = p[P_PILOT];
    P->circuit = (int)p[P_CIRCUIT];
    P->c_a = p[P_C_A];
    P->c_b = p[P_C_B];
    P->g_m = p[P_G_M];
    P->tau_m = p[P_TAU_M];
    P->tau_t = p[P_TAU_T];
    P->n_curve = (int)p[P_NCURVE];
    for (i = 0; i < VM_MAX_CURVE; i++) {
        P->cx[i] = p[P_CX + i];
        P->cy[i] = p[P_CY + i];
    }
    P->b_l = p[P_B_L];
    P->load_open = p[P_LOAD_OPEN];
    P->hold = p[P_HOLD] != 0.0;
}

/* model.run(P, S, u, ps, pt, dt, decim, out, load): n steps of dt; every decim-th step a
 * row of the 9 OUT_COLUMNS into out; load (nload = n) the load opening at each step, or
 * nload = 0. P[LOAD_OPEN] is left at the last opening, as the numba kernel leaves it.
 * Returns the rows written. */
__attribute__((visibility("default"))) long vb_run(double *p, double *s, const double *u,
                                                   const double *ps, const double *pt,
                                                   double dt, long n, long decim, double *out,
                                                   const double *load, long nload) {
    vm_packed P;
    vm_state S;
    vm_edges a;
    long k, row = 0;
    double q_supply, f, d;
    unpack(p, &P);
    vm_set_step(&P, dt);
    S.y = s[S_Y];
    S.v = s[S_V];
    S.pa = s[S_PA];
    S.pb = s[S_PB];
    S.qm = s[S_QM];
    S.qt = s[S_QT];
    S.z = s[S_Z];
    S.e = s[S_E];
    S.ue = s[S_UE];
    S.ps = s[S_PS];
    S.pt = s[S_PT];
    S.qmi = s[S_QMI];
    S.qti = s[S_QTI];
    S.uc = s[S_UC];
    for (k = 0; k < n; k++) {
        if (nload > 0)
            P.load_open = load[k];
        vm_step(&S, &P, u[k], ps[k], pt[k]);
        s[S_TIME] += dt;
        if ((k + 1) % decim == 0) {
            double *o = out + row * VB_NOUT;
            /* the supply flow the numba kernel records: q_PA + q_PB + pilot at the new
             * chamber pressures (model.hydraulics' q_supply) */
            edges(S.y, &P, &a);
            orifice(ps[k] - S.pa, P.ptr2, &f, &d);
            q_supply = a.pa * f;
            orifice(ps[k] - S.pb, P.ptr2, &f, &d);
            q_supply = q_supply + a.pb * f + P.pilot;
            o[0] = S.y;
            o[1] = S.v;
            o[2] = S.pa;
            o[3] = S.pb;
            o[4] = S.qm;
            o[5] = S.qt;
            o[6] = q_supply;
            o[7] = S.qti;
            o[8] = S.ue;
            row++;
        }
    }
    s[S_Y] = S.y;
    s[S_V] = S.v;
    s[S_PA] = S.pa;
    s[S_PB] = S.pb;
    s[S_QM] = S.qm;
    s[S_QT] = S.qt;
    s[S_Z] = S.z;
    s[S_E] = S.e;
    s[S_UE] = S.ue;
    s[S_PS] = S.ps;
    s[S_PT] = S.pt;
    s[S_QMI] = S.qmi;
    s[S_QTI] = S.qti;
    s[S_UC] = S.uc;
    p[P_LOAD_OPEN] = P.load_open;
    return row;
}
