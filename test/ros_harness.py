"""Shared helpers for ROS tests: isolated domains, an in-process executor, waiting, recording.

Usage (in-process)::

    DOMAIN_ID = domain_id_for(__file__)

    @pytest.fixture
    def ros():
        with RosHarness(DOMAIN_ID) as harness:
            yield harness

    def test_something(ros):
        node = ros.add_node(MyNode(namespace='/spine'))
        states = ros.record(JointState, '/spine/joint_reference')
        publisher = ros.publisher(Float64MultiArray, '/spine/motion_command')
        ros.wait_for_subscribers(publisher)
        publisher.publish(...)
        ros.spin_until(lambda: len(states) >= 10)

Isolation: every test module gets its own ``ROS_DOMAIN_ID`` (from :func:`domain_id_for`) and
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``; :func:`isolated_environment` gives the same
variables for subprocess nodes. Each :class:`RosHarness` has its own ``rclpy.Context``, so
tests do not share global ROS state, and it always shuts down (nodes destroyed, context shut
down) even when the test fails. Waits are bounded by a timeout and fail with a message; they
never assert wall-clock durations themselves.
"""

from __future__ import annotations

import os
import time
import zlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

import rclpy
from rclpy.client import Client
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.publisher import Publisher
from rclpy.qos import QoSProfile, ReliabilityPolicy

DEFAULT_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
MAX_DOMAIN_ID = 80
"""Highest ROS_DOMAIN_ID the tests use: high ids put FastDDS participant ports (7400 + 250·id +
participant offsets) into the Linux ephemeral range (32768+), where discovery can fail."""


def domain_id_for(key: str, pid: int | None = None) -> int:
    """A ROS_DOMAIN_ID in [1, 101] from this process id and ``key`` (e.g. ``__file__``).

    Different test modules (different keys) and concurrent pytest runs (different pids) get
    different domains with high probability, so parallel runs do not see each other's nodes.
    """
    pid = os.getpid() if pid is None else pid
    return 1 + (pid + zlib.crc32(os.path.basename(key).encode())) % MAX_DOMAIN_ID


def isolated_environment(domain_id: int, base: dict[str, str] | None = None) -> dict[str, str]:
    """``base`` (default ``os.environ``) with the isolating variables set, for subprocesses."""
    env = dict(os.environ if base is None else base)
    env['ROS_DOMAIN_ID'] = str(domain_id)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env.pop('ROS_STATIC_PEERS', None)
    return env


@dataclass
class Received:
    """One message as received: steady time (``time.monotonic()``, s) and the message."""

    time: float
    msg: Any


@dataclass
class Recorder:
    """Collects every message of one subscription (see :meth:`RosHarness.record`)."""

    topic: str
    items: list[Received] = field(default_factory=list)

    def __call__(self, msg: Any) -> None:
        self.items.append(Received(time.monotonic(), msg))

    def __len__(self) -> int:
        return len(self.items)

    @property
    def messages(self) -> list[Any]:
        return [item.msg for item in self.items]

    @property
    def last(self) -> Any:
        return self.items[-1].msg

    def clear(self) -> None:
        self.items.clear()

    def since(self, t: float) -> list[Received]:
        """Items received at or after steady time ``t``."""
        return [item for item in self.items if item.time >= t]


