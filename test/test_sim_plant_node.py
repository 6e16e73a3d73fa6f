"""The ``sim_plant`` node as a separate process: lockstep and paced stepping, /clock,
command validation, the paced-mode watchdog, the sign convention and the reset service.

Each module runs on its own ROS_DOMAIN_ID with localhost-only discovery. No test asserts a
wall-clock speed; paced-mode counts are loose. Uses the shared test/ros_harness.py.
"""

from __future__ import annotations

import math
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from itertools import pairwise
from pathlib import Path

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node
from rclpy.parameter import Parameter
from ros_harness import RosHarness, diagnostic_values, domain_id_for, isolated_environment
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, Float64MultiArray
from std_srvs.srv import Trigger

from spine_control.core.params import N_COILS
from spine_control.nodes.common import COIL_LABELS, CONTROL_QOS, LATENCY_QOS
from spine_sim.sim_plant_node import stamp_from_ns

ROOT = Path(__file__).resolve().parent.parent
DOMAIN_ID = domain_id_for(__file__)
RATE_HZ = 1000
PERIOD_NS = 1_000_000_000 // RATE_HZ
IDLE_S = 0.3
STALL_S = 0.6  # lockstep_stall_tolerance_s: no idle advance sooner after an answer
NAMESPACE = '/spine'
PACED_NAMESPACE = '/spine_paced'  # both plants live at once in the module's domain


def ros_env() -> dict[str, str]:
    return isolated_environment(DOMAIN_ID)


def to_ns(stamp) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def currents(**values: float) -> list[float]:
    """10 set-points from keyword labels, e.g. ``currents(j1c1=2.0)``."""
    out = [0.0] * N_COILS
    for label, value in values.items():
        out[COIL_LABELS.index(label)] = value
    return out


class PlantProcess:
    """``python -m spine_sim.sim_plant_node`` with its output captured to a file."""

    def __init__(
        self, tmp_path: Path, name: str, *parameters: str, namespace: str = NAMESPACE
    ) -> None:
        self.log = tmp_path / f'{name}.log'
        args = [sys.executable, '-m', 'spine_sim.sim_plant_node', '--ros-args',
                '-r', f'__ns:={namespace}']
        for parameter in parameters:
            args += ['-p', parameter]
        with self.log.open('w') as handle:
            self.process = subprocess.Popen(
                args, cwd=ROOT, env=ros_env(), stdout=handle, stderr=subprocess.STDOUT
            )

    def output(self) -> str:
        return self.log.read_text()

    def stop(self, sig: int = signal.SIGINT) -> int:
        """Stop with ``sig``; return the exit code (kills after 10 s)."""
        if self.process.poll() is None:
            self.process.send_signal(sig)
            try:
                self.process.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
                return -9
        return self.process.returncode


