"""The twin's sensor noise (core/sensors.py SensorBank, as devices/twin.py uses it)."""

from __future__ import annotations

import numpy as np

from core.channels import SENSED
from core.sensors import SensorBank
from devices.rig import default_sensors


def test_noise_does_not_depend_on_the_blocks_a_record_is_measured_in():
    """A paced twin measures 1 ms at a time (more when it catches up), an unpaced one in
    its chunks: the same seed gives the same record either way (the draws go sample by
    sample), so the served and the embedded twin read the same noise."""
    sensors = default_sensors()
    bank = SensorBank([sensors[name] for name in SENSED])
    true = np.linspace(0.0, 1.0, len(SENSED) * 100).reshape(len(SENSED), 100)
    whole = bank.measure(true, np.random.default_rng(3))
    rng = np.random.default_rng(3)
    parts = [bank.measure(true[:, a:b], rng) for a, b in ((0, 7), (7, 60), (60, 100))]
    assert np.array_equal(whole, np.hstack(parts))
