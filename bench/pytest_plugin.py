"""pytest plugin: run recipes as tests (registered through the ``pytest11`` entry point).

    pytest recipes/acceptance.yaml                 # a recipe file is one test item
    pytest --bench-recipe recipes/                 # every recipe under a folder
    pytest --bench-device twin --bench-out runs/   # device (twin by default), records

or ``bench_recipes = recipes/`` in the ini file. A failed recipe prints its failed-checks
table. The ``bench_run`` fixture runs a recipe from a test and returns the RunResult.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from .outcome import Outcome
from .recipe import is_recipe, load_recipe


def pytest_addoption(parser: pytest.Parser) -> None:
    g = parser.getgroup("valvebench", "ValveBench recipes as tests")
    g.addoption(
        "--bench-recipe",
        action="append",
        default=[],
        metavar="PATH",
        help="a recipe file or a folder of recipes to run as tests",
    )
    g.addoption(
        "--bench-device",
        default="twin",
        choices=("twin", "can"),
        help="device the recipes run on (default: twin)",
    )
    g.addoption(
        "--bench-out",
        default=None,
        metavar="DIR",
        help="runs folder for the records (default: a temporary folder)",
    )
    parser.addini("bench_recipes", "recipe files or folders run as tests", type="args", default=[])


def pytest_configure(config: pytest.Config) -> None:
    """Recipes are test items only where asked for: files named on the command line, and
    the recipes in the folders of ``--bench-recipe`` / ``bench_recipes``."""
    chosen = {Path(a.split("::")[0]).resolve() for a in config.args}
    extra = list(config.getoption("--bench-recipe")) + list(config.getini("bench_recipes"))
    for p in extra:
        path = Path(p)
        files = [
            f for f in (sorted(path.glob("*.yaml")) if path.is_dir() else [path]) if is_recipe(f)
        ]
        chosen.update(f.resolve() for f in files)
        config.args.extend(str(f) for f in files)
    config._bench_recipes = chosen  # type: ignore[attr-defined]


def pytest_collect_file(parent: pytest.Collector, file_path: Path) -> pytest.Collector | None:
    chosen: set[Path] = getattr(parent.config, "_bench_recipes", set())
    if file_path.resolve() in chosen and is_recipe(file_path):
        return RecipeFile.from_parent(parent, path=file_path)
    return None


class RecipeFile(pytest.File):
    def collect(self):
        yield RecipeItem.from_parent(self, name=self.path.stem)


class RecipeFailed(Exception):
    def __init__(self, result: Any) -> None:
        super().__init__(result.status)
        self.result = result


def _runs_dir(config: pytest.Config) -> Path:
    out = config.getoption("--bench-out")
    if out:
        return Path(out)
    return config._tmp_path_factory.mktemp("bench-runs")  # type: ignore[attr-defined]


def run_recipe(config: pytest.Config, path: Path | str, **kw: Any) -> Any:
    from .runner import execute

    recipe = load_recipe(path, kw.pop("valve", None), kw.pop("twin_sets", None))
    return execute(
        recipe,
        kw.pop("device", config.getoption("--bench-device")),
        out=kw.pop("out", _runs_dir(config)),
        **kw,
    )


class RecipeItem(pytest.Item):
    def runtest(self) -> None:
        result = run_recipe(self.config, self.path)
        self.user_properties.append(("record_dir", result.record_dir))
        self.user_properties += check_properties(result)
        if result.status != Outcome.PASSED:
            raise RecipeFailed(result)

    def repr_failure(self, excinfo: pytest.ExceptionInfo[BaseException], style=None) -> str:
        if isinstance(excinfo.value, RecipeFailed):
            return failure_text(excinfo.value.result)
        return str(super().repr_failure(excinfo, style))

    def reportinfo(self):
        return self.path, None, f"recipe {self.path.name}"


def check_properties(result: Any) -> list[tuple[str, str]]:
    """Every check as a JUnit XML property, so a CI dashboard shows the figures:
    name ``<procedure>.<characteristic>``, value JSON ``{value, min, max, unit, passed}``."""
    import json

    from procedures import PROCEDURES

    props = []
    for step in result.steps:
        proc = PROCEDURES.get(step.procedure)
        for c in step.checks:
            d = proc.describe(c.name) if proc else None
            props.append(
                (
                    f"{step.procedure}.{c.name}",
                    json.dumps(
                        {
                            "value": c.value,
                            "min": c.limit.min,
                            "max": c.limit.max,
                            "unit": d.unit if d else "",
                            "passed": c.passed,
                        }
                    ),
                )
            )
    return props


def failure_text(result: Any) -> str:
    lines = [
        f"recipe run {result.run_id}: {result.status}"
        + (f" — {result.reason}" if result.reason else ""),
        f"record: {result.record_dir}",
    ]
    failed = result.failed_checks
    if failed:
        lines.append("")
        lines.append(f"{'characteristic':32s} {'value':>12s}  {'limit':20s}")
        for c in failed:
            v = "—" if c.value is None else f"{c.value:.4g}"
            note = f"  ({c.note})" if c.note else ""
            lines.append(f"{c.name:32s} {v:>12s}  {c.limit!s:20s}{note}")
    return "\n".join(lines)


@pytest.fixture
def bench_run(request: pytest.FixtureRequest):
    """``bench_run(path, **kw)`` runs a recipe and returns its RunResult."""

    def _run(path: Path | str, **kw: Any) -> Any:
        return run_recipe(request.config, path, **kw)

    return _run