class Probe:
    """A :class:`RosHarness` (own rclpy Context) whose probe records the plant's outputs,
    sends commands and can echo a fixed command on every state (a trivial controller)."""

    def __init__(self, *, namespace: str = NAMESPACE, use_sim_time: bool = False) -> None:
        name = namespace.strip('/')
        self.ros = RosHarness(DOMAIN_ID, probe_name=f'{name}_probe')
        self.namespace = namespace
        self.states: list[JointState] = []
        self.coil_currents: list[Float64MultiArray] = []
        self.clock: list[int] = []
        self.diagnostics: list[dict[str, str]] = []
        self.echo: list[float] | None = None
        node = self.ros.probe
        node.create_subscription(JointState, f'{namespace}/joint_states', self._on_state,
                                 CONTROL_QOS)
        node.create_subscription(Float64MultiArray, f'{namespace}/coil_currents',
                                 self.coil_currents.append, CONTROL_QOS)
        node.create_subscription(Clock, '/clock', lambda msg: self.clock.append(to_ns(msg.clock)),
                                 CONTROL_QOS)
        node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diagnostics, 10)
        self.command = node.create_publisher(
            JointState, f'{namespace}/coil_current_command', CONTROL_QOS
        )
        self.latency: list[float] = []
        node.create_subscription(Float64, f'{namespace}/loop_latency',
                                 lambda msg: self.latency.append(msg.data), LATENCY_QOS)
        # A node on simulated time, subscribed to /clock by its TimeSource (best effort).
        self.sim_time_node = self.ros.add_node(Node(
            f'{name}_sim_time_probe', context=self.ros.context,
            parameter_overrides=[Parameter('use_sim_time', value=use_sim_time)],
        ))

    def _on_state(self, msg: JointState) -> None:
        self.states.append(msg)
        if self.echo is not None:
            self.send(self.echo)  # the answer to this state: its stamp

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        for status in msg.status:
            if status.name == f'{self.namespace}/sim_plant':
                self.diagnostics.append(diagnostic_values(status))

    def send(self, values: list[float], stamp_ns: int | None = None) -> None:
        """Publish a coil_current_command with ``values`` (A); stamped with ``stamp_ns``,
        by default the newest state's stamp (the answer to it); 0 = answers no state."""
        if stamp_ns is None:
            stamp_ns = to_ns(self.states[-1].header.stamp) if self.states else 0
        msg = JointState(name=list(COIL_LABELS), effort=[float(v) for v in values])
        msg.header.stamp = stamp_from_ns(stamp_ns)
        self.command.publish(msg)

    def spin_until(self, predicate: Callable[[], object], timeout_s: float = 10.0) -> bool:
        """Spin until ``predicate()``; False (not an exception) on timeout."""
        try:
            self.ros.spin_until(predicate, timeout_s)
        except AssertionError:
            return False
        return True

    def spin_for(self, seconds: float) -> None:
        self.ros.spin_for(seconds)

    def connect(self) -> None:
        """Wait until the plant is discovered both ways and publishing."""
        assert self.spin_until(
            lambda: self.command.get_subscription_count() > 0 and len(self.states) > 0, 30.0
        ), 'sim_plant did not come up'

    def reset(self) -> int:
        """Call ``~/reset``; return the stamp (ns) of the state it publishes."""
        count = len(self.states)
        response = self.ros.call(Trigger, f'{self.namespace}/sim_plant/reset', Trigger.Request())
        assert response.success, response.message
        assert self.spin_until(lambda: len(self.states) > count)
        self.settle()
        return to_ns(self.states[-1].header.stamp)

    def set_parameter(self, **values: object) -> list:
        return self.ros.set_parameters(f'{self.namespace}/sim_plant', **values)

    def run_echo(
        self, values: list[float], steps: int, timeout_s: float = 60.0
    ) -> list[JointState]:
        """Answer each state with ``values`` until ``steps`` more states arrived."""
        start = len(self.states)
        self.echo = values
        self.send(values)
        try:
            assert self.spin_until(lambda: len(self.states) >= start + steps, timeout_s)
        finally:
            self.echo = None
        return self.states[start:]

    def settle(self, quiet_s: float = 0.05) -> None:
        """Spin until nothing new arrived for ``quiet_s`` (in-flight messages drained)."""
        count = -1
        while count != len(self.states):
            count = len(self.states)
            self.spin_for(quiet_s)

    def close(self) -> None:
        self.ros.close()


@pytest.fixture(scope='module')
def lockstep(tmp_path_factory) -> Iterator[tuple[PlantProcess, Probe]]:
    tmp = tmp_path_factory.mktemp('sim_plant_lockstep')
    plant = PlantProcess(
        tmp, 'lockstep', 'mode:=lockstep', f'rate_hz:={RATE_HZ}', f'lockstep_idle_s:={IDLE_S}',
        f'lockstep_stall_tolerance_s:={STALL_S}', 'use_sim_time:=true',
    )
    probe = Probe()
    try:
        probe.connect()
        yield plant, probe
    finally:
        probe.close()
        code = plant.stop(signal.SIGTERM)
        assert code == 0, f'sim_plant exit code {code} on SIGTERM:\n{plant.output()}'


@pytest.fixture(scope='module')
def paced(tmp_path_factory) -> Iterator[tuple[PlantProcess, Probe]]:
    tmp = tmp_path_factory.mktemp('sim_plant_paced')
    # use_sim_time:=true must be ignored: a plant on sim time would wait for its own /clock.
    plant = PlantProcess(
        tmp, 'paced', 'mode:=paced', 'rate_hz:=500', 'input_timeout_s:=0.05',
        'use_sim_time:=true', namespace=PACED_NAMESPACE,
    )
    probe = Probe(namespace=PACED_NAMESPACE, use_sim_time=True)
    try:
        probe.connect()
        yield plant, probe
    finally:
        probe.close()
        code = plant.stop(signal.SIGINT)
        assert code == 0, f'sim_plant exit code {code} on SIGINT:\n{plant.output()}'


