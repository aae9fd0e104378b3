"""The valve-and-circuit equations, compiled with numba (one set, shared by both solvers).

State ``x`` (SI): ``y`` relative spool position, ``v = dy/dt`` [1/s], ``p_A``, ``p_B``
[Pa], ``q_m`` flow-meter reading [m³/s], ``q_t`` tank-meter reading [m³/s].

Equations (docs/architecture.md §3):

- spool: ``dy/dt = v``, ``dv/dt = ω²(u_e − y) − 2ξωv`` with the velocity state held at
  ±v_max (no wind-up) and ``dy/dt = 0`` against the mechanical stops |y| = 1;
- input side (:func:`input_chain`): null bias, a hard play of the threshold's width and a
  smooth rate-independent play for the rest of the hysteresis;
- edges PA, AT, PB, BT: opening ``a = ±y − o`` (``+`` for PA, BT), flow
  ``Q = B·(g(a) + a_leak)·Δp/(Δp²+p_tr²)^¼`` where g is the flow curve and a_leak the
  clearance leakage area, largest when the edge is just covered;
- chambers: ``dp/dt = E/V · ΣQ``; flow circuit: meter flow ``(p_A−p_B)/R_m`` from A to B;
  load circuit: ``Q = B_L·λ·f(p_A − p_B)`` through the load restriction of opening λ
  (0 closed … 1 open, B_L ten times the valve's edge gain: open, it takes about 1 % of
  the drop);
- meters: first-order lags of the meter flow and of the total return flow to tank.

Parameters travel as one float64 array ``P`` (see :func:`pack`).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from core.channels import Circuit

from .params import EDGES, RigHydraulics, ValveParams
from .units import BAR, LPM

# ---- parameter array layout ------------------------------------------------------------
OMEGA, ZETA, VMAX, BIAS, PLAY, SOFT, SOFT_LAMBDA = 0, 1, 2, 3, 4, 5, 6
O_PA, O_AT, O_PB, O_BT = 7, 8, 9, 10
B_A, B_B, PTR2, LEAK_D0 = 11, 12, 13, 14
LN_PA, LN_AT, LN_PB, LN_BT = 15, 16, 17, 18
PILOT, CIRCUIT, C_A, C_B, G_M, TAU_M, TAU_T, NCURVE = 19, 20, 21, 22, 23, 24, 25, 26
B_L, LOAD_OPEN, HOLD = 27, 28, 29
LOAD_CODE = 3.0
#: load restriction gain over the valve's edge gain B
LOAD_GAIN_RATIO = 10.0
CX, CY = 32, 48  # flow-curve breakpoints (relative opening, relative area), 16 each
NP = 64

# ---- state layout ----------------------------------------------------------------------
Y, V, PA, PB, QM, QT = 0, 1, 2, 3, 4, 5
NX = 6
Z, E, UE, PS, PT, QMI, QTI, TIME, UC = 6, 7, 8, 9, 10, 11, 12, 13, 14
NS = 15

# ---- output columns (one row per recorded sample) ---------------------------------------
OUT_COLUMNS = ("y", "v", "p_a", "p_b", "q_meter", "q_tank", "q_supply_inst", "q_tank_inst", "u_e")
NOUT = len(OUT_COLUMNS)

#: clearance-leakage decay length (relative stroke): covering an edge by this much halves
#: its leakage area. Keeps the leakage maximum at null (docs/architecture.md §3).
LEAK_DECAY = 0.02
#: smooth-play shape: input travel constant λ = 1.5·w (λ ≥ w keeps the output monotone)
SOFT_SHAPE = 1.5


def orifice_factor(dp: float, p_tr: float) -> float:
    """``Δp/(Δp²+p_tr²)^¼`` [Pa^½] — turbulent √Δp law with a laminar region."""
    return dp / (dp * dp + p_tr * p_tr) ** 0.25


def flow_gain(valve: ValveParams) -> float:
    """B [m³/s/√Pa]: rated flow through one edge fully open at half the rated valve drop.

    ``Q_rated = B · g(1 − o_PA) · f(Δp_rated/2)``, f the orifice factor.
    """
    a_full = curve_area(1.0 - valve.overlap_pa_pct / 100.0, curve_points(valve))
    f = orifice_factor(valve.rated_dp_bar * BAR / 2, valve.transition_pressure_bar * BAR)
    return valve.rated_flow_lpm * LPM / (a_full * f)


def curve_points(valve: ValveParams) -> tuple[np.ndarray, np.ndarray]:
    """The flow curve's breakpoints as (relative opening, relative area) arrays — the
    catalogue's inflected curve, or the single point (1, 1) of a linear spool."""
    if not valve.flow_curve:
        return np.array([1.0]), np.array([1.0])
    pts = np.asarray(valve.flow_curve) / 100.0
    return pts[:, 0], pts[:, 1]


