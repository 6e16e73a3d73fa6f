"""The spine's sinusoidal magnetic encoders: calibration (counts ↔ joint angle) and the
protocol's rail/frozen encoder-fault rule."""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from spine_hw_bridge.protocol.constants import (
    ADC_MAX,
    ENCODER_FROZEN_TIME_S,
    ENCODER_RAIL_TIME_S,
    NUM_JOINTS,
    FaultFlags,
)


@dataclass(frozen=True)
class EncoderCalibration:
    """Sinusoidal magnetic sensor of one joint: ``counts = offset + amplitude·sin(gain·θ)``.

    ``θ = asin(clip((counts − offset)/amplitude, −1, 1)) / gain``, unambiguous for
    ``|θ| ≤ π/(2·gain)`` (±9 deg at gain 10). The sensor output must stay strictly inside the
    ADC range (``0 < offset − amplitude`` and ``offset + amplitude < 4095``) so that a count at
    a rail (0 or 4095) always means a fault.

    Attributes:
        offset: counts at θ = 0, ADC counts.
        amplitude: peak deviation from ``offset``, ADC counts, > 0.
        gain: electrical radians per joint radian, > 0.
    """

    offset: float = 2048.0
    amplitude: float = 1800.0
    gain: float = 10.0

    def __post_init__(self) -> None:
        for name in ('offset', 'amplitude', 'gain'):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float | np.number):
                raise ValueError(f'{name}: {value!r} is not a number')
            if not math.isfinite(float(value)):
                raise ValueError(f'{name}: {value!r} is not finite')
            object.__setattr__(self, name, float(value))
        if self.amplitude <= 0.0:
            raise ValueError(f'amplitude: {self.amplitude} counts must be > 0')
        if self.gain <= 0.0:
            raise ValueError(f'gain: {self.gain} must be > 0')
        if not (self.offset - self.amplitude > 0.0 and self.offset + self.amplitude < ADC_MAX):
            raise ValueError(
                f'offset ± amplitude: {self.offset} ± {self.amplitude} counts must lie strictly '
                f'inside 0..{ADC_MAX} (a rail value must mean a fault)')

    @classmethod
    def from_mapping(cls, values: dict[str, Any]) -> EncoderCalibration:
        """From a YAML mapping with keys ``offset``, ``amplitude``, ``gain`` (defaults for
        missing keys; an unknown key raises ``ValueError``)."""
        unknown = set(values) - {'offset', 'amplitude', 'gain'}
        if unknown:
            raise ValueError(f'encoder calibration: unknown keys {sorted(unknown)}')
        return cls(**values)

    @property
    def max_angle_rad(self) -> float:
        """Largest |θ| that maps one-to-one, rad (π / (2·gain))."""
        return math.pi / (2.0 * self.gain)

    def resolution_rad(self, theta: float = 0.0) -> float:
        """Angle per count at ``theta``, rad/count (1 / (amplitude·gain·cos(gain·θ)))."""
        return 1.0 / (self.amplitude * self.gain * math.cos(self.gain * theta))

    def to_counts_float(self, theta: Any) -> Any:
        """Unquantised sensor output at ``theta`` (rad), counts (float, not clipped)."""
        return self.offset + self.amplitude * np.sin(self.gain * np.asarray(theta, float))

    def to_counts(self, theta: Any) -> Any:
        """ADC counts at joint angle ``theta`` (rad; scalar or array): rounded to the nearest
        integer and clipped to 0..4095. Returns ``int`` for a scalar, else an int64 array."""
        counts = np.clip(np.rint(self.to_counts_float(theta)), 0, ADC_MAX).astype(np.int64)
        return int(counts) if counts.ndim == 0 else counts

    def to_angle(self, counts: Any) -> Any:
        """Joint angle (rad) from ADC counts (scalar or array). Returns ``float`` for a
        scalar, else a float array."""
        if isinstance(counts, int | float):  # the per-frame path: plain floats are faster
            x = (counts - self.offset) / self.amplitude
            return math.asin(-1.0 if x < -1.0 else 1.0 if x > 1.0 else x) / self.gain
        x = (np.asarray(counts, float) - self.offset) / self.amplitude
        theta = np.arcsin(np.clip(x, -1.0, 1.0)) / self.gain
        return float(theta) if theta.ndim == 0 else theta


def counts_at_rail(counts: Any) -> Any:
    """True where a count is at an ADC rail (≤ 0 or ≥ 4095): the sensor or its wiring failed.
    Returns ``bool`` for a scalar, else a bool array."""
    c = np.asarray(counts)
    result = (c <= 0) | (c >= ADC_MAX)
    return bool(result) if result.ndim == 0 else result


@dataclass
class EncoderFaultDetector:
    """The encoder fault rule of the protocol, per joint: a fault while a count has been at a
    rail (0 or 4095) for ≥ ``rail_time_s`` or unchanged for ≥ ``frozen_time_s``; it clears as
    soon as the condition ends (not latched). ``frozen_time_s = 0`` disables the frozen rule
    (use it with noise-free simulated encoders).

    Attributes:
        rail_time_s: persistence of a rail value before a fault, s.
        frozen_time_s: persistence of an identical value before a fault, s (0 = off).
        n_joints: channels.
    """

    rail_time_s: float = ENCODER_RAIL_TIME_S
    frozen_time_s: float = ENCODER_FROZEN_TIME_S
    n_joints: int = NUM_JOINTS
    _last: list[int] | None = field(default=None, init=False, repr=False)
    _rail_t: list[float] = field(init=False, repr=False)
    _same_t: list[float] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if not (self.rail_time_s >= 0 and self.frozen_time_s >= 0):
            raise ValueError('rail_time_s and frozen_time_s must be >= 0')
        self._rail_t = [0.0] * self.n_joints
        self._same_t = [0.0] * self.n_joints

    def update(self, counts: Any, dt_s: float) -> list[bool]:
        """Account for one sample of all joints taken ``dt_s`` after the previous one;
        return the per-joint fault mask."""
        values = [int(c) for c in counts]
        if len(values) != self.n_joints:
            raise ValueError(f'counts: expected {self.n_joints} values, got {len(values)}')
        rail_limit = self.rail_time_s - 1e-12
        frozen_limit = self.frozen_time_s - 1e-12 if self.frozen_time_s > 0 else math.inf
        last = self._last
        fault = [False] * self.n_joints
        for j, c in enumerate(values):
            if c <= 0 or c >= ADC_MAX:
                self._rail_t[j] += dt_s
                fault[j] = self._rail_t[j] >= rail_limit
            else:
                self._rail_t[j] = 0.0
            if last is not None and c == last[j]:
                self._same_t[j] += dt_s
                fault[j] = fault[j] or self._same_t[j] >= frozen_limit
            else:
                self._same_t[j] = 0.0
        self._last = values
        return fault

    def flags(self, mask: Iterable[bool]) -> FaultFlags:
        """FaultFlags bits for a mask returned by :meth:`update`."""
        return FaultFlags.from_encoder_mask(mask)
