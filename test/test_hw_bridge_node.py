"""hw_bridge node against a scripted fake MCU on a pseudo-terminal.

The fake MCU (:class:`FakeMcu`) is a few lines of firmware behaviour on top of the codec: it
streams STATE at a fixed rate, answers CONFIG/ENABLE with ACK OK, HEARTBEAT with
HEARTBEAT_ACK and SETPOINT while disabled with ACK DISABLED, and records every frame it
receives, so the tests inspect the exact bytes the bridge sends. The bridge opens the pty
through a symlink that the tests re-point to simulate an unplug/replug.
"""

from __future__ import annotations

import contextlib
import math
import os
import re
import select
import signal
import subprocess
import sys
import threading
import time
import tty
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from cobs import cobs
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from lifecycle_msgs.msg import State as LifecycleStateMsg
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetState
from rclpy.qos import QoSProfile, ReliabilityPolicy
from ros_harness import (
    RosHarness,
    diagnostic_status,
    diagnostic_values,
    domain_id_for,
    isolated_environment,
)
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, Float64MultiArray
from std_srvs.srv import SetBool

from spine_control.core.actuator import default_torque_map
from spine_control.nodes.common import COIL_LABELS, LATENCY_QOS
from spine_control.nodes.parameters import ParameterError
from spine_hw_bridge.commands import parse_current_command
from spine_hw_bridge.hw_bridge_node import HwBridgeNode
from spine_hw_bridge.protocol import (
    HOST_TO_MCU,
    Ack,
    AckStatus,
    Config,
    Enable,
    EncoderCalibration,
    FaultFlags,
    Frame,
    FrameDecoder,
    Heartbeat,
    HeartbeatAck,
    Setpoint,
    SetpointAt,
    State,
    encode_frame,
)
from spine_hw_bridge.timing import (
    PENDING_SETPOINTS,
    LoopLatency,
    McuClock,
    PlayoutStep,
)

DOMAIN_ID = domain_id_for(__file__)
NODE = '/spine/hw_bridge'
STATE_RATE_HZ = 200
LENIENT_TIMEOUT_S = 1.0
DEEP_QOS = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
"""link_timeout_s of the tests that are not about link loss (a loaded CI machine must not
trigger a reconnect that re-sends CONFIG + ENABLE in the middle of a byte comparison)."""
REPO = Path(__file__).resolve().parents[1]


# ------------------------------------------------------------------------------ fake MCU


class FakeMcu:
    """Firmware stand-in on the master side of a fresh pty (raw mode)."""

    def __init__(self, rate_hz: int = STATE_RATE_HZ) -> None:
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)  # no echo / CR mapping before the bridge configures the port
        os.set_blocking(self.master, False)
        self.path = os.ttyname(self.slave)
        self.period_us = round(1e6 / rate_hz)
        self.decoder = FrameDecoder(accept=HOST_TO_MCU)
        self.lock = threading.Lock()
        self.frames: list[Frame] = []
        self.enabled = False
        self.seq = 0
        self.time_us = 0
        self.last_setpoint_seq = 0
        self.slack_us = 0
        self.timed: list[tuple[int, int, int]] = []  # (release µs, seq, slack µs)
        self.counts: Sequence[int] = [2048] * 6
        self.counts_at: Callable[[float], Sequence[int]] | None = None
        self.currents: Sequence[float] = [0.0] * 12
        self.streaming = True
        self._inject: list[bytes] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    # -------------------------------------------------------------- test API

    def messages(self, kind: type | None = None) -> list[Any]:
        with self.lock:
            return [f.message for f in self.frames if kind is None or isinstance(f.message, kind)]

    def clear(self) -> None:
        with self.lock:
            self.frames.clear()

    def inject(self, data: bytes) -> None:
        """Write ``data`` between two STATE frames."""
        with self.lock:
            self._inject.append(data)

    def skip_seq(self) -> None:
        """Consume one STATE sequence number without sending it."""
        with self.lock:
            self.seq = (self.seq + 1) % 65536

    def corrupted_state_frame(self) -> bytes:
        """The next STATE with one body byte inverted before COBS: valid framing, bad CRC
        (its sequence number is used up)."""
        with self.lock:
            payload = bytearray(cobs.decode(self._state_frame()[:-1]))
        payload[8] ^= 0xFF
        return cobs.encode(bytes(payload)) + b'\x00'

    def close(self) -> None:
        """Stop and close both pty ends: the port vanishes."""
        self._stop.set()
        self._thread.join(timeout=2.0)
        for fd in (self.master, self.slave):
            with contextlib.suppress(OSError):
                os.close(fd)

    # -------------------------------------------------------------- firmware

    def _write(self, data: bytes) -> None:
        # Buffer full / nobody reading: a UART just transmits into the void.
        with contextlib.suppress(OSError):
            os.write(self.master, data)

    def _state_frame(self) -> bytes:
        self.time_us = (self.time_us + self.period_us) % (1 << 32)
        while self.timed and self.timed[0][0] <= self.time_us:  # SETPOINT_ATs now due
            _, self.last_setpoint_seq, self.slack_us = self.timed.pop(0)
        counts = self.counts_at(self.time_us * 1e-6) if self.counts_at else self.counts
        faults = FaultFlags.ENABLED if self.enabled else FaultFlags(0)
        state = State(self.time_us, tuple(counts), tuple(self.currents), 48.0, int(faults),
                      self.last_setpoint_seq, self.slack_us)
        frame = encode_frame(state, self.seq)
        self.seq = (self.seq + 1) % 65536
        return frame

    def _reply(self, message: Any) -> None:
        self._write(encode_frame(message, self.seq))
        self.seq = (self.seq + 1) % 65536

    def _handle(self, frame: Frame) -> None:
        message = frame.message
        self.frames.append(frame)
        if isinstance(message, Config):
            ok = not message.mcu_range_errors()
            self._reply(Ack(frame.seq, int(frame.type), AckStatus.OK if ok else AckStatus.RANGE))
        elif isinstance(message, Enable):
            self.enabled = bool(message.enabled)
            self._reply(Ack(frame.seq, int(frame.type), AckStatus.OK))
        elif isinstance(message, Heartbeat):
            self._reply(HeartbeatAck(message.host_time_us, self.time_us))
        elif isinstance(message, Setpoint):
            if self.enabled:
                self.last_setpoint_seq, self.slack_us, self.timed = frame.seq, 0, []
            else:
                self._reply(Ack(frame.seq, int(frame.type), AckStatus.DISABLED))
        elif isinstance(message, SetpointAt):
            ahead = message.release_mcu_time_us - self.time_us  # no wrap in these tests
            # STATE's i16 saturates, as the firmware's does (a loaded host answers > 33 ms late)
            ahead = min(0x7FFF, max(-0x8000, ahead))
            if not self.enabled:
                self._reply(Ack(frame.seq, int(frame.type), AckStatus.DISABLED))
            elif ahead <= 0:
                self.last_setpoint_seq, self.slack_us = frame.seq, ahead
            else:
                self.timed = [t for t in self.timed if t[0] < message.release_mcu_time_us]
                self.timed.append((message.release_mcu_time_us, frame.seq, ahead))

    def _run(self) -> None:
        period = self.period_us * 1e-6
        next_t = time.monotonic()
        while not self._stop.is_set():
            timeout = max(0.0, min(next_t - time.monotonic(), 0.01))
            readable, _, _ = select.select([self.master], [], [], timeout)
            if readable:
                try:
                    data = os.read(self.master, 4096)
                except OSError:
                    data = b''
                with self.lock:
                    for frame in self.decoder.feed(data):
                        self._handle(frame)
            now = time.monotonic()
            if now >= next_t:
                next_t = max(next_t + period, now - 0.05)
                with self.lock:
                    if self.streaming:
                        self._write(self._state_frame())
                    for data in self._inject:
                        self._write(data)
                    self._inject.clear()


