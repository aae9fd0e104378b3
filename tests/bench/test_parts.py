"""The parts table: ordering codes → valve file, recipe and limits (``--part CODE``)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml
from conftest import ROOT, bench, short_flow_recipe

from bench.parts import load_parts

SHIPPED = {
    "4WRPEH 6 C3 B24L-2X/G24K0/A1M": "rexroth-4wrpeh6-24",
    "4wrpeh6c4b40p-2x/g24k0/a1m": "rexroth-4wrpeh6-40p",
    "4WS2EM 10-5X/45-C": "rexroth-4ws2em10-45c",
    "4WS2EM 10-5X/45-E": "rexroth-4ws2em10-45e",
    "D661-5628C": "moog-d661-20",
    "G771K200A": "moog-g771-38",
    "G773K200A": "moog-g773-38",
    "EX-SERVO-40": "example-servo-40",
    "EX-SERVO-40-T": "example-servo-40",
    "EX-PROP-24": "example-prop-24",
}


@pytest.mark.parametrize("code", SHIPPED)
def test_the_shipped_table_maps_catalogue_codes_to_their_valves(code):
    part = load_parts().match(code)
    assert part.valve_id == SHIPPED[code]
    assert part.recipe == (ROOT / "recipes/flow.yaml").resolve()


def test_a_part_gives_the_recipe_and_its_own_limits():
    r = bench("validate", "--part", "EX-SERVO-40-T", "--json")
    assert r.returncode == 0, r.stdout
    assert json.loads(r.stdout)["valve"] == "example-servo-40"
    from argparse import Namespace

    from bench.cli.runs import load

    def limits(code):
        args = Namespace(recipe=None, part=code, valve=None, twin_set=[], command="validate")
        return load(args).steps[0].limits["null_bias_pct"]

    assert (limits("EX-SERVO-40-T").min, limits("EX-SERVO-40-T").max) == (-0.5, 0.5)
    assert (limits("EX-SERVO-40").min, limits("EX-SERVO-40").max) == (-1.0, 1.0)


def test_an_unknown_code_is_exit_2_with_close_matches():
    r = bench("run", "--part", "G772K200A", "--no-ui", "--json")
    assert r.returncode == 2
    reason = json.loads(r.stdout)["reason"]
    assert "G772K200A" in reason and "G771K200A" in reason and "G773K200A" in reason
    r = bench("validate", "recipes/flow.yaml", "--part", "D661-5628C", "--valve", "x", "--json")
    assert r.returncode == 2 and "exclude" in json.loads(r.stdout)["reason"]
    r = bench("run", "--no-ui", "--json")
    assert r.returncode == 2 and "--part" in json.loads(r.stdout)["reason"]


def test_an_ambiguous_code_is_exit_2_naming_both_entries(tmp_path):
    doc = {
        "parts": 1,
        "entries": [
            {"name": "any D661", "glob": "D661*", "valve": "moog-d661-20"},
            {"name": "the 5628", "regex": "D661-5628C?", "valve": "moog-d661-20"},
        ],
    }
    (tmp_path / "parts.yaml").write_text(yaml.safe_dump(doc))
    r = bench(
        "validate", "--part", "D661-5628C", "--parts", tmp_path / "parts.yaml",
        "recipes/flow.yaml", "--json",
    )  # fmt: skip
    assert r.returncode == 2
    reason = json.loads(r.stdout)["reason"]
    assert "ambiguous" in reason and "any D661" in reason and "the 5628" in reason


def test_a_bad_table_names_file_line_and_key(tmp_path):
    bad = tmp_path / "parts.yaml"
    bad.write_text(
        "parts: 1\n"
        "entries:\n"
        "  - glob: 'A*'\n"
        "    regex: 'A.*'\n"
        "    valve: moog-d661-20\n"
        "  - regex: '(unclosed'\n"
        "    valve: moog-d661-20\n"
        "  - glob: 'B*'\n"
        "    vlave: moog-d661-20\n"
        "  - glob: 'C*'\n"
        "    valve: nowhere.yaml\n"
        "    examples: ['D1']\n"
        "  - glob: 'EX*'\n"
        "    valve: example-servo-40\n"
        "    recipe: ../flow-missing.yaml\n"
    )
    r = bench("validate", "--part", "A1", "--parts", bad, "--json")
    assert r.returncode == 2
    problems = {(p["line"], p["key"]) for p in json.loads(r.stdout)["problems"]}
    assert all(p["file"] == str(bad) for p in json.loads(r.stdout)["problems"])
    assert (3, "entries[0]") in problems
    assert (6, "entries[1].regex") in problems
    assert (9, "entries[2].vlave") in problems
    assert (8, "entries[2].valve") in problems  # missing required key: the entry's line
    assert (11, "entries[3].valve") in problems
    assert (12, "entries[3].examples[0]") in problems
    assert (15, "entries[4].recipe") in problems
    # a limit no step of the recipe produces points at the table too
    lim = tmp_path / "lim.yaml"
    lim.write_text(
        "parts: 1\nentries:\n  - glob: 'X'\n    valve: example-servo-40\n"
        f"    recipe: {ROOT / 'recipes/flow.yaml'}\n    limits:\n      nul_bias_pct: {{max: 1}}\n"
    )
    r = bench("validate", "--part", "X", "--parts", lim, "--json")
    assert r.returncode == 2
    (p,) = json.loads(r.stdout)["problems"]
    assert (p["line"], p["key"]) == (7, "entries[0].limits.nul_bias_pct")


def test_a_run_by_part_records_it_and_decides_on_the_parts_limits(tmp_path):
    recipe = short_flow_recipe(tmp_path)
    r = bench(
        "run", recipe, "--part", "EX-SERVO-40-T", "--no-ui", "--json", "--out", tmp_path / "runs",
        "--twin-set", "null_bias_pct=0.8",
    )  # fmt: skip
    assert r.returncode == 1, r.stdout[-2000:] + r.stderr[-2000:]
    res = json.loads(r.stdout)
    check = next(c for c in res["procedures"][0]["checks"] if c["name"] == "null_bias_pct")
    assert (check["min"], check["max"], check["passed"]) == (-0.5, 0.5, False)
    meta = json.loads((Path(res["record_dir"]) / "run.json").read_text())
    assert meta["part"] == "EX-SERVO-40-T" and meta["valve"] == "example-servo-40"


def test_a_parts_canopen_identity_is_checked_and_located(tmp_path):
    """``canopen:`` of an entry: UNSIGNED32 vendor id / product code (YAML hex), refused
    at its line and key otherwise; a good one is what a digital valve is checked against,
    with the table's file and line."""
    good = tmp_path / "parts.yaml"
    good.write_text(
        "parts: 1\nentries:\n  - glob: 'X*'\n    valve: example-servo-40\n"
        "    canopen: {vendor_id: 0x0000029A, product_code: 4711}\n"
    )
    part = load_parts(good).match("X1")
    want = part.expected_identity()
    assert (want["vendor_id"], want["product_code"]) == (0x29A, 4711)
    assert (want["file"], want["line"], want["part"]) == (str(good), 5, "X1")
    bad = tmp_path / "bad.yaml"
    bad.write_text(
        "parts: 1\nentries:\n  - glob: 'X*'\n    valve: example-servo-40\n"
        "    canopen:\n      vendor_id: -1\n      product_code: 0x1FFFFFFFF\n"
        "      prodcut: 1\n"
        "  - glob: 'Y*'\n    valve: example-servo-40\n    canopen: {}\n"
    )
    r = bench("validate", "--part", "X1", "--parts", bad, "--json")
    assert r.returncode == 2
    problems = {(p["line"], p["key"]) for p in json.loads(r.stdout)["problems"]}
    assert (6, "entries[0].canopen.vendor_id") in problems
    assert (7, "entries[0].canopen.product_code") in problems
    assert (8, "entries[0].canopen.prodcut") in problems
    assert (11, "entries[1].canopen") in problems
    # without canopen: the part states no identity (the valve file's is checked alone)
    assert load_parts().match("D661-5628C").expected_identity() == {}


