"""What a person reads at 80 columns: every option explained, tables that keep ids whole."""

from __future__ import annotations

import argparse

from bench.cli import build_parser


def _options_without_help(p: argparse.ArgumentParser, path: str):
    for a in p._actions:
        if isinstance(a, argparse._SubParsersAction):
            for name, sp in a.choices.items():
                yield from _options_without_help(sp, f"{path} {name}")
        elif a.option_strings and not isinstance(a, argparse._HelpAction) and not a.help:
            yield path, "/".join(a.option_strings)


def test_every_option_has_help():
    assert list(_options_without_help(build_parser(), "bench")) == []
