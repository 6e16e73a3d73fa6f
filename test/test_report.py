"""``spine_analyze report``: the bag loader, the run report's figures and summary from the
data, the model-only report against independent inverse dynamics, and the error paths.

The synthetic bag is written with ``rosbags.rosbag2.Writer`` (MCAP storage) from messages
serialized by ``rclpy.serialization`` (the middleware's own CDR), so the loader is read back
against bytes it did not produce itself.
"""

from __future__ import annotations

import io
import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
from rosbags.rosbag2 import Reader

from spine_control.analysis import analyze, numerics, plots, recorded, report
from spine_control.analysis.report_plots import find_line
from spine_control.core.actuator import default_torque_map
from spine_control.core.allocation import COIL_LAYOUT
from spine_control.core.dynamics import ExactModel, PaperModel
from spine_control.core.params import load_spine_params
from spine_control.core.trajectory import WaveMotion
from spine_control.recording.reader import load_run
from spine_control.recording.run_data import BagError, RunData, load_npz

PARAMS = load_spine_params()
TORQUE_MAP = default_torque_map()

RATE_HZ = 500.0
COUNT = 1001  # 2 s
T0 = 100.0  # sim-time stamp of the first state, s
BAG_CLOCK_NS = 1_700_000_000_000_000_000  # receive times on another clock than the stamps
AMPLITUDE = math.radians(3.0)
FREQUENCY = 1.0
PHASE = math.pi / 3
ERROR_AMPLITUDE = 0.001 * np.arange(1, 6)  # rad, per joint
ERROR_FREQUENCY = 3.0
AT_3A_INDEX, AT_3A_COIL = 500, COIL_LAYOUT.index('j3c2')
TORQUE_LIMIT_INDEX = 300
STALE_INDEX = 2


def synthetic_run() -> dict[str, np.ndarray]:
    """Known series: sinusoidal references, positions = reference − a known error."""
    t = np.arange(COUNT) / RATE_HZ
    omega, omega_e = 2 * math.pi * FREQUENCY, 2 * math.pi * ERROR_FREQUENCY
    phase = omega * t[:, None] - PHASE * np.arange(5)
    reference = AMPLITUDE * np.sin(phase)
    reference_velocity = AMPLITUDE * omega * np.cos(phase)
    error = ERROR_AMPLITUDE * np.sin(omega_e * t)[:, None]
    error_velocity = ERROR_AMPLITUDE * omega_e * np.cos(omega_e * t)[:, None]
    position = reference - error
    velocity = reference_velocity - error_velocity
    acceleration = (-AMPLITUDE * omega**2 * np.sin(phase)
                    + ERROR_AMPLITUDE * omega_e**2 * np.sin(omega_e * t)[:, None])
    torque = 0.5 * np.sin(phase + 0.3)
    torque[TORQUE_LIMIT_INDEX, 1] = 1.5
    command = np.zeros((COUNT, 10))
    command[:, 0::2] = np.clip(2.0 * np.sin(phase), 0.0, None)  # coil 1 on positive torque
    command[:, 1::2] = np.clip(-2.0 * np.sin(phase), 0.0, None)
    current = 0.98 * command + 0.01
    current[AT_3A_INDEX, AT_3A_COIL] = 3.0
    return {'t': t, 'reference': reference, 'reference_velocity': reference_velocity,
            'position': position, 'velocity': velocity, 'acceleration': acceleration,
            'error': error, 'torque': torque, 'command': command, 'current': current}


DIAGNOSTICS = [  # (state index it follows, level, name, message)
    (0, 0, '/spine/joint_controller', 'running'),
    (250, 1, '/spine/current_allocator', 'torque clamped'),
    (600, 2, '/spine/joint_controller', 'joint_states stale (timeout 0.05 s)'),
    (900, 2, '/spine/sim_plant', 'hard fault'),  # ERROR, but not a stale input
]
STALE_ZEROS = (700, 701)
"""States after which the controller and the allocator also send a stale-input zero (stamp 0,
no look-up angle): it answers no state and is timed by the state received before it."""
ANGLE_OFFSET = 0.01
"""Look-up angle of a torque command minus the measured angle of the state it answers, rad
(what the controller's prediction adds)."""
LATENCY_EVERY = 50
"""loop_latency after every 50th state (10 Hz at the 500 Hz of the synthetic run)."""


def latency_value(index: int) -> float:
    """The loop_latency sent after state ``index``, s."""
    return 0.002 + 1e-6 * index


def expected_commands(run: dict[str, np.ndarray], legacy: bool = False) -> dict[str, np.ndarray]:
    """What the loader must return for the commands of :func:`write_bag`, times relative to
    the first state: each command answers the state before the latest one received (one
    period of latency); a JointState command is timed by its stamp (that state), an old
    Float64MultiArray one by the latest state received before it (the next state); the
    stale-input zeros by the state received before them, and they arrive before the answer to
    that state."""
    t, count = run['t'], run['t'].size
    rows = list(range(count))
    times = [t[min(k + 1, count - 1)] if legacy else t[k] for k in rows]
    torque, command = list(run['torque']), list(run['command'])
    angles = list(run['position'] + ANGLE_OFFSET) if not legacy else [
        np.full(5, np.nan)] * count
    for index in sorted(STALE_ZEROS, reverse=True):  # before the answer to state `index`
        times.insert(index, t[index])
        torque.insert(index, np.zeros(5))
        command.insert(index, np.zeros(10))
        angles.insert(index, np.full(5, np.nan))
    return {'times': np.array(times), 'torque': np.array(torque),
            'command': np.array(command), 'angles': np.array(angles)}