class RosHarness:
    """A private rclpy context with one executor and a probe node; a context manager.

    Args:
        domain_id: ROS_DOMAIN_ID of the context (see :func:`domain_id_for`).
        probe_name: name of the test node that owns recorders, publishers and clients.
    """

    def __init__(self, domain_id: int, probe_name: str = 'test_probe') -> None:
        # Read by the RMW when the context starts; the domain id is passed explicitly.
        os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
        self.domain_id = domain_id
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.executor = SingleThreadedExecutor(context=self.context)
        self._nodes: list[Node] = []
        self.probe = self.add_node(Node(probe_name, context=self.context))

    # -------------------------------------------------------------- lifetime

    def __enter__(self) -> RosHarness:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Destroy every node, the executor and the context (idempotent)."""
        for node in reversed(self._nodes):
            self.executor.remove_node(node)
            node.destroy_node()
        self._nodes.clear()
        self.executor.shutdown(timeout_sec=1.0)
        self.context.try_shutdown()

    def add_node(self, node: Node) -> Node:
        """Spin ``node`` in this harness's executor (create it with ``context=h.context``)."""
        self.executor.add_node(node)
        self._nodes.append(node)
        return node

    def node_kwargs(self, namespace: str = '/spine', **parameters: Any) -> dict[str, Any]:
        """Keyword arguments for a node constructor: this context, namespace, overrides."""
        return {
            'context': self.context,
            'namespace': namespace,
            'parameter_overrides': [Parameter(name, value=value)
                                    for name, value in parameters.items()],
        }

    # -------------------------------------------------------------- spinning

    def spin_for(self, seconds: float) -> None:
        """Process callbacks for ``seconds`` of wall time."""
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=min(0.005, max(0.0, end - time.monotonic())))

    def spin_until(
        self, predicate: Callable[[], Any], timeout: float = 5.0, message: str = ''
    ) -> Any:
        """Spin until ``predicate()`` is truthy and return its value; AssertionError on timeout."""
        end = time.monotonic() + timeout
        while True:
            value = predicate()
            if value:
                return value
            if time.monotonic() > end:
                what = message or predicate
                raise AssertionError(f'timed out after {timeout} s waiting for {what}')
            self.executor.spin_once(timeout_sec=0.005)

    # -------------------------------------------------------------- endpoints

    def record(self, msg_type: Any, topic: str, qos: QoSProfile = DEFAULT_QOS) -> Recorder:
        """Subscribe the probe to ``topic`` and collect every message."""
        recorder = Recorder(topic)
        self.probe.create_subscription(msg_type, topic, recorder, qos)
        return recorder

    def publisher(self, msg_type: Any, topic: str, qos: QoSProfile = DEFAULT_QOS) -> Publisher:
        return self.probe.create_publisher(msg_type, topic, qos)

    def wait_for_subscribers(self, publisher: Publisher, count: int = 1,
                             timeout: float = 5.0) -> None:
        """Wait until ``publisher`` is matched with ``count`` subscriptions (discovery)."""
        self.spin_until(lambda: publisher.get_subscription_count() >= count, timeout,
                        f'{count} subscriber(s) of {publisher.topic_name}')

    def wait_for_publishers(self, topic: str, count: int = 1, timeout: float = 5.0) -> None:
        """Wait until the probe sees ``count`` publishers of ``topic``."""
        self.spin_until(lambda: self.probe.count_publishers(topic) >= count, timeout,
                        f'{count} publisher(s) of {topic}')

    def call(self, srv_type: Any, name: str, request: Any, timeout: float = 5.0) -> Any:
        """Call a service from the probe and return the response (AssertionError on timeout)."""
        client: Client = self.probe.create_client(srv_type, name)
        try:
            self.spin_until(client.service_is_ready, timeout, f'service {name}')
            future = client.call_async(request)
            self.spin_until(future.done, timeout, f'response of {name}')
            return future.result()
        finally:
            self.probe.destroy_client(client)

    def set_parameters(self, node_name: str, timeout: float = 5.0, **values: Any) -> list[Any]:
        """Set parameters over the ``<node>/set_parameters`` service, like ``ros2 param set``.

        Returns the list of rcl_interfaces/SetParametersResult, one per parameter.
        """
        from rcl_interfaces.srv import SetParameters

        request = SetParameters.Request(
            parameters=[Parameter(name, value=value).to_parameter_msg()
                        for name, value in values.items()]
        )
        return list(self.call(SetParameters, f'{node_name}/set_parameters', request,
                              timeout).results)