def curve_area(a: float, curve: tuple[np.ndarray, np.ndarray]) -> float:
    """g(a): relative flow area of an opening a >= 0, piecewise linear through the origin
    and the curve points, extrapolated beyond the last point with the last slope."""
    xs = np.concatenate([[0.0], curve[0]])
    ys = np.concatenate([[0.0], curve[1]])
    if a >= xs[-1]:
        return float(ys[-1] + (a - xs[-1]) * (ys[-1] - ys[-2]) / (xs[-1] - xs[-2]))
    return float(np.interp(a, xs, ys))


def leakage_area(valve: ValveParams) -> float:
    """Clearance leakage area at null (relative to full opening, per edge).

    At null with symmetric edges, by symmetry p_A = p_B = (p_s+p_t)/2 and two paths
    P→A→T and P→B→T each carry ``B·√(g0² + a_L²)·f(p_L/2)``, g0 = g(max(0, −o)) the
    underlap opening; their sum equals ``leakage_lpm`` at ``leakage_at_bar``. Underlap flow
    counts as leakage, so a_L is what remains (not below 0).
    """
    if valve.leakage_lpm == 0.0:
        return 0.0
    b = flow_gain(valve)
    f = orifice_factor(valve.leakage_at_bar * BAR / 2, valve.transition_pressure_bar * BAR)
    g0 = curve_area(max(0.0, -valve.overlap_pa_pct / 100.0), curve_points(valve))
    a_null = valve.leakage_lpm * LPM / (2 * b * f)
    return math.sqrt(max(0.0, a_null * a_null - g0 * g0))


def pack(valve: ValveParams, circuit: Circuit, rig: RigHydraulics | None = None) -> np.ndarray:
    """The kernel's parameter array ``P`` in SI for ``valve`` in ``circuit``."""
    rig = rig or RigHydraulics()
    P = np.zeros(NP)
    P[OMEGA] = 2 * math.pi * valve.natural_frequency_hz
    P[ZETA] = valve.damping
    P[VMAX] = 1000.0 / valve.stroke_time_ms
    P[BIAS] = valve.null_bias_pct / 100.0
    P[PLAY] = valve.threshold_pct / 100.0
    P[SOFT] = (valve.hysteresis_pct - valve.threshold_pct) / 100.0
    P[SOFT_LAMBDA] = SOFT_SHAPE * P[SOFT]
    laps = [getattr(valve, f"overlap_{e}_pct") / 100.0 for e in EDGES]
    P[O_PA : O_BT + 1] = laps
    b = flow_gain(valve)
    P[B_A] = b
    P[B_B] = b * valve.flow_ratio_b
    P[PTR2] = (valve.transition_pressure_bar * BAR) ** 2
    P[LEAK_D0] = LEAK_DECAY
    a_leak = leakage_area(valve)
    # numerator n with a_leak(cover = o) = a_L at null, for every edge's own lap
    P[LN_PA : LN_BT + 1] = [a_leak * (LEAK_DECAY + max(o, 0.0)) for o in laps]
    P[PILOT] = valve.pilot_flow_lpm * LPM
    P[CIRCUIT] = circuit.code
    P[B_L] = LOAD_GAIN_RATIO * b
    P[LOAD_OPEN] = 1.0
    lines = circuit in (Circuit.FLOW, Circuit.LOAD)
    volume = rig.line_volume_cm3 if lines else rig.manifold_volume_cm3
    P[C_A] = P[C_B] = rig.bulk_modulus_mpa * 1e6 / (volume * 1e-6)
    P[G_M] = (100 * LPM) / (rig.meter_dp_bar_at_100lpm * BAR)
    P[TAU_M] = rig.meter_lag_ms * 1e-3
    P[TAU_T] = rig.tank_meter_lag_ms * 1e-3
    xs, ys = curve_points(valve)
    if valve.flow_curve:
        P[NCURVE] = len(xs)
        P[CX : CX + len(xs)] = xs
        P[CY : CY + len(ys)] = ys
    return P


