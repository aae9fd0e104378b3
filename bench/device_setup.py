"""Build the device a run uses from a recipe and the command line: a lookup in the
device registry (:mod:`devices.registry`) and its kind's builder."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

from devices.protocols import Device
from devices.registry import DeviceOptions, kind
from twin.params import ValveParams

from .recipe import Recipe


def twin_params(recipe: Recipe) -> ValveParams:
    """The catalogue twin with the recipe's ``twin:`` block and ``--twin-set`` applied."""
    from devices.twin import catalogue_params

    return catalogue_params(recipe)


def make_device(
    recipe: Recipe,
    kind_name: str = "twin",
    realtime: bool = False,
    options: DeviceOptions | Mapping[str, Any] | None = None,
) -> Device:
    """The device of a run on the kind named ``kind_name`` (or an alias): ``options``
    typed, or the flat mapping of ``bench.runner`` (the CLI's CAN settings beside
    ``rig``, ``nidaq_grpc`` and ``twin``: other twin parameters than the recipe's valve
    implies, e.g. a fitted valve's). ValueError naming the kinds for an unknown one."""
    if not isinstance(options, DeviceOptions):
        options = DeviceOptions.of(options, realtime)
    elif realtime and not options.realtime:
        options = dataclasses.replace(options, realtime=True)
    return kind(kind_name).build(recipe, options)
