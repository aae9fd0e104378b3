"""``bench uncertainty validate RUN``: a recorded run's GUM uncertainties (JCGM 100, as
the run stated them) validated by an adaptive Monte Carlo (JCGM 101 §7.9, §8) through
the same evaluations, from the run's own recordings and its recipe's transducers."""

from __future__ import annotations

import argparse
import time
from concurrent.futures import Executor, ProcessPoolExecutor
from typing import Any

from .common import EXIT_OK, add_bench, add_db, add_json, add_out, emit_json, out
from .records import open_run


def validate_run(
    record: Any,
    *,
    block: int,
    max_trials: int,
    digits: int,
    executor: Executor | None = None,
) -> dict[str, Any]:
    """Each step of ``record`` re-evaluated from its recordings: the GUM uncertainty
    (procedures.uncertainty, seeded by the step's index as the run was) and its Monte
    Carlo validation (procedures.montecarlo)."""
    from procedures import PROCEDURES
    from procedures.montecarlo import validate_step
    from procedures.uncertainty import prepared, step_uncertainty

    from ..recipe import load_recipe

    path = record.path / "recipe.yaml"
    valve = record.valve_path
    recipe = load_recipe(path, None if valve is None else str(valve))
    plans = recipe.plans()
    results: list[dict[str, Any]] = []
    trials = 0
    t0 = time.monotonic()
    for step in record.steps:
        proc = PROCEDURES.get(step.procedure)
        if proc is None or step.index >= len(plans):
            continue
        plan = plans[step.index]
        rate = plan.actions[0].sample_rate_hz  # for files that predate their own rate
        recs = record.recordings(step.index, rate)
        if len(recs) != len(plan.actions):
            continue
        res = proc.evaluate(recs, plan, recipe.info)
        rig = recipe.rig
        gum = step_uncertainty(
            proc,
            recs,
            plan,
            recipe.info,
            res.characteristics,
            rig.sensors,
            rig.command,
            seed=step.index,
            method=res.method_u,
            executor=executor,
        )
        state, errors = prepared(proc, recs, plan, recipe.info, rig.sensors, rig.command)
        for v in validate_step(
            state,
            errors,
            res.characteristics,
            gum,
            seed=1000 + step.index,
            block=block,
            max_trials=max_trials,
            digits=digits,
            executor=executor,
        ):
            results.append({"procedure": step.procedure, "step": step.name, **v.as_dict()})
            trials = max(trials, v.trials)
    return {
        "run_id": record.run_id,
        "method": "JCGM 101:2008 §7.9 adaptive Monte Carlo against the JCGM 100 GUM U (§8)",
        "block": block,
        "digits": digits,
        "trials": trials,
        "seconds": time.monotonic() - t0,
        "results": results,
    }


def cmd_validate(args: argparse.Namespace) -> int:
    record = open_run(args)
    with ProcessPoolExecutor(max(1, args.workers)) as pool:
        doc = validate_run(
            record,
            block=args.block,
            max_trials=args.max_trials,
            digits=args.digits,
            executor=pool if args.workers > 1 else None,
        )
    if args.json:
        emit_json(doc)
        return EXIT_OK
    from rich.table import Table

    t = Table(title=f"GUM U of run {doc['run_id']} against Monte Carlo (JCGM 101)")
    for c in ("procedure", "characteristic", "y ± U (GUM)", "MC interval", "δ", "trials", ""):
        t.add_column(c)
    for r in doc["results"]:
        t.add_row(
            r["procedure"],
            r["characteristic"],
            f"{r['value']:.6g} ± {r['gum_U']:.3g} (k = {r['gum_k']:.2f})",
            f"[{r['mc_low']:.6g}, {r['mc_high']:.6g}]" if r["mc_low"] is not None else "—",
            f"{r['delta']:.2g}",
            str(r["trials"]),
            "[green]validated[/]" if r["validated"] else "[red]not validated[/]",
        )
    out.print(t)
    return EXIT_OK


def register(sub: Any) -> None:
    p = sub.add_parser("uncertainty", help="the measurement uncertainty of recorded runs")
    usub = p.add_subparsers(dest="uncertainty_command", required=True)
    v = usub.add_parser(
        "validate",
        help="validate a run's GUM uncertainties by an adaptive Monte Carlo (JCGM 101)",
    )
    v.add_argument("run", help="run id (or its start), or a run directory")
    v.add_argument(
        "--block",
        type=int,
        default=1000,
        help="trials a block (default 1000; JCGM 101 suggests 10⁴, minutes an evaluation)",
    )
    v.add_argument(
        "--max-trials", type=int, default=100_000, help="at most this many (default 10⁵)"
    )
    v.add_argument(
        "--digits",
        type=int,
        choices=(1, 2),
        default=1,
        help="significant digits of u the tolerance δ is set from (default 1)",
    )
    v.add_argument("--workers", type=int, default=2, help="worker processes (default 2)")
    add_out(v)
    add_db(v)
    add_bench(v)
    add_json(v)
    v.set_defaults(func=cmd_validate)
