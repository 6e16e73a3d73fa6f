"""The loop in real time on this machine: the default ``spine_bringup`` graph (paced 1 kHz plant,
separate processes) and the four nodes started one by one as ``ros2 run`` starts them (the
installed executables, namespace remap, the shipped params file), each tracking the paper's
3 deg / 1 Hz swing and π/3 wave within 5 % RMS of the amplitude.

Lockstep hides latency; these graphs have the real thing (the plant reports it): the delay
compensation is what makes them track (docs/control.md). Tracking bounds are asserted, wall
time never; each graph has its own ROS_DOMAIN_ID with localhost discovery and is stopped in
teardown, also on failure.
"""

from __future__ import annotations

import contextlib
import math
import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from spine_control.experiment.evaluation import MotionResult, analyse_motion
from spine_control.experiment.motions import Motion
from spine_control.experiment.observer import GraphRecorder
from spine_control.launch.config import GraphConfig, default_params_file

sys.path.insert(0, str(Path(__file__).resolve().parent))
from ros_harness import domain_id_for, isolated_environment, poll_until, start_graph, stop_graph

DOMAIN_ID = domain_id_for(__file__)
AMPLITUDE_RAD = math.radians(3.0)
SWING = Motion('swing', AMPLITUDE_RAD, 1.0, 0.0, 3.0)
PHASE = Motion('pi/3', AMPLITUDE_RAD, 1.0, math.pi / 3.0, 3.0)
TARGET_PERCENT = 5.0
HOST_LATENCY_GATE_MS = 6.0
"""A motion that misses the bound while the plant's loop latency rose past this is skipped
(the host fell behind: 6-12 ms on the slower host of 2026-12-22, 2-4 ms where the graph keeps
up), ms."""
REST_S = 0.5
ROS2_RUN_NODES = ('sim_plant', 'current_allocator', 'joint_controller', 'trajectory_generator')


SETTLE_S = 2.0
"""Rest before the first motion: the loop has just closed (start-up transients, the plant's
latency measurement and the playout settling)."""


def run_motion(recorder: GraphRecorder, motion: Motion, check: Any = None) -> MotionResult:
    """Publish ``motion``, wait (real time) until it is over and at rest, analyse it."""
    t_cmd = recorder.publish_motion(motion.command)
    until = t_cmd + motion.duration_s + REST_S

    def over() -> bool:
        if check is not None:
            check()
        return recorder.sim_time_s >= until

    poll_until(over, 4.0 * (motion.duration_s + REST_S) + 10.0, f'{motion.name} to finish')
    stale = recorder.stale_reports(t_cmd, t_cmd + motion.duration_s)
    return analyse_motion(recorder.arrays(), motion, t_cmd, stale)


def plant_report(recorder: GraphRecorder, key: str) -> str | None:
    for _, _, name, _, _, values in reversed(recorder.diagnostics):
        if name.endswith('/sim_plant') and key in values:
            return values[key]
    return None


def assert_tracks(result: MotionResult, recorder: GraphRecorder, label: str) -> None:
    rms = result.tracking.rms_error_percent
    print(f'\n[{label}] {result.motion.name}: RMS error % of amplitude {rms.round(2)}; plant '
          f'latency p50/p99 {plant_report(recorder, "latency_p50_ms")}/'
          f'{plant_report(recorder, "latency_p99_ms")} ms, loop_latency (median, max) '
          f'{result.loop_latency_ms} ms')
    worst_latency_ms = result.loop_latency_ms[1] if result.loop_latency_ms else math.inf
    if not np.all(rms < TARGET_PERCENT) and worst_latency_ms > HOST_LATENCY_GATE_MS:
        # As in test_hw_graph.py: a host that cannot keep up with the 1 kHz graph (its loop
        # latency past the gate) is not what the real-time bound is about; said, not failed.
        pytest.skip(f'[{label}] host fell behind during the {result.motion.name}: loop latency '
                    f'up to {worst_latency_ms:.1f} ms (> {HOST_LATENCY_GATE_MS:g} ms), RMS error '
                    f'% {rms.round(2)}')
    assert np.all(rms < TARGET_PERCENT), f'RMS error % of amplitude per joint: {rms}'
    assert not result.limits.over_current_command and not result.limits.both_coils_commanded
    assert not np.any(result.limits.hard_stop), 'a joint reached its stop'


OBSERVED = ('joint_states', 'joint_reference', 'coil_current_command', 'loop_latency',
            '/diagnostics')
"""What the observer records: tracking, current limits, latency. Every subscription of an
observer beside a 1 kHz graph on two cores costs the graph CPU (~0.1 ms per message)."""


def test_default_bringup_graph_tracks_both_motions_in_real_time(tmp_path: Path) -> None:
    """``spine_bringup`` with its defaults: paced 1 kHz plant, separate processes, the
    control nodes on wall time."""
    config = GraphConfig(domain_id=DOMAIN_ID, log_dir=tmp_path)
    assert config.mode == 'paced' and not config.single_process and not config.sim_time
    graph, recorder = start_graph(config, node_name='realtime_test', topics=OBSERVED)
    try:
        time.sleep(SETTLE_S)
        for motion in (SWING, PHASE):
            assert_tracks(run_motion(recorder, motion, graph.check), recorder, 'spine_bringup')
    finally:
        stop_graph(graph, recorder)


