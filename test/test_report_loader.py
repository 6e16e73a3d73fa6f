"""The bag loader of ``spine_analyze report`` (spine_control.recording): what it returns for
the synthetic bag (test/synthetic_bag.py), old bags, the demo's npz, skipped and
undecodable messages."""

from __future__ import annotations

import io
import json

import numpy as np
import pytest
from rosbags.rosbag2 import Reader
from synthetic_bag import (
    BAG_CLOCK_NS,
    COUNT,
    DIAGNOSTICS,
    LATENCY_EVERY,
    RATE_HZ,
    STALE_ZEROS,
    T0,
    expected_commands,
    latency_value,
    write_bag,
)

from spine_control.core.allocation import COIL_LAYOUT
from spine_control.recording.reader import load_run
from spine_control.recording.run_data import BagError, load_npz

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
