"""Campaign throughput on Dask: members per second at 1 and 2 local workers for a
flow-only and a full-sequence recipe, the speed-up, and the overhead per member
(scheduling, serialisation, result writing) against the member's own compute time.

    python benchmarks/campaign_speed.py --json [--members 24]

``overhead_per_member_s`` = the steady interval between completions × workers − the
median member compute time (the ``wall_s`` each member row records); the cluster's start
and the final writing are excluded (the interval runs from the first completion to the
last).
"""

from __future__ import annotations

import argparse
import json
import tempfile
import textwrap
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

RECIPES = {"flow": ROOT / "recipes" / "flow.yaml", "full": ROOT / "recipes" / "acceptance.yaml"}


def measure(kind: str, members: int, workers: int, work: Path) -> dict:
    from bench.campaign.engine import CampaignRun
    from bench.campaign.spec import load_campaign

    path = work / f"{kind}-{workers}.yaml"
    path.write_text(
        textwrap.dedent(
            f"""\
            campaign: 1
            name: speed {kind}
            recipe: {RECIPES[kind]}
            count: {members}
            seed: 1
            vary:
              hysteresis_pct: {{uniform: [0.1, 0.6]}}
            """
        )
    )
    times: list[float] = []
    engine = CampaignRun(
        load_campaign(path),
        work / "runs",
        workers=workers,
        on_progress=lambda p: times.append(time.monotonic()),
    )
    t0 = time.monotonic()
    summary = engine.run()
    total = time.monotonic() - t0
    import pyarrow.parquet as pq

    rows = pq.read_table(Path(summary["record_dir"]) / "members.parquet").to_pydict()
    compute = float(np.median(rows["wall_s"]))  # the first members also load numba's cache
    # from the first completion to the last, scaled to all members: the steady rate
    run_s = (times[-1] - times[0]) * members / max(len(times) - 1, 1)
    per_member = run_s * workers / members
    return {
        "recipe": kind,
        "workers": workers,
        "members": members,
        "total_s": total,
        "members_per_s": members / run_s,
        "member_compute_s": compute,
        "overhead_per_member_s": per_member - compute,
        "overhead_pct": (per_member - compute) / compute * 100,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--members", type=int, default=24)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    out = []
    with tempfile.TemporaryDirectory() as tmp:
        for kind in ("flow", "full"):
            rows = [measure(kind, args.members, w, Path(tmp)) for w in (1, 2)]
            rows[1]["speedup"] = rows[1]["members_per_s"] / rows[0]["members_per_s"]
            out += rows
    if args.json:
        print(json.dumps({"runs": out}, indent=1))
    else:
        for r in out:
            print(
                f"{r['recipe']:5s} {r['workers']} worker(s): {r['members_per_s']:.2f} members/s, "
                f"member {r['member_compute_s']:.2f} s, overhead {r['overhead_pct']:.1f} %"
                + (f", speed-up {r['speedup']:.2f}" if "speedup" in r else "")
            )


if __name__ == "__main__":
    main()
