"""procedures/flow_load: flow against load (the load circuit). Known answers on synthetic
recordings, then measured on twins whose answers are known."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import synthetic_recording as synthetic

from devices.rig import RigProfile
from devices.twin import TwinDevice
from procedures import PROCEDURES
from procedures.base import ValveInfo, run
from twin.catalogue import from_catalogue
from twin.model import BAR, LPM
from twin.valvefile import load_valve

flow_load, null_shift = PROCEDURES["flow_load"], PROCEDURES["null_shift"]
INFO = ValveInfo.from_catalogue(load_valve("example-servo-40"))
RNG = np.random.default_rng(11)


# ---- flow_load --------------------------------------------------------------------------
@pytest.mark.parametrize("n_true, k", [(0.5, 4.78), (0.62, 3.1)])
def test_flow_load_finds_a_known_power_law(n_true, k):
    """Q = K·Δp_v^n with 0.3 % noise: the fit returns n and K·70^n. Over Δp_v from ~5 to
    ~70 bar and ~10⁴ samples, the slope's standard error is ~1e-4: 0.005 is > 10 σ."""
    plan = flow_load.plan({"amplitudes_pct": [100]}, INFO, 70.0)
    (action,) = plan.actions
    t, _ = action.waveform.samples(action.sample_rate_hz)
    opening = action.load.render(t)
    p_load = 70.0 * (1 - opening**2 / (opening**2 + 0.01))  # rises to ~70 bar as it closes
    dp_v = 70.0 - p_load
    q = k * dp_v**n_true * (1 + RNG.normal(0, 0.003, t.size))
    rec = synthetic(action, p_p=70.0, p_a=35.0 + p_load / 2, p_b=35.0 - p_load / 2, flow=q)
    res = flow_load.evaluate([rec], plan, INFO)
    c = res.characteristics
    assert c["flow_exponent_a100"] == pytest.approx(n_true, abs=0.005)
    assert c["flow_at_rated_dp_lpm_a100"] == pytest.approx(k * 70**n_true, rel=0.005)


def test_flow_load_says_why_when_the_sweep_covers_too_little():
    plan = flow_load.plan({"amplitudes_pct": [50]}, INFO, 70.0)
    (action,) = plan.actions
    rec = synthetic(action, p_p=70.0, p_a=35.0, p_b=35.0, flow=20.0)  # no load ever builds
    res = flow_load.evaluate([rec], plan, INFO)
    assert res.characteristics["flow_exponent_a50"] is None
    assert "too little" in res.notes["flow_exponent_a50"]


def test_flow_load_on_the_twin_is_the_orifice_law_and_the_catalogue_flow():
    """The twin's edges follow Q ∝ Δp/(Δp²+p_tr²)^¼ — the √ law above p_tr = 0.5 bar — so
    n = 0.5 within 0.01 (the laminar region below 2 bar is excluded; what is left is the
    flow meter's lag over a 10 s sweep, < 0.1 %). At the rated drop the flow is the
    catalogue's rated flow times the signal, within the 2.5 % instrument accuracy of
    ISO 10770-1 clause 6 (noise on)."""
    servo = from_catalogue("example-servo-40")
    with TwinDevice(servo, RigProfile(noise=True, seed=5)) as d:
        res = run(flow_load, {"amplitudes_pct": [50, 100]}, d, INFO, 140.0)
    c = res.characteristics
    for a in (50, 100):
        assert c[f"flow_exponent_a{a}"] == pytest.approx(0.5, abs=0.01), a
        expected = flow_load.catalogue_figure(f"flow_at_rated_dp_lpm_a{a}", INFO, 140.0)
        assert expected == pytest.approx(40.0 * a / 100)
        assert c[f"flow_at_rated_dp_lpm_a{a}"] == pytest.approx(expected, rel=0.025), a


def test_the_load_circuit_conserves_flow():
    """In the load circuit what enters A from P leaves through the restriction and B to
    tank: at steady state supply flow = tank flow (no leakage, no pilot) = meter flow."""
    from core.channels import Circuit
    from twin.solver import Twin

    valve = from_catalogue("example-servo-40").replace(leakage_lpm=0.0, pilot_flow_lpm=0.0)
    tw = Twin(valve, Circuit.LOAD)
    tw.reset(0.6, 100 * BAR)
    out = tw.advance(np.full(5000, 0.6), 100 * BAR, load=np.full(5000, 0.07))
    q_supply, q_tank, q_meter = out[-1, 6], out[-1, 7], out[-1, 4]
    assert q_supply == pytest.approx(q_tank, rel=1e-6)
    assert q_meter == pytest.approx(q_supply, rel=1e-4)  # the meter's lag has settled
    assert 20 < (out[-1, 2] - out[-1, 3]) / BAR < 80  # a real load drop
    assert q_meter / LPM > 5


def test_the_can_rig_refuses_the_load_circuit_clearly():
    from core.channels import Circuit
    from devices.base import DeviceFault
    from devices.can.driver import CanDaq

    with pytest.raises(DeviceFault, match="no load circuit"):
        CanDaq("virtual", "vt-none").configure(Circuit.LOAD, 70.0)
