/*
 * ValveBench twin: the equations of twin/model.py in C99, operation for operation in the
 * same order (so that both give the same numbers, not merely close ones). Each function
 * names its Python counterpart; change both together (docs/fmu.md, "One set of
 * equations, two implementations").
 */
#include <math.h>

#include "valve_model.h"

#define VM_BAR 1e5
#define VM_LPM (1e-3 / 60.0)
#define VM_PI 3.141592653589793 /* math.pi */
#define VM_LEAK_DECAY 0.02      /* model.LEAK_DECAY */
#define VM_SOFT_SHAPE 1.5       /* model.SOFT_SHAPE */
#define VM_LOAD_GAIN_RATIO 10.0 /* model.LOAD_GAIN_RATIO */
#define VM_SPOOL_WH_MAX 0.1     /* model.SPOOL_WH_MAX */

/* Python's max(a, b) and min(a, b): the first argument unless the second is larger
 * (smaller) */
static double py_max(double a, double b) { return b > a ? b : a; }
static double py_min(double a, double b) { return b < a ? b : a; }

/* ---- pack (twin/model.py: orifice_factor, curve_area, flow_gain, leakage_area, pack) -- */

static double orifice_factor(double dp, double p_tr) {
    return dp / pow(dp * dp + p_tr * p_tr, 0.25);
}

/* g(a) through the origin and the curve points (numpy.interp inside, the last slope
 * beyond the last point); linear: the single point (1, 1) */
static double curve_area(double a, const vm_params *vp) {
    double xs[VM_MAX_CURVE + 1], ys[VM_MAX_CURVE + 1];
    int m, j;
    xs[0] = 0.0;
    ys[0] = 0.0;
    if (vp->n_curve == 0) {
        xs[1] = 1.0;
        ys[1] = 1.0;
        m = 2;
    } else {
        for (j = 0; j < vp->n_curve; j++) {
            xs[j + 1] = vp->curve_signal_pct[j] / 100.0;
            ys[j + 1] = vp->curve_flow_pct[j] / 100.0;
        }
        m = vp->n_curve + 1;
    }
    if (a >= xs[m - 1])
        return ys[m - 1] + (a - xs[m - 1]) * (ys[m - 1] - ys[m - 2]) / (xs[m - 1] - xs[m - 2]);
    if (a < xs[0])
        return ys[0];
    for (j = 0; j < m - 2 && a >= xs[j + 1]; j++) {
    }
    if (a == xs[j])
        return ys[j];
    return (ys[j + 1] - ys[j]) / (xs[j + 1] - xs[j]) * (a - xs[j]) + ys[j];
}

static double flow_gain(const vm_params *vp) {
    const double *p = vp->p;
    double a_full = curve_area(1.0 - p[VM_OVERLAP_PA_PCT] / 100.0, vp);
    double f = orifice_factor(p[VM_RATED_DP_BAR] * VM_BAR / 2, p[VM_TRANSITION_PRESSURE_BAR] * VM_BAR);
    return p[VM_RATED_FLOW_LPM] * VM_LPM / (a_full * f);
}

static double leakage_area(const vm_params *vp) {
    const double *p = vp->p;
    double b, f, g0, a_null;
    if (p[VM_LEAKAGE_LPM] == 0.0)
        return 0.0;
    b = flow_gain(vp);
    f = orifice_factor(p[VM_LEAKAGE_AT_BAR] * VM_BAR / 2, p[VM_TRANSITION_PRESSURE_BAR] * VM_BAR);
    g0 = curve_area(py_max(0.0, -p[VM_OVERLAP_PA_PCT] / 100.0), vp);
    a_null = p[VM_LEAKAGE_LPM] * VM_LPM / (2 * b * f);
    return sqrt(py_max(0.0, a_null * a_null - g0 * g0));
}

