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

from spine_control.bringup import GraphConfig, default_params_file
from spine_control.demo import GraphRecorder, Motion, MotionResult, analyse_motion

sys.path.insert(0, str(Path(__file__).resolve().parent))
from ros_harness import domain_id_for, isolated_environment, poll_until, start_graph, stop_graph

DOMAIN_ID = domain_id_for(__file__)
AMPLITUDE_RAD = math.radians(3.0)
SWING = Motion('swing', AMPLITUDE_RAD, 1.0, 0.0, 3.0)
PHASE = Motion('pi/3', AMPLITUDE_RAD, 1.0, math.pi / 3.0, 3.0)
TARGET_PERCENT = 5.0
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