# ---- compiled pieces -------------------------------------------------------------------
@njit(cache=True, inline="always")
def _orifice(dp, ptr2):
    """Orifice factor f(Δp) and its derivative df/dΔp = (Δp²/2 + p_tr²)/(Δp²+p_tr²)^(5/4)."""
    s = dp * dp + ptr2
    r = 1.0 / math.sqrt(math.sqrt(s))
    return dp * r, r * (0.5 * dp * dp + ptr2) / s


@njit(cache=True, inline="always")
def _area(a, P):
    n = int(P[NCURVE])
    if n == 0:
        return a
    x0 = 0.0
    y0 = 0.0
    for i in range(n):
        x1 = P[CX + i]
        y1 = P[CY + i]
        if a <= x1 or i == n - 1:
            return y0 + (a - x0) * (y1 - y0) / (x1 - x0)
        x0 = x1
        y0 = y1
    return a


@njit(cache=True, inline="always")
def _edge(opening, lap_num, P):
    """Effective relative area of one edge: ``√(g(a)² + a_leak²)`` — the flow area when
    open, the clearance leakage area ``a_leak = n/(d0 + cover)`` when covered; the root
    sum keeps it continuous and lets the orifice dominate once the edge opens."""
    g = _area(opening, P) if opening > 0.0 else 0.0
    cover = -opening if opening < 0.0 else 0.0
    al = lap_num / (P[LEAK_D0] + cover)
    return math.sqrt(g * g + al * al)


@njit(cache=True, inline="always")
def spool_deriv(y, v, ue, P):
    """(dy/dt, dv/dt) of the spool with velocity and position limits."""
    w = P[OMEGA]
    a = w * w * (ue - y) - 2.0 * P[ZETA] * w * v
    vmax = P[VMAX]
    if (v >= vmax and a > 0.0) or (v <= -vmax and a < 0.0):
        a = 0.0
    dy = v
    if (y >= 1.0 and v > 0.0) or (y <= -1.0 and v < 0.0):
        dy = 0.0
    return dy, a


@njit(cache=True, inline="always")
def hydraulics(y, pa, pb, ps, pt, P):
    """Net flows into A and B, their Jacobian wrt (p_A, p_B), meter, tank and supply flow."""
    ptr2 = P[PTR2]
    ba = P[B_A]
    bb = P[B_B]
    a_pa = ba * _edge(y - P[O_PA], P[LN_PA], P)
    a_at = ba * _edge(-y - P[O_AT], P[LN_AT], P)
    a_pb = bb * _edge(-y - P[O_PB], P[LN_PB], P)
    a_bt = bb * _edge(y - P[O_BT], P[LN_BT], P)
    f, d = _orifice(ps - pa, ptr2)
    q_pa = a_pa * f
    g_pa = a_pa * d
    f, d = _orifice(pa - pt, ptr2)
    q_at = a_at * f
    g_at = a_at * d
    f, d = _orifice(ps - pb, ptr2)
    q_pb = a_pb * f
    g_pb = a_pb * d
    f, d = _orifice(pb - pt, ptr2)
    q_bt = a_bt * f
    g_bt = a_bt * d
    if P[CIRCUIT] == 0.0:  # flow: the meter's laminar resistance joins A and B
        gm = P[G_M]
        qm = gm * (pa - pb)
    elif P[CIRCUIT] == LOAD_CODE:  # load: the restriction's orifice joins them
        f, d = _orifice(pa - pb, ptr2)
        bl = P[B_L] * P[LOAD_OPEN]
        qm = bl * f
        gm = bl * d
    else:
        gm = 0.0
        qm = 0.0
    n_a = q_pa - q_at - qm
    n_b = q_pb - q_bt + qm
    j_aa = -(g_pa + g_at) - gm
    j_bb = -(g_pb + g_bt) - gm
    q_tank = q_at + q_bt + P[PILOT]
    q_supply = q_pa + q_pb + P[PILOT]
    return n_a, n_b, j_aa, gm, j_bb, qm, q_tank, q_supply