void vm_pack(const vm_params *vp, int circuit, vm_packed *P) {
    const double *p = vp->p;
    double b, a_leak, volume;
    int i;
    P->omega = 2 * VM_PI * p[VM_NATURAL_FREQUENCY_HZ];
    P->zeta = p[VM_DAMPING];
    P->vmax = 1000.0 / p[VM_STROKE_TIME_MS];
    P->bias = p[VM_NULL_BIAS_PCT] / 100.0;
    P->play = p[VM_THRESHOLD_PCT] / 100.0;
    P->soft = (p[VM_HYSTERESIS_PCT] - p[VM_THRESHOLD_PCT]) / 100.0;
    P->soft_lambda = VM_SOFT_SHAPE * P->soft;
    P->o_pa = p[VM_OVERLAP_PA_PCT] / 100.0;
    P->o_at = p[VM_OVERLAP_AT_PCT] / 100.0;
    P->o_pb = p[VM_OVERLAP_PB_PCT] / 100.0;
    P->o_bt = p[VM_OVERLAP_BT_PCT] / 100.0;
    b = flow_gain(vp);
    P->b_a = b;
    P->b_b = b * p[VM_FLOW_RATIO_B];
    P->ptr2 = pow(p[VM_TRANSITION_PRESSURE_BAR] * VM_BAR, 2.0);
    P->leak_d0 = VM_LEAK_DECAY;
    a_leak = leakage_area(vp);
    P->ln_pa = a_leak * (VM_LEAK_DECAY + py_max(P->o_pa, 0.0));
    P->ln_at = a_leak * (VM_LEAK_DECAY + py_max(P->o_at, 0.0));
    P->ln_pb = a_leak * (VM_LEAK_DECAY + py_max(P->o_pb, 0.0));
    P->ln_bt = a_leak * (VM_LEAK_DECAY + py_max(P->o_bt, 0.0));
    P->pilot = p[VM_PILOT_FLOW_LPM] * VM_LPM;
    P->circuit = circuit;
    P->b_l = VM_LOAD_GAIN_RATIO * b;
    P->load_open = 1.0;
    P->hold = 0;
    volume = (circuit == VM_FLOW || circuit == VM_LOAD) ? p[VM_LINE_VOLUME_CM3]
                                                         : p[VM_MANIFOLD_VOLUME_CM3];
    P->c_a = P->c_b = p[VM_BULK_MODULUS_MPA] * 1e6 / (volume * 1e-6);
    P->g_m = (100 * VM_LPM) / (p[VM_METER_DP_BAR_AT_100LPM] * VM_BAR);
    P->tau_m = p[VM_METER_LAG_MS] * 1e-3;
    P->tau_t = p[VM_TANK_METER_LAG_MS] * 1e-3;
    P->n_curve = vp->n_curve;
    for (i = 0; i < VM_MAX_CURVE; i++) {
        P->cx[i] = i < vp->n_curve ? vp->curve_signal_pct[i] / 100.0 : 0.0;
        P->cy[i] = i < vp->n_curve ? vp->curve_flow_pct[i] / 100.0 : 0.0;
    }
}

/* ---- the kernel (twin/model.py: _orifice, _area, _edge, spool_deriv, hydraulics,
 * input_chain, spool_substeps, spool_step, refresh, run) ------------------------------- */

/* f = dp/(dp^2 + p_tr^2)^(1/4) and df/ddp */
static void orifice(double dp, double ptr2, double *f, double *d) {
    double s = dp * dp + ptr2;
    double r = 1.0 / sqrt(sqrt(s));
    *f = dp * r;
    *d = r * (0.5 * dp * dp + ptr2) / s;
}

static double area(double a, const vm_packed *P) {
    int n = P->n_curve, i;
    double x0 = 0.0, y0 = 0.0, x1, y1;
    if (n == 0)
        return a;
    for (i = 0; i < n; i++) {
        x1 = P->cx[i];
        y1 = P->cy[i];
        if (a <= x1 || i == n - 1)
            return y0 + (a - x0) * (y1 - y0) / (x1 - x0);
        x0 = x1;
        y0 = y1;
    }
    return a;
}

static void spool_deriv(double y, double v, double ue, const vm_packed *P, double vmax,
                        double *dy, double *dv) {
    double w = P->omega;
    double a = w * w * (ue - y) - 2.0 * P->zeta * w * v;
    if ((v >= vmax && a > 0.0) || (v <= -vmax && a < 0.0))
        a = 0.0;
    *dy = v;
    if ((y >= 1.0 && v > 0.0) || (y <= -1.0 && v < 0.0))
        *dy = 0.0;
    *dv = a;
}

/* the four edges' effective areas times their gains (model._edge: sqrt(g^2 + a_leak^2),
 * a_leak = n/(d0 + cover)); they depend on the spool alone, so both flow evaluations of a
 * step share them. Written lane by lane (PA, AT, PB, BT) so the compiler may take two or
 * four lanes in one SIMD instruction: the same IEEE operations, the same numbers. */
typedef struct {
    double pa, at, pb, bt;
} vm_edges;

