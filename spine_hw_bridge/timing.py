"""Time on the serial link, ROS-free: the MCU's clock unwrapped and the loop latency of the
set-points (samples, percentiles, the MCU playout's arrival ages). The encoder velocity
filter over MCU sample times is :class:`spine_control.core.filters.VelocityFilter`."""

from __future__ import annotations

import collections
import math
import threading
import time

import numpy as np

from spine_control.core.stamps import NS_PER_S

SEQ_MODULUS = 1 << 16
"""Host and MCU sequence numbers are u16 and wrap (protocol §5)."""
LATENCY_WINDOW = 20_000
"""Loop-latency samples kept for the percentiles on /diagnostics (20 s at 1 kHz)."""
RECENT_LATENCY_S = 1.0
"""``loop_latency`` is the p90 of the samples of this much stamp time before the newest
STATE, s."""
RECENT_LATENCY_CAPACITY = 4096
"""Samples kept for ``loop_latency``: at most one per STATE, so this holds more than
:data:`RECENT_LATENCY_S` at the protocol's 2000 Hz maximum STATE rate."""
PENDING_SETPOINTS = 256
"""Stamped SETPOINTs remembered until a STATE reports them applied (256 ms at 1 kHz, far
beyond the MCU watchdog); a longer-unconfirmed one is forgotten without a sample."""
AGE_WINDOW = 1000
"""SETPOINT_AT arrival ages the playout is computed from (the newest; 1 s at 1 kHz)."""
MAX_PLAYOUT_S = 0.1
"""Longest command playout the bridge asks of the MCU, s (the controller's longest horizon)."""
PLAYOUT_DECREASE_S = 1.0
"""The playout is lowered by at most one STATE period per this long, s (raised by one per
update)."""
U32_MODULUS = 1 << 32
"""The wire's µs timestamps are u32 and wrap (every 71.6 min)."""