# ------------------------------------------------------------------------------ fixtures


@pytest.fixture
def mcus() -> Iterator[list[FakeMcu]]:
    created: list[FakeMcu] = []
    yield created
    for mcu in created:
        mcu.close()


def point(link: Path, target: str) -> None:
    """Atomically (re-)point the symlink ``link`` at ``target``."""
    tmp = link.with_suffix('.tmp')
    if tmp.is_symlink():
        tmp.unlink()
    tmp.symlink_to(target)
    os.replace(tmp, link)


def new_mcu(mcus: list[FakeMcu], link: Path | None = None) -> FakeMcu:
    mcu = FakeMcu()
    mcus.append(mcu)
    if link is not None:
        point(link, mcu.path)
    return mcu


def bridge(ros: RosHarness, port: str, **parameters: Any) -> HwBridgeNode:
    values = {'port': port, 'autostart': False, 'state_rate_hz': STATE_RATE_HZ,
              'link_timeout_s': LENIENT_TIMEOUT_S}
    values.update(parameters)
    return ros.add_node(HwBridgeNode(**ros.node_kwargs(**values)))


def transition(ros: RosHarness, transition_id: int) -> bool:
    request = ChangeState.Request(transition=Transition(id=transition_id))
    return bool(ros.call(ChangeState, f'{NODE}/change_state', request).success)


def lifecycle_state(ros: RosHarness) -> int:
    return int(ros.call(GetState, f'{NODE}/get_state', GetState.Request()).current_state.id)


def last_status(diagnostics: Any) -> DiagnosticStatus | None:
    statuses = list(diagnostic_status(diagnostics, NODE))
    return statuses[-1] if statuses else None


def wait_diag(ros: RosHarness, diagnostics: Any, predicate: Callable[[DiagnosticStatus,
              dict[str, str]], bool], timeout: float = 5.0, message: str = '') -> DiagnosticStatus:
    def check() -> DiagnosticStatus | None:
        status = last_status(diagnostics)
        if status is not None and predicate(status, diagnostic_values(status)):
            return status
        return None
    return ros.spin_until(check, timeout, message or 'diagnostics')


def activate(ros: RosHarness) -> None:
    assert transition(ros, Transition.TRANSITION_CONFIGURE)
    assert transition(ros, Transition.TRANSITION_ACTIVATE)


def coil_command(currents: Sequence[float], stamp: Any = None,
                 names: Sequence[str] = COIL_LABELS) -> JointState:
    """A ``coil_current_command``: ``effort`` = ``currents`` (A) of the coils ``names``,
    stamped with ``stamp`` (default zero: a command that answers no state)."""
    msg = JointState(name=list(names), effort=[float(value) for value in currents])
    if stamp is not None:
        msg.header.stamp = stamp
    return msg


def answer_states(ros: RosHarness, currents: Sequence[float],
                  timeout: float = 5.0) -> list[int]:
    """Make the probe answer every joint_states with a command stamped like it (what the
    allocator does), once the bridge subscribes; returns the list of answered stamps, ns."""
    publisher = ros.publisher(JointState, '/spine/coil_current_command')
    answered: list[int] = []

    def answer(state: JointState) -> None:
        answered.append(state.header.stamp.sec * 1_000_000_000 + state.header.stamp.nanosec)
        publisher.publish(coil_command(currents, state.header.stamp))

    ros.probe.create_subscription(JointState, '/spine/joint_states', answer, 10)
    ros.wait_for_subscribers(publisher, timeout=timeout)
    return answered


# ------------------------------------------------------------------------------ unit level


