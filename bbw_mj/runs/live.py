"""``--realtime``: a loop sink that paces simulated time to the wall clock (docs/live.md).

:class:`Pacer` stands before the log in the sinks: before a chunk of samples (the
compiled loop's, :data:`bbw_mj.loop.simulate.CHUNK_SAMPLES`; every :data:`PACE_S` of
simulated time in the Python loop) goes to the log and the live stream, it sleeps until
the wall time since the first chunk reaches the chunk's last sample time (the clock
starts at the first chunk, so the loop's compilation is not lag).  It records the lag,
wall − simulated time, at each of those points: the sleep's overshoot where it slept,
and where the simulation was slower than real time ("late") what it fell behind, which
no pacing can mend.  ``--realtime`` works with or without ``--live``.
"""

from __future__ import annotations

import time

import numpy as np

#: s of simulated time between two pacing points in the Python (per-sample) loop.
PACE_S = 0.05


class Pacer:
    """Sleeps so that no sample reaches the sinks after it before its simulated time."""

    def __init__(self, clock=time.perf_counter, sleep=time.sleep):
        self._clock, self._sleep = clock, sleep
        self.lags: list[float] = []      # s, wall − simulated time at each pacing point
        self.simulated = 0.0             # s, the last paced sample's time
        self.late = 0                    # pacing points reached after their time (no sleep)

    def start(self, info: dict) -> None:
        self.period = info["control_period"]
        self.every = max(1, round(PACE_S / self.period))
        self.lags, self.simulated, self.late = [], 0.0, 0
        self.t0 = None

    def _pace(self, t: float) -> None:
        if self.t0 is None:                # the clock starts with the first chunk (after
            self.t0 = self._clock() - t    # the loop's compilation and set-up): lag 0
        ahead = t - (self._clock() - self.t0)
        if ahead > 0:
            self._sleep(ahead)
        elif self.lags:
            self.late += 1
        self.lags.append(self._clock() - self.t0 - t)
        self.simulated = t

    def sample(self, index: int, values: dict, terms: dict) -> None:
        if index % self.every == 0:
            self._pace(index * self.period)

    def samples(self, start: int, rows, terms, terms_of) -> None:
        if len(rows):
            self._pace((start + len(rows) - 1) * self.period)

    def finish(self, status: str, message: str = "") -> None:
        pass

    def stats(self) -> dict:
        """p50/p99/max of |lag| (s), the pacing points, how many were late (the
        simulation behind the wall clock there) and the real-time factor (simulated /
        wall time at the last point; below 1: the simulation could not keep up)."""
        lag = np.abs(np.asarray(self.lags, dtype=float))
        if not len(lag):
            return {"points": 0}
        wall = self.simulated + self.lags[-1]       # s, at the last pacing point
        return {"points": len(lag), "late": self.late, "p50_s": float(np.percentile(lag, 50)),
                "p99_s": float(np.percentile(lag, 99)), "max_s": float(lag.max()),
                "realtime_factor": self.simulated / wall if wall > 0 else 1.0}

    def report(self) -> str:
        """One line: the pacing jitter (ms) and the real-time factor."""
        s = self.stats()
        if not s["points"]:
            return "realtime: no sample paced"
        return (f"|wall − simulated time| at {s['points']} chunk ends: p50 "
                f"{s['p50_s'] * 1e3:.2f} ms, p99 {s['p99_s'] * 1e3:.2f} ms, max "
                f"{s['max_s'] * 1e3:.2f} ms; {s['late']} late; simulated/wall "
                f"{s['realtime_factor']:.3f}")
