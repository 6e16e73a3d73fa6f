"""The MCU emulator executable (``python -m spine_hw_bridge.mcu_emulator``) on a pty / TCP
port, driven over pyserial. These tests check counts and proportions loosely and never
assert wall-clock speed."""

from __future__ import annotations

import itertools
import json
import os
import select
import signal
import statistics
import subprocess
import sys
import time
from pathlib import Path

import pytest
import serial
from emulator_host import currents

from spine_hw_bridge.mcu_emulator import LISTEN_PREFIX
from spine_hw_bridge.protocol import (
    MCU_TO_HOST,
    Ack,
    AckStatus,
    Config,
    Enable,
    FaultFlags,
    FrameDecoder,
    Heartbeat,
    MessageType,
    SequenceTracker,
    Setpoint,
    State,
    encode_frame,
)

REPO = Path(__file__).resolve().parents[1]


# --- executable -------------------------------------------------------------------------------


def _start(args: list[str]) -> tuple[subprocess.Popen, str]:
    proc = subprocess.Popen([sys.executable, '-m', 'spine_hw_bridge.mcu_emulator', *args],
                            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    ready, _, _ = select.select([proc.stdout], [], [], 20.0)
    if not ready:
        proc.kill()
        pytest.fail('mcu_emulator printed nothing within 20 s')
    line = proc.stdout.readline().strip()
    assert line.startswith(LISTEN_PREFIX), line
    return proc, line[len(LISTEN_PREFIX):]


def _stop(proc: subprocess.Popen) -> tuple[int, str]:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
    try:
        out, _ = proc.communicate(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, _ = proc.communicate()
    return proc.returncode, out


class SerialHost:
    """A minimal host over pyserial: decode, count, answer each STATE with a SETPOINT."""

    def __init__(self, port: serial.Serial) -> None:
        self.port = port
        self.seq = 0
        self.decoder = FrameDecoder(accept=MCU_TO_HOST)
        self.tracker = SequenceTracker()
        self.states: list[State] = []
        self.acks: list[Ack] = []

    def send(self, message) -> None:
        self.port.write(encode_frame(message, self.seq))
        self.seq = (self.seq + 1) & 0xFFFF

    def pump(self, duration_s: float, setpoint: tuple[float, ...] | None) -> None:
        end = time.monotonic() + duration_s
        while time.monotonic() < end:
            data = self.port.read(4096)
            if not data:
                time.sleep(0.0005)
                continue
            for frame in self.decoder.feed(data):
                self.tracker.update(frame.seq)
                if isinstance(frame.message, State):
                    self.states.append(frame.message)
                    if setpoint is not None:
                        self.send(Setpoint(setpoint))
                elif isinstance(frame.message, Ack):
                    self.acks.append(frame.message)


def _read_stats(path: Path) -> dict:
    deadline = time.monotonic() + 5
    while time.monotonic() < deadline:
        try:
            return json.loads(path.read_text())
        except (FileNotFoundError, json.JSONDecodeError):
            time.sleep(0.05)
    pytest.fail(f'no stats file {path}')


def test_pty_emulator_streams_follows_setpoints_and_counts_corruption(tmp_path: Path) -> None:
    stats_path, link = tmp_path / 'stats.json', tmp_path / 'ttySPINE'
    proc, path = _start(['--pty', '--link', str(link), '--corrupt-fraction', '0.1',
                         '--seed', '3', '--stats-file', str(stats_path)])
    try:
        assert path.startswith('/dev/') and os.path.realpath(link) == path
        port = serial.Serial(str(link), 921600, timeout=0)
        host = SerialHost(port)
        port.write(b'\x00')

        def enabled() -> bool:
            return any(a.acked_type == MessageType.ENABLE and a.status == AckStatus.OK
                       for a in host.acks)

        # As a host does: ENABLE again until it is acknowledged (once in a full CI-like run
        # the first one's ACK never came within 1.5 s on the loaded machine).
        for _ in range(10):
            host.send(Enable(True))
            host.pump(0.5, currents(c0=1.0, c6=0.5))
            if enabled():
                break
        assert enabled()
        host.pump(1.0, currents(c0=1.0, c6=0.5))
        snapshot = _read_stats(stats_path)
        host.pump(1.0, currents(c0=1.0, c6=0.5))  # everything counted in snapshot arrives
        port.close()
        final = _read_stats(stats_path)
        assert final['uptime_s'] > snapshot['uptime_s']  # rewritten while running
    finally:
        code, out = _stop(proc)
    assert code == 0 and 'summary' in out and not link.exists()
    final = json.loads(stats_path.read_text())
    assert len(host.states) > 100
    assert all(s.faults & FaultFlags.ENABLED for s in host.states[-50:])
    # Tracking (a starved test process may let the watchdog trip now and then: skip those).
    fed = [s for s in host.states[len(host.states) // 2:] if not s.faults & FaultFlags.WATCHDOG]
    assert len(fed) > 0.5 * (len(host.states) - len(host.states) // 2)
    assert statistics.median(s.coil_currents_a[0] for s in fed) == pytest.approx(1.0, abs=0.05)
    assert statistics.median(s.coil_currents_a[6] for s in fed) == pytest.approx(0.5, abs=0.05)
    crc = host.decoder.crc_errors
    assert host.decoder.framing_errors == 0
    assert 0.04 <= crc / (crc + len(host.states)) <= 0.2
    assert snapshot['injected_corruptions'] - 3 <= crc <= final['injected_corruptions']
    assert abs(host.tracker.dropped - crc) <= 2  # each corrupted STATE is one seq gap
    assert final['frames_in'] >= 0.9 * host.seq and final['crc_errors_in'] == 0
    assert final['setpoints_applied'] > 100


def test_tcp_emulator_heartbeat_and_bad_config(tmp_path: Path) -> None:
    proc, address = _start(['--tcp', '0', '--duration', '20'])
    try:
        port = serial.serial_for_url(address.replace('tcp://', 'socket://'), timeout=0)
        host = SerialHost(port)
        host.send(Heartbeat(42))
        host.send(Config(state_rate_hz=2001))
        host.pump(0.5, None)
        port.close()
    finally:
        code, _ = _stop(proc)
    assert code == 0
    assert host.acks and host.acks[-1] == Ack(1, MessageType.CONFIG, AckStatus.RANGE)
    assert len(host.states) > 10 and host.states[-1].faults == 0


def test_disconnect_and_reconnect_on_the_same_link(tmp_path: Path) -> None:
    link = tmp_path / 'ttySPINE'
    proc, first = _start(['--link', str(link), '--disconnect-after', '0.5',
                          '--reconnect-after', '0.5'])
    try:
        deadline = time.monotonic() + 10
        while link.exists() and time.monotonic() < deadline:
            time.sleep(0.02)
        assert not link.exists()  # the port disappeared
        while not link.exists() and time.monotonic() < deadline:
            time.sleep(0.02)
        port = serial.Serial(str(link), 921600, timeout=0)
        host = SerialHost(port)
        host.pump(0.3, None)
        port.close()
    finally:
        code, out = _stop(proc)
    assert code == 0 and 'disconnected' in out
    assert len(host.states) > 10 and host.states[0].mcu_time_us < 1_000_000  # MCU restarted
    assert first.startswith('/dev/')


def test_time_scale_slows_the_mcu_clock_and_its_state_rate(tmp_path: Path) -> None:
    # --time-scale 0.2: 5 wall seconds per MCU second. Over 1.5 s of wall time the host sees
    # about 0.3 s of MCU time at the 1 kHz STATE rate of MCU time, i.e. about 300 STATEs.
    proc, address = _start(['--tcp', '0', '--time-scale', '0.2', '--duration', '20'])
    try:
        port = serial.serial_for_url(address.replace('tcp://', 'socket://'), timeout=0)
        host = SerialHost(port)
        host.pump(0.2, None)
        started, first = time.monotonic(), len(host.states)
        host.pump(1.5, None)
        wall_s = time.monotonic() - started
        port.close()
    finally:
        code, _ = _stop(proc)
    assert code == 0
    states = host.states[first:]
    mcu_s = (states[-1].mcu_time_us - states[0].mcu_time_us) * 1e-6
    assert mcu_s / wall_s == pytest.approx(0.2, rel=0.15)
    gaps = [b.mcu_time_us - a.mcu_time_us for a, b in itertools.pairwise(states)]
    assert statistics.median(gaps) == 1000 and all(gap % 1000 == 0 for gap in gaps)
    assert len(states) / wall_s == pytest.approx(200, rel=0.15)  # 1 kHz of MCU time


def test_time_scale_outside_its_range_is_refused() -> None:
    for value in ('0', '1.5', 'nan'):
        result = subprocess.run([sys.executable, '-m', 'spine_hw_bridge.mcu_emulator',
                                 '--time-scale', value], cwd=REPO, capture_output=True,
                                text=True, timeout=30)
        assert result.returncode == 2 and '--time-scale' in result.stderr, result.stderr


def test_clean_exit_delivers_every_frame_written_before_closing_the_pty(tmp_path: Path) -> None:
    # Closing a pty master discards the slave's unread input: a host that is slow to read at
    # the moment of SIGTERM must still get every STATE the emulator counts as written.
    stats_path = tmp_path / 'stats.json'
    proc, path = _start(['--pty', '--stats-file', str(stats_path)])
    try:
        port = serial.Serial(path, 921600, timeout=0)
        host = SerialHost(port)
        host.pump(0.5, None)
        proc.send_signal(signal.SIGTERM)
        time.sleep(0.2)  # not reading: STATEs pile up unread in the pty
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline:
            try:
                host.pump(0.05, None)
            except serial.SerialException:
                break  # the emulator closed the pty after we read everything
            if proc.poll() is not None and not port.in_waiting:
                break
        port.close()
    finally:
        code, _ = _stop(proc)
    assert code == 0
    final = json.loads(stats_path.read_text())
    assert len(host.states) > 100 and host.decoder.crc_errors == 0
    assert len(host.states) == final['frames_out_by_type']['STATE']