def test_parse_current_command_names_the_bad_element_and_clamps() -> None:
    currents, clamped = parse_current_command([0.5, 0.0, 4.0] + [0.0] * 6 + [3.5], 3.0)
    assert currents == [0.5, 0.0, 3.0] + [0.0] * 6 + [3.0] and clamped == 2
    assert parse_current_command([3.0] * 10, 3.0) == ([3.0] * 10, 0)  # the limit itself passes
    for data, where in (([0.0] * 9, 'effort: expected 10'),
                        ([0.0, math.nan] + [0.0] * 8, 'effort[1] (j1c2): not a finite'),
                        ([0.0] * 9 + [math.inf], 'effort[9] (j5c2): not a finite'),
                        ([0.0] * 4 + [-0.1] + [0.0] * 5, 'effort[4] (j3c1): negative')):
        with pytest.raises(ValueError, match=re.escape(where)):
            parse_current_command(data, 3.0)


def test_loop_latency_pairs_each_setpoint_with_the_first_state_reporting_it() -> None:
    ms = 1_000_000  # ns
    latency = LoopLatency()
    latency.sent(10, 100 * ms)
    assert latency.applied(9, 101 * ms) is None  # an older set-point is still the applied one
    assert latency.applied(10, 103 * ms) == pytest.approx(0.003)
    assert latency.applied(10, 104 * ms) is None  # reported again: no second sample
    # 11 and 12 sent, the first STATE reports 12: 12's sample; 11 is forgotten unsampled.
    latency.sent(11, 104 * ms)
    latency.sent(12, 105 * ms)
    assert latency.applied(12, 106 * ms) == pytest.approx(0.001)
    assert latency.applied(13, 107 * ms) is None  # an unstamped set-point: never sent()
    latency.sent(65535, 200 * ms)  # across the u16 wrap
    latency.sent(0, 201 * ms)
    assert latency.applied(65535, 202 * ms) == pytest.approx(0.002)
    assert latency.applied(0, 204 * ms) == pytest.approx(0.003)
    latency.sent(1, 210 * ms)
    latency.clear()  # a new link reuses the sequence numbers: forget the old ones
    assert latency.applied(1, 211 * ms) is None
    summary = latency.summary()
    assert summary['latency_samples'] == 4
    assert summary['latency_max_ms'] == pytest.approx(3.0)
    assert 1.0 <= summary['latency_p50_ms'] <= summary['latency_p99_ms'] <= 3.0


def test_timed_setpoints_give_exact_samples_and_the_playout_from_their_arrival_ages() -> None:
    """SETPOINT_AT: the sample is release − state time (or arrival − state time when it came
    late, slack < 0), in MCU µs; the playout is the p90 of the arrival ages (release − slack
    − state time) rounded up to whole periods, 0 before any."""
    latency = LoopLatency()
    assert latency.playout_us(1000) == 0
    state_us = 5_000_000
    for k in range(10):  # arrival ages 18.2, 18.4, ..., 20.0 ms; released 21 ms after
        seq = 100 + k
        latency.sent(seq, 1 + k, release_us=state_us + 21_000, state_mcu_us=state_us)
        slack = 21_000 - (18_200 + 200 * k)
        assert latency.applied(seq, 10**9, slack_us=slack) == pytest.approx(0.021)
    assert latency.playout_us(1000) == 20_000  # p90 20.0 ms → 20 periods
    # Late (it arrived 2 ms after its release time): acted on arrival, 23 ms after its state.
    latency.sent(200, 50, release_us=state_us + 21_000, state_mcu_us=state_us)
    assert latency.applied(200, 10**9, slack_us=-2000) == pytest.approx(0.023)
    # Across the u32 wrap of MCU time.
    latency.sent(201, 60, release_us=5000, state_mcu_us=(1 << 32) - 15_000)
    assert latency.applied(201, 10**9, slack_us=1000) == pytest.approx(0.020)
    assert latency.playout_us(3000) == 21_000  # p90 of the 12 ages 20.0 ms, in 3 ms periods


def test_loop_latency_memory_is_bounded_and_recent_p90_covers_the_last_second() -> None:
    latency = LoopLatency()
    assert latency.recent_p90() is None and latency.summary()['latency_samples'] == 0
    for seq in range(PENDING_SETPOINTS + 1):  # never confirmed: the oldest is forgotten
        latency.sent(seq, 1)
    assert latency.applied(0, 2) is None
    assert latency.applied(PENDING_SETPOINTS, 3) == pytest.approx(2e-9)
    # 20 samples of 50 ms, then, a second later, 20 of 1..20 ms: p90 of the last second only.
    seq, ns = PENDING_SETPOINTS + 1, 1_000_000_000
    for k in range(20):
        latency.sent(seq, ns + k * 10_000_000)
        latency.applied(seq, ns + k * 10_000_000 + 50_000_000)
        seq += 1
    ns += 2_000_000_000
    for k in range(20):
        latency.sent(seq, ns + k * 10_000_000)
        latency.applied(seq, ns + k * 10_000_000 + (k + 1) * 1_000_000)
        seq += 1
    assert latency.recent_p90() == pytest.approx(0.019)  # nearest rank above 90 %, as sim_plant
    assert latency.summary()['latency_max_ms'] == pytest.approx(50.0)


def test_mcu_clock_unwraps_and_never_runs_backwards_over_a_new_link() -> None:
    clock = McuClock()
    near_wrap = (1 << 32) - 1500
    assert clock.update(near_wrap) == 0  # the first STATE is time 0
    assert clock.update(near_wrap + 1000) == 1000
    assert clock.update((near_wrap + 2000) % (1 << 32)) == 2000  # across the wrap
    assert clock.update((near_wrap + 2000) % (1 << 32)) == 2001  # a repeat: +1 µs
    clock.restart()  # a reset MCU starts again at 0 µs: the time goes on
    assert clock.update(0) == 2002
    assert clock.update(1000) == 3002
    assert clock.update(500) == 3003  # backwards on one link: +1 µs


