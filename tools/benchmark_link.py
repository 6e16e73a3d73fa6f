#!/usr/bin/env python3
"""Benchmark the serial loop through a pty: the highest loop rate the link sustains.

Not a test; it prints what it measured in one run on this machine.

For each line rate (921,600 and 3,000,000 baud by default) and each requested loop rate, it
starts ``mcu_emulator --pty --baud B`` (the emulator then holds every byte for its time on an
8N1 wire, both directions, and a STATE waiting for the wire is replaced by the next one, as
the firmware's §7.10 rule says), opens the pty with pyserial, sends CONFIG with
``state_rate_hz`` = the requested rate and ENABLE 1, and runs a host loop that answers every
STATE with a SETPOINT, like ``hw_bridge`` does in the graph. It reports:

* STATE frames per second received by the host, and per second of MCU time;
* the fraction of STATEs that report a new SETPOINT applied since the previous STATE
  (``last_setpoint_seq`` advanced: the loop closed on every sample = 1.0);
* the loop latency: host time from writing SETPOINT *k* until the first STATE whose
  ``last_setpoint_seq`` is *k* arrives (wire time both ways + the MCU's sample wait);
* MCU counters: STATEs replaced (for lack of wire time or a late sample), watchdog trips,
  emulator stalls (the emulator process starved of CPU);
* the emulator's CPU over the measured seconds, % of one core (utime + stime from
  ``/proc/<pid>/stat``);
* the theoretical limit from the frame sizes (``protocol.max_frame_rate_hz``): the STATE
  frame is the longer one, so it bounds the loop.

A rate is *sustained* when the host receives at least 98 % of the requested STATEs and the
MCU's watchdog never tripped (every SETPOINT gap stayed under 50 ms). The "applied" column is
reported beside it: a Python host answering each STATE does not land a new SETPOINT before
every next STATE. The MCU accepts
``state_rate_hz`` up to 2,000 Hz (protocol §6.4), so at 3 Mbaud the protocol, not the wire,
caps the loop; the emulator is a Python process, so on a small machine its CPU may cap it
first (the stall counter shows it).

``--realtime`` starts the emulator with ``--realtime`` and raises this host loop the same way
(``SCHED_RR``, else ``nice -10``, when permitted): on a machine shared with other jobs the
rates then show what the link and the emulator sustain rather than how busy the machine was
(the CPU column is unaffected: it is CPU time, not a share of the wall clock).

Usage::

    python tools/benchmark_link.py [--seconds 3] [--bauds 921600 3000000]
        [--rates 500 1000 1250 1500 1600 1750 2000] [--realtime]
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import serial

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from spine_hw_bridge.mcu_emulator import LISTEN_PREFIX, raise_priority
from spine_hw_bridge.protocol import (
    MCU_TO_HOST,
    Config,
    Enable,
    FrameDecoder,
    MessageType,
    SequenceTracker,
    Setpoint,
    State,
    encode_frame,
    max_frame_rate_hz,
)

SUSTAINED_FRACTION = 0.98
SETPOINT_A = (0.0, 0.0, 0.0, 0.0, 0.3, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


@dataclass
class LinkResult:
    baud: int
    requested_hz: int
    host_state_hz: float
    mcu_state_hz: float
    applied_per_state: float
    latency_ms: tuple[float, float, float]
    replaced: int
    wire_replaced: int
    watchdog_trips: int
    stalls: int
    seq_dropped: int
    emulator_cpu_percent: float

    @property
    def sustained(self) -> bool:
        return (
            self.host_state_hz >= SUSTAINED_FRACTION * self.requested_hz
            and self.watchdog_trips == 0
        )


def process_cpu_s(pid: int) -> float:
    """CPU time (user + system) of process ``pid`` so far, s, from ``/proc/<pid>/stat``."""
    fields = Path(f'/proc/{pid}/stat').read_text().rpartition(')')[2].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def _start_emulator(baud: int, stats: Path, seconds: float,
                    realtime: bool) -> tuple[subprocess.Popen, str]:
    argv = [sys.executable, '-m', 'spine_hw_bridge.mcu_emulator', '--pty', '--baud', str(baud),
            '--stats-file', str(stats), '--duration', f'{seconds + 5.0:.1f}',
            *(['--realtime'] if realtime else [])]
    process = subprocess.Popen(argv, stdout=subprocess.PIPE, text=True,
                               env={**os.environ, 'PYTHONUNBUFFERED': '1'})
    assert process.stdout is not None
    line = process.stdout.readline()
    if not line.startswith(LISTEN_PREFIX):
        process.kill()
        raise RuntimeError(f'mcu_emulator did not start: {line!r}')
    return process, line[len(LISTEN_PREFIX):].strip()


def run_point(baud: int, rate_hz: int, seconds: float, realtime: bool = False) -> LinkResult:
    """One (baud, rate) point; see the module docstring."""
    with tempfile.TemporaryDirectory(prefix='spine_link_bench_') as tmp:
        stats_path = Path(tmp) / 'stats.json'
        process, path = _start_emulator(baud, stats_path, seconds, realtime)
        try:
            return _host_loop(process, path, stats_path, baud, rate_hz, seconds)
        finally:
            process.terminate()
            process.wait(timeout=10)


def _host_loop(process: subprocess.Popen, path: str, stats_path: Path, baud: int,
               rate_hz: int, seconds: float) -> LinkResult:
    port = serial.Serial(path, baudrate=baud, timeout=0.01)
    decoder = FrameDecoder(accept=MCU_TO_HOST)
    tracker = SequenceTracker()
    seq = 0

    def send(message: object) -> float:
        nonlocal seq
        seq = (seq + 1) & 0xFFFF
        port.write(encode_frame(message, seq))
        return time.monotonic()

    send(Config(state_rate_hz=rate_hz, watchdog_s=0.05))
    send(Enable(True))
    sent_at: dict[int, float] = {}
    latencies: list[float] = []
    arrivals: list[float] = []
    mcu_times: list[int] = []
    applied_seqs: list[int] = []
    answered = -1
    warmup_end = time.monotonic() + 0.5
    end = warmup_end + seconds
    cpu_start: tuple[float, float] | None = None
    while True:
        data = port.read(max(1, port.in_waiting))
        now = time.monotonic()
        if cpu_start is None and now >= warmup_end:
            cpu_start = (now, process_cpu_s(process.pid))
        if now >= end:
            break
        for frame in decoder.feed(data):
            if frame.type != MessageType.STATE:
                continue
            state: State = frame.message
            tracker.update(frame.seq)
            k = state.last_setpoint_seq
            if now >= warmup_end:
                arrivals.append(now)
                mcu_times.append(state.mcu_time_us)
                applied_seqs.append(k)
                if k in sent_at and k != answered:
                    latencies.append(now - sent_at.pop(k))
                    answered = k
            written = send(Setpoint(SETPOINT_A))
            sent_at[seq] = written
            if len(sent_at) > 4096:
                sent_at.clear()
    assert cpu_start is not None
    cpu_percent = 100.0 * (process_cpu_s(process.pid) - cpu_start[1]) / (now - cpu_start[0])
    send(Enable(False))
    port.close()
    time.sleep(0.7)  # one more stats-file period
    after = json.loads(stats_path.read_text())
    span = arrivals[-1] - arrivals[0] if len(arrivals) > 1 else float('nan')
    mcu_span = (mcu_times[-1] - mcu_times[0]) * 1e-6 if len(mcu_times) > 1 else float('nan')
    lat = np.array(latencies) * 1e3 if latencies else np.array([np.nan])
    advanced = sum(b != a for a, b in itertools.pairwise(applied_seqs))
    return LinkResult(
        baud=baud,
        requested_hz=rate_hz,
        host_state_hz=(len(arrivals) - 1) / span,
        mcu_state_hz=(len(mcu_times) - 1) / mcu_span,
        applied_per_state=advanced / max(1, len(applied_seqs) - 1),
        latency_ms=(float(np.percentile(lat, 50)), float(np.percentile(lat, 99)),
                    float(np.max(lat))),
        replaced=int(after['states_replaced']),
        wire_replaced=int(after.get('wire_states_replaced', 0)),
        watchdog_trips=int(after['watchdog_trips']),
        stalls=int(after['stalls']),
        seq_dropped=int(tracker.dropped),
        emulator_cpu_percent=cpu_percent,
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--seconds', type=float, default=3.0, help='measured time per point')
    parser.add_argument('--bauds', type=int, nargs='+', default=[921_600, 3_000_000])
    parser.add_argument('--rates', type=int, nargs='+',
                        default=[500, 1000, 1250, 1500, 1600, 1750, 2000])
    parser.add_argument('--realtime', action='store_true',
                        help='raise the emulator and this host loop to real-time priority')
    args = parser.parse_args(argv)
    if args.realtime:
        print(f'host loop scheduling: {raise_priority()}')
    print(f'{"baud":>9} {"asked Hz":>8} {"host Hz":>8} {"MCU Hz":>8} {"applied":>7} '
          f'{"lat p50/p99/max ms":>20} {"repl":>5} {"wire":>5} {"wdog":>4} {"stall":>5} '
          f'{"gaps":>5} {"emu CPU":>7}  sustained')
    for baud in args.bauds:
        limit = max_frame_rate_hz(MessageType.STATE, baud)
        best = 0
        for rate in args.rates:
            r = run_point(baud, rate, args.seconds, args.realtime)
            p50, p99, pmax = r.latency_ms
            print(f'{baud:>9} {rate:>8} {r.host_state_hz:>8.0f} {r.mcu_state_hz:>8.0f} '
                  f'{r.applied_per_state:>7.3f} {p50:>6.2f}/{p99:>6.2f}/{pmax:>6.2f} '
                  f'{r.replaced:>5} {r.wire_replaced:>5} {r.watchdog_trips:>4} {r.stalls:>5} '
                  f'{r.seq_dropped:>5} {r.emulator_cpu_percent:>6.1f}%  '
                  f'{"yes" if r.sustained else "no"}', flush=True)
            if r.sustained:
                best = max(best, rate)
        setpoint_limit = max_frame_rate_hz(MessageType.SETPOINT, baud)
        print(f'  {baud} baud: highest sustained loop rate {best} Hz; theoretical limit '
              f'{limit:.0f} Hz (STATE), {setpoint_limit:.0f} Hz (SETPOINT); '
              f'protocol cap 2000 Hz\n', flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