# --------------------------------------------------------------------------- pure helpers


def test_stamp_from_ns_is_exact():
    stamp = stamp_from_ns(12_345_000_001_000)
    assert (stamp.sec, stamp.nanosec) == (12_345, 1_000)


def test_help_lists_topics_and_parameters_without_ros():
    result = subprocess.run(
        [sys.executable, '-m', 'spine_sim.sim_plant_node', '--help'],
        cwd=ROOT, env=ros_env(), capture_output=True, text=True, timeout=60, check=False,
    )
    assert result.returncode == 0, result.stderr
    for word in ('coil_current_command', 'joint_states', 'coil_currents', '/clock', '~/reset',
                 'mode', 'rate_hz', 'lockstep_idle_s', 'input_timeout_s', 'real_time_factor',
                 'initial_positions_deg'):
        assert word in result.stdout


@pytest.mark.parametrize(
    ('parameter', 'named'),
    [('mode:=fast', 'mode'),
     ('rate_hz:=3000', 'physics_timestep_s'),
     ('current_loop.rate_hz:=21000.0', 'current_loop.rate_hz'),
     ('initial_positions_deg:=[0.0,0.0,9.0,0.0,0.0]', 'initial_positions_deg[2]')],
)
def test_bad_parameter_at_start_exits_non_zero_naming_it(tmp_path, parameter, named):
    plant = PlantProcess(tmp_path, 'bad', parameter)
    try:
        code = plant.process.wait(timeout=60)
    finally:
        plant.stop(signal.SIGKILL)
    assert code not in (0, None)
    assert named in plant.output()


# --------------------------------------------------------------------------- lockstep


def test_lockstep_advances_exactly_one_period_per_command(lockstep):
    _, probe = lockstep
    probe.reset()
    probe.clock.clear()
    start = len(probe.states) - 1
    states = probe.run_echo(currents(j1c1=0.1), 200)
    probe.settle()
    stamps = [to_ns(state.header.stamp) for state in probe.states]
    steps = np.diff(stamps[start:])
    assert len(steps) >= 200
    assert np.all(steps == PERIOD_NS), f'stamp steps (ns): {sorted(set(steps.tolist()))}'
    # /clock carried exactly the same times, in order.
    assert probe.clock[-len(steps):] == stamps[start + 1:]
    assert [state.name for state in states[:1]] == [[f'joint_{i}' for i in range(1, 6)]]
    assert all(len(s.position) == len(s.velocity) == len(s.effort) == 5 for s in states)


def test_lockstep_unstamped_commands_do_not_advance(lockstep):
    """Commands that answer no state (stamp 0: the watchdogs' zeros, a hand-made command)
    must not count as answers, or the pairing slips a step; a stamped zero answer does."""
    _, probe = lockstep
    probe.settle()
    before = len(probe.states)
    for _ in range(20):
        probe.send(currents(), stamp_ns=0)
        probe.send(currents(j1c1=0.5), stamp_ns=0)
        probe.spin_for(0.002)
    probe.spin_for(IDLE_S * 0.5)
    # Forty unstamped commands in well under one idle period: no state beyond idle advances.
    assert len(probe.states) - before <= 1
    count = len(probe.states)
    probe.send(currents())  # stamped with the current state: the answer, zero or not
    assert probe.spin_until(lambda: len(probe.states) > count, 0.5 * IDLE_S), \
        probe.diagnostics[-1]
    probe.settle()
    assert probe.spin_until(
        lambda: int(probe.diagnostics[-1]['unstamped_commands']) >= 40, 2.0)


def test_lockstep_late_answer_to_an_idled_state_does_not_advance_the_new_one(lockstep):
    """A stalled controller still answers the state the plant idled past; pairing that
    answer with the new state would leave every later command a step late for good."""
    _, probe = lockstep
    probe.reset()
    probe.run_echo(currents(j1c1=0.1), 20)  # a live controller
    probe.settle()
    count = len(probe.states)
    # A stall past the tolerance: the plant idles on.
    assert probe.spin_until(lambda: len(probe.states) > count, STALL_S + 2 * IDLE_S)
    idled = len(probe.states)
    left_behind = to_ns(probe.states[count - 1].header.stamp)
    probe.send(currents(j1c1=0.1), stamp_ns=left_behind)  # the late answer
    probe.spin_for(0.25 * IDLE_S)
    assert len(probe.states) == idled, 'a late answer advanced the new state'
    probe.send(currents(j1c1=0.1))  # the answer to the new state
    assert probe.spin_until(lambda: len(probe.states) > idled, 0.5 * IDLE_S)
    probe.settle()