# ------------------------------------------------------------------------------ lifecycle


def test_configure_fails_cleanly_on_a_missing_port(ros: RosHarness, tmp_path: Path) -> None:
    missing = str(tmp_path / 'no_such_tty')
    diagnostics = ros.record(DiagnosticArray, '/diagnostics')
    bridge(ros, missing)
    assert not transition(ros, Transition.TRANSITION_CONFIGURE)
    assert lifecycle_state(ros) == LifecycleStateMsg.PRIMARY_STATE_UNCONFIGURED
    status = wait_diag(ros, diagnostics, lambda s, v: missing in s.message)
    assert status.level == DiagnosticStatus.ERROR
    assert missing in diagnostic_values(status)['port_error']
    response = ros.call(SetBool, f'{NODE}/enable', SetBool.Request(data=True))
    assert not response.success and missing in response.message


def test_autostart_retries_until_the_port_appears(
    ros: RosHarness, mcus: list[FakeMcu], tmp_path: Path
) -> None:
    link = tmp_path / 'ttySPINE'
    node = bridge(ros, str(link), autostart=True, reconnect_min_s=0.02, reconnect_max_s=0.1)
    ros.spin_until(lambda: node.counts['autostart_attempts'] >= 3, 5.0, 'three attempts')
    assert node.lifecycle_state == 'unconfigured'
    mcu = new_mcu(mcus, link)
    ros.spin_until(lambda: node.lifecycle_state == 'active', 5.0, 'autostart activation')
    ros.spin_until(lambda: mcu.messages(Enable), 5.0, 'ENABLE at the MCU')
    assert [type(m) for m in mcu.messages() if not isinstance(m, Heartbeat)][:2] == [
        Config, Enable]
    assert mcu.messages(Enable)[0].enabled is True


def test_lifecycle_transitions_send_config_enable_and_disable(
    ros: RosHarness, mcus: list[FakeMcu]
) -> None:
    mcu = new_mcu(mcus)
    bridge(ros, mcu.path, current_limit_a=2.5, pi_kp_v_per_a=40.0, pi_ki_v_per_a_s=5000.0,
           watchdog_s=0.04, heartbeat_rate_hz=0.0)

    def sent() -> list[Any]:
        return mcu.messages()

    assert transition(ros, Transition.TRANSITION_CONFIGURE)
    assert lifecycle_state(ros) == LifecycleStateMsg.PRIMARY_STATE_INACTIVE
    ros.spin_for(0.1)
    assert sent() == []  # configure only opens the port

    assert transition(ros, Transition.TRANSITION_ACTIVATE)
    ros.spin_until(lambda: len(sent()) >= 2, 5.0, 'CONFIG + ENABLE')
    assert sent() == [Config(2.5, 40.0, 5000.0, 0.04, STATE_RATE_HZ), Enable(True)]

    mcu.clear()
    assert transition(ros, Transition.TRANSITION_DEACTIVATE)
    ros.spin_until(lambda: len(sent()) >= 2, 5.0, 'zero SETPOINT + ENABLE 0')
    assert sent() == [Setpoint((0.0,) * 12), Enable(False)]

    mcu.clear()
    response = ros.call(SetBool, f'{NODE}/enable', SetBool.Request(data=True))
    assert response.success and response.message == 'active'
    ros.spin_until(lambda: len(sent()) >= 2, 5.0, 'enable service: CONFIG + ENABLE')
    assert [type(m) for m in sent()] == [Config, Enable] and sent()[1].enabled
    mcu.clear()
    response = ros.call(SetBool, f'{NODE}/enable', SetBool.Request(data=False))
    assert response.success and lifecycle_state(ros) == LifecycleStateMsg.PRIMARY_STATE_INACTIVE
    ros.spin_until(lambda: len(sent()) >= 2, 5.0, 'enable service: zero + disable')
    assert sent() == [Setpoint((0.0,) * 12), Enable(False)]

    assert transition(ros, Transition.TRANSITION_CLEANUP)
    assert lifecycle_state(ros) == LifecycleStateMsg.PRIMARY_STATE_UNCONFIGURED
    mcu.clear()
    ros.spin_for(0.1)
    assert sent() == []

    # Shutdown from active: zero currents and disable before closing.
    activate(ros)
    ros.spin_until(lambda: len(mcu.messages(Enable)) >= 1, 5.0, 'ENABLE')
    mcu.clear()
    assert transition(ros, Transition.TRANSITION_ACTIVE_SHUTDOWN)
    assert lifecycle_state(ros) == LifecycleStateMsg.PRIMARY_STATE_FINALIZED
    ros.spin_until(lambda: len(sent()) >= 2, 5.0, 'shutdown: zero + disable')
    assert sent() == [Setpoint((0.0,) * 12), Enable(False)]


# ------------------------------------------------------------------------------ data path


