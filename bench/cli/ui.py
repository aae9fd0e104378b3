"""``bench ui``: pick a recipe or a past run in the terminal UI."""

from __future__ import annotations

import argparse
from typing import Any

from .common import EXIT_OK, add_db, add_out
from .records import cmd_show, index_rows
from .runs import run_with_ui


def cmd_ui(args: argparse.Namespace) -> int:
    from pathlib import Path

    from core.yamlspec import SpecError, load

    from ..budget import DEFAULT_MAX_DURATION_S
    from ..recipe import is_recipe, load_recipe
    from ..record import runs_dir
    from ..ui.picker import Picker

    recipes = []
    for p in filter(is_recipe, sorted(Path(args.recipes).glob("*.yaml"))):
        try:
            name = str(load(p).data.get("name", ""))
        except SpecError as e:
            name = f"(invalid: {e.problems[0].message})"
        recipes.append((p, name))
    root = runs_dir(args.out)
    runs = index_rows(root, args)
    choice = Picker(recipes, runs).run()
    if choice is None:
        return EXIT_OK
    kind, what = choice
    if kind == "run":
        args.run = what["dir"]
        return cmd_show(args)
    args.recipe, args.valve, args.twin_set = str(what), None, []
    args.device, args.realtime, args.serial, args.operator = "twin", False, "", ""
    args.yes, args.json, args.can_option, args.bench = True, False, [], None
    args.can_interface = args.can_channel = None
    args.max_duration_s = DEFAULT_MAX_DURATION_S
    return run_with_ui(args, load_recipe(args.recipe))


def register(sub: Any) -> None:
    u = sub.add_parser("ui", help="pick a recipe or a past run in the terminal UI")
    u.add_argument("--recipes", default="recipes", help="folder of recipes")
    add_out(u)
    add_db(u)
    u.set_defaults(func=cmd_ui)