def host_time_us() -> int:
    """Host steady clock, µs, modulo 2³² (the HEARTBEAT timestamp)."""
    return (time.monotonic_ns() // 1000) % U32_MODULUS


class McuClock:
    """The MCU's STATE timestamps (µs modulo 2³²) as one continuous time, µs from 0.

    Unwraps the 32-bit counter (it wraps every 71.6 min). :meth:`restart` (a new link: the
    MCU may have been reset and restarted its clock at 0) makes the next timestamp continue
    1 µs after the last time handed out, so the time never runs backwards or repeats; a
    timestamp that went backwards on the same link (more than half the counter range ahead
    counts as backwards) also advances by 1 µs only.
    """

    def __init__(self) -> None:
        self._last_raw: int | None = None
        self._time_us = -1

    def restart(self) -> None:
        """The next timestamp comes from a new link (or a reset MCU)."""
        self._last_raw = None

    def update(self, raw_us: int) -> int:
        """Account for the STATE timestamp ``raw_us`` (µs mod 2³²); return its time, µs."""
        if self._last_raw is None:
            delta = 1
        else:
            delta = (raw_us - self._last_raw) % U32_MODULUS
            if delta == 0 or delta >= U32_MODULUS // 2:
                delta = 1
        self._last_raw = raw_us
        self._time_us += delta
        return self._time_us


class LoopLatency:
    """State → application latency of the stamped set-points, as the host can measure it.

    :meth:`sent` remembers the stamp of the state a SETPOINT answers under the SETPOINT's
    host sequence number; :meth:`applied` takes each STATE's ``last_setpoint_seq``: the
    first STATE that reports a remembered SETPOINT gives the sample ``state stamp − command
    stamp``, s, an upper bound on the true latency by at most one STATE period (module
    docstring, "Latency"). Remembered SETPOINTs older than the reported one were superseded
    before any STATE reported them and are forgotten; at most :data:`PENDING_SETPOINTS` are
    remembered (the oldest forgotten first), so memory is bounded and sequence numbers that
    wrapped (u16) never match a stale entry for long.

    Thread-safe: the executor calls :meth:`sent` (under the link's transmit lock, before the
    write, so a STATE can never report a SETPOINT not remembered yet), the reader thread
    :meth:`applied`, the executor the read-outs.
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._pending: collections.deque[tuple[int, int, int, int]] = collections.deque(
            maxlen=PENDING_SETPOINTS)
        self._ages_us: collections.deque[int] = collections.deque(maxlen=AGE_WINDOW)
        self._samples: collections.deque[float] = collections.deque(maxlen=LATENCY_WINDOW)
        self._recent: collections.deque[tuple[int, float]] = collections.deque(
            maxlen=RECENT_LATENCY_CAPACITY)
        self._newest_stamp_ns = 0

    def clear(self) -> None:
        """Forget the remembered SETPOINTs (a new link, a new activation); samples stay."""
        with self._lock:
            self._pending.clear()

    def sent(self, seq: int, stamp_ns: int, release_us: int = -1, state_mcu_us: int = 0) -> None:
        """A SETPOINT with host sequence number ``seq`` answering the state stamped
        ``stamp_ns`` (ns, > 0) is about to be written; for a SETPOINT_AT also its release
        time and the MCU time of that state (µs, u32)."""
        with self._lock:
            self._pending.append((seq, stamp_ns, release_us, state_mcu_us))

    def applied(self, seq: int, stamp_ns: int, slack_us: int = 0) -> float | None:
        """A STATE published with stamp ``stamp_ns`` (ns) reports SETPOINT ``seq`` as the
        last one applied (with ``setpoint_slack_us``); returns the new sample, s, or None.

        A SETPOINT_AT's sample is exact, from MCU times: it acted at its release time, or on
        arrival (release − slack) when it came late; its arrival age (arrival − the state's
        MCU time) is kept for :meth:`playout_us`."""
        with self._lock:
            self._newest_stamp_ns = stamp_ns
            pending = self._pending
            while pending:
                oldest, command_ns, release_us, state_mcu_us = pending[0]
                behind = (seq - oldest) % SEQ_MODULUS
                if behind >= SEQ_MODULUS // 2:
                    return None  # the oldest remembered one is newer: not applied yet
                pending.popleft()
                if behind == 0:
                    if release_us >= 0:
                        acted_us = (release_us - min(slack_us, 0) - state_mcu_us) % (1 << 32)
                        self._ages_us.append((release_us - slack_us - state_mcu_us) % (1 << 32))
                        latency_s = acted_us * 1e-6
                    else:
                        latency_s = (stamp_ns - command_ns) / NS_PER_S
                    self._samples.append(latency_s)
                    self._recent.append((stamp_ns, latency_s))
                    return latency_s
            return None

    def playout_us(self, period_us: int) -> int:
        """The release delay that makes 90 % of the recent SETPOINT_ATs arrive in time: the
        90th percentile of their arrival ages, rounded up to whole periods, at most
        :data:`MAX_PLAYOUT_S`; 0 (act on arrival) before any."""
        with self._lock:
            ages = sorted(self._ages_us)
        if not ages:
            return 0
        p90 = ages[min(len(ages) - 1, int(0.9 * len(ages)))]
        return min(-(-p90 // period_us) * period_us, round(MAX_PLAYOUT_S * 1e6))

    def recent_p90(self) -> float | None:
        """90th percentile of the samples taken within :data:`RECENT_LATENCY_S` of stamp
        time before the newest STATE, s (None without one)."""
        with self._lock:  # copy only: the reader thread waits for this lock
            since = self._newest_stamp_ns - round(RECENT_LATENCY_S * NS_PER_S)
            samples = list(self._recent)
        recent = sorted(value for stamp, value in samples if stamp > since)
        if not recent:
            return None
        return recent[min(len(recent) - 1, int(0.9 * len(recent)))]

    def summary(self) -> dict[str, float | int]:
        """``latency_p50_ms``, ``latency_p99_ms``, ``latency_max_ms`` over the last
        :data:`LATENCY_WINDOW` samples (NaN before any) and ``latency_samples``."""
        with self._lock:
            samples = list(self._samples)
        values = np.array(samples, dtype=float) * 1e3
        if not values.size:
            nan = math.nan
            return {'latency_p50_ms': nan, 'latency_p99_ms': nan, 'latency_max_ms': nan,
                    'latency_samples': 0}
        p50, p99 = np.percentile(values, (50.0, 99.0))
        return {'latency_p50_ms': float(p50), 'latency_p99_ms': float(p99),
                'latency_max_ms': float(values.max()), 'latency_samples': int(values.size)}


class PlayoutStep:
    """The playout the bridge asks of the MCU, moved toward its target (the 90th percentile
    of the arrival ages, :meth:`LoopLatency.playout_us`) one STATE period at a time: up at
    every update, down at most once per :data:`PLAYOUT_DECREASE_S`. Each change moves the
    time the commands in flight act at, a disturbance to the prediction; a host stall that
    pushes the arrival ages up for a moment must not jump the playout by many periods (in
    real time at 1 kHz a jump from 4 to 13 ms threw the π/3 wave into the stops). The first
    playout is taken whole: until then every command acted on arrival, too early for the
    prediction over a long latency (at 20 ms, ramping up one period at a time took 0.2 s of
    MCU time, into the start of a motion commanded at once; one such π/3 run in seventeen
    went to the stops and stayed there)."""

    def __init__(self) -> None:
        self.playout_us = 0
        """The current playout, µs (0 = act on arrival)."""
        self._lowered_at_s = 0.0

    def update(self, target_us: int, period_us: int, now_s: float) -> int:
        """Move toward ``target_us`` (µs) by at most one ``period_us`` (µs) at steady-clock
        time ``now_s`` (s); return the new playout, µs."""
        current = self.playout_us
        if current == 0:
            self._lowered_at_s = now_s
            self.playout_us = target_us
        elif target_us > current:
            self.playout_us = min(target_us, current + period_us)
        elif target_us < current and now_s - self._lowered_at_s >= PLAYOUT_DECREASE_S:
            self._lowered_at_s = now_s
            self.playout_us = max(target_us, current - period_us)
        return self.playout_us
