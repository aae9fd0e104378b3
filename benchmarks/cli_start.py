"""CLI start: how long a command takes from the shell to its answer, against numpy's import.

    python benchmarks/cli_start.py [--json] [--repeat N]

Each figure is the median wall time of ``--repeat`` (default 5) fresh processes, measured
in the same run as the reference ``python -c "import numpy"`` so that the ratios hold on a
busy or a quiet machine alike:

- ``bench --help``; ``bench history`` and ``bench valves`` (an empty runs folder, the
  catalogue); ``bench show RUN`` and ``bench history`` on a runs folder with one run when
  ``--with-run`` is given (it makes one twin run first, not timed).
- ``ratio``: each command's median over the reference's median (goals: ``--help`` ≤ 2,
  ``history`` ≤ 3).
- ``heavy``: which of numba, scipy, matplotlib, asammdf, dask, uvicorn, nidaqmx, can the
  command's process imported (``-X importtime``) — none, for these commands.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
HEAVY = ("numba", "scipy", "matplotlib", "asammdf", "dask", "uvicorn", "nidaqmx", "can")


def wall(argv: list[str], env: dict[str, str], repeat: int) -> float:
    """Median wall time of ``argv`` in a fresh process (s); a failing command is an error."""
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        r = subprocess.run(argv, capture_output=True, env=env, cwd=ROOT)
        times.append(time.perf_counter() - t0)
        if r.returncode != 0:
            raise SystemExit(f"{' '.join(argv)}: exit {r.returncode}\n{r.stderr.decode()[-800:]}")
    return statistics.median(times)


def heavy_imports(argv: list[str], env: dict[str, str]) -> list[str]:
    """The heavy top-level packages a command imports (``-X importtime`` of its process)."""
    r = subprocess.run([argv[0], "-X", "importtime", *argv[1:]], capture_output=True, env=env)
    names = {
        line.rsplit("|", 1)[-1].strip().split(".")[0]
        for line in r.stderr.decode().splitlines()
        if line.startswith("import time:")
    }
    return sorted(n for n in HEAVY if n in names)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--with-run", action="store_true", help="also time show/history with a run")
    a = ap.parse_args()
    py = sys.executable
    runs = Path(tempfile.mkdtemp(prefix="cli-start-"))
    env = {**os.environ, "BENCH_RUNS": str(runs)}
    env.pop("VALVEBENCH_DB", None)
    # as on a user's machine: Python keeps the modules' byte code (a session that sets
    # PYTHONDONTWRITEBYTECODE would compile every module of ours at every start)
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    bench = [py, "-m", "bench.cli"]
    commands = {
        "bench --help": [*bench, "--help"],
        "bench history": [*bench, "history", "--out", str(runs)],
        "bench valves": [*bench, "valves"],
    }
    if a.with_run:
        r = subprocess.run(
            [*bench, "run", "recipes/flow.yaml", "--no-ui", "--json", "--out", str(runs)],
            capture_output=True,
            cwd=ROOT,
            env=env,
        )
        run_id = json.loads(r.stdout)["run_id"]
        commands["bench history (1 run)"] = [*bench, "history", "--out", str(runs)]
        commands["bench show RUN"] = [*bench, "show", run_id, "--out", str(runs)]
    wall([py, "-c", "import numpy"], env, 1)  # the file cache warm for both
    for argv in commands.values():
        wall(argv, env, 1)  # and the byte code of every module the commands import
    numpy_s = wall([py, "-c", "import numpy"], env, a.repeat)
    rows = {}
    for name, argv in commands.items():
        s = wall(argv, env, a.repeat)
        rows[name] = {"median_s": s, "ratio": s / numpy_s, "heavy": heavy_imports(argv, env)}
    doc = {"repeat": a.repeat, "import_numpy_s": numpy_s, "commands": rows}
    if a.json:
        print(json.dumps(doc, indent=1))
        return
    print(f"python -c 'import numpy': {numpy_s * 1e3:.0f} ms (median of {a.repeat})")
    for name, r in rows.items():
        heavy = ", ".join(r["heavy"]) or "none"
        print(f"{name:24s} {r['median_s'] * 1e3:6.0f} ms  {r['ratio']:4.2f}x  heavy: {heavy}")


if __name__ == "__main__":
    main()