def test_lockstep_waits_out_a_controller_stall_shorter_than_the_tolerance(lockstep):
    _, probe = lockstep
    probe.reset()
    probe.run_echo(currents(j1c1=0.1), 5)
    probe.settle()
    waiting = len(probe.states)
    probe.spin_for(STALL_S - 0.25)  # longer than lockstep_idle_s, shorter than the tolerance
    assert len(probe.states) == waiting, 'idled during a short controller stall'
    probe.send(currents(j1c1=0.1))  # the stalled controller's answer: paired, one step
    assert probe.spin_until(lambda: len(probe.states) > waiting, 0.5 * IDLE_S)
    probe.settle()


def test_lockstep_first_answer_of_a_new_controller_advances_after_a_dead_one(lockstep):
    """A controller started after the first one died is paired from its first answer."""
    _, probe = lockstep
    probe.reset()
    probe.run_echo(currents(j1c1=0.1), 5)
    probe.spin_for(STALL_S + 12 * IDLE_S)  # the controller is gone; the plant idles on
    probe.settle()
    idled = len(probe.states)
    probe.send(currents(j1c1=0.1))
    assert probe.spin_until(lambda: len(probe.states) > idled, 0.5 * IDLE_S)
    probe.settle()


def test_lockstep_answers_act_at_their_own_state_time(lockstep):
    """Lockstep latency, from the commands' stamps, is zero: each answer acts from its
    state's time; loop_latency says so."""
    _, probe = lockstep
    probe.reset()
    probe.latency.clear()
    probe.run_echo(currents(j1c1=0.1), 300)
    probe.settle()
    assert probe.spin_until(lambda: probe.latency and probe.diagnostics
                            and int(probe.diagnostics[-1]['latency_samples']) > 0, 2.0)
    assert probe.latency[-1] == 0.0
    assert float(probe.diagnostics[-1]['latency_max_ms']) == 0.0


def test_lockstep_stamps_of_no_published_state_are_counted_not_applied(lockstep):
    _, probe = lockstep
    probe.settle()
    count = len(probe.states)
    unknown = int(probe.diagnostics[-1]['unknown_stamp_commands'])
    probe.send(currents(j1c1=1.0), stamp_ns=to_ns(probe.states[-1].header.stamp) + 123)
    probe.spin_for(0.25 * IDLE_S)
    assert len(probe.states) == count
    assert probe.spin_until(
        lambda: int(probe.diagnostics[-1]['unknown_stamp_commands']) == unknown + 1, 2.0)


def test_lockstep_rate_figure(lockstep, capsys):
    """Not asserted beyond progress: prints sim-time steps per wall second with an echo."""
    _, probe = lockstep
    probe.settle()
    steps = 1000
    wall = time.monotonic()
    states = probe.run_echo(currents(j1c1=0.1), steps)
    wall = time.monotonic() - wall
    sim = (to_ns(states[-1].header.stamp) - to_ns(states[0].header.stamp)) / 1e9
    with capsys.disabled():
        print(f'\n[sim_plant lockstep] {steps / wall:.0f} steps/s, '
              f'sim/wall = {sim / wall:.2f} at {RATE_HZ} Hz (echo controller in-process)')
    probe.settle()
    assert sim > 0


def test_lockstep_idle_advances_with_zero_current(lockstep):
    _, probe = lockstep
    probe.reset()
    probe.run_echo(currents(j1c1=2.0), 50)
    probe.settle()
    held = float(probe.coil_currents[-1].data[0])
    assert held == pytest.approx(2.0, abs=0.05)  # the PI loop holds the 2 A command
    last = to_ns(probe.states[-1].header.stamp)
    count, measured = len(probe.states), len(probe.coil_currents)
    # No command for a few idle periods: the plant must step on by itself, with zero current.
    assert probe.spin_until(lambda: len(probe.states) >= count + 3, 10 * IDLE_S)
    probe.settle()
    idle = [to_ns(state.header.stamp) for state in probe.states[count:]]
    assert np.all(np.diff([last, *idle]) == PERIOD_NS)
    assert probe.spin_until(lambda: probe.clock[-1] == idle[-1], 1.0)  # /clock went along
    # Zero set-point: the buck free-wheels, so the coil current decays with L/R (<= 20 ms)
    # every idle step, where a held 2 A set-point would keep it at 2 A.
    coil_1 = [held, *(float(msg.data[0]) for msg in probe.coil_currents[measured:])]
    assert len(coil_1) >= 4
    assert all(later < 0.98 * earlier for earlier, later in pairwise(coil_1))


