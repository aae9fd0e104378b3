"""The valve's clock on the bench's time base: each actual-value TPDO carries the
node's high-resolution time stamp (0x1013, µs modulo 2³²) of the instant its values
belong to; :class:`ValveClock` unwraps it and maps it onto the setpoint stream's time
(seconds from the DAQ's start), so the record dates each setpoint the valve held, and
each actual value, by the valve's own clock — not by when the bench sent the SYNC it
answered (docs/canopen.md, "Timing").

Definition. For TPDO k, stamped ``v_k`` [s, the valve's clock] in answer to the SYNC the
bench sent at ``s_k`` [s, the stream's time], ``d_k = v_k − s_k`` is the clocks' offset
plus the SYNC's way to the valve and any time the valve was late. Its lower envelope,
the minimum over a trailing window of :data:`WINDOW_S`, is the offset plus the shortest
way: a valve (or a served twin) that stalls raises ``d_k`` for the SYNCs it answers late
and leaves the envelope where it was. The TPDO's time is ``v_k − min d``: the SYNC's own
time when the valve answered at once, later by as much as the valve was late. The window
follows a drift of the two clocks (100 ppm moves the offset 0.2 ms in 2 s).
"""

from __future__ import annotations

from collections import deque

#: the trailing window of the offset's lower envelope [s]: longer than any stall it must
#: see through (the host's 100 ms), short against a clock drift
WINDOW_S = 2.0
#: the stamp's modulus [µs]
WRAP = 1 << 32


class LowerEnvelope:
    """The minimum of ``d`` over a trailing window of ``window_s`` of ``x`` (a
    monotonic deque: each :meth:`add` is O(1) amortised)."""

    def __init__(self, window_s: float = WINDOW_S) -> None:
        self.window_s = window_s
        self._env: deque[tuple[float, float]] = deque()  # (x, d), d increasing
        self.value = float("nan")

    def add(self, x: float, d: float) -> float:
        """The window's minimum with ``d`` (at ``x``) added."""
        env = self._env
        while env and env[-1][1] >= d:
            env.pop()
        env.append((x, d))
        while env[0][0] < x - self.window_s:
            env.popleft()
        self.value = env[0][1]
        return self.value


class Stamps:
    """A 0x1013 stamp (µs modulo 2³²) unwrapped into seconds of its clock."""

    def __init__(self) -> None:
        self._last_raw: int | None = None
        self._us = 0  # the unwrapped stamp of the last one [µs]

    def unwrap(self, raw: int) -> float:
        """The stamp ``raw`` [µs mod 2³²] as seconds of its clock, continuous across the
        wrap (a stamp at most 35 min after the one before)."""
        raw = int(raw) % WRAP
        if self._last_raw is None:
            self._us = raw
        else:
            step = (raw - self._last_raw) % WRAP
            if step >= WRAP // 2:  # earlier than the last: a reordered stamp
                step -= WRAP
            self._us += step
        self._last_raw = raw
        return self._us / 1e6


class ValveClock(Stamps):
    """Maps a valve's 0x1013 stamps onto the stream's time base (module docstring)."""

    def __init__(self, window_s: float = WINDOW_S) -> None:
        super().__init__()
        self._envelope = LowerEnvelope(window_s)
        self._last_t = float("-inf")

    @property
    def offset_s(self) -> float:
        """The present lower envelope of d [s] (NaN before the first stamp)."""
        return self._envelope.value

    def add(self, raw: int, sync_s: float) -> float:
        """The time [s, the stream's] of a TPDO stamped ``raw`` answering the SYNC sent at
        ``sync_s``: the stamp less the lower envelope of the offset (module docstring)."""
        v = self.unwrap(raw)
        offset = self._envelope.add(sync_s, v - sync_s)
        # never before the TPDO before it: the envelope rising as a low offset leaves the
        # window must not reorder samples
        self._last_t = max(self._last_t, v - offset)
        return self._last_t


class MasterClock(Stamps):
    """The master's 0x1013 stamps on a node's setpoints, on the node's clock: for the
    frame stamped ``m_k`` [s, the master's clock] that the node got to at ``a_k`` [s,
    its own], ``a_k − m_k`` is the clocks' offset plus the frame's way and any time
    the node's thread was late; its lower envelope over :data:`WINDOW_S` is the offset
    plus the shortest way, and the send is ``m_k`` plus that envelope — the instant the
    frame could have been on the node at the earliest, whenever the node got to it.
    (The valve's clock is the mirror image: its stamp comes after the bench's event.)"""

    def __init__(self, window_s: float = WINDOW_S) -> None:
        super().__init__()
        self._envelope = LowerEnvelope(window_s)

    def add(self, raw: int, arrived_s: float) -> float:
        """The node's time [s] of the send of a frame stamped ``raw`` that it got to at
        ``arrived_s`` (module docstring of :class:`MasterClock`)."""
        m = self.unwrap(raw)
        return m + self._envelope.add(arrived_s, arrived_s - m)


#: how far ahead of the oldest unanswered SYNC a TPDO's setpoint is looked for [SYNCs]
PAIR_LOOKAHEAD = 64


def answered_sync(
    pending: deque[tuple[float, int, float]], held: int | None
) -> tuple[tuple[float, int, float], int] | None:
    """The SYNC a TPDO answers, taken from ``pending`` (the SYNCs sent and not answered
    yet, oldest first: their send time [s], the setpoint sent with them [counts] and
    that setpoint's send time [s]):
    the oldest — the TPDOs answer the SYNCs in order — unless the setpoint the TPDO says
    the valve held (``held``; None: not mapped) is not that SYNC's but a later one's
    (within :data:`PAIR_LOOKAHEAD`): the answers to the SYNCs before it were lost (or
    never sent) and those SYNCs are dropped. A late answer is told from a lost one
    this way, which neither the valve's stamp (late is late) nor a count can do.
    (the SYNC's entry, how many were dropped before it); None when nothing is
    pending."""
    if not pending:
        return None
    dropped = 0
    if held is not None and pending[0][1] != held:
        for j in range(1, min(len(pending), PAIR_LOOKAHEAD)):
            if pending[j][1] == held:
                for _ in range(j):
                    pending.popleft()
                dropped = j
                break
    return pending.popleft(), dropped
