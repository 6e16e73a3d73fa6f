"""``hw_bridge``'s parameters turned into what it uses, ROS-free: the encoder calibrations,
the CONFIG it sends, the link settings, and the checks that span several parameters.

Every function takes ``value``, a lookup of a parameter's value by name (the node's current
values, or those of a change being validated)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from spine_control.core.parameter_spec import ParameterSpec, list_lengths, list_ranges
from spine_control.core.params import N_JOINTS
from spine_hw_bridge.commands import wire_current_limit
from spine_hw_bridge.protocol import MCU_MAX_CURRENT_LIMIT_A, Config, EncoderCalibration
from spine_hw_bridge.serial_link import LinkSettings

ParameterValue = Callable[[str], Any]
"""A parameter's value by name."""

CALIBRATION_PARAMETERS = ('encoder_offset', 'encoder_amplitude', 'encoder_gain')
CONFIG_PARAMETERS = ('current_limit_a', 'pi_kp_v_per_a', 'pi_ki_v_per_a_s', 'watchdog_s',
                     'state_rate_hz')
"""Parameters sent in CONFIG; a run-time change re-sends CONFIG while active."""
RUNTIME_PARAMETERS = frozenset(
    CONFIG_PARAMETERS + CALIBRATION_PARAMETERS + ('velocity_cutoff_hz', 'command_playout'))
"""Parameters applied at once; every other one takes effect at the next configure."""

P = ParameterSpec
_CALIBRATION = EncoderCalibration()
"""The encoder calibration defaults (one home: :class:`EncoderCalibration`)."""

HW_BRIDGE: tuple[ParameterSpec, ...] = (
    P('port', '/dev/ttyACM0', 'serial device path, pty path or pyserial URL '
      '(socket://host:port, loop://); read at configure'),
    P('baud_rate', 921_600, 'UART rate, baud (8N1); read at configure',
      value_range=(1200, 12_500_000)),
    P('read_timeout_s', 0.01, 'longest blocking read of the reader thread, s; '
      'read at configure', value_range=(0.001, 0.1)),
    P('write_timeout_s', 0.01, 'longest blocking write, s; read at configure',
      value_range=(0.0005, 1.0)),
    P('link_timeout_s', 0.05, 'no valid STATE for this long = link down, s '
      '(>= 2/state_rate_hz); read at configure', value_range=(0.005, 5.0)),
    P('connect_timeout_s', 0.5, 'after an open, wait this long for the first '
      'STATE before closing and backing off, s; read at configure',
      value_range=(0.005, 10.0)),
    P('reconnect_min_s', 0.05, 'first reopen/retry delay after a loss, s; '
      'read at configure', value_range=(0.01, 10.0)),
    P('reconnect_max_s', 2.0, 'longest reopen/retry delay (doubling back-off), '
      's; read at configure', value_range=(0.01, 60.0)),
    P('current_limit_a', MCU_MAX_CURRENT_LIMIT_A, 'set-point clamp and MCU '
      'CONFIG current limit, A (<= 3)', value_range=(0.0, MCU_MAX_CURRENT_LIMIT_A)),
    P('watchdog_s', 0.05, 'MCU set-point watchdog period (CONFIG), s',
      value_range=(0.001, 1.0)),
    P('pi_kp_v_per_a', 45.0, 'MCU current-loop proportional gain (CONFIG), V/A',
      value_range=(0.0, 65.535)),
    P('pi_ki_v_per_a_s', 6000.0, 'MCU current-loop integral gain (CONFIG), '
      'V/(A·s)', value_range=(0.0, 4_294_967.0)),
    P('state_rate_hz', 1000, 'MCU STATE streaming rate (CONFIG), Hz',
      value_range=(1, 2000)),
    P('heartbeat_rate_hz', 10.0, 'HEARTBEAT rate for the round-trip latency, '
      'Hz (0 = off); read at configure', value_range=(0.0, 1000.0)),
    P('encoder_offset', [_CALIBRATION.offset] * N_JOINTS, 'joint 1..5 encoder counts at '
      'θ = 0, ADC counts', value_range=(1.0, 4094.0), length=N_JOINTS),
    P('encoder_amplitude', [_CALIBRATION.amplitude] * N_JOINTS, 'joint 1..5 encoder peak '
      'deviation from offset, ADC counts', value_range=(1.0, 2047.0), length=N_JOINTS),
    P('encoder_gain', [_CALIBRATION.gain] * N_JOINTS, 'joint 1..5 electrical rad per joint '
      'rad (counts = offset + amplitude·sin(gain·θ))',
      value_range=(0.01, 1000.0), length=N_JOINTS),
    P('velocity_cutoff_hz', 100.0, 'cutoff of the low-pass filtered finite-'
      'difference velocity, Hz', value_range=(0.1, 10_000.0)),
    P('publish_effort', True, 'joint_states effort = net coil torque estimated '
      'from the measured currents through the torque map, N·m (false: empty)'),
    P('command_playout', False, 'send stamped commands as SETPOINT_AT, to act '
      'at the MCU time of the state they answer + the 90th percentile of their '
      'arrival ages (a jitter buffer on the MCU; for links with >= 10 ms of latency); '
      'false: SETPOINT, acting on arrival'),
    P('torque_map_file', '', "coil-1 torque map CSV ('' = shipped); read at "
      'configure'),
    P('torque_map_coil2_file', '', "coil-2 torque map CSV ('' = mirror of coil "
      '1); read at configure'),
    P('autostart', True, 'configure + activate at start, retrying a failed '
      'configure with back-off', read_only=True),
    P('clock_source', 'host', "joint_states stamps: 'host' (ROS time at "
      "read) or 'mcu' (the MCU's STATE time, also published on /clock)",
      read_only=True),
)
"""hw_bridge's parameters (declared by the node, listed in its ``--help``)."""
LIST_RANGES = list_ranges(HW_BRIDGE)
LIST_LENGTHS = list_lengths(HW_BRIDGE)



