"""The trajectory generator's checks of what it is asked, ROS-free: a ``motion_command``'s
values, joint positions within the range, and which ``joint_states`` stamps it publishes a
reference at in ``follow_joint_states`` mode.

Every refusal is a :class:`~spine_control.core.errors.MessageError` naming the field.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from spine_control.core.errors import MessageError

BACKWARD_RUN = 5
"""In ``follow_joint_states`` mode, joint_states stamped behind the reference time are refused
(a foreign or hand-made message, e.g. stamp 0) unless this many come in a row, each later than
the one before: that is a restarted plant, whose time starts again."""
PERIOD_TOLERANCE_NS = 1000
"""A state this much short of a whole reference period after the last reference still gets
one, ns."""
_RANGE_TOLERANCE_RAD = 1e-12


def check_motion_command(values: Sequence[float], limit_rad: float,
                         max_frequency_hz: float) -> None:
    """Check ``[amplitude_rad, frequency_hz, phase_shift_rad, cycles]``.

    Raises:
        MessageError: naming the element (``data[i] (name)``): a negative amplitude or one
            beyond ±``limit_rad``, negative cycles, a frequency outside
            (0, ``max_frequency_hz``] (Hz) for a non-zero amplitude.
    """
    amplitude, frequency, _, cycles = (float(value) for value in values)
    limit_deg = math.degrees(limit_rad)
    if amplitude < 0.0:
        raise MessageError(f'data[0] (amplitude_rad): must be >= 0, got {amplitude!r}')
    if amplitude > limit_rad + _RANGE_TOLERANCE_RAD:
        raise MessageError(
            f'data[0] (amplitude_rad): {math.degrees(amplitude):.3f} deg is beyond the '
            f'joint range ±{limit_deg:g} deg'
        )
    if cycles < 0.0:
        raise MessageError(f'data[3] (cycles): must be >= 0, got {cycles!r}')
    if amplitude > 0.0 and not 0.0 < frequency <= max_frequency_hz:
        raise MessageError(
            f'data[1] (frequency_hz): must be in (0, {max_frequency_hz:g}] Hz, got {frequency!r}'
        )


def check_joint_positions(positions: np.ndarray, field: str, names: Sequence[str],
                          joint_names: Sequence[str], limit_rad: float) -> None:
    """Check the positions (rad, indexed like ``joint_names``) of the joints ``names``
    (in the message's order) against ±``limit_rad``; NaN = a joint not named.

    Raises:
        MessageError: naming ``field[i] (joint)`` of the first joint beyond the range.
    """
    for index, name in enumerate(names):
        value = positions[joint_names.index(name)]
        if abs(value) > limit_rad + _RANGE_TOLERANCE_RAD:
            raise MessageError(
                f'{field}[{index}] ({name}): {math.degrees(value):.3f} deg is beyond the '
                f'joint range ±{math.degrees(limit_rad):g} deg'
            )


class StateStampFilter:
    """``follow_joint_states``: which joint_states stamps get a reference (one every
    ``period_ns``), and which are refused as stamped behind the reference time."""

    def __init__(self, period_ns: int) -> None:
        self.period_ns = period_ns
        self._backward_run = 0
        self._backward_last_ns = -1

    def publish_at(self, stamp_ns: int, last_ns: int | None) -> bool:
        """Whether a state stamped ``stamp_ns`` gets a reference, the last one having been
        at ``last_ns`` (``None`` before the first).

        Raises:
            MessageError: the stamp is behind the reference time and not (yet) the
                :data:`BACKWARD_RUN` th of a run of rising stamps (a restarted plant, whose
                time starts again: published, then held).
        """
        elapsed_ns = None if last_ns is None else stamp_ns - last_ns
        if elapsed_ns is not None and elapsed_ns < 0:
            # One state behind among the plant's own is a foreign one and must not abort
            # the motion.
            run = self._backward_run + 1 if stamp_ns > self._backward_last_ns else 1
            self._backward_run, self._backward_last_ns = run, stamp_ns
            if run < BACKWARD_RUN:
                raise MessageError(
                    f'header.stamp {stamp_ns * 1e-9:.3f} s is {-elapsed_ns * 1e-9:.3f} s behind '
                    f'the reference time (another publisher on joint_states?); {BACKWARD_RUN} '
                    'in a row are taken as a restarted plant')
        else:
            self._backward_run, self._backward_last_ns = 0, -1
        return (elapsed_ns is None or elapsed_ns < 0
                or elapsed_ns >= self.period_ns - PERIOD_TOLERANCE_NS)