@njit(cache=True, inline="always")
def input_chain(u, S, P):
    """Effective spool command u_e for command u (relative); updates the play states.

    u_e = soft(hard(u − bias)): hard play of width t (the reversal threshold) and a
    smooth rate-independent play of width w = h − t, ``e ← ±w/2 + (e ∓ w/2)·exp(−|Δz|/λ)``.
    A slow full sweep therefore shows an input-side loop of width h = t + w.
    """
    x = u - P[BIAS]
    z0 = S[Z]
    half = 0.5 * P[PLAY]
    z = z0
    if x - z > half:
        z = x - half
    elif x - z < -half:
        z = x + half
    S[Z] = z
    w = P[SOFT]
    if w > 0.0 and z != z0:
        target = 0.5 * w if z > z0 else -0.5 * w
        S[E] = target + (S[E] - target) * math.exp(-abs(z - z0) / P[SOFT_LAMBDA])
    return z - S[E]


#: the spool's RK4 takes sub-steps of at most this many radians of its natural frequency
#: (ω·h ≤ 0.1): one sub-step for f_n ≤ 160 Hz at 100 µs, more only for faster spools
SPOOL_WH_MAX = 0.1


@njit(cache=True, inline="always")
def spool_substeps(P, dt):
    """Number of RK4 sub-steps of the spool in a step of ``dt``."""
    return max(1, math.ceil(P[OMEGA] * dt / SPOOL_WH_MAX))


@njit(cache=True, inline="always")
def spool_step(u, S, P, dt):
    """One step of the spool: RK4 in :func:`spool_substeps` sub-steps, state clamped after
    each; returns the new (y, v, u_e). ``P[HOLD]`` 0: u is the command at the step's end,
    joined linearly from the previous effective command (first-order hold: a continuous
    command sampled at the steps); 1: u is the command from the step's start, held over
    it (zero-order hold: a DAC's output, changing at the step's start)."""
    ue0 = S[UE]
    ue1 = input_chain(u, S, P)
    if P[HOLD] != 0.0:
        ue0 = ue1
    S[UC] = u
    n = spool_substeps(P, dt)
    h = dt / n
    vmax = P[VMAX]
    y = S[Y]
    v = S[V]
    for i in range(n):
        a0 = ue0 + (ue1 - ue0) * (i / n)
        a1 = ue0 + (ue1 - ue0) * ((i + 1) / n)
        am = 0.5 * (a0 + a1)
        k1y, k1v = spool_deriv(y, v, a0, P)
        k2y, k2v = spool_deriv(y + 0.5 * h * k1y, v + 0.5 * h * k1v, am, P)
        k3y, k3v = spool_deriv(y + 0.5 * h * k2y, v + 0.5 * h * k2v, am, P)
        k4y, k4v = spool_deriv(y + h * k3y, v + h * k3v, a1, P)
        y += h / 6.0 * (k1y + 2.0 * k2y + 2.0 * k3y + k4y)
        v += h / 6.0 * (k1v + 2.0 * k2v + 2.0 * k3v + k4v)
        y = min(max(y, -1.0), 1.0)
        v = min(max(v, -vmax), vmax)
    return y, v, ue1


@njit(cache=True)
def rhs(x, ue, ps, pt, P, dx):
    """dx/dt of the state vector (the reference solver's right-hand side)."""
    dy, dv = spool_deriv(x[Y], x[V], ue, P)
    n_a, n_b, _, _, _, qm, q_tank, _ = hydraulics(x[Y], x[PA], x[PB], ps, pt, P)
    dx[Y] = dy
    dx[V] = dv
    dx[PA] = P[C_A] * n_a
    dx[PB] = P[C_B] * n_b
    dx[QM] = (qm - x[QM]) / P[TAU_M]
    dx[QT] = (q_tank - x[QT]) / P[TAU_T]


@njit(cache=True)
def uniform_interp(t, dt, values):
    """``values`` sampled every ``dt`` from t = 0, joined by cubic Catmull-Rom segments
    (continuous slope, exact for quadratics; held past the ends). A linear join would put
    a kink at every grid point, and a variable-step solver at tight tolerance steps on
    each of them."""
    n = values.shape[0]
    pos = t / dt
    if pos <= 0.0:
        return values[0]
    i = int(pos)
    if i >= n - 1:
        return values[n - 1]
    s = pos - i
    p1 = values[i]
    p2 = values[i + 1]
    p0 = values[i - 1] if i > 0 else 2.0 * p1 - p2
    p3 = values[i + 2] if i + 2 < n else 2.0 * p2 - p1
    return p1 + 0.5 * s * (
        p2 - p0 + s * (2.0 * p0 - 5.0 * p1 + 4.0 * p2 - p3 + s * (3.0 * (p1 - p2) + p3 - p0))
    )