def write_bag(path: Path, run: dict[str, np.ndarray], legacy: bool = False) -> Path:
    """A rosbag2 MCAP bag of the synthetic run, as bag_recorder would record the graph.

    ``legacy``: the commands as std_msgs/Float64MultiArray, as bags were recorded before the
    commands became stamped JointStates (and no loop_latency).
    """
    from builtin_interfaces.msg import Time
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
    from rclpy.serialization import serialize_message
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64, Float64MultiArray

    typestore = get_typestore(Stores.ROS2_JAZZY)
    names = [f'joint_{j}' for j in range(1, 6)]
    command_type = 'std_msgs/msg/Float64MultiArray' if legacy else 'sensor_msgs/msg/JointState'

    def stamp(seconds: float) -> Time:
        nanoseconds = round(seconds * 1e9)
        return Time(sec=nanoseconds // 1_000_000_000, nanosec=nanoseconds % 1_000_000_000)

    def torque_command(index: int | None) -> bytes:
        """The controller's answer to state ``index`` (None: a stale-input zero)."""
        if legacy:
            values = run['torque'][index] if index is not None else np.zeros(5)
            return serialize_message(Float64MultiArray(data=values.tolist()))
        msg = JointState(name=names, effort=[0.0] * 5)
        if index is not None:
            msg.position = (run['position'][index] + ANGLE_OFFSET).tolist()
            msg.effort = run['torque'][index].tolist()
            msg.header.stamp = stamp(T0 + run['t'][index])
        return serialize_message(msg)

    def current_command(index: int | None) -> bytes:
        """The allocator's answer to state ``index`` (None: a stale-input zero)."""
        values = run['command'][index] if index is not None else np.zeros(10)
        if legacy:
            return serialize_message(Float64MultiArray(data=values.tolist()))
        msg = JointState(name=list(COIL_LAYOUT), effort=values.tolist())
        if index is not None:
            msg.header.stamp = stamp(T0 + run['t'][index])
        return serialize_message(msg)

    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        topics = [('/spine/joint_states', 'sensor_msgs/msg/JointState'),
                  ('/spine/joint_reference', 'sensor_msgs/msg/JointState'),
                  ('/spine/joint_torque_command', command_type),
                  ('/spine/coil_current_command', command_type),
                  ('/spine/coil_currents', 'std_msgs/msg/Float64MultiArray'),
                  ('/diagnostics', 'diagnostic_msgs/msg/DiagnosticArray')]
        if not legacy:
            topics.append(('/spine/loop_latency', 'std_msgs/msg/Float64'))
        connections = {topic: writer.add_connection(topic, msgtype, typestore=typestore)
                       for topic, msgtype in topics}
        diagnostics = {index: (level, name, message)
                       for index, level, name, message in DIAGNOSTICS}

        def answer(index: int | None, receive: int) -> None:
            writer.write(connections['/spine/joint_torque_command'], receive,
                         torque_command(index))
            writer.write(connections['/spine/coil_current_command'], receive + 100,
                         current_command(index))

        for k in range(COUNT):
            receive = BAG_CLOCK_NS + k * 2_000_000  # 2 ms apart, not the stamps' clock
            sim = T0 + run['t'][k]
            state = JointState(name=names, position=run['position'][k].tolist(),
                               velocity=run['velocity'][k].tolist(), effort=[])
            state.header.stamp = stamp(sim)
            reference = JointState(name=names, position=run['reference'][k].tolist(),
                                   velocity=run['reference_velocity'][k].tolist())
            reference.header.stamp = stamp(sim)
            writer.write(connections['/spine/joint_states'], receive,
                         serialize_message(state))
            writer.write(connections['/spine/joint_reference'], receive + 100,
                         serialize_message(reference))
            if k > 0:  # one period of latency: the answer to the previous state
                answer(k - 1, receive + 200)
            if k in STALE_ZEROS:
                answer(None, receive + 300)
            writer.write(connections['/spine/coil_currents'], receive + 400,
                         serialize_message(Float64MultiArray(data=run['current'][k].tolist())))
            if k in diagnostics:
                level, name, message = diagnostics[k]
                array = DiagnosticArray(status=[DiagnosticStatus(
                    level=bytes([level]), name=name, message=message, hardware_id='spine')])
                array.header.stamp = stamp(1234.5)  # steady clock: must not be used
                writer.write(connections['/diagnostics'], receive + 500,
                             serialize_message(array))
            if not legacy and k % LATENCY_EVERY == 0:
                writer.write(connections['/spine/loop_latency'], receive + 600,
                             serialize_message(Float64(data=latency_value(k))))
        answer(COUNT - 1, BAG_CLOCK_NS + COUNT * 2_000_000)
    return path


@pytest.fixture(scope='module')
def run_data() -> dict[str, np.ndarray]:
    return synthetic_run()


@pytest.fixture(scope='module')
def bag(tmp_path_factory, run_data) -> Path:
    return write_bag(tmp_path_factory.mktemp('bags') / 'run', run_data)


@pytest.fixture(scope='module')
def legacy_bag(tmp_path_factory, run_data) -> Path:
    return write_bag(tmp_path_factory.mktemp('bags') / 'legacy', run_data, legacy=True)


# --------------------------------------------------------------------------- loader


def test_loader_returns_what_was_written(bag, run_data):
    data = load_run(bag, progress=False)
    np.testing.assert_allclose(data.times_s, run_data['t'], rtol=0, atol=2e-9)
    assert data.start_stamp_s == pytest.approx(T0, abs=1e-9)
    np.testing.assert_array_equal(data.positions_rad, run_data['position'])
    np.testing.assert_array_equal(data.velocities_rad_s, run_data['velocity'])
    assert np.isnan(data.efforts_nm).all()  # effort was not sent
    np.testing.assert_array_equal(data.reference_positions_rad, run_data['reference'])
    np.testing.assert_array_equal(data.reference_velocities_rad_s,
                                  run_data['reference_velocity'])
    np.testing.assert_allclose(data.references_rad, run_data['reference'], rtol=0, atol=1e-15)
    np.testing.assert_allclose(data.tracking_errors_rad, run_data['error'], rtol=0,
                               atol=1e-15)
    np.testing.assert_array_equal(data.currents_a, run_data['current'])
    # Measured currents (no header) carry the stamp of the joint state received before them.
    np.testing.assert_allclose(data.current_times_s, data.times_s, rtol=0, atol=0)
    # Commands are timed by the state they answer (their stamp), one period before the
    # state received just before them; the stale-input zeros (stamp 0) by that state.
    expected = expected_commands(run_data)
    np.testing.assert_array_equal(data.torque_commands_nm, expected['torque'])
    np.testing.assert_array_equal(data.torque_angles_rad, expected['angles'])
    np.testing.assert_array_equal(data.current_commands_a, expected['command'])
    for times in (data.torque_times_s, data.current_command_times_s):
        np.testing.assert_allclose(times, expected['times'], rtol=0, atol=2e-9)
    # loop_latency: the values, timed by the state received before them.
    every = slice(None, None, LATENCY_EVERY)
    np.testing.assert_array_equal(data.latencies_s,
                                  [latency_value(k) for k in range(COUNT)[every]])
    np.testing.assert_array_equal(data.latency_times_s, data.times_s[every])
    assert data.diagnostics_levels.tolist() == [level for _, level, _, _ in DIAGNOSTICS]
    assert list(data.diagnostics_messages) == [message for *_, message in DIAGNOSTICS]
    np.testing.assert_array_equal(data.diagnostics_times_s,
                                  data.times_s[[index for index, *_ in DIAGNOSTICS]])
    assert data.message_counts['/spine/joint_states'] == COUNT
    assert data.message_counts['/diagnostics'] == len(DIAGNOSTICS)
    assert data.duration_s == pytest.approx((COUNT - 1) / RATE_HZ)


def test_old_bags_with_array_commands_load_by_their_recorded_type(legacy_bag, bag, run_data):
    """Float64MultiArray commands (bags from before the stamped JointState commands) are read
    from ``data`` and timed by the latest state received before them."""
    with Reader(legacy_bag) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
    assert types['/spine/joint_torque_command'] == 'std_msgs/msg/Float64MultiArray'
    data = load_run(legacy_bag, progress=False)
    expected = expected_commands(run_data, legacy=True)
    np.testing.assert_array_equal(data.torque_commands_nm, expected['torque'])
    np.testing.assert_array_equal(data.current_commands_a, expected['command'])
    assert np.isnan(data.torque_angles_rad).all()
    for times in (data.torque_times_s, data.current_command_times_s):
        np.testing.assert_allclose(times, expected['times'], rtol=0, atol=2e-9)
    assert data.latencies_s.size == 0 and not data.skipped
    # The same run, so the same tracking; the commands' times are one period apart.
    new = load_run(bag, progress=False)
    np.testing.assert_array_equal(data.positions_rad, new.positions_rad)
    assert np.median(data.torque_times_s - new.torque_times_s) == pytest.approx(1 / RATE_HZ)


def test_commands_of_the_wrong_width_are_skipped_and_counted(tmp_path, run_data):
    from rclpy.serialization import serialize_message
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore
    from sensor_msgs.msg import JointState

    path = write_bag(tmp_path / 'source', run_data)
    copy = tmp_path / 'odd'
    typestore = get_typestore(Stores.ROS2_JAZZY)
    with Reader(path) as reader, Writer(copy, version=9,
                                        storage_plugin=StoragePlugin.MCAP) as writer:
        connections = {c.topic: writer.add_connection(c.topic, c.msgtype, typestore=typestore)
                       for c in reader.connections}
        for connection, timestamp, raw in reader.messages():
            writer.write(connections[connection.topic], timestamp, raw)
        # No effort (a hand-made ros2 topic pub with positions only), and 4 coils.
        writer.write(connections['/spine/joint_torque_command'], BAG_CLOCK_NS + 10**9,
                     serialize_message(JointState(name=[f'joint_{j}' for j in range(1, 6)],
                                                  position=[0.0] * 5)))
        writer.write(connections['/spine/coil_current_command'], BAG_CLOCK_NS + 10**9,
                     serialize_message(JointState(name=list(COIL_LAYOUT[:4]),
                                                  effort=[0.0] * 4)))
    data = load_run(copy, progress=False)
    assert data.skipped == {'/spine/joint_torque_command': 1, '/spine/coil_current_command': 1}
    assert data.torque_commands_nm.shape == (COUNT + len(STALE_ZEROS), 5)


def test_reference_is_interpolated_to_state_times_and_not_extrapolated():
    from spine_control.recording.run_data import align_reference

    times = np.array([-0.5, 0.0, 0.25, 1.0, 1.5])
    ref_t = np.array([0.0, 0.5, 1.0])
    ref = np.outer([0.0, 1.0, 3.0], np.arange(1, 6))
    aligned = align_reference(times, ref_t, ref)
    assert np.isnan(aligned[[0, 4]]).all()
    np.testing.assert_allclose(aligned[1:4], np.outer([0.0, 0.5, 3.0], np.arange(1, 6)))


def test_progress_bar_on_request(bag):
    stream = io.StringIO()
    load_run(bag, progress=True, progress_stream=stream)
    text = stream.getvalue()
    messages = (COUNT * 5 + 2 * len(STALE_ZEROS) + len(DIAGNOSTICS)
                + len(range(0, COUNT, LATENCY_EVERY)))
    assert '100%' in text and f'/{messages} messages' in text
    quiet = io.StringIO()
    load_run(bag, progress=None, progress_stream=quiet)  # small bag: no bar by default
    assert quiet.getvalue() == ''


def test_demo_npz_loads_like_a_bag(tmp_path, run_data, bag):
    t = T0 + run_data['t']
    expected = expected_commands(run_data)
    # The observer saves in arrival order, which need not be the stamps' (an answer to an
    # older state after a stale zero): the loader sorts by time, keeping the arrival order of
    # equal times. Here the second half of the commands arrived first.
    half = expected['times'].size // 2
    arrival = np.r_[np.arange(half, expected['times'].size), np.arange(half)]
    path = tmp_path / 'demo_run.npz'
    np.savez_compressed(
        path, summary=np.array(json.dumps({'motions': [{'stale_reports': []}]})), state_t=t,
        state_position=run_data['position'], state_velocity=run_data['velocity'],
        state_effort=np.zeros_like(run_data['position']), ref_t=t,
        ref_position=run_data['reference'], ref_velocity=run_data['reference_velocity'],
        torque_t=T0 + expected['times'][arrival], torque=expected['torque'][arrival],
        torque_angle=expected['angles'][arrival], command_t=T0 + expected['times'][arrival],
        command=expected['command'][arrival], current_t=t, current=run_data['current'],
        latency_t=t[::LATENCY_EVERY],
        latency=[latency_value(k) for k in range(COUNT)[::LATENCY_EVERY]])
    from_npz, from_bag = load_npz(path), load_run(bag, progress=False)
    for name in ('times_s', 'positions_rad', 'references_rad', 'currents_a',
                 'current_times_s', 'torque_commands_nm', 'torque_angles_rad', 'torque_times_s',
                 'current_command_times_s', 'current_commands_a', 'latency_times_s',
                 'latencies_s'):
        np.testing.assert_allclose(getattr(from_npz, name), getattr(from_bag, name),
                                   rtol=0, atol=1e-9, err_msg=name)
    # A file of an older demo (no look-up angles, no latency) still loads.
    old = tmp_path / 'old_run.npz'
    with np.load(path) as saved:
        np.savez_compressed(old, **{key: saved[key] for key in saved.files
                                    if key not in ('torque_angle', 'latency_t', 'latency')})
    from_old = load_npz(old)
    assert np.isnan(from_old.torque_angles_rad).all() and from_old.latencies_s.size == 0


# --------------------------------------------------------------------------- numerics


def test_acceleration_estimate_is_exact_for_linear_velocity_and_known_for_a_sine():
    t = np.arange(2001) / 1000.0
    linear = np.outer(0.3 + 2.5 * t, np.arange(1, 6))
    velocity, acceleration = numerics.estimate_acceleration(t, linear, 0.1)
    np.testing.assert_allclose(acceleration, np.tile(2.5 * np.arange(1, 6), (t.size, 1)),
                               rtol=1e-9)
    np.testing.assert_allclose(velocity, linear, rtol=1e-9)
    omega = 2 * math.pi
    sine = np.tile(np.sin(omega * t)[:, None], (1, 5))
    _, acceleration = numerics.estimate_acceleration(t, sine, 0.1)
    x = math.pi * 0.1
    gain = 3 * (math.sin(x) - x * math.cos(x)) / x**3  # documented attenuation (0.990)
    interior = slice(60, -60)
    np.testing.assert_allclose(acceleration[interior, 0],
                               gain * omega * np.cos(omega * t[interior]), rtol=0, atol=2e-3)


# --------------------------------------------------------------------------- bag report


def test_report_cli_writes_figures_and_a_summary_from_the_data(bag, run_data, tmp_path,
                                                                capsys):
    out = tmp_path / 'report'
    assert analyze.main(['report', str(bag), '--out', str(out), '--json']) == 0
    summary = json.loads(capsys.readouterr().out)
    for name in ('joint_positions', 'coil_currents_module1', 'torque_vs_position',
                 'tracking_error', 'limits', 'loop_latency'):
        png = out / f'{name}.png'
        assert png.stat().st_size > 10_000 and png.read_bytes()[:4] == b'\x89PNG'
        assert summary['figures'][name] == str(png)
    latencies = [latency_value(k) for k in range(0, COUNT, LATENCY_EVERY)]
    assert summary['loop_latency_ms'] == {'samples': len(latencies),
                                          'median': pytest.approx(1e3 * np.median(latencies)),
                                          'max': pytest.approx(1e3 * max(latencies))}
    assert json.loads((out / 'summary.json').read_text()) == summary
    assert str(out) in (out / 'summary.txt').read_text()
    # Tracking error: an independent numpy computation on what was written.
    error = run_data['reference'] - run_data['position']
    np.testing.assert_allclose(summary['tracking']['rms_error_deg'],
                               np.degrees(np.sqrt(np.mean(error**2, axis=0))), rtol=1e-12)
    np.testing.assert_allclose(summary['tracking']['peak_error_deg'],
                               np.degrees(np.max(np.abs(error), axis=0)), rtol=1e-12)
    assert summary['tracking']['samples'] == COUNT
    assert summary['duration_s'] == pytest.approx(2.0)
    # Peaks per coil and the limit hits.
    assert summary['peak_current_measured_a'] == dict(zip(
        COIL_LAYOUT, np.max(run_data['current'], axis=0).tolist(), strict=True))
    assert summary['peak_current_command_a']['j1c1'] == pytest.approx(2.0, abs=1e-4)
    hits = summary['limit_hits']
    at_3a = hits['current_measured_at_limit']
    assert at_3a['samples'] == 1 and at_3a['which'] == ['j3c2']
    assert at_3a['first_time_s'] == pytest.approx(run_data['t'][AT_3A_INDEX], abs=1e-9)
    assert hits['current_command_at_limit']['samples'] == 0
    assert hits['torque_at_limit']['samples'] == 1 and hits['torque_at_limit']['which'] == [2]
    assert hits['hard_stop']['samples'] == 0
    stale = hits['stale_diagnostics']
    assert stale['count'] == 1 and stale['names'] == ['/spine/joint_controller']
    assert stale['first_time_s'] == pytest.approx(run_data['t'][600], abs=1e-9)
    assert any('j3c2' in line and '3 A' in line for line in summary['limits_hit'])


def test_report_text_names_the_figures(bag, tmp_path, capsys):
    out = tmp_path / 'text'
    assert analyze.main(['report', str(bag), '--out', str(out)]) == 0
    text = capsys.readouterr().out
    assert f'Figures in {out}' in text and str(out / 'joint_positions.png') in text
    assert 'measured coil current at/above 3 A: 1 samples' in text


def test_plotted_series_are_the_bag_data(bag, run_data, tmp_path):
    data = load_run(bag, progress=False)
    result = report.bag_report(data, PARAMS, TORQUE_MAP, tmp_path / 'figs')
    figures = result.figures
    t = run_data['t']
    for j in range(1, 6):
        measured = find_line(figures['joint_positions'], f'measured_{j}')
        np.testing.assert_allclose(measured.get_xdata(), t, atol=2e-9)
        np.testing.assert_array_equal(measured.get_ydata(),
                                      np.degrees(run_data['position'][:, j - 1]))
        reference = find_line(figures['joint_positions'], f'reference_{j}')
        np.testing.assert_allclose(reference.get_ydata(),
                                   np.degrees(run_data['reference'][:, j - 1]), atol=1e-12)
        error = find_line(figures['tracking_error'], f'error_{j}')
        np.testing.assert_allclose(error.get_ydata(), np.degrees(run_data['error'][:, j - 1]),
                                   atol=1e-12)
    commands = expected_commands(run_data)
    for coil in ('j1c1', 'j1c2'):
        column = COIL_LAYOUT.index(coil)
        line = find_line(figures['coil_currents_module1'], f'measured_{coil}')
        np.testing.assert_array_equal(line.get_ydata(), run_data['current'][:, column])
        line = find_line(figures['coil_currents_module1'], f'command_{coil}')
        np.testing.assert_array_equal(line.get_ydata(), commands['command'][:, column])
        np.testing.assert_allclose(line.get_xdata(), commands['times'], rtol=0, atol=2e-9)
    # The recorded torque commands at their look-up angles (the measured angle at the time
    # of the stale zeros, which carry none).
    zeros = np.isnan(commands['angles'][:, 0])
    for j in range(1, 6):
        dots = find_line(figures['torque_vs_position'], f'commanded_{j}')
        np.testing.assert_array_equal(dots.get_ydata(), commands['torque'][:, j - 1])
        angles = np.where(zeros, np.interp(commands['times'], t, run_data['position'][:, j - 1]),
                          commands['angles'][:, j - 1])
        np.testing.assert_allclose(dots.get_xdata(), np.degrees(angles), rtol=0, atol=1e-9)
        assert np.all(np.abs(dots.get_xdata()[~zeros]
                             - np.degrees(run_data['position'][:, j - 1] + ANGLE_OFFSET)) < 1e-9)
    latency = find_line(figures['loop_latency'], 'loop_latency')
    np.testing.assert_allclose(latency.get_xdata(), t[::LATENCY_EVERY], atol=2e-9)
    np.testing.assert_allclose(latency.get_ydata(),
                               [1e3 * latency_value(k) for k in range(0, COUNT, LATENCY_EVERY)])
    # Fig. 10/11 view: x = recorded position; y = the paper model at the recorded motion.
    acceleration = result.extra['acceleration_rad_s2']
    velocity = result.extra['velocity_rad_s']
    paper = PaperModel(PARAMS).inverse_dynamics(run_data['position'], velocity, acceleration)
    exact = ExactModel(PARAMS, include_top_core=True).inverse_dynamics(
        run_data['position'], velocity, acceleration)
    actuator = exact + run_data['position'] * PARAMS.spring_rates_nm_per_rad
    analytic = PaperModel(PARAMS).inverse_dynamics(run_data['position'], run_data['velocity'],
                                                   run_data['acceleration'])
    view = figures['torque_vs_position']
    for j in range(1, 6):
        model = find_line(view, f'model_{j}')
        np.testing.assert_array_equal(model.get_xdata(), np.degrees(run_data['position'][:, j - 1]))
        np.testing.assert_allclose(model.get_ydata(), paper[:, j - 1], rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(find_line(view, f'multibody_{j}').get_ydata(),
                                   exact[:, j - 1], rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(find_line(view, f'actuator_{j}').get_ydata(),
                                   actuator[:, j - 1], rtol=1e-12, atol=1e-15)
        # The estimated acceleration reproduces the true motion's torque (interior samples;
        # the 3 Hz error component is attenuated by the fit, hence the tolerance).
        interior = slice(50, -50)
        peak = np.max(np.abs(analytic[:, j - 1]))
        np.testing.assert_allclose(model.get_ydata()[interior], analytic[interior, j - 1],
                                   rtol=0, atol=0.05 * peak + 1e-4)
    angles, positive, negative = plots.capability_curves_deg(TORQUE_MAP, PARAMS)
    np.testing.assert_array_equal(find_line(view, 'capability_coil1').get_ydata(), positive)
    np.testing.assert_array_equal(find_line(view, 'capability_coil2').get_ydata(), negative)
    np.testing.assert_array_equal(find_line(view, 'capability_coil2').get_xdata(), angles)
    # Limit hits: the one 3 A sample is marked at its time and value.
    marks = find_line(figures['limits'], 'hits_current_measured')
    np.testing.assert_allclose(marks.get_xdata(), [t[AT_3A_INDEX]], atol=1e-9)
    np.testing.assert_allclose(marks.get_ydata(), [3.0])
    np.testing.assert_allclose(find_line(figures['limits'], 'hits_stale').get_xdata(),
                               [t[600]], atol=1e-9)
    np.testing.assert_allclose(find_line(figures['limits'], 'current_measured').get_ydata(),
                               np.max(run_data['current'], axis=1))


def test_window_option_restricts_the_tracking_summary(bag, run_data, tmp_path, capsys):
    out = tmp_path / 'window'
    assert analyze.main(['report', str(bag), '--out', str(out), '--json',
                         '--window', '0.5', '1.5']) == 0
    summary = json.loads(capsys.readouterr().out)
    inside = (run_data['t'] >= 0.5 - 1e-9) & (run_data['t'] <= 1.5 + 1e-9)
    error = run_data['error'][inside]
    assert summary['tracking']['samples'] == int(inside.sum())
    np.testing.assert_allclose(summary['tracking']['rms_error_deg'],
                               np.degrees(np.sqrt(np.mean(error**2, axis=0))), rtol=1e-9)


# --------------------------------------------------------------------------- model report


def test_model_report_multibody_agrees_with_the_exact_chain(tmp_path):
    result = report.model_report(PARAMS, TORQUE_MAP, tmp_path / 'model')
    exact = ExactModel(PARAMS, include_top_core=True)
    paper = PaperModel(PARAMS)
    assert set(result.requirements) == {'swing_4p5deg_2hz', 'phase_4p5deg_2hz'}
    for column, requirement in enumerate(result.requirements.values()):
        q = requirement.positions_rad
        omega = 2 * math.pi * 2.0
        t = requirement.times_s
        phase_shift = (0.0, math.pi / 3)[column]
        phase = omega * t[:, None] - phase_shift * np.arange(5)
        np.testing.assert_allclose(q, math.radians(4.5) * np.sin(phase), atol=1e-15)
        dq = math.radians(4.5) * omega * np.cos(phase)
        ddq = -math.radians(4.5) * omega**2 * np.sin(phase)
        # MuJoCo's mj_inverse (the report's multibody) vs our analytic chain: two engines.
        np.testing.assert_allclose(requirement.torque_exact_nm, exact.inverse_dynamics(q, dq, ddq),
                                   rtol=0, atol=1e-9)
        np.testing.assert_allclose(requirement.torque_paper_nm, paper.inverse_dynamics(q, dq, ddq),
                                   rtol=0, atol=1e-12)
        # The Fig. 10 figure plots exactly these series.
        figure = result.figures['fig10_model_vs_multibody']
        for j in range(1, 6):
            np.testing.assert_array_equal(
                find_line(figure, f'{column}_dashed_{j}').get_ydata(),
                requirement.torque_exact_nm[:, j - 1])
            np.testing.assert_array_equal(
                find_line(figure, f'{column}_solid_{j}').get_xdata(), np.degrees(q[:, j - 1]))
        traces = result.figures['fig4_torque_traces']
        np.testing.assert_array_equal(find_line(traces, f'{column}_model_1').get_ydata(),
                                      requirement.torque_paper_nm[:, 0])
        capability = result.figures['fig11_capability']
        np.testing.assert_allclose(
            find_line(capability, f'{column}_solid_1').get_ydata(),
            requirement.torque_exact_nm[:, 0] + q[:, 0] * PARAMS.spring_rates_nm_per_rad[0])
    swing = result.summary['motions'][0]
    # The paper: the model's torque is "marginally lower than simulation" on every joint.
    assert all(value > 0 for value in swing['peak_model_below_multibody_percent'])
    assert swing['peak_torque_multibody_nm'][0] == pytest.approx(1.077, abs=5e-4)
    assert swing['multibody_vs_exact_max_nm'] < 1e-9
    assert swing['feasible'] is False and result.summary['motions'][1]['feasible'] is True


def test_model_only_cli_writes_its_figures(tmp_path, capsys):
    out = tmp_path / 'model_cli'
    assert analyze.main(['report', '--out', str(out), '--json']) == 0
    summary = json.loads(capsys.readouterr().out)
    for name in ('fig4_torque_traces', 'fig10_model_vs_multibody', 'fig11_capability',
                 'requirement_swing_4p5deg_2hz', 'requirement_phase_4p5deg_2hz'):
        png = out / f'{name}.png'
        assert png.stat().st_size > 10_000 and summary['figures'][name] == str(png)
    assert (out / 'summary.txt').read_text().startswith('Model-only report')


# --------------------------------------------------------------------------- errors


def test_missing_bag_is_a_clear_error(tmp_path, capsys):
    missing = tmp_path / 'no_such_bag'
    assert analyze.main(['report', str(missing), '--out', str(tmp_path / 'o')]) == 2
    err = capsys.readouterr().err
    assert str(missing) in err and 'no such bag' in err and 'metadata.yaml' in err
    assert not (tmp_path / 'o').exists()


def test_corrupt_bag_is_a_clear_error(tmp_path, bag, capsys):
    garbage = tmp_path / 'garbage'
    garbage.mkdir()
    (garbage / 'metadata.yaml').write_text('rosbag2_bagfile_information: [not, a, bag\n')
    assert analyze.main(['report', str(garbage)]) == 2
    err = capsys.readouterr().err
    assert str(garbage) in err and 'cannot read the bag' in err and 'recover' in err

    broken = tmp_path / 'broken'
    shutil.copytree(bag, broken)
    for mcap in broken.glob('*.mcap'):
        mcap.write_bytes(b'\x89MCAP0\r\n' + b'\x00garbage' * 64)
    assert analyze.main(['report', str(broken)]) == 2
    err = capsys.readouterr().err
    assert str(broken) in err and ('corrupt' in err or 'cannot read' in err)

    no_metadata = tmp_path / 'crashed'
    no_metadata.mkdir()
    assert analyze.main(['report', str(no_metadata)]) == 2
    err = capsys.readouterr().err
    assert 'no metadata.yaml' in err and 'spine_control.recording recover' in err


def test_bag_without_joint_states_names_the_topic(tmp_path):
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    typestore = get_typestore(Stores.ROS2_JAZZY)
    path = tmp_path / 'other'
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        connection = writer.add_connection('/chatter', 'std_msgs/msg/String', typestore=typestore)
        message = typestore.types['std_msgs/msg/String'](data='hello')
        writer.write(connection, 1, typestore.serialize_cdr(message, 'std_msgs/msg/String'))
    with pytest.raises(BagError, match=r'/spine/joint_states.*/chatter'):
        load_run(path)


def test_fast_cdr_end_padding_is_accepted_and_junk_is_not():
    from rclpy.serialization import serialize_message
    from rosbags.typesys import Stores, get_typestore
    from sensor_msgs.msg import JointState

    from spine_control.recording.reader import deserialize

    typestore = get_typestore(Stores.ROS2_JAZZY)
    raw = serialize_message(JointState(name=['a'], position=[0.25], velocity=[0.5], effort=[]))
    with pytest.raises(Exception, match='size mismatch'):  # why the reader has its own decoder
        typestore.deserialize_cdr(raw, 'sensor_msgs/msg/JointState')
    message = deserialize(typestore, raw, 'sensor_msgs/msg/JointState')
    assert list(message.name) == ['a'] and message.position.tolist() == [0.25]
    # A coil_current_command of a typed publisher: only effort, 8 bytes of padding.
    command = serialize_message(JointState(name=list(COIL_LAYOUT), effort=[1.5] * 10))
    assert deserialize(typestore, command, 'sensor_msgs/msg/JointState').effort.tolist() == (
        [1.5] * 10)
    with pytest.raises(ValueError, match='9 bytes beyond the message'):
        deserialize(typestore, command + b'\x00', 'sensor_msgs/msg/JointState')
    with pytest.raises(ValueError, match='bytes beyond the message'):
        deserialize(typestore, raw + b'\x00' * 8, 'sensor_msgs/msg/JointState')


def _run_with_motions(commands: list[tuple[float, list[float]]], error_fraction: float,
                      duration_s: float = 10.0) -> RunData:
    """1 kHz states following the WaveMotions of ``commands`` (time, motion_command) with a
    constant error of ``error_fraction`` of each motion's amplitude on every joint."""
    t = np.arange(round(duration_s * 1000)) / 1000.0
    reference = np.zeros((t.size, 5))
    velocity = np.zeros((t.size, 5))
    error = np.zeros(t.size)
    for index, (at, (amplitude, frequency, phase, cycles)) in enumerate(commands):
        if not 0.0 < amplitude <= math.radians(4.5):  # to rest, or refused by the generator
            continue
        until = commands[index + 1][0] if index + 1 < len(commands) else duration_s
        wave = WaveMotion(amplitude, frequency, phase, cycles=cycles, start_time=at)
        inside = (t >= at) & (t < until)
        for k in np.flatnonzero(inside):
            sample = wave.sample(t[k])
            reference[k], velocity[k] = sample.positions, sample.velocities
        error[inside] = error_fraction * amplitude
    empty = np.empty((0, 5))
    return RunData(
        source=Path('synthetic'), start_stamp_s=0.0, times_s=t,
        positions_rad=reference - error[:, None], velocities_rad_s=velocity,
        efforts_nm=np.full((t.size, 5), np.nan), references_rad=reference,
        reference_times_s=t, reference_positions_rad=reference,
        reference_velocities_rad_s=velocity, torque_times_s=np.empty(0),
        torque_commands_nm=empty, current_command_times_s=np.empty(0),
        current_commands_a=np.empty((0, 10)), current_times_s=np.empty(0),
        currents_a=np.empty((0, 10)), diagnostics_times_s=np.empty(0),
        diagnostics_levels=np.empty(0, dtype=np.int64), diagnostics_names=(),
        diagnostics_messages=(),
        motion_command_times_s=np.array([at for at, _ in commands]),
        motion_commands=np.array([command for _, command in commands], dtype=float),
    )


def test_motion_tracking_reports_each_wave_over_its_full_amplitude_part():
    amplitude = math.radians(3.0)
    data = _run_with_motions([
        (1.0, [amplitude, 1.0, 0.0, 3.0]),          # finite: full amplitude 2..3 s
        (4.5, [0.0, 1.0, 0.0, 1.0]),                # amplitude 0 (to rest): no window
        (5.0, [amplitude / 2, 2.0, 1.0472, 0.0]),   # until stopped: 5.5 s .. the next command
        (8.0, [math.radians(9.0), 1.0, 0.0, 1.0]),  # refused by the generator: never moved
    ], error_fraction=0.02)
    first, second = recorded.motion_tracking(data)
    # The quintic ramp leaves zero velocity slowly: the start is found a few ms late.
    assert first.start_s == pytest.approx(1.0, abs=0.01)
    assert first.tracking.window_s == pytest.approx((2.0, 3.0), abs=0.01)
    np.testing.assert_allclose(first.tracking.rms_error_percent, 2.0, rtol=1e-9)
    assert second.describe() == '1.50 deg at 2 Hz, phase 60 deg, until stopped'
    assert second.tracking.window_s == pytest.approx((5.5, 8.0), abs=0.01)
    np.testing.assert_allclose(second.tracking.rms_error_percent, 2.0, rtol=1e-3)
    text = report.format_bag_summary({**_minimal_summary(),
                                      'motions': [first.as_dict(), second.as_dict()]})
    assert '1. 3.00 deg at 1 Hz, phase 0 deg, 3 cycles' in text
    assert '2. 1.50 deg at 2 Hz' in text


def test_a_motion_command_the_recorder_received_late_gives_the_same_window():
    """A busy recorder may receive the motion_command after the generator started the
    motion (its recorded time then follows the start): the start is found all the same; a
    reference moving for longer than a recorder's lag, or since before the previous command,
    is not taken for it."""
    from dataclasses import replace

    amplitude = math.radians(3.0)
    on_time = _run_with_motions([(1.0, [amplitude, 1.0, 0.0, 3.0]),
                                 (5.0, [amplitude, 1.0, 0.0, 0.0]),
                                 (6.5, [amplitude / 2, 1.0, 0.0, 2.0])], error_fraction=0.02)
    [first, second, third] = recorded.motion_tracking(on_time)
    late = replace(on_time, motion_command_times_s=np.add(on_time.motion_command_times_s,
                                                          [0.05, 0.0, 0.1]))
    # (The quintic ramp leaves rest slowly: its last rest sample is a few ms after 1 s.)
    assert recorded.command_time(late, 1.05) == pytest.approx(first.start_s, abs=1e-12)
    # Not further back than RECEIVE_LAG_S, nor than the previous command or motion.
    assert recorded.command_time(late, 1.5) == 1.5
    assert recorded.command_time(late, 1.05, floor_s=1.02) == 1.05
    again = recorded.motion_tracking(late)
    assert again[0].start_s == first.start_s and again[0].tracking.samples == (
        first.tracking.samples)
    np.testing.assert_array_equal(again[0].tracking.rms_error_rad, first.tracking.rms_error_rad)
    assert [motion.start_s for motion in again[1:]] == [second.start_s, third.start_s]
    # The third one is all ramp (2 cycles): measured over its whole length.
    assert third.tracking.window_s == pytest.approx((6.5, 8.5), abs=0.01)


def _minimal_summary() -> dict:
    tracking = {'window_s': [0.0, 1.0], 'samples': 1, 'amplitude_rad': 0.05,
                'rms_error_deg': [0.0] * 5, 'rms_error_percent': [0.0] * 5,
                'peak_error_deg': [0.0] * 5, 'peak_error_percent': [0.0] * 5}
    requirement = {'smoothing_s': 0.1, 'peak_required_torque_paper_nm': [0.0] * 5,
                   'peak_required_torque_exact_nm': [0.0] * 5,
                   'peak_actuator_torque_nm': [0.0] * 5, 'capability_margin_nm': [0.0] * 5}
    return {'source': 'synthetic', 'duration_s': 1.0, 'joint_states': 1, 'tracking': tracking,
            'peak_current_command_a': {}, 'peak_current_measured_a': {},
            'torque_requirement': requirement, 'limits_hit': [], 'out_dir': 'x', 'figures': {}}
