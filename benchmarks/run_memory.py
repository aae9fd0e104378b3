"""Memory and disk of one run against the length of its plan.

The default flow recipe (one 2 × 20 s triangle at 1 kHz) at 1×, 10× and 100× its
ramp time, each in a fresh process: peak resident memory (ru_maxrss), the record on
disk, wall time. A plan's memory is bounded by its largest acquisition (held while it is
evaluated), which :mod:`bench.budget` caps before a run starts.

    python benchmarks/run_memory.py --json [--scales 1 10 100]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

CHILD = textwrap.dedent(
    """
    import json, resource, sys
    from bench.cli import main
    code = main(["run", sys.argv[1], "--no-ui", "--out", sys.argv[2], "--json"])
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    print(json.dumps({"exit": code, "maxrss_kb": peak}), file=sys.stderr)
    """
)


def measure(scale: float, work: Path) -> dict:
    recipe = work / f"flow-{scale:g}x.yaml"
    recipe.write_text(
        (ROOT / "recipes" / "flow.yaml")
        .read_text()
        .replace("ramp_time_s: 20", f"ramp_time_s: {20 * scale:g}")
    )
    runs = work / f"runs-{scale:g}"
    t0 = time.perf_counter()
    r = subprocess.run(
        [sys.executable, "-c", CHILD, str(recipe), str(runs)],
        capture_output=True,
        text=True,
        cwd=ROOT,
    )
    wall = time.perf_counter() - t0
    stats = json.loads(r.stderr.strip().splitlines()[-1])
    record = sum(p.stat().st_size for p in runs.rglob("*") if p.is_file())
    return {
        "scale": scale,
        "simulated_s": 40 * scale,
        "samples": int(40_000 * scale) + 1,
        "exit": stats["exit"],
        "peak_rss_mb": stats["maxrss_kb"] / 1024,
        "record_mb": record / 1e6,
        "wall_s": wall,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scales", type=float, nargs="+", default=[1, 10, 100])
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        rows = [measure(s, Path(tmp)) for s in args.scales]
    base = rows[0]["peak_rss_mb"]
    for r in rows:
        r["rss_over_1x"] = r["peak_rss_mb"] / base
    if args.json:
        print(json.dumps({"runs": rows}, indent=1))
    else:
        for r in rows:
            print(
                f"{r['scale']:>5g}×  {r['samples']:>9,} samples  peak RSS "
                f"{r['peak_rss_mb']:7.1f} MB ({r['rss_over_1x']:.2f}×)  record "
                f"{r['record_mb']:7.1f} MB  {r['wall_s']:6.1f} s"
            )


if __name__ == "__main__":
    main()
