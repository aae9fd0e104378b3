"""The measurement uncertainty's cost: the acceptance recipe (recipes/acceptance.yaml) is
acquired once on the embedded twin (noise on, the default bench's transducers), then
every step's GUM uncertainty (procedures.uncertainty: two evaluations a transducer
error, ten for the repeatability) is timed on those recordings — the time a run spends
on its uncertainties, beside the time the evaluation itself takes. ``uncertainty_s``: on
a caller-owned pool of two worker processes; ``single_process_s``: the same evaluations
in this process alone, as a run computes them, and the ratio.

    python benchmarks/uncertainty_speed.py --json [--repeat 3]
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from concurrent.futures import Executor, ProcessPoolExecutor
from pathlib import Path

from bench.recipe import load_recipe
from devices.rig import RigProfile
from devices.twin import TwinDevice
from procedures import PROCEDURES
from procedures.base import acquire, with_defaults
from procedures.uncertainty import step_uncertainty
from twin.catalogue import from_catalogue

ROOT = Path(__file__).resolve().parents[1]


def acquire_recipe(recipe_path: Path) -> tuple[object, list[tuple[str, object, list]]]:
    recipe = load_recipe(recipe_path)
    valve = from_catalogue(recipe.valve.id)
    steps = []
    with TwinDevice(valve, RigProfile(noise=True, seed=1)) as d:
        for st in recipe.steps:
            proc = PROCEDURES[st.procedure]
            plan = proc.plan(
                with_defaults(st.params, proc.params), recipe.info, st.supply_pressure_bar
            )
            recs = acquire(plan, d)
            steps.append((st.procedure, plan, recs))
    return recipe, steps


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--recipe", default=str(ROOT / "recipes" / "acceptance.yaml"))
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    recipe, steps = acquire_recipe(Path(args.recipe))
    rig = RigProfile()
    per_step: dict[str, list[float]] = {}
    evaluation: dict[str, float] = {}
    trials: dict[str, int] = {}

    def once(executor: Executor | None) -> float:
        total = 0.0
        for i, (name, plan, recs) in enumerate(steps):
            proc = PROCEDURES[name]
            t0 = time.perf_counter()
            res = proc.evaluate(recs, plan, recipe.info)
            evaluation[name] = time.perf_counter() - t0
            t0 = time.perf_counter()
            u = step_uncertainty(
                proc,
                recs,
                plan,
                recipe.info,
                res.characteristics,
                rig.sensors,
                rig.command,
                seed=i,
                method=res.method_u,
                executor=executor,
            )
            dt = time.perf_counter() - t0
            if executor is not None:
                per_step.setdefault(name, []).append(dt)
            trials[name] = u.trials
            total += dt
        return total

    with ProcessPoolExecutor(2) as pool:
        totals = [once(pool) for _ in range(args.repeat)]
    single = [once(None) for _ in range(args.repeat)]
    doc = {
        "recipe": str(args.recipe),
        "uncertainty_s": statistics.median(totals),
        "uncertainty_s_all": totals,
        "single_process_s": statistics.median(single),
        "speedup": statistics.median(single) / statistics.median(totals),
        "per_step_s": {k: statistics.median(v) for k, v in per_step.items()},
        "evaluation_s": evaluation,
        "trials": trials,
        "ratio_to_evaluation": statistics.median(totals) / max(sum(evaluation.values()), 1e-9),
    }
    if args.json:
        print(json.dumps(doc, indent=1))
    else:
        for k, v in doc.items():
            print(f"{k}: {v}")


if __name__ == "__main__":
    main()