def test_coil_1_current_tilts_joint_1_positive_and_coil_2_negative(lockstep):
    _, probe = lockstep
    probe.reset()
    states = probe.run_echo(currents(j1c1=2.0), 400)
    probe.settle()
    position = np.degrees(states[-1].position)
    assert position[0] > 0.3, f'joint 1 at {position[0]:.3f} deg under coil 1'
    assert states[-1].effort[0] > 0.05
    measured = np.asarray(probe.coil_currents[-1].data)
    assert measured[0] == pytest.approx(2.0, abs=0.1)
    assert np.all(np.abs(measured[1:]) < 0.05)
    assert probe.coil_currents[-1].layout.dim[0].label == ','.join(COIL_LABELS)

    probe.reset()
    states = probe.run_echo(currents(j1c2=2.0), 400)
    probe.settle()
    assert np.degrees(states[-1].position[0]) < -0.3
    assert states[-1].effort[0] < -0.05


def test_bad_commands_are_refused_without_advancing_and_the_node_keeps_running(lockstep):
    plant, probe = lockstep
    probe.reset()
    last = to_ns(probe.states[-1].header.stamp)
    count = len(probe.states)

    def refused() -> int:
        return int(probe.diagnostics[-1]['commands_refused']) if probe.diagnostics else 0

    start_refused = refused()
    start_both = int(probe.diagnostics[-1]['both_coils_commands']) if probe.diagnostics else 0
    bad = [[0.0] * 9, currents(j2c2=math.nan), currents(j3c1=-1.0),
           currents(j4c1=3.0, j4c2=3.0), currents(j1c1=3.5)]
    for data in bad:
        probe.send(data)
    probe.spin_for(IDLE_S / 3)  # well inside the idle time: nothing may advance
    assert len(probe.states) == count, 'a refused command advanced the plant'
    assert probe.spin_until(lambda: refused() >= start_refused + 5, 5.0)
    assert probe.diagnostics[-1]['last_refusal'] == 'effort[0] (j1c1): 3.5 A above the 3 A limit'
    assert int(probe.diagnostics[-1]['both_coils_commands']) == start_both + 1
    assert 'so far): effort: expected 10' in plant.output()
    # Still running: a good command advances exactly one period.
    count = len(probe.states)
    probe.send(currents())
    assert probe.spin_until(lambda: len(probe.states) > count)
    assert to_ns(probe.states[count].header.stamp) in (last + PERIOD_NS, last + 2 * PERIOD_NS)
    assert plant.process.poll() is None


def test_reset_returns_to_initial_positions_without_time_going_back(lockstep):
    _, probe = lockstep
    probe.reset()
    probe.run_echo(currents(j2c1=2.5), 200)
    probe.settle()
    tilted = to_ns(probe.states[-1].header.stamp)
    assert np.degrees(probe.states[-1].position[1]) > 0.3
    stamp = probe.reset()
    assert stamp >= tilted
    assert np.allclose(np.degrees(probe.states[-1].position), 0.0, atol=0.05)
    assert np.allclose(probe.states[-1].velocity, 0.0, atol=1e-3)


def test_parameter_sets_are_validated(lockstep):
    plant, probe = lockstep
    (sim_time,) = probe.set_parameter(use_sim_time=True)
    assert not sim_time.successful and '/clock source' in sim_time.reason
    (positions,) = probe.set_parameter(initial_positions_deg=[0.0, 0.0, 0.0, 6.0, 0.0])
    assert not positions.successful and 'initial_positions_deg[3]' in positions.reason
    (short,) = probe.set_parameter(initial_positions_deg=[0.0, 0.0])
    assert not short.successful and 'expected 5' in short.reason
    (rate,) = probe.set_parameter(rate_hz=500)
    assert not rate.successful  # read only: the period is fixed for the run
    (gain,) = probe.set_parameter(**{'current_loop.kp_v_per_a': 10.0})
    assert not gain.successful
    (idle,) = probe.set_parameter(lockstep_idle_s=IDLE_S)
    assert idle.successful
    (stall,) = probe.set_parameter(lockstep_stall_tolerance_s=-1.0)
    assert not stall.successful
    assert plant.process.poll() is None