@njit(cache=True)
def rhs_on_grid(time, x, dt, ue_grid, ps, pt, P, dx):
    """:func:`rhs` with the effective command read off a uniform grid at ``time`` — the
    reference solver's right-hand side in one compiled call."""
    rhs(x, uniform_interp(time, dt, ue_grid), ps, pt, P, dx)


@njit(cache=True)
def refresh(S, P):
    """Recompute the instantaneous flows stored in the state (after editing it)."""
    _, _, _, _, _, qm, q_tank, _ = hydraulics(S[Y], S[PA], S[PB], S[PS], S[PT], P)
    S[QMI] = qm
    S[QTI] = q_tank


@njit(cache=True, nogil=True)  # other threads (bus I/O, the status loop) run meanwhile
def run(P, S, u, ps, pt, dt, decim, out, load):
    """Advance the state ``S`` by ``len(u)`` fixed steps of ``dt`` seconds.

    ``u[k]``, ``ps[k]``, ``pt[k]`` are the command (relative) and supply/tank pressures
    [Pa] at the end of step k; ``load[k]`` the load restriction's opening (an empty
    array: it stays as it is); every ``decim``-th step one row of OUT_COLUMNS is written
    to ``out``. Scheme: input chain at step ends, first-order hold between them (or,
    with ``P[HOLD]``, each command held from its step's start); spool
    RK4 (explicit); chamber pressures by linearised backward Euler at the new spool
    position (stable for any E/V); meter lags by the trapezoidal rule.
    """
    n = u.shape[0]
    row = 0
    varied = load.shape[0] > 0
    for k in range(n):
        if varied:
            P[LOAD_OPEN] = load[k]
        y, v, ue1 = spool_step(u[k], S, P, dt)
        p_s = ps[k]
        p_t = pt[k]
        pa = S[PA]
        pb = S[PB]
        n_a, n_b, j_aa, j_ab, j_bb, _, _, _ = hydraulics(y, pa, pb, p_s, p_t, P)
        ca = dt * P[C_A]
        cb = dt * P[C_B]
        m11 = 1.0 - ca * j_aa
        m12 = -ca * j_ab
        m21 = -cb * j_ab
        m22 = 1.0 - cb * j_bb
        r1 = ca * n_a
        r2 = cb * n_b
        det = m11 * m22 - m12 * m21
        pa += (r1 * m22 - m12 * r2) / det
        pb += (m11 * r2 - m21 * r1) / det
        lo = min(p_s, p_t)
        hi = max(p_s, p_t)
        pa = min(max(pa, lo), hi)
        pb = min(max(pb, lo), hi)
        _, _, _, _, _, qm, q_tank, q_supply = hydraulics(y, pa, pb, p_s, p_t, P)
        am = 0.5 * dt / P[TAU_M]
        at = 0.5 * dt / P[TAU_T]
        S[QM] = (S[QM] * (1.0 - am) + am * (S[QMI] + qm)) / (1.0 + am)
        S[QT] = (S[QT] * (1.0 - at) + at * (S[QTI] + q_tank)) / (1.0 + at)
        S[Y] = y
        S[V] = v
        S[PA] = pa
        S[PB] = pb
        S[UE] = ue1
        S[PS] = p_s
        S[PT] = p_t
        S[QMI] = qm
        S[QTI] = q_tank
        S[TIME] += dt
        if (k + 1) % decim == 0:
            o = out[row]
            o[0] = y
            o[1] = v
            o[2] = pa
            o[3] = pb
            o[4] = S[QM]
            o[5] = S[QT]
            o[6] = q_supply
            o[7] = q_tank
            o[8] = ue1
            row += 1
    return row


@njit(cache=True)
def spool_only(P, S, u, dt, decim, out):
    """Like :func:`run` for the spool alone (no hydraulics): ``out[:, 0]`` is y.

    Used where only spool dynamics matter (catalogue fitting, Bode of the spool)."""
    n = u.shape[0]
    row = 0
    for k in range(n):
        S[Y], S[V], S[UE] = spool_step(u[k], S, P, dt)
        S[TIME] += dt
        if (k + 1) % decim == 0:
            out[row, 0] = S[Y]
            row += 1
    return row
