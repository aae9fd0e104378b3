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


class ValveClock:
    """Maps a valve's 0x1013 stamps onto the stream's time base (module docstring)."""

    def __init__(self, window_s: float = WINDOW_S) -> None:
        self.window_s = window_s
        self._last_raw: int | None = None
        self._valve_us = 0  # the unwrapped stamp of the last TPDO [µs]
        self._env: deque[tuple[float, float]] = deque()  # (s_k, d_k), d increasing
        self.offset_s = float("nan")  # the present lower envelope of d [s]
        self._last_t = float("-inf")

    def unwrap(self, raw: int) -> float:
        """The stamp ``raw`` [µs mod 2³²] as seconds of the valve's clock, continuous
        across the wrap (a stamp at most 35 min after the one before)."""
        raw = int(raw) % WRAP
        if self._last_raw is None:
            self._valve_us = raw
        else:
            step = (raw - self._last_raw) % WRAP
            if step >= WRAP // 2:  # earlier than the last: a reordered stamp
                step -= WRAP
            self._valve_us += step
        self._last_raw = raw
        return self._valve_us / 1e6

    def add(self, raw: int, sync_s: float) -> float:
        """The time [s, the stream's] of a TPDO stamped ``raw`` answering the SYNC sent at
        ``sync_s``: the stamp less the lower envelope of the offset (module docstring)."""
        v = self.unwrap(raw)
        d = v - sync_s
        env = self._env
        while env and env[-1][1] >= d:  # a monotonic deque: its head is the window's min
            env.pop()
        env.append((sync_s, d))
        while env[0][0] < sync_s - self.window_s:
            env.popleft()
        self.offset_s = env[0][1]
        # never before the TPDO before it: the envelope rising as a low offset leaves the
        # window must not reorder samples
        self._last_t = max(self._last_t, v - self.offset_s)
        return self._last_t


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