def test_the_start_dialogs_part_reaches_the_device_as_part_does(tmp_path):
    """A part entered in the operator UI's start dialog (the ``start(…, part=CODE)`` the
    dialog calls) builds the device with that part's CANopen identity from the parts
    table — the same ``part_identity`` ``bench run --part CODE`` gives it — and another
    part of the table its own; nothing is opened (the identity is checked at open)."""
    from bench.cli import build_parser
    from bench.cli.runs import PartResolver, device_options, load
    from bench.runner import starter

    table = tmp_path / "parts.yaml"
    table.write_text(
        "parts: 1\nentries:\n  - glob: 'X*'\n    valve: example-servo-40\n"
        "    canopen: {vendor_id: 0x0000029A, product_code: 4711}\n"
        "  - glob: 'Y*'\n    valve: example-servo-40\n"
        "    canopen: {product_code: 0x0BADCAFE}\n"
    )
    rig = str(ROOT / "rigs" / "canopen-example.yaml")
    words = ["run", "recipes/flow.yaml", "--device", "canopen", "--no-ui", "--rig", rig,
             "--parts", str(table)]  # fmt: skip

    def cli(*more: str):
        args = build_parser().parse_args([*words, *more])
        return args, load(args)

    args, recipe = cli()  # no --part on the command line: the dialog chooses it
    parts = PartResolver(args)
    start = starter(
        recipe, "canopen", for_part=parts.recipe, identity_for_part=parts.identity,
        out=tmp_path / "runs", device_options=device_options(args),
    )  # fmt: skip

    class Quiet:
        critical = False

        def on_event(self, event):
            pass

    for code, want in (("X1", {"vendor_id": 0x29A, "product_code": 4711}),
                       ("Y2", {"product_code": 0x0BADCAFE})):  # fmt: skip
        by_flag, _ = cli("--part", code)
        handle = start("SN-1", "ada", Quiet(), part=code)
        try:
            got = handle.device.valve.part
            assert got == device_options(by_flag)["part_identity"]
            assert {k: got[k] for k in want} == want and got["part"] == code
            assert got["file"] == str(table)
        finally:
            handle.close()
    # without a part the dialog's run checks none (the command line gave none)
    handle = start("SN-1", "ada", Quiet())
    try:
        assert handle.device.valve.part == {}
    finally:
        handle.close()