def read_calibrations(value: ParameterValue) -> list[EncoderCalibration]:
    """Per-joint calibrations; ``ValueError`` naming the joint when one is invalid."""
    offset, amplitude, gain = (list(value(name)) for name in CALIBRATION_PARAMETERS)
    calibrations = []
    for joint in range(N_JOINTS):
        try:
            calibrations.append(
                EncoderCalibration(offset[joint], amplitude[joint], gain[joint]))
        except ValueError as error:
            raise ValueError(f'encoder calibration of joint {joint + 1} (encoder_offset/'
                             f'encoder_amplitude/encoder_gain[{joint}]): {error}') from None
    return calibrations


def mcu_config(value: ParameterValue) -> Config:
    """The CONFIG of the parameters (the current limit rounded down to the wire's LSB)."""
    return Config(
        current_limit_a=wire_current_limit(float(value('current_limit_a'))),
        pi_kp_v_per_a=float(value('pi_kp_v_per_a')),
        pi_ki_v_per_a_s=float(value('pi_ki_v_per_a_s')),
        watchdog_s=float(value('watchdog_s')),
        state_rate_hz=int(value('state_rate_hz')),
    )


def link_settings(value: ParameterValue) -> LinkSettings:
    """How the serial link opens and supervises the port."""
    return LinkSettings(
        port=str(value('port')),
        baud_rate=int(value('baud_rate')),
        read_timeout_s=float(value('read_timeout_s')),
        write_timeout_s=float(value('write_timeout_s')),
        link_timeout_s=float(value('link_timeout_s')),
        connect_timeout_s=float(value('connect_timeout_s')),
        reconnect_min_s=float(value('reconnect_min_s')),
        reconnect_max_s=float(value('reconnect_max_s')),
    )


def parameter_errors(value: ParameterValue) -> str | None:
    """Why the parameters do not go together (a bad calibration, a CONFIG the MCU would
    refuse, back-off bounds the wrong way round, a link timeout under two STATE periods),
    or None when they do."""
    try:
        read_calibrations(value)
        errors = mcu_config(value).mcu_range_errors()
    except ValueError as error:
        return str(error)
    if errors:
        return '; '.join(errors)
    if value('reconnect_min_s') > value('reconnect_max_s'):
        return (f"reconnect_min_s: {value('reconnect_min_s')} s above "
                f"reconnect_max_s {value('reconnect_max_s')} s")
    min_timeout = 2.0 / value('state_rate_hz')
    if value('link_timeout_s') < min_timeout:
        return (f"link_timeout_s: {value('link_timeout_s')} s is shorter "
                f"than two STATE periods at state_rate_hz {value('state_rate_hz')} "
                f'({min_timeout:g} s)')
    return None