def diagnostic_status(recorder: Recorder, name: str) -> Iterator[Any]:
    """DiagnosticStatus entries named ``name`` (fully qualified node name) in ``recorder``."""
    for msg in recorder.messages:
        for status in msg.status:
            if status.name == name:
                yield status


def diagnostic_values(status: Any) -> dict[str, str]:
    """The key/value pairs of a DiagnosticStatus as a dict."""
    return {item.key: item.value for item in status.values}


# ---------------------------------------------------------------------- whole-graph tests


def poll_until(predicate: Callable[[], Any], timeout_s: float, what: str,
               check: Callable[[], None] | None = None) -> Any:
    """Poll ``predicate`` every 10 ms until it returns something truthy (returned) or
    ``timeout_s`` passes (AssertionError naming ``what``); ``check`` runs between polls
    (e.g. ``SpineGraph.check``, which raises when a child died)."""
    deadline = time.monotonic() + timeout_s
    while True:
        value = predicate()
        if value:
            return value
        if check is not None:
            check()
        assert time.monotonic() < deadline, f'timed out waiting for {what}'
        time.sleep(0.01)


def interrupt(process: Any, timeout_s: float = 20.0) -> int:
    """SIGINT ``process`` (a ``subprocess.Popen``) and return its exit code; killed if it
    has not exited within ``timeout_s`` (the error then propagates)."""
    import signal

    process.send_signal(signal.SIGINT)
    try:
        return process.wait(timeout=timeout_s)
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()


def pid_alive(pid: int) -> bool:
    """Whether process ``pid`` exists (our children are reaped by Popen, so no zombies)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def cpu_cores(pid: int, seconds: float) -> float:
    """CPU (user + system) process ``pid`` uses over the next ``seconds`` of wall time, in
    cores."""
    from spine_control.launch.process_group import cpu_seconds

    start_cpu, start = cpu_seconds(pid), time.monotonic()
    time.sleep(seconds)
    return (cpu_seconds(pid) - start_cpu) / (time.monotonic() - start)


def start_graph(
    config: Any, node_name: str = 'system_test', ready_timeout_s: float = 60.0,
    topics: Any = None,
) -> tuple[Any, Any]:
    """Start a :class:`~spine_control.launch.bringup.SpineGraph` in its own domain and an observer.

    Returns ``(graph, recorder)`` once every node is up and the observer sees the loop
    closed (joint_states and coil_current_command flowing). On any failure everything
    started is stopped before the error propagates.
    """
    import math

    from spine_control.experiment.observer import GraphRecorder
    from spine_control.launch.graph import SpineGraph
    from spine_control.launch.probe import GraphProbe

    assert config.domain_id is not None, 'give the graph its own domain_id'
    graph = SpineGraph(config, env=isolated_environment(config.domain_id))
    recorder = None
    try:
        graph.start()
        probe = GraphProbe(config.namespace, config.nodes, config.domain_id)
        try:
            graph.wait_ready(probe.ready, timeout_s=ready_timeout_s)
        finally:
            probe.close()
        recorder = GraphRecorder(config.namespace, config.domain_id, node_name=node_name,
                                 topics=topics)
        recorder.start()
        assert recorder.wait_for_subscribers(), 'motion_command has no subscriber'
        deadline = time.monotonic() + 20.0
        while math.isnan(recorder.sim_time_s) or not recorder.command:
            graph.check()
            assert time.monotonic() < deadline, 'the observer sees no closed loop'
            time.sleep(0.01)
        return graph, recorder
    except BaseException:
        if recorder is not None:
            recorder.close()
        graph.stop()
        raise


def stop_graph(graph: Any, recorder: Any) -> None:
    """Close the observer, stop every child and check that none is left running."""
    pids = list(graph.group.pids().values())
    recorder.close()
    graph.stop()
    assert not [pid for pid in pids if pid_alive(pid)], 'children left running'