# --------------------------------------------------------------------------- paced


def test_paced_publishes_at_about_the_rate_even_with_use_sim_time_requested(paced):
    plant, probe = paced
    probe.states.clear()
    probe.spin_for(1.0)
    # 500 Hz for ~1 s of wall time; loose bounds, no speed assertion.
    assert 100 < len(probe.states) < 1500, len(probe.states)
    stamps = np.array([to_ns(state.header.stamp) for state in probe.states])
    steps = np.diff(stamps)
    # Every step is one period; the probe may miss a sample when it falls behind (depth 10).
    assert np.all(steps > 0) and np.all(steps % 2_000_000 == 0)
    assert np.mean(steps == 2_000_000) > 0.5
    assert 'use_sim_time:=true ignored' in plant.output()
    # A use_sim_time subscriber (TimeSource QoS) follows the plant's /clock.
    # (The probe's states can trail its /clock, which keeps only the newest time, by the
    # backlog of a probe behind on a busy machine: it catches up to that time.)
    now = probe.sim_time_node.get_clock().now().nanoseconds
    assert stamps[0] <= now
    assert probe.spin_until(lambda: to_ns(probe.states[-1].header.stamp) >= now, 5.0)
    assert to_ns(probe.states[-1].header.stamp) - now < 100_000_000


def test_paced_stamps_are_wall_time_and_latency_is_measured_from_them(paced):
    """Paced stamps follow the system clock (nodes on wall time and on /clock agree); the
    state → application latency of answered states is whole periods, at least one, and
    loop_latency publishes it."""
    _, probe = paced
    probe.spin_for(0.1)
    assert abs(to_ns(probe.states[-1].header.stamp) / 1e9 - time.time()) < 1.0
    probe.latency.clear()
    probe.run_echo(currents(j1c1=0.2), 500)
    assert probe.spin_until(lambda: len(probe.latency) >= 2, 2.0)
    assert all(value >= 0.002 - 1e-9 and round(value / 0.002, 6) % 1 == 0
               for value in probe.latency), probe.latency
    diagnostics = probe.diagnostics[-1]
    assert int(diagnostics['latency_samples']) > 100
    assert float(diagnostics['latency_p50_ms']) >= 2.0


def test_paced_stale_command_falls_back_to_zero_current(paced):
    _, probe = paced

    def coil_1() -> float:
        return float(probe.coil_currents[-1].data[0]) if probe.coil_currents else 0.0

    # Commands at 100 Hz (every 10 ms < input_timeout_s): the current follows the command.
    deadline = time.monotonic() + 0.4
    while time.monotonic() < deadline:
        probe.send(currents(j1c1=2.0))
        probe.spin_for(0.01)
    assert coil_1() == pytest.approx(2.0, abs=0.1)
    # Then silence: after input_timeout_s the plant applies zero (the MCU watchdog).
    assert probe.spin_until(lambda: coil_1() < 0.05, 2.0)
    probe.spin_for(0.1)
    assert max(abs(value) for value in probe.coil_currents[-1].data) < 0.05
    assert probe.diagnostics and int(probe.diagnostics[-1]['stale_command_steps']) > 0



def test_paced_stamps_stay_on_the_wall_clock_when_steps_are_dropped(paced):
    """A stalled plant (SIGSTOP, far longer than its catch-up) drops steps: their time is
    skipped, so the stamps after the stall are wall time again, not behind it."""
    plant, probe = paced
    probe.spin_for(0.2)
    dropped = int(probe.diagnostics[-1]['dropped_steps'])
    plant.process.send_signal(signal.SIGSTOP)
    time.sleep(0.5)
    plant.process.send_signal(signal.SIGCONT)
    assert probe.spin_until(
        lambda: int(probe.diagnostics[-1]['dropped_steps']) > dropped + 100, 5.0)
    probe.spin_for(0.2)
    assert abs(to_ns(probe.states[-1].header.stamp) / 1e9 - time.time()) < 0.2
