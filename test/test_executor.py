"""The executor a spine process spins (``run_node``, ``spine_bringup --single-process``).

rclpy's EventsExecutor is the default; these tests prove that what the nodes rely on still
works on it, each against the SingleThreadedExecutor as the reference: services, parameters
set and read over their services (``ros2 param set/get``), lifecycle transitions, steady-clock
timers, sim-time timers on ``/clock``, and a clean exit on SIGINT/SIGTERM (exit code 0, no
traceback, no hang, no CPU left burning), also while callbacks are busy and during start-up.
The other exits of ``run_node`` keep their codes (2 for a refused parameter, 1 and the
traceback for an exception in a callback, 0 when a callback shut the context down).

Every node runs as a subprocess driven from an rclpy harness in the test process, on this
module's own ROS_DOMAIN_ID with localhost-only discovery.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from lifecycle_msgs.msg import State as LifecycleStateMsg
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetState
from rcl_interfaces.srv import GetParameters, ListParameters
from ros_harness import RosHarness, cpu_cores, domain_id_for, isolated_environment
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from std_srvs.srv import Trigger

from spine_control.launch.config import EXECUTORS as BRINGUP_EXECUTORS
from spine_control.launch.config import GraphConfig
from spine_control.launch.graph import SpineGraph
from spine_control.nodes.common import make_joint_state
from spine_control.nodes.executors import DEFAULT_EXECUTOR, EXECUTORS

ROOT = Path(__file__).resolve().parent.parent
DOMAIN_ID = domain_id_for(__file__)
COMPARED = ('events', 'single')
"""The default executor and the reference it must behave like."""
BURN_CORES = 0.25
"""CPU (cores) above which an idle node counts as burning: an idle node uses a few percent;
a busy-waiting executor takes a whole core, and still more than this on a loaded machine."""
EXIT_TIMEOUT_S = 10.0
"""Hang guard for an exit after a signal (not a speed requirement)."""

MANAGED_NODE = '''
"""A LifecycleNode and a few misbehaving nodes, run through run_node (test_executor.py)."""
import sys
import time

import rclpy
from rclpy.lifecycle import LifecycleNode, TransitionCallbackReturn
from rclpy.node import Node
from std_msgs.msg import String

from spine_control.nodes.executors import run_node
from spine_control.nodes.health import steady_clock


class Managed(LifecycleNode):
    """Publishes 'tick' on a 100 Hz steady timer while active."""

    def __init__(self) -> None:
        super().__init__('managed')
        self._timer = None
        self._publisher = self.create_publisher(String, 'ticks', 10)

    def on_activate(self, state):
        self._timer = self.create_timer(0.01, self._tick, clock=steady_clock())
        return super().on_activate(state)

    def on_deactivate(self, state):
        self.destroy_timer(self._timer)
        self._timer = None
        return super().on_deactivate(state)

    def _tick(self) -> None:
        self._publisher.publish(String(data='tick'))


class SlowStart(Node):
    """Takes 1.5 s to construct (a signal then arrives before the executor spins)."""

    def __init__(self) -> None:
        super().__init__('slow_start')
        print('constructing', flush=True)
        time.sleep(1.5)


class Raises(Node):
    """Its first timer callback raises."""

    def __init__(self) -> None:
        super().__init__('raises')
        self.create_timer(0.2, self._tick)

    def _tick(self) -> None:
        raise ValueError('boom from a callback')


class ShutsDown(Node):
    """Its first timer callback shuts the context down (as rclpy.shutdown() from a node)."""

    def __init__(self) -> None:
        super().__init__('shuts_down')
        self.create_timer(0.2, self._tick)

    def _tick(self) -> None:
        rclpy.shutdown()


if __name__ == '__main__':
    factory = {cls.__name__: cls for cls in (Managed, SlowStart, Raises, ShutsDown)}[sys.argv[1]]
    sys.exit(run_node(factory, sys.argv[1:], 'test node'))
'''


ROS_PROBE_NAME = 'executor_test'
"""Name of the :class:`RosHarness` probe node of the shared ``ros`` fixture (conftest)."""


class NodeProcess:
    """A node as a subprocess (``argv`` after the interpreter), its output in a log file."""

    def __init__(self, tmp_path: Path, name: str, argv: list[str]) -> None:
        self.log = tmp_path / f'{name}.log'
        with self.log.open('w') as handle:
            self.process = subprocess.Popen(
                [sys.executable, *argv], cwd=ROOT, env=isolated_environment(DOMAIN_ID),
                stdout=handle, stderr=subprocess.STDOUT)

    @property
    def output(self) -> str:
        return self.log.read_text()

    def cpu_cores(self, seconds: float) -> float:
        """CPU used over the next ``seconds`` of wall time, in cores."""
        return cpu_cores(self.process.pid, seconds)

    def wait(self, timeout_s: float = EXIT_TIMEOUT_S) -> int:
        """Exit code; fails the test (after a SIGKILL) when the process hangs."""
        try:
            return self.process.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            cores = self.cpu_cores(1.0)
            self.process.kill()
            self.process.wait()
            raise AssertionError(f'no exit within {timeout_s} s (burning {cores:.2f} cores):\n'
                                 f'{self.output}') from None

    def stop(self, signum: int = signal.SIGINT) -> int:
        """Send ``signum`` and return the exit code."""
        self.process.send_signal(signum)
        return self.wait()

    def kill(self) -> None:
        if self.process.poll() is None:
            self.process.kill()
            self.process.wait()


@pytest.fixture
def processes() -> Iterator[list[NodeProcess]]:
    started: list[NodeProcess] = []
    yield started
    for process in started:
        process.kill()


def start_node(processes: list[NodeProcess], tmp_path: Path, module: str, executor: str,
               *parameters: str, name: str | None = None) -> NodeProcess:
    """``python -m module --executor executor --ros-args -r __ns:=/spine -p ...``."""
    argv = ['-m', module, '--executor', executor, '--ros-args', '-r', '__ns:=/spine']
    for parameter in parameters:
        argv += ['-p', parameter]
    process = NodeProcess(tmp_path, name or f'{module.rsplit(".", 1)[-1]}_{executor}', argv)
    processes.append(process)
    return process


def start_test_node(processes: list[NodeProcess], tmp_path: Path, node: str,
                    executor: str) -> NodeProcess:
    """One of the nodes of :data:`MANAGED_NODE`, through ``run_node``."""
    script = tmp_path / 'managed_node.py'
    script.write_text(MANAGED_NODE)
    process = NodeProcess(tmp_path, f'{node}_{executor}',
                          [str(script), node, '--executor', executor])
    processes.append(process)
    return process


def wait_for_node(ros: RosHarness, process: NodeProcess, name: str, namespace: str = '/spine',
                  timeout: float = 30.0) -> None:
    def present() -> bool:
        assert process.process.poll() is None, f'exited early:\n{process.output}'
        return (name, namespace) in ros.probe.get_node_names_and_namespaces()

    ros.spin_until(present, timeout, f'node {namespace}/{name}')


def assert_clean(process: NodeProcess, code: int) -> None:
    output = process.output
    assert code == 0, output
    assert 'Traceback' not in output and 'Exception in' not in output, output
    assert 'exception was never retrieved' not in output, output  # a callback failed late


# ---------------------------------------------------------------------- the choice


def test_one_executor_choice_shared_by_the_nodes_and_the_bringup() -> None:
    assert DEFAULT_EXECUTOR == 'events'
    assert BRINGUP_EXECUTORS == EXECUTORS
    config = GraphConfig()
    assert config.executor == DEFAULT_EXECUTOR
    graph = SpineGraph(GraphConfig(executor='single'))
    for name in config.nodes:
        argv = graph.node_argv(name)
        assert argv[argv.index('--executor') + 1] == 'single'
        assert argv.index('--executor') < argv.index('--ros-args')  # run_node's, not rclpy's
    single = SpineGraph(GraphConfig(single_process=True, executor='multi')).single_process_argv()
    assert single[single.index('--executor') + 1] == 'multi'
    with pytest.raises(ValueError, match="executor: expected one of events, single, multi"):
        GraphConfig(executor='fast')  # type: ignore[arg-type]


def test_node_help_offers_the_executors_and_an_unknown_one_is_refused() -> None:
    run = [sys.executable, '-m', 'spine_control.nodes.current_allocator']
    help_text = subprocess.run([*run, '--help'], capture_output=True, text=True, timeout=60,
                               check=True).stdout
    assert '--executor {events,single,multi}' in help_text
    refused = subprocess.run([*run, '--executor', 'fast'], capture_output=True, text=True,
                             timeout=60, env=isolated_environment(DOMAIN_ID))
    assert refused.returncode == 2
    assert "invalid choice: 'fast'" in refused.stderr


# ---------------------------------------------------------------------- shutdown


@pytest.mark.parametrize('signum', [signal.SIGINT, signal.SIGTERM], ids=['SIGINT', 'SIGTERM'])
@pytest.mark.parametrize('executor', EXECUTORS)
def test_a_busy_node_exits_cleanly_on_a_signal(ros: RosHarness, processes: list[NodeProcess],
                                               tmp_path: Path, executor: str,
                                               signum: int) -> None:
    """The paced plant (a 1 kHz timer publishing three topics) is signalled mid-stream (the
    MultiThreadedExecutor too: its callbacks in flight must finish before the node goes)."""
    plant = start_node(processes, tmp_path, 'spine_sim.sim_plant_node', executor,
                       'mode:=paced', 'rate_hz:=1000')
    states = ros.record(JointState, '/spine/joint_states')
    ros.spin_until(lambda: len(states) >= 200, 30.0, '200 joint_states')
    assert_clean(plant, plant.stop(signum))


@pytest.mark.parametrize('executor', COMPARED)
def test_an_idle_node_burns_no_cpu_and_exits_on_sigint(ros: RosHarness,
                                                       processes: list[NodeProcess],
                                                       tmp_path: Path, executor: str) -> None:
    """rclpy 7.1's EventsExecutor, spun without a timeout, busy-waits on a whole core. The
    node's start-up may still be running when it is discoverable (0.32 cores over the first
    2 s once on a slow host), so up to three 2 s windows are measured: an idle node settles
    within them, a busy-waiting one never does."""
    controller = start_node(processes, tmp_path, 'spine_control.nodes.joint_controller',
                            executor)
    wait_for_node(ros, controller, 'joint_controller')
    windows = []
    for _ in range(3):
        windows.append(controller.cpu_cores(2.0))
        if windows[-1] < BURN_CORES:
            break
    assert windows[-1] < BURN_CORES, f'cores while idle, per 2 s window: {windows}'
    assert_clean(controller, controller.stop(signal.SIGINT))


@pytest.mark.parametrize('executor', COMPARED)
def test_a_signal_during_start_up_exits_cleanly(processes: list[NodeProcess], tmp_path: Path,
                                                executor: str) -> None:
    node = start_test_node(processes, tmp_path, 'SlowStart', executor)
    deadline = time.monotonic() + 30.0
    while 'constructing' not in node.output:
        assert node.process.poll() is None and time.monotonic() < deadline, node.output
        time.sleep(0.02)
    assert_clean(node, node.stop(signal.SIGINT))


@pytest.mark.parametrize('executor', COMPARED)
def test_a_context_shut_down_by_a_callback_is_a_clean_exit(processes: list[NodeProcess],
                                                           tmp_path: Path,
                                                           executor: str) -> None:
    node = start_test_node(processes, tmp_path, 'ShutsDown', executor)
    assert_clean(node, node.wait(30.0))


@pytest.mark.parametrize('executor', COMPARED)
def test_an_exception_in_a_callback_ends_the_process_with_its_traceback(
        processes: list[NodeProcess], tmp_path: Path, executor: str) -> None:
    node = start_test_node(processes, tmp_path, 'Raises', executor)
    assert node.wait(30.0) == 1, node.output
    assert 'ValueError: boom from a callback' in node.output


@pytest.mark.parametrize('executor', COMPARED)
def test_a_refused_parameter_still_exits_with_code_2(tmp_path: Path, executor: str) -> None:
    result = subprocess.run(
        [sys.executable, '-m', 'spine_control.nodes.joint_controller', '--executor', executor,
         '--ros-args', '-p', 'input_timeout_s:=-1.0'],
        cwd=ROOT, env=isolated_environment(DOMAIN_ID), capture_output=True, text=True,
        timeout=60)
    assert result.returncode == 2, result.stdout + result.stderr
    assert 'parameter refused' in result.stderr and 'input_timeout_s' in result.stderr


# ---------------------------------------------------------------------- services, parameters


@pytest.mark.parametrize('executor', COMPARED)
def test_services_and_parameter_services_answer(ros: RosHarness, processes: list[NodeProcess],
                                                tmp_path: Path, executor: str) -> None:
    generator = start_node(processes, tmp_path, 'spine_control.nodes.trajectory_generator',
                           executor)
    wait_for_node(ros, generator, 'trajectory_generator')
    node = '/spine/trajectory_generator'
    assert ros.call(Trigger, f'{node}/stop', Trigger.Request(), timeout=10.0).success
    # ros2 param set: a value in range is taken, one outside is refused with the range.
    accepted, = ros.set_parameters(node, timeout=10.0, max_frequency_hz=3.0)
    assert accepted.successful, accepted.reason
    refused, = ros.set_parameters(node, timeout=10.0, max_frequency_hz=50.0)
    assert not refused.successful
    # ros2 param get / list.
    values = ros.call(GetParameters, f'{node}/get_parameters',
                      GetParameters.Request(names=['max_frequency_hz']), timeout=10.0).values
    assert [value.double_value for value in values] == [3.0]
    names = ros.call(ListParameters, f'{node}/list_parameters', ListParameters.Request(),
                     timeout=10.0).result.names
    assert {'max_frequency_hz', 'publish_rate_hz', 'use_sim_time'} <= set(names)
    assert_clean(generator, generator.stop(signal.SIGINT))


# ---------------------------------------------------------------------- lifecycle


def _transition(ros: RosHarness, node: str, transition: int) -> bool:
    request = ChangeState.Request(transition=Transition(id=transition))
    return bool(ros.call(ChangeState, f'{node}/change_state', request, timeout=10.0).success)


def _state(ros: RosHarness, node: str) -> int:
    return int(ros.call(GetState, f'{node}/get_state', GetState.Request(),
                        timeout=10.0).current_state.id)


@pytest.mark.parametrize('executor', COMPARED)
def test_lifecycle_transitions_create_and_destroy_a_timer(ros: RosHarness,
                                                          processes: list[NodeProcess],
                                                          tmp_path: Path, executor: str) -> None:
    managed = start_test_node(processes, tmp_path, 'Managed', executor)
    ticks = ros.record(String, '/ticks')
    wait_for_node(ros, managed, 'managed', namespace='/')
    assert _state(ros, '/managed') == LifecycleStateMsg.PRIMARY_STATE_UNCONFIGURED
    assert _transition(ros, '/managed', Transition.TRANSITION_CONFIGURE)
    assert _state(ros, '/managed') == LifecycleStateMsg.PRIMARY_STATE_INACTIVE
    ros.spin_for(0.3)
    assert len(ticks) == 0  # no timer before activate
    assert _transition(ros, '/managed', Transition.TRANSITION_ACTIVATE)
    assert _state(ros, '/managed') == LifecycleStateMsg.PRIMARY_STATE_ACTIVE
    ros.spin_until(lambda: len(ticks) >= 20, 10.0, '20 ticks of the timer made on activate')
    assert _transition(ros, '/managed', Transition.TRANSITION_DEACTIVATE)
    ros.spin_for(0.3)  # ticks already in flight
    count = len(ticks)
    ros.spin_for(0.5)
    assert len(ticks) == count, 'the timer destroyed on deactivate still fires'
    assert_clean(managed, managed.stop(signal.SIGINT))


def test_a_node_with_a_guard_condition_falls_back_to_the_single_threaded_executor(
        ros: RosHarness) -> None:
    """rclpy 7.1's EventsExecutor refuses guard conditions: create_executor gives such a
    node the SingleThreadedExecutor (and says so); without one, the EventsExecutor."""
    from rclpy.node import Node

    from spine_control.nodes.executors import create_executor

    plain = Node('plain_node', context=ros.context)
    guarded = Node('guarded_node', context=ros.context)
    guarded.create_guard_condition(lambda: None)
    try:
        executor, kind = create_executor('events', [plain])
        assert kind == 'events'
        executor.shutdown()
        executor, kind = create_executor('events', [plain, guarded])
        assert kind == 'single'
        executor.shutdown()
    finally:
        plain.destroy_node()
        guarded.destroy_node()


# ---------------------------------------------------------------------- timers on /clock


@pytest.mark.parametrize('executor', COMPARED)
def test_sim_time_timers_follow_clock_and_steady_timers_do_not(
        ros: RosHarness, processes: list[NodeProcess], tmp_path: Path, executor: str) -> None:
    """The generator's 100 Hz reference timer runs on /clock: nothing while /clock stands
    still, one reference per 10 ms of sim time while it runs (at a quarter of wall speed),
    stamped with sim time. Its diagnostics timer (steady clock) publishes meanwhile."""
    from diagnostic_msgs.msg import DiagnosticArray

    generator = start_node(processes, tmp_path, 'spine_control.nodes.trajectory_generator',
                           executor, 'use_sim_time:=true', 'publish_rate_hz:=100.0')
    references = ros.record(JointState, '/spine/joint_reference')
    diagnostics = ros.record(DiagnosticArray, '/diagnostics')
    clock = ros.publisher(Clock, '/clock')
    states = ros.publisher(JointState, '/spine/joint_states')
    wait_for_node(ros, generator, 'trajectory_generator')
    ros.wait_for_subscribers(clock, timeout=10.0)
    ros.wait_for_subscribers(states, timeout=10.0)
    start_ns = 1_000_000_000_000  # 1000 s of sim time: far from the wall clock's epoch time

    def publish_time(ns: int) -> None:
        stamp = Clock()
        stamp.clock.sec, stamp.clock.nanosec = divmod(ns, 1_000_000_000)
        clock.publish(stamp)

    publish_time(start_ns)
    ros.spin_for(0.2)
    states.publish(make_joint_state(Clock().clock, [0.0] * 5))  # the generator starts on it
    ros.spin_for(0.5)  # /clock stands still
    frozen = len(references)
    assert frozen <= 1, f'{frozen} references while /clock stood still'
    ros.spin_until(lambda: len(diagnostics) >= 1, 5.0, 'diagnostics on the steady clock')
    step_ns, steps = 5_000_000, 120  # 0.6 s of sim time over about 2.4 s of wall time
    for index in range(1, steps + 1):
        publish_time(start_ns + index * step_ns)
        ros.spin_for(0.02)
    ros.spin_for(0.3)
    stamps = [msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
              for msg in references.messages]
    sim_span = steps * step_ns * 1e-9
    assert stamps and all(start_ns * 1e-9 <= t <= start_ns * 1e-9 + sim_span for t in stamps)
    # A wall-clock 100 Hz timer would have published about 240 references.
    assert 0.5 * sim_span / 0.01 <= len(stamps) <= sim_span / 0.01 + 2, len(stamps)
    assert_clean(generator, generator.stop(signal.SIGINT))
