"""The FMU's variables (docs/fmu.md): names, causality, units, meaning.

One table, :func:`variables`, makes both the model description and the C variable table
(``fmu_config.h``), so that the two cannot disagree. A variable's value reference is its
position in the table (0 is the time, which only FMI 3 declares).

Parameters carry the §5 names of :class:`~twin.params.ValveParams` and
:class:`~twin.params.RigHydraulics`, their ranges checked by the FMU as the Python classes
check them. *Tunable* ones (the input side, leakage, pilot flow, spool dynamics) may be
changed between steps: a HiL engineer tunes the twin during a run, the state carries
over. *Fixed* ones (the spool's geometry and flow gain, the rig's hydraulics, the step)
are set before initialisation.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from core.validate import Range

from ..params import RigHydraulics, ValveParams

#: circuit codes of the FMU's ``circuit`` input (the kernel's own codes differ: model.py)
CIRCUITS = {0: "isolated", 1: "flow", 2: "blocked", 3: "leakage", 4: "load"}
#: bits of ``fault_sensor_dropout``, in the order of the C table (valve_fmu.h S_*)
DROPOUT_BITS = {"x_s_signal": 1, "Q_a_signal": 2, "p_A_signal": 4, "p_B_signal": 8}
#: the inputs' saturation limits [bar]
SUPPLY_MAX_BAR = 1000.0
TANK_MAX_BAR = 50.0

#: units: name → (SI base-unit exponents, factor); "1" is dimensionless
UNITS: dict[str, tuple[dict[str, int], float]] = {
    "1": ({}, 1.0),
    "%": ({}, 0.01),
    "s": ({"s": 1}, 1.0),
    "ms": ({"s": 1}, 1e-3),
    "us": ({"s": 1}, 1e-6),
    "Hz": ({"s": -1}, 1.0),
    "bar": ({"kg": 1, "m": -1, "s": -2}, 1e5),
    "MPa": ({"kg": 1, "m": -1, "s": -2}, 1e6),
    "l/min": ({"m": 3, "s": -1}, 1e-3 / 60.0),
    "cm3": ({"m": 3}, 1e-6),
    "V": ({"kg": 1, "m": 2, "s": -3, "A": -1}, 1.0),
    "mA": ({"A": 1}, 1e-3),
}


@dataclass(frozen=True)
class Parameter:
    """A physical parameter: its §5 name, unit, whether it is tunable during a run, and
    what it means; ``owner`` is the Python class that holds it."""

    name: str
    unit: str
    tunable: bool
    description: str
    owner: type = ValveParams

    @property
    def range(self) -> Range:
        f = {f.name: f for f in dataclasses.fields(self.owner)}[self.name]
        return f.metadata["range"]

    @property
    def enum(self) -> str:
        """The C name of the parameter (valve_model.h enum vm_param)."""
        return "VM_" + self.name.upper()


#: every physical parameter, in the order of valve_model.h enum vm_param
PARAMETERS: tuple[Parameter, ...] = (
    Parameter("natural_frequency_hz", "Hz", True, "f_n of the spool's second-order term"),
    Parameter("damping", "1", True, "damping ratio ξ of the spool"),
    Parameter(
        "stroke_time_ms", "ms", True, "0 → 100 % stroke at the velocity limit (100 % / v_max)"
    ),
    Parameter("rated_flow_lpm", "l/min", False, "rated flow at rated_dp_bar (sets the gain B)"),
    Parameter("rated_dp_bar", "bar", False, "valve pressure drop (two edges) of the rated flow"),
    Parameter("overlap_pa_pct", "%", False, "lap of edge P→A, % of stroke (negative: underlap)"),
    Parameter("overlap_at_pct", "%", False, "lap of edge A→T, % of stroke (negative: underlap)"),
    Parameter("overlap_pb_pct", "%", False, "lap of edge P→B, % of stroke (negative: underlap)"),
    Parameter("overlap_bt_pct", "%", False, "lap of edge B→T, % of stroke (negative: underlap)"),
    Parameter("null_bias_pct", "%", True, "command (% of rated signal) at hydraulic null"),
    Parameter("hysteresis_pct", "%", True, "input-side loop width, % of rated signal"),
    Parameter("threshold_pct", "%", True, "reversal dead band, % of rated signal (≤ hysteresis)"),
    Parameter("leakage_lpm", "l/min", True, "internal leakage at null (pilot flow excluded)"),
    Parameter("leakage_at_bar", "bar", True, "supply pressure of leakage_lpm"),
    Parameter("pilot_flow_lpm", "l/min", True, "constant pilot-stage flow to tank"),
    Parameter("flow_ratio_b", "1", False, "B-side flow gain relative to A"),
    Parameter("transition_pressure_bar", "bar", False, "laminar-turbulent transition p_tr"),
    Parameter("bulk_modulus_mpa", "MPa", False, "oil bulk modulus E", RigHydraulics),
    Parameter("line_volume_cm3", "cm3", False, "A and B line volume, flow circuit", RigHydraulics),
    Parameter("manifold_volume_cm3", "cm3", False, "A and B volume, closed ports", RigHydraulics),
    Parameter(
        "meter_dp_bar_at_100lpm", "bar", False, "flow meter drop at 100 l/min", RigHydraulics
    ),
    Parameter("meter_lag_ms", "ms", False, "flow meter time constant", RigHydraulics),
    Parameter("tank_meter_lag_ms", "ms", False, "tank return meter time constant", RigHydraulics),
)


@dataclass(frozen=True)
class Variable:
    """One FMU variable. ``type``: Real, Integer or Boolean (FMI 3: Float64, Int32,
    Boolean); ``role``: its C role (valve_fmu.h enum fmu_role); ``start``, ``min``,
    ``max`` as written in the model description (None: none)."""

    name: str
    type: str
    causality: str
    variability: str
    role: str
    unit: str | None
    description: str
    start: Any = None
    min: float | None = None
    max: float | None = None
    index: str = "0"  # the vm_param enum of a parameter


def sensor_text(sensor: Any, what: str) -> str:
    """``"p_A as the transducer emits it: 0…400 bar as 4…20 mA"``."""
    unit = "% of stroke" if what == "x_s" else sensor.unit
    low, high = (
        (sensor.low * 100, sensor.high * 100) if what == "x_s" else (sensor.low, sensor.high)
    )
    return (
        f"{what} as the rig's transducer emits it: {low:g}…{high:g} {unit} as "
        f"{sensor.signal.min:g}…{sensor.signal.max:g} {sensor.signal.unit}, saturated "
        f"(dropout: 0 {sensor.signal.unit})"
    )


def variables(
    valve: ValveParams,
    rig: RigHydraulics,
    signal: Any,
    sensors: dict[str, Any],
    step_us: float,
    supply_bar: float,
) -> list[Variable]:
    """The FMU's variables for ``valve`` on ``rig`` with the command ``signal`` (a
    :class:`~twin.io.SignalRange`) and the four signal outputs' ``sensors`` (keys
    ``x_s``, ``Q_a``, ``p_A``, ``p_B``); start values are the valve's parameters."""
    su = signal.unit
    zero_signal = float(signal.from_relative(0.0))
    out = [
        Variable("time", "Real", "independent", "continuous", "R_TIME", "s", "simulation time"),
        Variable(
            "u",
            "Real",
            "input",
            "continuous",
            "R_U",
            su,
            f"command signal into the valve, {signal.min:g}…{signal.max:g} {su} = −100…100 % "
            "(saturated)",
            zero_signal,
            signal.min,
            signal.max,
        ),
        Variable(
            "circuit",
            "Integer",
            "input",
            "discrete",
            "R_CIRCUIT",
            None,
            "manifold: " + ", ".join(f"{k} {v}" for k, v in CIRCUITS.items()),
            1,
            0,
            4,
        ),
        Variable(
            "supply_pressure_bar",
            "Real",
            "input",
            "continuous",
            "R_SUPPLY",
            "bar",
            f"rig supply pressure (saturated to 0…{SUPPLY_MAX_BAR:g} bar)",
            supply_bar,
            0.0,
            SUPPLY_MAX_BAR,
        ),
        Variable(
            "tank_pressure_bar",
            "Real",
            "input",
            "continuous",
            "R_TANK",
            "bar",
            f"rig tank pressure (saturated to 0…{TANK_MAX_BAR:g} bar)",
            0.0,
            0.0,
            TANK_MAX_BAR,
        ),
        Variable(
            "load",
            "Real",
            "input",
            "continuous",
            "R_LOAD",
            "1",
            "load restriction opening, 0 closed … 1 open (load circuit; saturated)",
            1.0,
            0.0,
            1.0,
        ),
        Variable(
            "fault_spool_stuck",
            "Boolean",
            "input",
            "discrete",
            "R_STUCK",
            None,
            "fault injection: the spool sticks where it is (no velocity) while true",
            False,
        ),
        Variable(
            "fault_sensor_dropout",
            "Integer",
            "input",
            "discrete",
            "R_DROPOUT",
            None,
            "fault injection: signal outputs that drop out to 0, a sum of "
            + ", ".join(f"{b} {n}" for n, b in DROPOUT_BITS.items()),
            0,
            0,
            15,
        ),
    ]
    outputs = [
        ("x_s", "R_X_S", "%", "spool position, % of stroke"),
        ("Q_a", "R_Q_A", "l/min", "flow through the meter A→B (flow and load circuits)"),
        ("Q_t", "R_Q_T", "l/min", "tank return flow, pilot flow included (tank-line meter)"),
        ("p_A", "R_P_A", "bar", "pressure in port A"),
        ("p_B", "R_P_B", "bar", "pressure in port B"),
        ("p_P", "R_P_P", "bar", "pressure in port P (the supply; tank when isolated)"),
        ("p_T", "R_P_T", "bar", "pressure in port T (the tank)"),
    ]
    for name, role, unit, text in outputs:
        out.append(Variable(name, "Real", "output", "continuous", role, unit, text))
    for name in ("x_s", "Q_a", "p_A", "p_B"):
        s = sensors[name]
        out.append(
            Variable(
                f"{name}_signal",
                "Real",
                "output",
                "continuous",
                f"R_{name.upper()}_SIGNAL",
                s.signal.unit,
                sensor_text(s, name),
            )
        )
    for p in PARAMETERS:
        r = p.range
        holder = valve if p.owner is ValveParams else rig
        out.append(
            Variable(
                p.name,
                "Real",
                "parameter",
                "tunable" if p.tunable else "fixed",
                "R_PARAM",
                p.unit,
                p.description,
                float(getattr(holder, p.name)),
                r.low,
                r.high,
                p.enum,
            )
        )
    out += [
        Variable(
            "step_us",
            "Real",
            "parameter",
            "fixed",
            "R_STEP_US",
            "us",
            "the twin's longest internal step: a doStep takes equal steps of at most this, "
            "ending on t + h (the spool's RK4 sub-steps within each for fast spools)",
            float(step_us),
            1.0,
            10000.0,
        ),
        Variable(
            "settle_s",
            "Real",
            "parameter",
            "fixed",
            "R_SETTLE_S",
            "s",
            "at initialisation the twin settles this long at the initial inputs",
            0.1,
            0.0,
            10.0,
        ),
    ]
    return out
