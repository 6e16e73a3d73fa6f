"""Torque-to-current allocation of the spine's coils (paper Fig. 6, Eq. 6).

For each joint the commanded actuator torque is clamped to ``±torque_limit_nm``; its sign
chooses the coil (positive, counter-clockwise → coil 1; negative → coil 2); the chosen coil's
current is ``i = sqrt(|tau| / tau_c(theta, 1 A))`` from the map's 1 A curve, clamped to
``current_limit_a``; the other coil gets zero. The two coils of a joint are never driven at
once.

Edge cases, by design:

- **Range ends.** A measured angle beyond the map's angle grid (the ±4.5 deg hard stops;
  encoder noise or overshoot can read slightly beyond) is clamped to the grid edge for the
  look-up, so the current stays finite and continuous in ``theta``.
- **Near-zero torque.** ``|tau| < dead_band_nm`` (default :data:`TORQUE_DEAD_BAND_NM` =
  1e-6 N·m, ≈ 1e-6 of the 1.5 N·m limit and far below anything the coils resolve) gives zero
  current in both coils. This keeps rounding noise around zero from switching the excitation
  between coils. It is not a hysteresis: a torque command that is genuinely noisy around zero
  at larger amplitude still alternates coils, as the paper's controller does (Fig. 16).
- **Non-finite input.** NaN or ±inf torque or angle raises ``ValueError`` naming the joint and
  the field; an allocation never contains NaN.

Two implementations with identical results: :func:`allocate` (NumPy, any number of joints,
returns an :class:`Allocation`; the reference, used by the analysis code) and
:func:`allocate_currents` (plain floats into a preallocated list, for the 1 kHz hot path).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from spine_control.core.actuator import ScalarUnitCurve, TorqueMap
from spine_control.core.params import N_JOINTS

TORQUE_DEAD_BAND_NM = 1e-6
"""Torque magnitude below which both coils are off, N·m."""

COIL_LAYOUT: tuple[str, ...] = tuple(
    f'j{joint}c{coil}' for joint in range(1, N_JOINTS + 1) for coil in (1, 2)
)
"""Labels of the 10-element wire layout ``[j1c1, j1c2, …, j5c1, j5c2]`` of coil currents."""


def both_coils_text(currents: Sequence[float]) -> str | None:
    """Why wire-layout set-points ``[j1c1, j1c2, …]`` (A) are unsafe, or ``None``: the
    first joint whose two coils both have a non-zero set-point.

    Never both coils of a joint at once is a safety invariant of this actuator (the two
    coils pull the same pin against each other: the current heats the coils and the
    structure and does no work); the allocation never does it, so a command that does came
    from elsewhere (a foreign publisher, a hand-made message) and is refused where it would
    act: ``sim_plant``, ``hw_bridge`` and the MCU (ACK BOTH_COILS, docs/wire_protocol.md).
    """
    for index in range(0, len(currents) - 1, 2):
        coil1, coil2 = currents[index], currents[index + 1]
        if coil1 > 0.0 and coil2 > 0.0:
            return (f'effort[{index}], effort[{index + 1}] ({COIL_LAYOUT[index]}, '
                    f'{COIL_LAYOUT[index + 1]}): both coils of joint {index // 2 + 1} on '
                    f'({coil1:g} A, {coil2:g} A); a joint takes one coil at a time')
    return None


def enforce_output(currents: list[float], current_limit_a: float) -> int:
    """Make wire-layout currents ``[j1c1, j1c2, …]`` (A) safe in place: each clamped to
    [0, limit] (NaN → 0), and both coils of a joint that has both on set to zero.

    The last line of defence of the invariant :func:`both_coils_text` checks on the receiving
    side: the current allocator applies it to every command it publishes.

    Returns the number of joints that had both coils on.
    """
    both = 0
    for index in range(0, len(currents), 2):
        coil1, coil2 = currents[index], currents[index + 1]
        coil1 = min(coil1, current_limit_a) if coil1 > 0.0 else 0.0  # NaN > 0 is False
        coil2 = min(coil2, current_limit_a) if coil2 > 0.0 else 0.0
        if coil1 > 0.0 and coil2 > 0.0:
            coil1 = coil2 = 0.0
            both += 1
        currents[index], currents[index + 1] = coil1, coil2
    return both


@dataclass(frozen=True, eq=False)
class Allocation:
    """Coil currents for one torque command.

    Attributes:
        currents: coil currents, A, shape ``(n_joints, 2)`` with columns ``[coil 1, coil 2]``;
            finite, ``0 <= i <= current_limit_a``, at most one non-zero per row.
        torque_limited: per joint, True where ``|tau|`` exceeded ``torque_limit_nm``.
        current_limited: per joint, True where Eq. (6) asked for more than
            ``current_limit_a`` (the coil then cannot deliver the commanded torque).
        commanded_torque: torque after the torque limit, N·m, shape ``(n_joints,)``. Within
            the dead band it is still the (tiny) commanded value while the currents are zero.
    """

    currents: NDArray[np.float64]
    torque_limited: NDArray[np.bool_]
    current_limited: NDArray[np.bool_]
    commanded_torque: NDArray[np.float64]

    def __post_init__(self) -> None:
        for name in ('currents', 'torque_limited', 'current_limited', 'commanded_torque'):
            getattr(self, name).setflags(write=False)


def _joint_vector(name: str, values: ArrayLike) -> NDArray[np.float64]:
    array = np.asarray(values, dtype=float)
    if array.ndim != 1 or array.size == 0:
        raise ValueError(f'{name}: expected a 1-D array, one value per joint, got {array.shape}')
    bad = np.flatnonzero(~np.isfinite(array))
    if bad.size:
        raise ValueError(f'{name}: joint {bad[0] + 1} is not finite ({array[bad[0]]!r})')
    return array


def _positive_limit(name: str, value: float) -> float:
    value = float(value)
    if not (math.isfinite(value) and value > 0.0):
        raise ValueError(f'{name}: must be finite and > 0, got {value!r}')
    return value


def allocate(
    torque_nm: ArrayLike,
    theta: ArrayLike,
    torque_map: TorqueMap,
    *,
    current_limit_a: float = 3.0,
    torque_limit_nm: float = 1.5,
    dead_band_nm: float = TORQUE_DEAD_BAND_NM,
) -> Allocation:
    """Coil currents (A) that produce ``torque_nm`` (N·m) at joint angles ``theta`` (rad).

    Args:
        torque_nm: commanded actuator torque per joint, N·m, shape ``(n,)`` (``n = 5`` on the
            spine; any ``n >= 1`` is accepted, e.g. for analysing a batch of samples of one
            joint).
        theta: measured joint angle per joint, rad, shape ``(n,)``; any finite value (clamped
            to the map's angle grid for the look-up).
        torque_map: the actuator map whose 1 A curve is the Eq. (6) look-up table.
        current_limit_a: coil current limit, A (paper: 3 A).
        torque_limit_nm: actuator torque limit, N·m (paper: 1.5 N·m).
        dead_band_nm: ``|tau|`` below this gives zero current in both coils, N·m, >= 0.

    Raises:
        ValueError: non-finite torque or angle (naming the joint and field), mismatched
            shapes, or a non-positive/non-finite limit.
    """
    torque = _joint_vector('torque_nm', torque_nm)
    angle = _joint_vector('theta', theta)
    if torque.shape != angle.shape:
        raise ValueError(f'torque_nm {torque.shape} and theta {angle.shape} differ in shape')
    current_limit = _positive_limit('current_limit_a', current_limit_a)
    torque_limit = _positive_limit('torque_limit_nm', torque_limit_nm)
    dead_band = float(dead_band_nm)
    if not (math.isfinite(dead_band) and dead_band >= 0.0):
        raise ValueError(f'dead_band_nm: must be finite and >= 0, got {dead_band_nm!r}')

    commanded = np.clip(torque, -torque_limit, torque_limit)
    torque_limited = np.abs(torque) > torque_limit
    active = np.abs(commanded) >= dead_band
    positive = commanded > 0.0

    # Both curves are evaluated for all joints (5 elements: cheaper than masking); the map
    # guarantees a strictly positive 1 A curve, so the division is safe.
    unit = np.where(
        positive,
        torque_map.unit_current_torque(1, angle),
        torque_map.unit_current_torque(2, angle),
    )
    wanted = np.where(active, np.sqrt(np.abs(commanded) / unit), 0.0)
    current_limited = wanted > current_limit
    current = np.minimum(wanted, current_limit)

    currents = np.zeros((torque.size, 2))
    currents[:, 0] = np.where(positive, current, 0.0)
    currents[:, 1] = np.where(positive, 0.0, current)
    return Allocation(currents, torque_limited, current_limited, commanded)


def allocate_currents(
    torque_nm: Sequence[float],
    theta: Sequence[float],
    unit_curves: tuple[ScalarUnitCurve, ScalarUnitCurve],
    out: list[float],
    *,
    current_limit_a: float = 3.0,
    torque_limit_nm: float = 1.5,
    dead_band_nm: float = TORQUE_DEAD_BAND_NM,
) -> tuple[int, int]:
    """:func:`allocate` in plain floats for the hot path: writes the currents into ``out``.

    Same rule, same edge cases and bit-identical currents and flags as :func:`allocate`
    (property-tested), without NumPy or an :class:`Allocation` object: 4.5 µs for 5 joints
    instead of 43 µs for ``flatten_currents(allocate(...).currents)`` (measured min, this
    machine).

    Args:
        torque_nm: commanded actuator torque per joint, N·m, ``n >= 1`` floats.
        theta: measured joint angle per joint, rad, ``n`` floats (clamped to the map's grid
            for the look-up).
        unit_curves: the map's ``(coil 1, coil 2)`` 1 A look-ups, made once with
            :func:`~spine_control.core.actuator.scalar_unit_current_torques`.
        out: preallocated list of ``2·n`` floats; on return it holds the currents in A in the
            wire layout :data:`COIL_LAYOUT` ``[j1c1, j1c2, …]`` (what
            ``flatten_currents(allocate(...).currents)`` gives). Left partly written when an
            error is raised.
        current_limit_a: coil current limit, A, finite and > 0.
        torque_limit_nm: actuator torque limit, N·m, finite and > 0.
        dead_band_nm: ``|tau|`` below this gives zero current in both coils, N·m, >= 0.

    Returns:
        ``(torque_limited, current_limited)`` as bit masks: bit ``k`` (``mask >> k & 1``) is
        set when joint ``k + 1`` was torque limited / current limited, as
        :attr:`Allocation.torque_limited` and :attr:`Allocation.current_limited`. Both are 0
        in normal operation, so ``if torque_limited or current_limited:`` is the cheap test.

    Raises:
        ValueError: as :func:`allocate` (non-finite torque or angle naming the field and the
            joint, mismatched lengths, a bad limit), or ``out`` not of length ``2·n``.
    """
    count = len(torque_nm)
    if count == 0 or len(theta) != count:
        raise ValueError(
            f'torque_nm ({count}) and theta ({len(theta)}) must have the same length >= 1'
        )
    if len(out) != 2 * count:
        raise ValueError(f'out: expected {2 * count} currents, got {len(out)}')
    if not 0.0 < current_limit_a < math.inf:
        raise ValueError(f'current_limit_a: must be finite and > 0, got {current_limit_a!r}')
    if not 0.0 < torque_limit_nm < math.inf:
        raise ValueError(f'torque_limit_nm: must be finite and > 0, got {torque_limit_nm!r}')
    if not 0.0 <= dead_band_nm < math.inf:
        raise ValueError(f'dead_band_nm: must be finite and >= 0, got {dead_band_nm!r}')
    isfinite = math.isfinite
    for name, values in (('torque_nm', torque_nm), ('theta', theta)):
        for joint, value in enumerate(values, start=1):
            if not isfinite(value):
                raise ValueError(f'{name}: joint {joint} is not finite ({value!r})')
    coil1, coil2 = unit_curves
    sqrt = math.sqrt
    torque_limited = current_limited = 0
    for joint in range(count):
        torque = torque_nm[joint]
        if torque > torque_limit_nm:
            torque = torque_limit_nm
            torque_limited |= 1 << joint
        elif torque < -torque_limit_nm:
            torque = -torque_limit_nm
            torque_limited |= 1 << joint
        slot = 2 * joint
        if abs(torque) < dead_band_nm:
            out[slot] = out[slot + 1] = 0.0
        elif torque > 0.0:
            current = sqrt(torque / coil1(theta[joint]))
            if current > current_limit_a:
                current = current_limit_a
                current_limited |= 1 << joint
            out[slot] = current
            out[slot + 1] = 0.0
        else:
            current = sqrt(abs(torque) / coil2(theta[joint]))  # abs: +0.0 when dead band is 0
            if current > current_limit_a:
                current = current_limit_a
                current_limited |= 1 << joint
            out[slot] = 0.0
            out[slot + 1] = current
    return torque_limited, current_limited


def flatten_currents(currents: ArrayLike) -> list[float]:
    """``(5, 2)`` currents (A) → the 10-element wire list ``[j1c1, j1c2, …, j5c2]``."""
    array = np.asarray(currents, dtype=float)
    if array.shape != (N_JOINTS, 2):
        raise ValueError(f'currents: expected shape ({N_JOINTS}, 2), got {array.shape}')
    return [float(value) for value in array.reshape(-1)]


def unflatten_currents(values: Sequence[float] | ArrayLike) -> NDArray[np.float64]:
    """Inverse of :func:`flatten_currents`: 10 wire values (A) → a new ``(5, 2)`` array."""
    array = np.array(values, dtype=float)
    if array.shape != (len(COIL_LAYOUT),):
        raise ValueError(f'currents: expected {len(COIL_LAYOUT)} values, got shape {array.shape}')
    return array.reshape(N_JOINTS, 2)