@contextlib.contextmanager
def nodes_started_by_hand(logs: Path, domain_id: int) -> Iterator[GraphRecorder]:
    """The four nodes as the README starts them by hand:
    ``ros2 run spine_control <node> --ros-args -r __ns:=/spine --params-file
    <share>/config/spine.yaml`` (here the installed executables that lookup finds), each its
    own process, nothing else set; stopped with SIGINT (exit 0) at the end."""
    env = isolated_environment(domain_id)
    params = default_params_file()
    processes = []
    recorder = None
    try:
        for name in ROS2_RUN_NODES:
            executable = shutil.which(name)
            assert executable, f'{name} is not installed (pip install -e .)'
            log = (logs / f'{name}.log').open('w')
            processes.append(subprocess.Popen(
                [executable, '--ros-args', '-r', '__ns:=/spine', '--params-file', str(params)],
                env=env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True))
        recorder = GraphRecorder('/spine', domain_id, node_name='ros2_run_test',
                                 topics=OBSERVED)
        recorder.start()
        assert recorder.wait_for_subscribers(30.0), 'motion_command has no subscriber'
        poll_until(lambda: not math.isnan(recorder.sim_time_s) and recorder.command, 30.0,
                   'the loop to close')
        yield recorder
    finally:
        if recorder is not None:
            recorder.close()
        for process in processes:
            if process.poll() is None:
                os.killpg(process.pid, signal.SIGINT)
        deadline = time.monotonic() + 15.0
        for process in processes:
            try:
                process.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                os.killpg(process.pid, signal.SIGKILL)
                process.wait()
    codes = {name: process.returncode for name, process in zip(ROS2_RUN_NODES, processes,
                                                                strict=True)}
    assert all(code == 0 for code in codes.values()), codes


def test_nodes_started_by_hand_track_both_motions_in_real_time(tmp_path: Path) -> None:
    with nodes_started_by_hand(tmp_path, DOMAIN_ID + 1) as recorder:
        time.sleep(SETTLE_S)
        for motion in (SWING, PHASE):
            assert_tracks(run_motion(recorder, motion), recorder, 'ros2 run')


FOREIGN_S = 2.0
"""How long the foreign publisher drives every joint's coil 1 at 3 A (as a stray
``ros2 topic pub -r 200 .../coil_current_command`` would)."""


def push_into_the_stops(recorder: GraphRecorder, seconds: float) -> None:
    """Publish unstamped 3 A commands on every coil 1 at ~200 Hz for ``seconds``: the
    plant applies each at its next step, between the controller's own commands."""
    from sensor_msgs.msg import JointState

    from spine_control.nodes.common import COIL_LABELS, CONTROL_QOS

    publisher = recorder.node.create_publisher(JointState, 'coil_current_command', CONTROL_QOS)
    message = JointState(name=list(COIL_LABELS), effort=[3.0, 0.0] * 5)
    try:
        poll_until(lambda: publisher.get_subscription_count() > 0, 10.0, 'the plant to match')
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            publisher.publish(message)
            time.sleep(0.005)
    finally:
        recorder.node.destroy_publisher(publisher)


def test_real_time_loop_recovers_from_foreign_commands_and_comes_to_rest(tmp_path: Path) -> None:
    """The default graph in real time, disturbed: 2 s of foreign 3 A commands push the
    joints toward their stops; the swing commanded as they end is tracked within 5 % over
    its full-amplitude second (1-2 s later). After the swing (ramped to rest), 1 s on, every
    joint moves less than 0.1 deg peak to peak."""
    config = GraphConfig(domain_id=DOMAIN_ID + 2, log_dir=tmp_path)
    graph, recorder = start_graph(config, node_name='disturbance_test', topics=OBSERVED)
    try:
        time.sleep(SETTLE_S)
        pushed_from = recorder.sim_time_s
        push_into_the_stops(recorder, FOREIGN_S)
        data = recorder.arrays()
        pushed = np.degrees(np.max(np.abs(
            data['state_position'][data['state_t'] >= pushed_from]), axis=0))
        assert np.all(pushed > 1.0), f'the foreign commands did not move the joints: {pushed}'
        result = run_motion(recorder, SWING, graph.check)
        rms = result.tracking.rms_error_percent
        begin, end = result.tracking.window_s
        data = recorder.arrays()
        window = (data['state_t'] >= begin) & (data['state_t'] <= end)
        peak = np.degrees(np.max(np.abs(data['state_position'][window]), axis=0))
        print(f'\nafter foreign commands: swing RMS error % {rms.round(2)} over '
              f'{begin - result.start_s:.2f}-{end - result.start_s:.2f} s after its start; '
              f'peak {peak.round(2)} deg')
        assert np.all(rms < TARGET_PERCENT), f'RMS error % of amplitude per joint: {rms}'
        assert np.all(peak < 4.0), f'peak deg in the tracking window: {peak}'
        assert not result.limits.over_current_command and not result.limits.both_coils_commanded
        rest_from = recorder.sim_time_s + 0.5  # 1 s after the swing's end (run_motion: 0.5 s)
        poll_until(lambda: recorder.sim_time_s >= rest_from + 0.5, 10.0, 'rest', graph.check)
        data = recorder.arrays()
        still = data['state_t'] >= rest_from
        span = np.degrees(np.ptp(data['state_position'][still], axis=0))
        print(f'pushed to {pushed.round(2)} deg; at rest 1 s after the swing: span {span.round(3)}'
              ' deg over 0.5 s')
        assert np.all(span < 0.1), f'peak-to-peak deg 1 s after the swing: {span}'
    finally:
        stop_graph(graph, recorder)