def test_state_frames_become_joint_states_and_coil_currents(
    ros: RosHarness, mcus: list[FakeMcu]
) -> None:
    calibrations = [EncoderCalibration(), EncoderCalibration(2000.0, 1500.0, 8.0),
                    EncoderCalibration(), EncoderCalibration(2100.0, 1700.0, 12.0),
                    EncoderCalibration()]
    angles = np.array([0.0, 0.05, -0.03, 0.06, -0.07])
    mcu = new_mcu(mcus)
    mcu.counts = [calibrations[j].to_counts(angles[j]) for j in range(5)] + [2048]
    mcu.currents = [1.0, 0.0, 0.0, 0.5, 0.0, 0.0, 2.0, 0.0, 0.0, 0.0, 0.777, 0.777]
    bridge(ros, mcu.path, velocity_cutoff_hz=5.0,
           encoder_offset=[c.offset for c in calibrations],
           encoder_amplitude=[c.amplitude for c in calibrations],
           encoder_gain=[c.gain for c in calibrations])
    states = ros.record(JointState, '/spine/joint_states')
    currents = ros.record(Float64MultiArray, '/spine/coil_currents')
    diagnostics = ros.record(DiagnosticArray, '/diagnostics')
    assert transition(ros, Transition.TRANSITION_CONFIGURE)  # inactive: state still flows
    ros.spin_until(lambda: len(states) >= 20 and len(currents) >= 20, 5.0, 'state topics')

    msg = states.last
    assert list(msg.name) == [f'joint_{j}' for j in range(1, 6)]
    resolution = np.array([c.resolution_rad(a) for c, a in zip(calibrations, angles, strict=True)])
    assert np.all(np.abs(np.array(msg.position) - angles) <= 0.6 * resolution)
    assert np.allclose(msg.velocity, 0.0, atol=1e-9)
    torque_map = default_torque_map()
    position = np.array(msg.position)
    i = np.array(mcu.currents[:10]).reshape(5, 2)
    expected = torque_map.torque(1, position, i[:, 0]) + torque_map.torque(2, position, i[:, 1])
    assert np.allclose(msg.effort, expected, atol=1e-9) and abs(msg.effort[3]) > 0
    assert list(currents.last.data) == pytest.approx(mcu.currents[:10])  # module 6 dropped
    assert currents.last.layout.dim[0].label.startswith('j1c1,j1c2')

    # A constant-rate ramp on joint 1: the filtered finite difference settles at the rate.
    rate = 0.05  # rad/s
    start = mcu.time_us * 1e-6
    calibration = calibrations[0]
    mcu.counts_at = lambda t: [calibration.to_counts(-0.06 + rate * (t - start)),
                               *mcu.counts[1:]]
    ros.spin_for(1.2)
    assert states.last.velocity[0] == pytest.approx(rate, rel=0.15)
    assert states.last.velocity[1] == pytest.approx(0.0, abs=1e-9)

    status = wait_diag(ros, diagnostics, lambda s, v: int(v['states_received']) > 100)
    values = diagnostic_values(status)
    assert values['link'] == 'up' and values['lifecycle_state'] == 'inactive'
    assert float(values['state_fps']) > 0.0
    assert values['mcu_faults'] == 'none' and float(values['bus_voltage_v']) == 48.0


def test_clock_source_mcu_stamps_states_with_mcu_time_and_publishes_clock(
    ros: RosHarness, mcus: list[FakeMcu]
) -> None:
    mcu = new_mcu(mcus)
    mcu.time_us = (1 << 32) - 100 * mcu.period_us  # wraps 100 STATEs in
    bridge(ros, mcu.path, clock_source='mcu')
    # Deep reader histories: the stamps are compared one by one, and the probe shares its
    # executor (and the GIL) with the bridge, so a busy machine could overflow depth 10.
    states = ros.record(JointState, '/spine/joint_states', DEEP_QOS)
    clocks = ros.record(Clock, '/clock', DEEP_QOS)
    assert transition(ros, Transition.TRANSITION_CONFIGURE)
    ros.spin_until(lambda: len(states) >= 150 and len(clocks) >= 150, 10.0, 'states + clock')
    stamps = np.array([m.header.stamp.sec + m.header.stamp.nanosec * 1e-9
                       for m in states.messages[:150]])
    # MCU time from 0 at the first STATE (the probe may have missed the first few), exactly
    # one STATE period apart, across the 32-bit wrap.
    periods = stamps[0] / (mcu.period_us * 1e-6)
    assert periods == pytest.approx(round(periods), abs=1e-6) and periods < 100
    assert np.allclose(np.diff(stamps), mcu.period_us * 1e-6, atol=1e-9)
    clock_times = {round(m.clock.sec + m.clock.nanosec * 1e-9, 9) for m in clocks.messages}
    assert set(np.round(stamps, 9).tolist()) <= clock_times  # /clock carries every stamp


def test_clock_source_must_be_host_or_mcu(ros: RosHarness) -> None:
    with pytest.raises(ParameterError, match="clock_source: 'wall'"):
        HwBridgeNode(**ros.node_kwargs(port='loop://', autostart=False, clock_source='wall'))


def test_heartbeat_latency_is_reported(ros: RosHarness, mcus: list[FakeMcu]) -> None:
    mcu = new_mcu(mcus)
    bridge(ros, mcu.path, heartbeat_rate_hz=50.0)
    diagnostics = ros.record(DiagnosticArray, '/diagnostics')
    assert transition(ros, Transition.TRANSITION_CONFIGURE)
    status = wait_diag(ros, diagnostics, lambda s, v: int(v['heartbeat_rtt_samples']) >= 5)
    values = diagnostic_values(status)
    assert 0.0 < float(values['heartbeat_rtt_p50_ms']) <= float(values['heartbeat_rtt_max_ms'])
    assert values['latency_samples'] == '0'  # the loop latency: no command answered a state
    assert len(mcu.messages(Heartbeat)) >= 5
    # HEARTBEAT_ACKs share the MCU's sequence counter with STATE: no frame counts as lost.
    assert values['dropped_frames'] == '0'