static void edges(double y, const vm_packed *P, vm_edges *e) {
    double opening[4] = {y - P->o_pa, -y - P->o_at, -y - P->o_pb, y - P->o_bt};
    double num[4] = {P->ln_pa, P->ln_at, P->ln_pb, P->ln_bt};
    double gain[4] = {P->b_a, P->b_a, P->b_b, P->b_b};
    double g[4], cover[4], out[4], al;
    int i;
    for (i = 0; i < 4; i++) {
        g[i] = opening[i] > 0.0 ? area(opening[i], P) : 0.0;
        cover[i] = opening[i] < 0.0 ? -opening[i] : 0.0;
    }
    for (i = 0; i < 4; i++) {
        al = num[i] / (P->leak_d0 + cover[i]);
        out[i] = gain[i] * sqrt(g[i] * g[i] + al * al);
    }
    e->pa = out[0];
    e->at = out[1];
    e->pb = out[2];
    e->bt = out[3];
}

typedef struct {
    double n_a, n_b, j_aa, j_ab, j_bb;
} vm_flows;

/* the net flows into A and B and their Jacobian (model.hydraulics) */
static void hydraulics(const vm_edges *a, double pa, double pb, double ps, double pt,
                       const vm_packed *P, vm_flows *o) {
    double ptr2 = P->ptr2, f, d, gm, qm, bl, dp[4], ar[4], q[4], g[4], sq, r;
    int i;
    dp[0] = ps - pa; /* PA, AT, PB, BT: f = dp/(dp^2 + p_tr^2)^(1/4) and its derivative */
    dp[1] = pa - pt;
    dp[2] = ps - pb;
    dp[3] = pb - pt;
    ar[0] = a->pa;
    ar[1] = a->at;
    ar[2] = a->pb;
    ar[3] = a->bt;
    for (i = 0; i < 4; i++) {
        sq = dp[i] * dp[i] + ptr2;
        r = 1.0 / sqrt(sqrt(sq));
        q[i] = ar[i] * (dp[i] * r);
        g[i] = ar[i] * (r * (0.5 * dp[i] * dp[i] + ptr2) / sq);
    }
    if (P->circuit == VM_FLOW) { /* the meter's laminar resistance joins A and B */
        gm = P->g_m;
        qm = gm * (pa - pb);
    } else if (P->circuit == VM_LOAD) { /* the restriction's orifice joins them */
        orifice(pa - pb, ptr2, &f, &d);
        bl = P->b_l * P->load_open;
        qm = bl * f;
        gm = bl * d;
    } else {
        gm = 0.0;
        qm = 0.0;
    }
    o->n_a = q[0] - q[1] - qm;
    o->n_b = q[2] - q[3] + qm;
    o->j_aa = -(g[0] + g[1]) - gm;
    o->j_ab = gm;
    o->j_bb = -(g[2] + g[3]) - gm;
}

/* the meter flow and the total tank flow alone (model.hydraulics' qm and q_tank: the
 * same operations, without the Jacobian and the supply edges nobody reads) */
static void meter_flows(const vm_edges *a, double pa, double pb, double pt, const vm_packed *P,
                        double *qm, double *q_tank) {
    double ptr2 = P->ptr2, s, r;
    if (P->circuit == VM_FLOW) {
        *qm = P->g_m * (pa - pb);
    } else if (P->circuit == VM_LOAD) {
        s = (pa - pb) * (pa - pb) + ptr2;
        r = 1.0 / sqrt(sqrt(s));
        *qm = P->b_l * P->load_open * ((pa - pb) * r);
    } else {
        *qm = 0.0;
    }
    s = (pa - pt) * (pa - pt) + ptr2;
    r = 1.0 / sqrt(sqrt(s));
    *q_tank = a->at * ((pa - pt) * r);
    s = (pb - pt) * (pb - pt) + ptr2;
    r = 1.0 / sqrt(sqrt(s));
    *q_tank = *q_tank + a->bt * ((pb - pt) * r) + P->pilot;
}

static double input_chain(double u, vm_state *S, const vm_packed *P) {
    double x = u - P->bias, z0 = S->z, half = 0.5 * P->play, z = z0, w, target;
    if (x - z > half)
        z = x - half;
    else if (x - z < -half)
        z = x + half;
    S->z = z;
    w = P->soft;
    if (w > 0.0 && z != z0) {
        target = z > z0 ? 0.5 * w : -0.5 * w;
        S->e = target + (S->e - target) * exp(-fabs(z - z0) / P->soft_lambda);
    }
    return z - S->e;
}

static int spool_substeps(const vm_packed *P, double dt) {
    double n = ceil(P->omega * dt / VM_SPOOL_WH_MAX);
    return n > 1.0 ? (int)n : 1;
}

