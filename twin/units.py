"""The SI factors the twin's state is kept in, without the kernel (no numba): pressures
in Pa, flows in m³/s. A value in bar times ``BAR`` is in Pa; one in l/min times ``LPM``
is in m³/s."""

from __future__ import annotations

#: one bar [Pa]
BAR = 1e5
#: one litre per minute [m³/s]
LPM = 1e-3 / 60.0
