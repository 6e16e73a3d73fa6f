"""``hw_bridge``'s parameters turned into what it uses, ROS-free: the encoder calibrations,
the CONFIG it sends, the link settings, and the checks that span several parameters.

Every function takes ``value``, a lookup of a parameter's value by name (the node's current
values, or those of a change being validated)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from spine_control.core.params import N_JOINTS
from spine_hw_bridge.commands import wire_current_limit
from spine_hw_bridge.protocol import Config, EncoderCalibration
from spine_hw_bridge.serial_link import LinkSettings

ParameterValue = Callable[[str], Any]
"""A parameter's value by name."""

CALIBRATION_PARAMETERS = ('encoder_offset', 'encoder_amplitude', 'encoder_gain')
LIST_RANGES = {
    'encoder_offset': (1.0, 4094.0),
    'encoder_amplitude': (1.0, 2047.0),
    'encoder_gain': (0.01, 1000.0),
}
LIST_LENGTHS = {name: N_JOINTS for name in CALIBRATION_PARAMETERS}
CONFIG_PARAMETERS = ('current_limit_a', 'pi_kp_v_per_a', 'pi_ki_v_per_a_s', 'watchdog_s',
                     'state_rate_hz')
"""Parameters sent in CONFIG; a run-time change re-sends CONFIG while active."""
RUNTIME_PARAMETERS = frozenset(
    CONFIG_PARAMETERS + CALIBRATION_PARAMETERS + ('velocity_cutoff_hz', 'command_playout'))
"""Parameters applied at once; every other one takes effect at the next configure."""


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
