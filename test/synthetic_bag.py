"""The synthetic run of the report tests and its rosbag2 bag (:func:`write_bag`), with the
values the loader must return for it (:func:`expected_commands`). The ``run_data``, ``bag``
and ``legacy_bag`` fixtures (test/conftest.py) make them once per test module.

The bag is written with ``rosbags.rosbag2.Writer`` (MCAP storage) from messages serialized
by ``rclpy.serialization`` (the middleware's own CDR), so the loader is read back against
bytes it did not produce itself.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from spine_control.core.allocation import COIL_LAYOUT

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