def test_commands_become_clamped_setpoints(ros: RosHarness, mcus: list[FakeMcu]) -> None:
    mcu = new_mcu(mcus)
    node = bridge(ros, mcu.path, current_limit_a=2.0, heartbeat_rate_hz=0.0)
    diagnostics = ros.record(DiagnosticArray, '/diagnostics')
    publisher = ros.publisher(JointState, '/spine/coil_current_command')
    ros.wait_for_subscribers(publisher)
    activate(ros)
    ros.spin_until(lambda: mcu.messages(Enable), 5.0, 'ENABLE')

    command = [0.5, 0.0, 4.0, 0.0, 0.0, 1.999, 0.0, 0.0, 0.25, 0.0]
    publisher.publish(coil_command(command))
    ros.spin_until(lambda: mcu.messages(Setpoint), 5.0, 'SETPOINT')
    assert mcu.messages(Setpoint)[-1] == Setpoint(
        (0.5, 0.0, 2.0, 0.0, 0.0, 1.999, 0.0, 0.0, 0.25, 0.0, 0.0, 0.0))
    # Any coil order: the set-points go to the named coils.
    publisher.publish(coil_command(command[::-1], names=COIL_LABELS[::-1]))
    ros.spin_until(lambda: len(mcu.messages(Setpoint)) >= 2, 5.0, 'second SETPOINT')
    assert mcu.messages(Setpoint)[-1] == mcu.messages(Setpoint)[0]

    # The 3 A ceiling holds whatever the configured limit: it cannot be raised above 3 A.
    results = ros.set_parameters(NODE, current_limit_a=3.5)
    assert not results[0].successful
    assert ros.set_parameters(NODE, current_limit_a=3.0)[0].successful
    ros.spin_until(lambda: mcu.messages(Config)[-1].current_limit_a == 3.0, 5.0,
                   'CONFIG re-sent with the new limit')
    publisher.publish(coil_command([7.0] + [0.0] * 9))
    ros.spin_until(lambda: mcu.messages(Setpoint)[-1].currents_a[0] == 3.0, 5.0, '3 A clamp')

    sent = len(mcu.messages(Setpoint))
    refused = [
        (coil_command([0.1] * 9, names=COIL_LABELS[:9]), "name: missing 'j5c2'"),
        (coil_command([0.1] * 9), 'effort: expected 10 values, got 9'),
        (coil_command([0.1] * 9 + [0.2], names=[*COIL_LABELS[:9], 'j6c1']), "unknown name 'j6c1'"),
        (coil_command([math.nan] + [0.0] * 9), 'effort[0]: not a finite number'),
        (JointState(name=list(COIL_LABELS)), 'effort: required'),
        (coil_command([0.0, -1.0] + [0.0] * 8), 'effort[1] (j1c2): negative current'),
    ]
    for index, (msg, reason) in enumerate(refused, start=1):
        publisher.publish(msg)
        status = wait_diag(ros, diagnostics, lambda s, v, n=index: v['commands_refused'] == str(n),
                           message=f'refusal {index}')
        assert reason in diagnostic_values(status)['last_refusal']
    assert int(diagnostic_values(status)['currents_clamped']) == 3
    assert node.counts['commands_refused'] == len(refused)
    ros.spin_for(0.1)
    assert len(mcu.messages(Setpoint)) == sent
    # The MCU applied them: STATE confirms through last_setpoint_seq.
    assert diagnostic_values(status)['mcu_enabled'] == 'True'


def test_a_refused_command_keeps_the_last_good_one(ros: RosHarness, mcus: list[FakeMcu]) -> None:
    mcu = new_mcu(mcus)
    bridge(ros, mcu.path, heartbeat_rate_hz=0.0)
    diagnostics = ros.record(DiagnosticArray, '/diagnostics')
    publisher = ros.publisher(JointState, '/spine/coil_current_command')
    ros.wait_for_subscribers(publisher)
    activate(ros)
    ros.spin_until(lambda: mcu.messages(Enable), 5.0, 'ENABLE')
    good = [1.0, 0.0] * 5
    publisher.publish(coil_command(good))
    ros.spin_until(lambda: mcu.messages(Setpoint), 5.0, 'the good SETPOINT')
    good_seq = mcu.last_setpoint_seq
    wait_diag(ros, diagnostics, lambda s, v: v['last_setpoint_seq_applied'] == str(good_seq),
              message='the good SETPOINT applied')
    # One at a time: the bridge keeps only the newest coil_current_command (NEWEST_QOS).
    both_coils = [0.0, 0.0, 2.0, 2.0] + [0.0] * 6
    for count, bad in enumerate(([1.0, -0.5] * 5, [math.inf] * 10, both_coils), start=1):
        publisher.publish(coil_command(bad))
        wait_diag(ros, diagnostics, lambda s, v, count=count: v['commands_refused'] == str(count),
                  message=f'{count} refused')
    ros.spin_for(0.2)  # 40 STATE periods: any SETPOINT of a refused command would be applied
    values = diagnostic_values(last_status(diagnostics))
    # Nothing was sent for them: the MCU still runs the good set-points.
    assert mcu.messages(Setpoint) == [setpoint_of(good)]
    assert values['last_setpoint_seq_applied'] == str(good_seq)
    assert values['setpoints_sent'] == '1' and values['commands_refused'] == '3'
    assert values['both_coils_commands'] == '1'
    assert 'both coils of joint 2 on' in values['last_refusal']


def setpoint_of(currents: Sequence[float]) -> Setpoint:
    """The SETPOINT the bridge sends for the 10 graph ``currents`` (module 6 at 0 A)."""
    return Setpoint((*currents, 0.0, 0.0))