void vm_set_step(vm_packed *P, double dt) {
    P->dt = dt;
    P->n_sub = spool_substeps(P, dt);
    P->h = dt / P->n_sub;
    P->half_h = 0.5 * P->h;
    P->h6 = P->h / 6.0;
    P->ca = dt * P->c_a;
    P->cb = dt * P->c_b;
    P->am = 0.5 * dt / P->tau_m;
    P->at = 0.5 * dt / P->tau_t;
    P->one_m_am = 1.0 - P->am;
    P->one_p_am = 1.0 + P->am;
    P->one_m_at = 1.0 - P->at;
    P->one_p_at = 1.0 + P->at;
}

static void spool_step(double u, vm_state *S, const vm_packed *P, double *y_out, double *v_out,
                       double *ue_out) {
    double ue0 = S->ue, ue1, du, h = P->h, hh = P->half_h, h6 = P->h6, vmax = P->vmax;
    double y = S->y, v = S->v, a0, a1, am, f0, f1;
    double k1y, k1v, k2y, k2v, k3y, k3v, k4y, k4v;
    int n = P->n_sub, i;
    ue1 = input_chain(u, S, P);
    if (P->hold)
        ue0 = ue1;
    S->uc = u;
    du = ue1 - ue0;
    for (i = 0; i < n; i++) {
        /* i/n and (i+1)/n; 0/n and n/n are exactly 0 and 1 */
        f0 = i == 0 ? 0.0 : (double)i / n;
        f1 = i + 1 == n ? 1.0 : (double)(i + 1) / n;
        a0 = ue0 + du * f0;
        a1 = ue0 + du * f1;
        am = 0.5 * (a0 + a1);
        spool_deriv(y, v, a0, P, vmax, &k1y, &k1v);
        spool_deriv(y + hh * k1y, v + hh * k1v, am, P, vmax, &k2y, &k2v);
        spool_deriv(y + hh * k2y, v + hh * k2v, am, P, vmax, &k3y, &k3v);
        spool_deriv(y + h * k3y, v + h * k3v, a1, P, vmax, &k4y, &k4v);
        y += h6 * (k1y + 2.0 * k2y + 2.0 * k3y + k4y);
        v += h6 * (k1v + 2.0 * k2v + 2.0 * k3v + k4v);
        y = py_min(py_max(y, -1.0), 1.0);
        v = py_min(py_max(v, -vmax), vmax);
    }
    *y_out = y;
    *v_out = v;
    *ue_out = ue1;
}

void vm_refresh(vm_state *S, const vm_packed *P) {
    vm_edges a;
    edges(S->y, P, &a);
    meter_flows(&a, S->pa, S->pb, S->pt, P, &S->qmi, &S->qti);
}

void vm_reset(vm_state *S, const vm_packed *P, double u, double ps, double pt) {
    S->v = S->qm = S->qt = S->e = 0.0;
    S->uc = u;
    S->z = u - P->bias;
    S->ue = S->z;
    S->y = py_min(py_max(S->ue, -1.0), 1.0);
    S->pa = S->pb = 0.5 * (ps + pt);
    S->ps = ps;
    S->pt = pt;
    vm_refresh(S, P);
}

void vm_step(vm_state *S, const vm_packed *P, double u, double ps, double pt) {
    double y, v, ue1, pa, pb, ca = P->ca, cb = P->cb, m11, m12, m21, m22, r1, r2, det, lo, hi;
    double qm, q_tank;
    vm_edges a;
    vm_flows o;
    spool_step(u, S, P, &y, &v, &ue1);
    pa = S->pa;
    pb = S->pb;
    edges(y, P, &a);
    hydraulics(&a, pa, pb, ps, pt, P, &o);
    m11 = 1.0 - ca * o.j_aa;
    m12 = -ca * o.j_ab;
    m21 = -cb * o.j_ab;
    m22 = 1.0 - cb * o.j_bb;
    r1 = ca * o.n_a;
    r2 = cb * o.n_b;
    det = m11 * m22 - m12 * m21;
    pa += (r1 * m22 - m12 * r2) / det;
    pb += (m11 * r2 - m21 * r1) / det;
    lo = py_min(ps, pt);
    hi = py_max(ps, pt);
    pa = py_min(py_max(pa, lo), hi);
    pb = py_min(py_max(pb, lo), hi);
    meter_flows(&a, pa, pb, pt, P, &qm, &q_tank);
    S->qm = (S->qm * P->one_m_am + P->am * (S->qmi + qm)) / P->one_p_am;
    S->qt = (S->qt * P->one_m_at + P->at * (S->qti + q_tank)) / P->one_p_at;
    S->y = y;
    S->v = v;
    S->pa = pa;
    S->pb = pb;
    S->ue = ue1;
    S->ps = ps;
    S->pt = pt;
    S->qmi = qm;
    S->qti = q_tank;
}