def test_stamped_commands_give_the_loop_latency(ros: RosHarness, mcus: list[FakeMcu]) -> None:
    """With MCU stamps the samples are exact and whole STATE periods: with the playout
    (SETPOINT_AT) from the state a command answers to the MCU time it acted
    (≥ 0: this fake MCU's clock moves only with its STATEs); with plain SETPOINTs to the
    first STATE the MCU sent after applying it (≥ 1 period)."""
    mcu = new_mcu(mcus)
    bridge(ros, mcu.path, clock_source='mcu', heartbeat_rate_hz=0.0, command_playout=True)
    latencies = ros.record(Float64, '/spine/loop_latency', LATENCY_QOS)
    diagnostics = ros.record(DiagnosticArray, '/diagnostics')
    answered = answer_states(ros, [0.5, 0.0] * 5)
    activate(ros)
    ros.spin_until(lambda: len(latencies) >= 3, 10.0, 'loop_latency')
    period_s = mcu.period_us * 1e-6
    for msg in latencies.messages:
        periods = msg.data / period_s
        assert periods == pytest.approx(round(periods), abs=1e-6) and 0 <= round(periods) < 100
    status = wait_diag(ros, diagnostics, lambda s, v: int(v['latency_samples']) >= 50,
                       message='50 latency samples')
    values = diagnostic_values(status)
    p50, p99, worst = (float(values[f'latency_{key}_ms']) for key in ('p50', 'p99', 'max'))
    assert 0.0 <= p50 <= p99 <= worst < 1000.0
    assert int(values['timed_setpoints_sent']) > 0
    # At most one sample per STATE answered. The MCU clock starts at 0: the answer to that
    # first state carries stamp 0, i.e. counts as unstamped.
    assert int(values['latency_samples']) <= len(answered)
    assert int(values['unstamped_commands']) <= answered.count(0) <= 1


def test_unstamped_commands_give_no_latency_samples(ros: RosHarness, mcus: list[FakeMcu]) -> None:
    mcu = new_mcu(mcus)
    bridge(ros, mcu.path, heartbeat_rate_hz=0.0)
    latencies = ros.record(Float64, '/spine/loop_latency', LATENCY_QOS)
    diagnostics = ros.record(DiagnosticArray, '/diagnostics')
    publisher = ros.publisher(JointState, '/spine/coil_current_command')
    ros.wait_for_subscribers(publisher)
    activate(ros)
    ros.spin_until(lambda: mcu.messages(Enable), 5.0, 'ENABLE')
    for k in range(20):
        publisher.publish(coil_command([0.1 * (k % 3), 0.0] * 5))  # stamp 0: answers no state
        ros.spin_for(0.01)
    status = wait_diag(ros, diagnostics, lambda s, v: v['unstamped_commands'] == '20'
                       and v['last_setpoint_seq_applied'] == str(mcu.last_setpoint_seq),
                       message='20 unstamped commands sent and applied')
    values = diagnostic_values(status)
    assert values['setpoints_sent'] == '20' and values['latency_samples'] == '0'
    assert math.isnan(float(values['latency_p50_ms']))
    ros.spin_for(2 * 0.1)  # two loop_latency periods
    assert len(latencies) == 0


def test_garbage_and_a_corrupted_frame_are_counted(ros: RosHarness, mcus: list[FakeMcu]) -> None:
    mcu = new_mcu(mcus)
    bridge(ros, mcu.path, heartbeat_rate_hz=0.0)
    states = ros.record(JointState, '/spine/joint_states')
    diagnostics = ros.record(DiagnosticArray, '/diagnostics')
    assert transition(ros, Transition.TRANSITION_CONFIGURE)
    wait_diag(ros, diagnostics, lambda s, v: v['link'] == 'up' and int(v['states_received']) > 0)
    before = diagnostic_values(last_status(diagnostics))
    assert before['crc_errors'] == '0' and before['framing_errors'] == '0'

    # One framing error (a run of garbage ended by 0x00) ...
    mcu.inject(b'\x17\x42\x99\x05\x00')
    # ... and one CRC error: a STATE with one body byte changed (still valid COBS), whose
    # sequence number is then missing: one dropped frame.
    mcu.inject(mcu.corrupted_state_frame())
    received = len(states)
    status = wait_diag(ros, diagnostics, lambda s, v: v['crc_errors'] == '1'
                       and v['framing_errors'] == '1' and v['dropped_frames'] == '1', 5.0,
                       'one CRC, one framing error, one dropped frame')
    assert status.level == DiagnosticStatus.OK
    ros.spin_until(lambda: len(states) > received + 50, 5.0, 'state after the garbage')


# ------------------------------------------------------------------------------ unplug


def test_port_vanishing_is_reported_and_the_bridge_reconnects(
    ros: RosHarness, mcus: list[FakeMcu], tmp_path: Path
) -> None:
    link = tmp_path / 'ttySPINE'
    first = new_mcu(mcus, link)
    node = bridge(ros, str(link), reconnect_min_s=0.02, reconnect_max_s=0.2,
                  link_timeout_s=0.05)
    states = ros.record(JointState, '/spine/joint_states')
    diagnostics = ros.record(DiagnosticArray, '/diagnostics')
    activate(ros)
    ros.spin_until(lambda: len(states) > 20, 5.0, 'state from the first MCU')

    unplugged = time.monotonic()
    first.close()
    status = wait_diag(ros, diagnostics, lambda s, v: s.message.startswith('link down'), 2.0,
                       "'link down' on /diagnostics")
    reported = next(item.time for item in diagnostics.items if item.time >= unplugged and any(
        s.name == NODE and s.message.startswith('link down') for s in item.msg.status))
    assert status.level == DiagnosticStatus.ERROR
    assert reported - unplugged < 0.1, f'loss reported after {reported - unplugged:.3f} s'
    wait_diag(ros, diagnostics, lambda s, v: int(v['reopen_failures']) >= 2, 5.0,
              'reopen attempts on the vanished port')
    assert node.lifecycle_state == 'active'  # the node stays active and keeps retrying

    second = new_mcu(mcus, link)  # replugged: a new pty behind the same path
    received = len(states)
    ros.spin_until(lambda: len(states) > received + 20, 5.0, 'state from the second MCU')
    ros.spin_until(lambda: second.messages(Enable), 5.0, 'ENABLE re-sent')
    assert [type(m) for m in second.messages() if not isinstance(m, Heartbeat)][:2] == [
        Config, Enable]
    wait_diag(ros, diagnostics, lambda s, v: s.level == DiagnosticStatus.OK
              and v['link'] == 'up' and int(v['reconnects']) >= 1, 5.0, 'link up again')


def test_link_timeout_without_state_is_reported(ros: RosHarness, mcus: list[FakeMcu]) -> None:
    mcu = new_mcu(mcus)
    bridge(ros, mcu.path, link_timeout_s=0.05)
    diagnostics = ros.record(DiagnosticArray, '/diagnostics')
    assert transition(ros, Transition.TRANSITION_CONFIGURE)
    wait_diag(ros, diagnostics, lambda s, v: v['link'] == 'up')
    silenced = time.monotonic()
    mcu.streaming = False
    wait_diag(ros, diagnostics, lambda s, v: 'no STATE' in s.message, 2.0, 'link timeout')
    reported = next(item.time for item in diagnostics.items if item.time >= silenced and any(
        s.name == NODE and 'no STATE' in s.message for s in item.msg.status))
    assert reported - silenced < 0.1, f'loss reported after {reported - silenced:.3f} s'
    mcu.streaming = True
    wait_diag(ros, diagnostics, lambda s, v: v['link'] == 'up'
              and s.level == DiagnosticStatus.OK, 5.0,
              'link up after the silence')


# ------------------------------------------------------------------------------ process


def test_sigterm_zeroes_and_disables_before_exit(mcus: list[FakeMcu]) -> None:
    mcu = new_mcu(mcus)
    env = isolated_environment(DOMAIN_ID + 1 if DOMAIN_ID < 101 else 1)
    process = subprocess.Popen(
        [sys.executable, '-m', 'spine_hw_bridge.hw_bridge_node', '--ros-args', '-r',
         '__ns:=/spine', '-p', f'port:={mcu.path}', '-p', f'state_rate_hz:={STATE_RATE_HZ}'],
        cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        deadline = time.monotonic() + 20.0
        while not mcu.messages(Enable) and time.monotonic() < deadline:
            time.sleep(0.02)
        assert mcu.messages(Enable) == [Enable(True)], 'autostart did not enable the MCU'
        mcu.clear()
        process.send_signal(signal.SIGTERM)
        code = process.wait(timeout=10.0)
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
    output = process.stdout.read().decode() if process.stdout else ''
    assert code == 0, output
    sent = [m for m in mcu.messages() if not isinstance(m, Heartbeat)]
    assert sent == [Setpoint((0.0,) * 12), Enable(False)], output


def other_domain(offset: int) -> int:
    """A ROS_DOMAIN_ID next to this module's, for a test with a process of its own."""
    return 1 + (DOMAIN_ID - 1 + offset) % 101


def test_the_bridge_process_spins_the_events_executor(mcus: list[FakeMcu], tmp_path: Path) -> None:
    """Without a guard condition the bridge runs on rclpy's EventsExecutor (no fallback to
    the SingleThreadedExecutor logged) and closes the loop there: it answers its lifecycle
    and ~/enable services and measures the latency of stamped commands (host stamps)."""
    mcu = new_mcu(mcus)
    domain = other_domain(2)
    log = tmp_path / 'hw_bridge.log'
    with log.open('w') as out:
        process = subprocess.Popen(
            [sys.executable, '-m', 'spine_hw_bridge.hw_bridge_node', '--executor', 'events',
             '--ros-args', '-r', '__ns:=/spine', '-p', f'port:={mcu.path}',
             '-p', f'state_rate_hz:={STATE_RATE_HZ}', '-p', f'link_timeout_s:={LENIENT_TIMEOUT_S}'],
            cwd=REPO, env=isolated_environment(domain), stdout=out, stderr=subprocess.STDOUT)
    try:
        with RosHarness(domain) as ros:
            latencies = ros.record(Float64, '/spine/loop_latency', LATENCY_QOS)
            answer_states(ros, [0.5, 0.0] * 5, timeout=30.0)
            ros.spin_until(lambda: len(latencies) >= 3, 20.0, 'loop_latency')
            assert all(0.0 <= msg.data < 1.0 for msg in latencies.messages), latencies.messages
            assert lifecycle_state(ros) == LifecycleStateMsg.PRIMARY_STATE_ACTIVE
            assert ros.call(SetBool, f'{NODE}/enable', SetBool.Request(data=False)).success
            assert lifecycle_state(ros) == LifecycleStateMsg.PRIMARY_STATE_INACTIVE
            assert ros.call(SetBool, f'{NODE}/enable', SetBool.Request(data=True)).success
        process.send_signal(signal.SIGTERM)
        code = process.wait(timeout=10.0)
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
    output = log.read_text()
    assert code == 0, output
    assert 'link up' in output and 'SingleThreadedExecutor' not in output, output


def test_the_playout_is_taken_whole_first_then_moves_one_period_at_a_time() -> None:
    """:class:`PlayoutStep`: the first target at once (every command acted on arrival until
    then); later up by one period per update, down by one period at most once a second."""
    step = PlayoutStep()
    assert step.update(0, 1000, 0.0) == 0  # nothing known yet: act on arrival
    assert step.update(21_000, 1000, 0.1) == 21_000
    assert step.update(25_000, 1000, 0.2) == 22_000
    assert step.update(25_000, 1000, 0.3) == 23_000
    assert step.update(10_000, 1000, 0.4) == 23_000  # lowered 0.2 s ago (the first): wait
    assert step.update(10_000, 1000, 1.1) == 22_000
    assert step.update(10_000, 1000, 1.5) == 22_000
    assert step.update(10_000, 1000, 2.1) == 21_000
    assert step.playout_us == 21_000
