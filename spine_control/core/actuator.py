"""Torque of the spine's reluctance actuator as a function of joint angle and coil current.

Conventions (docs/model.md, "Torque map conventions"):

- Joint angle ``theta`` is the deviation from straight, in **rad** (the CSV files use deg).
- Coil 1 produces counter-clockwise (positive) torque and closes its airgap as ``theta``
  grows, so its torque is largest at ``theta = +4.5 deg``. Coil 2 produces clockwise
  (negative) torque; unless a separate coil-2 grid is given it is the mirror image of coil 1,
  ``tau_2(theta, i) = -tau_1(-theta, i)``.
- Torque is in **N·m** and signed; current is in **A**. A reluctance actuator's torque does
  not depend on the sign of its current, so only ``|i|`` is used.

:class:`TorqueMap` holds a torque grid and interpolates it bilinearly; it is what the
controller's current allocator (Eq. 6) and the simulated plant use. The analytic model the
shipped default map is generated from is :class:`~spine_control.core.reluctance.ReluctanceModel`
(the paper's FEA map, Fig. 5, is not published as numbers). Any map, e.g. an FEA export, can
be loaded from CSV with :func:`load_torque_map_csv`.
"""

from __future__ import annotations

import csv
import functools
import math
from bisect import bisect_right
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from spine_control.core.params import ConfigError
from spine_control.core.resources import config_path

FloatArray = NDArray[np.float64]

DEFAULT_MAP_FILE = 'torque_map_coil1.csv'
"""File name of the shipped coil-1 map in ``config/``."""

UNIT_CURRENT_A = 1.0
"""The current of the Eq. (6) look-up curve, A."""

COILS = (1, 2)
"""Coil numbers: 1 = counter-clockwise (positive torque), 2 = clockwise (negative)."""


def _check_coil(coil: int) -> None:
    if coil not in COILS:
        raise ValueError(f'coil must be 1 or 2, got {coil!r}')


def _frozen(values: ArrayLike) -> FloatArray:
    array = np.array(values, dtype=float)  # always a private copy
    array.setflags(write=False)
    return array


def _check_axis(name: str, values: FloatArray) -> None:
    if values.ndim != 1:
        raise ConfigError(f'{name}: expected a 1-D grid, got shape {values.shape}')
    if values.size < 2:
        raise ConfigError(f'{name}: need at least 2 grid points, got {values.size}')
    bad = np.flatnonzero(~np.isfinite(values))
    if bad.size:
        raise ConfigError(f'{name}[{bad[0]}]: must be finite, got {values[bad[0]]!r}')
    steps = np.diff(values)
    bad = np.flatnonzero(steps <= 0.0)
    if bad.size:
        k = bad[0]
        raise ConfigError(
            f'{name}: grid must be strictly increasing, but element {k + 1} ({values[k + 1]!r}) '
            f'does not exceed element {k} ({values[k]!r})'
        )


def _bracket(grid: FloatArray, x: FloatArray) -> tuple[NDArray[np.intp], FloatArray]:
    """Lower cell index and fractional position of ``x`` (already clamped) on ``grid``."""
    index = np.clip(np.searchsorted(grid, x, side='right') - 1, 0, grid.size - 2)
    low = grid[index]
    fraction = (x - low) / (grid[index + 1] - low)
    return index, fraction


@dataclass(frozen=True, eq=False)
class TorqueGrid:
    """Signed torque of one coil on a rectangular (angle, current) grid.

    Attributes:
        angles_rad: joint angles, rad, strictly increasing, shape ``(n_angles,)``, ≥ 2 points.
        currents_a: coil currents, A, strictly increasing, ≥ 0, shape ``(n_currents,)``,
            ≥ 2 points, spanning :data:`UNIT_CURRENT_A` (1 A) so that Eq. (6) is defined.
        torque_nm: signed torque, N·m, shape ``(n_angles, n_currents)``, finite.

    The arrays are stored as read-only copies. Construction raises :class:`ConfigError` on
    a malformed grid. Equality is identity (compare arrays with ``np.array_equal``).
    """

    angles_rad: FloatArray
    currents_a: FloatArray
    torque_nm: FloatArray

    def __post_init__(self) -> None:
        for name in ('angles_rad', 'currents_a', 'torque_nm'):
            object.__setattr__(self, name, _frozen(getattr(self, name)))
        _check_axis('angles_rad', self.angles_rad)
        _check_axis('currents_a', self.currents_a)
        if self.currents_a[0] < 0.0:
            raise ConfigError(f'currents_a[0]: currents must be >= 0 A, got {self.currents_a[0]!r}')
        if not self.currents_a[0] <= UNIT_CURRENT_A <= self.currents_a[-1]:
            raise ConfigError(
                f'currents_a: grid {self.currents_a[0]!r}..{self.currents_a[-1]!r} A must span '
                f'{UNIT_CURRENT_A} A (the Eq. 6 look-up current)'
            )
        expected = (self.angles_rad.size, self.currents_a.size)
        if self.torque_nm.shape != expected:
            raise ConfigError(
                f'torque_nm: expected shape (n_angles, n_currents) = {expected}, '
                f'got {self.torque_nm.shape}'
            )
        bad = np.argwhere(~np.isfinite(self.torque_nm))
        if bad.size:
            row, col = bad[0]
            raise ConfigError(
                f'torque_nm[{row}, {col}]: must be finite, got {self.torque_nm[row, col]!r}'
            )

    def interpolate(self, theta: ArrayLike, current: ArrayLike) -> FloatArray:
        """Bilinear interpolation of the grid at ``(theta [rad], |current| [A])``.

        Inputs broadcast against each other. Values outside the grid are clamped to its edge
        (no extrapolation). Exact on grid points. NaN inputs give NaN.
        """
        theta = np.clip(np.asarray(theta, dtype=float), self.angles_rad[0], self.angles_rad[-1])
        current = np.clip(
            np.abs(np.asarray(current, dtype=float)), self.currents_a[0], self.currents_a[-1]
        )
        theta, current = np.broadcast_arrays(theta, current)
        row, u = _bracket(self.angles_rad, theta)
        col, v = _bracket(self.currents_a, current)
        t = self.torque_nm
        # (1 - f)·a + f·b rather than a + f·(b - a): exact at both cell edges.
        low = (1.0 - v) * t[row, col] + v * t[row, col + 1]
        high = (1.0 - v) * t[row + 1, col] + v * t[row + 1, col + 1]
        return (1.0 - u) * low + u * high

    def unit_current_column(self) -> FloatArray:
        """Torque at 1 A at each grid angle, N·m, shape ``(n_angles,)`` (interpolated in
        current when 1 A is not a grid current)."""
        return self.interpolate(self.angles_rad, UNIT_CURRENT_A)


def _check_unit_torque(coil: int, magnitude: FloatArray, angles_rad: FloatArray) -> None:
    """Refuse a 1 A curve (``magnitude``, N·m, the coil's torque times its sign) that is not
    > 0 at every grid angle, naming the coil, the signed torque and the angle."""
    bad = np.flatnonzero(~(magnitude > 0.0))
    if bad.size:
        k = bad[0]
        rule = '> 0 (counter-clockwise)' if coil == 1 else '< 0 (clockwise, signed)'
        torque = magnitude[k] if coil == 1 else -magnitude[k]
        raise ConfigError(
            f'coil {coil}: torque at {UNIT_CURRENT_A} A must be {rule} at every angle, got '
            f'{torque!r} N·m at {math.degrees(angles_rad[k])!r} deg'
        )


@dataclass(frozen=True, eq=False)
class TorqueMap:
    """Actuator torque map of one joint: coil 1 on a grid, coil 2 on a grid or mirrored.

    Attributes:
        coil1: grid of coil-1 torque, N·m (positive, counter-clockwise).
        coil2: grid of coil-2 torque, N·m, **signed** (negative, clockwise), possibly on its
            own angle/current grid; ``None`` means coil 2 is the mirror of coil 1,
            ``tau_2(theta, i) = -tau_1(-theta, i)``.

    Contract: the 1 A curve of each coil is non-zero with the coil's sign at every grid angle
    (coil 1 > 0, coil 2 < 0), so Eq. (6) ``i = sqrt(|tau| / |tau_c(theta, 1 A)|)`` is always
    defined. A violation raises :class:`ConfigError`; a coil-2 grid given as magnitudes
    (positive) is refused by this rule.

    Out-of-grid inputs: an angle outside the grid's angle range is clamped to the nearest
    edge (the joint's hard stops sit at the edge, so the edge torque is the physically
    closest value); a current beyond the grid's current range is clamped likewise, so the
    map never extrapolates into saturation it does not describe.
    """

    coil1: TorqueGrid
    coil2: TorqueGrid | None = None
    _unit: tuple[FloatArray, FloatArray] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        unit1 = self.coil1.unit_current_column()
        _check_unit_torque(1, unit1, self.coil1.angles_rad)
        if self.coil2 is None:
            unit2 = unit1
        else:
            unit2 = -self.coil2.unit_current_column()
            _check_unit_torque(2, unit2, self.coil2.angles_rad)
        for unit in (unit1, unit2):
            unit.setflags(write=False)
        object.__setattr__(self, '_unit', (unit1, unit2))

    @classmethod
    def from_arrays(
        cls,
        angles_rad: ArrayLike,
        currents_a: ArrayLike,
        coil1_nm: ArrayLike,
        coil2_nm: ArrayLike | None = None,
    ) -> TorqueMap:
        """Build a map from coil-1 (and optionally signed coil-2) tables on one grid."""
        coil1 = TorqueGrid(angles_rad, currents_a, coil1_nm)
        coil2 = None if coil2_nm is None else TorqueGrid(angles_rad, currents_a, coil2_nm)
        return cls(coil1, coil2)

    @property
    def angles_rad(self) -> FloatArray:
        """Angle grid of coil 1, rad."""
        return self.coil1.angles_rad

    @property
    def currents_a(self) -> FloatArray:
        """Current grid of coil 1, A."""
        return self.coil1.currents_a

    @property
    def mirrored(self) -> bool:
        """True when coil 2 is the mirror of coil 1 (no separate coil-2 grid)."""
        return self.coil2 is None

    def torque(self, coil: int, theta: ArrayLike, current: ArrayLike) -> FloatArray:
        """Signed torque of ``coil`` (1 or 2), N·m, at angle ``theta`` (rad) and ``current`` (A).

        Vectorised: ``theta`` and ``current`` broadcast (e.g. shape ``(5,)`` for all joints);
        a scalar pair gives a 0-d array. Out-of-grid values are clamped (class docstring).
        """
        _check_coil(coil)
        if coil == 1:
            return self.coil1.interpolate(theta, current)
        if self.coil2 is not None:
            return self.coil2.interpolate(theta, current)
        return -self.coil1.interpolate(-np.asarray(theta, dtype=float), current)

    def unit_current_torque(self, coil: int, theta: ArrayLike) -> FloatArray:
        """``|tau_coil(theta, 1 A)|``, N·m: the Eq. (6) look-up table, always > 0.

        Linear interpolation along angle of the 1 A column (itself interpolated in current if
        1 A is not a grid current); angles outside the grid are clamped to its edge. For one
        scalar angle in a hot loop use :func:`scalar_unit_current_torques` (same values, plain
        floats, ~7× faster).
        """
        _check_coil(coil)
        theta = np.asarray(theta, dtype=float)
        if coil == 1:
            return np.interp(theta, self.coil1.angles_rad, self._unit[0])
        if self.coil2 is not None:
            return np.interp(theta, self.coil2.angles_rad, self._unit[1])
        return np.interp(-theta, self.coil1.angles_rad, self._unit[1])

    def capability(self, coil: int, theta: ArrayLike, current: ArrayLike = 3.0) -> FloatArray:
        """Signed torque ``coil`` can produce at ``theta`` (rad) with ``current`` (A), N·m.

        The default 3 A is the paper's current limit (Sec. II-D, Fig. 7).
        """
        return self.torque(coil, theta, current)


# --- CSV --------------------------------------------------------------------------------------


def _parse_float(text: str, where: str, path: Path) -> float:
    try:
        value = float(text)
    except ValueError:
        raise ConfigError(f'{path}: {where}: not a number: {text!r}') from None
    if not math.isfinite(value):
        raise ConfigError(f'{path}: {where}: must be finite, got {text!r}')
    return value


def _read_grid_csv(path: Path, sign: float = 1.0) -> TorqueGrid:
    try:
        with path.open(newline='', encoding='utf-8-sig') as handle:  # -sig: tolerate Excel BOM
            rows = [
                (number, [cell.strip() for cell in row])
                for number, row in enumerate(csv.reader(handle), start=1)
            ]
    except OSError as error:
        raise ConfigError(f'{path}: cannot read torque map: {error.strerror}') from None
    except (UnicodeDecodeError, csv.Error) as error:
        raise ConfigError(f'{path}: not a readable CSV file: {error}') from None
    rows = [(number, row) for number, row in rows if any(row)]  # skip blank lines
    if not rows:
        raise ConfigError(f'{path}: empty file (expected a header row of currents in A)')

    header_line, header = rows[0]
    currents = [
        _parse_float(cell, f'line {header_line}, column {col} (header current, A)', path)
        for col, cell in enumerate(header[1:], start=2)
    ]
    if len(currents) < 2:
        raise ConfigError(
            f'{path}: line {header_line}: need at least 2 currents in the header, '
            f'got {len(currents)}'
        )
    angles: list[float] = []
    table: list[list[float]] = []
    for line, row in rows[1:]:
        if len(row) != len(header):
            raise ConfigError(
                f'{path}: line {line}: ragged row: {len(row)} cells, but the header has '
                f'{len(header)}'
            )
        angles.append(_parse_float(row[0], f'line {line}, column 1 (angle, deg)', path))
        table.append(
            [
                _parse_float(cell, f'line {line}, column {col} (torque at {current:g} A)', path)
                for col, (cell, current) in enumerate(zip(row[1:], currents, strict=True), 2)
            ]
        )
    if len(angles) < 2:
        raise ConfigError(f'{path}: need at least 2 angle rows, got {len(angles)}')
    lines = [line for line, _ in rows]
    for k in range(1, len(currents)):
        if currents[k] <= currents[k - 1]:
            raise ConfigError(
                f'{path}: line {header_line}, column {k + 2}: currents must be strictly '
                f'increasing, but {currents[k]:g} A follows {currents[k - 1]:g} A'
            )
    for k in range(1, len(angles)):
        if angles[k] <= angles[k - 1]:
            raise ConfigError(
                f'{path}: line {lines[k + 1]}, column 1: angles must be strictly increasing, '
                f'but {angles[k]:g} deg follows {angles[k - 1]:g} deg'
            )
    coil = 'coil 1' if sign > 0 else 'coil 2'
    for (line, _), values in zip(rows[1:], table, strict=True):
        for col, (value, current) in enumerate(zip(values, currents, strict=True)):
            where = f'{path}: line {line}, column {col + 2} (torque at {current:g} A)'
            if sign * value < 0.0:
                raise ConfigError(
                    f'{where}: {value:g} N·m has the wrong sign: a coil only pulls, so {coil} '
                    f'torques are {"≥" if sign > 0 else "≤"} 0 (docs/model.md, "CSV format")')
            if col and sign * value < sign * values[col - 1]:
                raise ConfigError(
                    f'{where}: |{value:g}| N·m is less than |{values[col - 1]:g}| N·m at '
                    f'{currents[col - 1]:g} A: the torque magnitude must not fall as the '
                    'current grows')
    try:
        return TorqueGrid(np.radians(angles), currents, table)
    except ConfigError as error:
        raise ConfigError(f'{path}: {error}') from None


def load_torque_map_csv(path: str | Path, coil2_path: str | Path | None = None) -> TorqueMap:
    """Load a torque map from CSV (the format of docs/model.md, "CSV format").

    Format: the header row holds a label cell (e.g. ``angle_deg``) then the grid currents in
    A; each following row holds an angle in deg then the torque in N·m at each current. Both
    grids strictly increasing, at least 2 points each, every cell finite. Blank lines are
    ignored. ``path`` is coil 1 (positive torque); ``coil2_path``, if given, is coil 2 with
    **signed** (negative) torque, otherwise coil 2 is the mirror of coil 1.

    Raises:
        ConfigError: naming the file, the line/column and the fault (unreadable or empty
            file, non-numeric or non-finite cell, ragged row, non-increasing grid, fewer than
            2 angles or currents, no 1 A in the current range, a torque of the wrong sign
            (coil 1 ≥ 0, coil 2 ≤ 0) or one whose magnitude falls as the current grows).
    """
    path = Path(path)
    coil1 = _read_grid_csv(path)
    coil2 = None if coil2_path is None else _read_grid_csv(Path(coil2_path), sign=-1.0)
    try:
        return TorqueMap(coil1, coil2)
    except ConfigError as error:
        source = path if coil2_path is None else f'{path} + {coil2_path}'
        raise ConfigError(f'{source}: {error}') from None


def _write_grid_csv(grid: TorqueGrid, path: Path, digits: int) -> None:
    def fmt(value: float) -> str:
        text = f'{value:.{digits}g}'
        return '0' if text == '-0' else text

    angles_deg = np.degrees(grid.angles_rad)
    with path.open('w', newline='', encoding='utf-8') as handle:
        writer = csv.writer(handle, lineterminator='\n')
        writer.writerow(['angle_deg', *(fmt(c) for c in grid.currents_a)])
        for angle, row in zip(angles_deg, grid.torque_nm, strict=True):
            writer.writerow([fmt(angle), *(fmt(t) for t in row)])


def write_torque_map_csv(
    torque_map: TorqueMap,
    path: str | Path,
    *,
    coil2_path: str | Path | None = None,
    significant_digits: int = 17,
) -> None:
    """Write ``torque_map`` in the format :func:`load_torque_map_csv` reads.

    Coil 1 goes to ``path``; a separate coil-2 grid goes to ``coil2_path`` (signed torque).
    The default 17 significant digits round-trip every float exactly (angles pass through a
    deg/rad conversion, so they round-trip to within an ulp).

    Raises:
        ValueError: the map has a separate coil-2 grid but no ``coil2_path`` was given (it
            would be lost silently), or ``significant_digits`` is not in 1..17.
    """
    if not 1 <= significant_digits <= 17:
        raise ValueError(f'significant_digits must be in 1..17, got {significant_digits}')
    if torque_map.coil2 is not None and coil2_path is None:
        raise ValueError('the map has a separate coil-2 grid: pass coil2_path to write it')
    _write_grid_csv(torque_map.coil1, Path(path), significant_digits)
    if torque_map.coil2 is not None and coil2_path is not None:
        _write_grid_csv(torque_map.coil2, Path(coil2_path), significant_digits)


@functools.lru_cache(maxsize=1)
def default_torque_map() -> TorqueMap:
    """The shipped map ``config/torque_map_coil1.csv`` (coil 2 mirrored).

    Generated from :class:`~spine_control.core.reluctance.ReluctanceModel` by
    ``tools/generate_torque_map.py``. The map is
    immutable, so the loaded instance is cached and shared.
    """
    return load_torque_map_csv(config_path(DEFAULT_MAP_FILE))


# --- scalar evaluators ------------------------------------------------------------------------


class ScalarTorqueGrid:
    """:meth:`TorqueGrid.interpolate` for one scalar (angle, current), same arithmetic, in
    plain Python: about ten times faster than the vectorised call for a single point (the
    plant's inner loop and the bridge's per-frame effort estimate)."""

    def __init__(self, grid: TorqueGrid) -> None:
        self.angles = grid.angles_rad.tolist()
        self.currents = grid.currents_a.tolist()
        self.table = grid.torque_nm.tolist()
        self.zero_at_zero_current = self.currents[0] == 0.0 and not np.any(grid.torque_nm[:, 0])
        self.last_row = len(self.angles) - 2
        self.last_col = len(self.currents) - 2

    def __call__(self, theta: float, current: float) -> float:
        angles, currents, table = self.angles, self.currents, self.table
        # Clamp and bracket exactly as TorqueGrid.interpolate (np.clip, searchsorted - 1).
        if theta < angles[0]:
            theta = angles[0]
        elif theta > angles[-1]:
            theta = angles[-1]
        if current < 0.0:
            current = -current
        if current < currents[0]:
            current = currents[0]
        elif current > currents[-1]:
            current = currents[-1]
        row = bisect_right(angles, theta) - 1
        if row > self.last_row:
            row = self.last_row
        elif row < 0:
            row = 0
        col = bisect_right(currents, current) - 1
        if col > self.last_col:
            col = self.last_col
        elif col < 0:
            col = 0
        low_angle, low_current = angles[row], currents[col]
        u = (theta - low_angle) / (angles[row + 1] - low_angle)
        v = (current - low_current) / (currents[col + 1] - low_current)
        lower, upper = table[row], table[row + 1]
        low = (1.0 - v) * lower[col] + v * lower[col + 1]
        high = (1.0 - v) * upper[col] + v * upper[col + 1]
        return (1.0 - u) * low + u * high


def scalar_coil_torques(
    torque_map: TorqueMap,
) -> tuple[Callable[[float, float], float], Callable[[float, float], float]]:
    """Plain-Python ``(τ₁(θ, i), τ₂(θ, i))``, N·m, signed: the values of
    ``torque_map.torque(1, θ, i)`` and ``torque_map.torque(2, θ, i)`` for one scalar pair, fast
    enough for a per-frame estimate (coil 2 mirrored from coil 1 when the map has no coil-2
    grid)."""
    coil1 = ScalarTorqueGrid(torque_map.coil1)
    if torque_map.coil2 is not None:
        return coil1, ScalarTorqueGrid(torque_map.coil2)
    return coil1, lambda theta, current: -coil1(-theta, current)


class ScalarUnitCurve:
    """One coil's Eq. (6) look-up ``|tau_c(theta, 1 A)|`` at one scalar angle, in plain Python.

    Calling it with ``theta`` (rad, a float) returns the float N·m that
    :meth:`TorqueMap.unit_current_torque` returns for that coil and angle, bit for bit: the
    same clamping to the grid edges and the same arithmetic as ``np.interp``
    (``slope·(x − x_j) + y_j`` with ``slope = (y_{j+1} − y_j)/(x_{j+1} − x_j)``, here
    precomputed; the cell found by bisection; a grid so fine that a slope overflows would
    differ on its grid points, no real map). NaN gives NaN. Build both coils' curves with
    :func:`scalar_unit_current_torques`.

    Args:
        angles_rad: the coil's angle grid, rad, strictly increasing.
        values_nm: the 1 A torque magnitude at each grid angle, N·m, > 0.
        mirrored: look the curve up at ``-theta`` (coil 2 as the mirror of coil 1).
    """

    __slots__ = ('_angles', '_first', '_last', '_mirrored', '_slopes', '_values')

    def __init__(self, angles_rad: ArrayLike, values_nm: ArrayLike, mirrored: bool) -> None:
        self._angles: list[float] = np.asarray(angles_rad, dtype=float).tolist()
        self._values: list[float] = np.asarray(values_nm, dtype=float).tolist()
        angles, values = self._angles, self._values
        self._slopes = [
            (values[j + 1] - values[j]) / (angles[j + 1] - angles[j])
            for j in range(len(angles) - 1)
        ]
        self._first, self._last = angles[0], angles[-1]
        self._mirrored = mirrored

    def __call__(self, theta: float) -> float:
        x = -theta if self._mirrored else theta
        if x < self._last:
            if x <= self._first:
                return self._values[0]
            j = bisect_right(self._angles, x) - 1
            return self._slopes[j] * (x - self._angles[j]) + self._values[j]
        if x >= self._last:
            return self._values[-1]
        return math.nan


def scalar_unit_current_torques(torque_map: TorqueMap) -> tuple[ScalarUnitCurve, ScalarUnitCurve]:
    """Plain-Python ``(coil 1, coil 2)`` Eq. (6) look-ups: ``curves[c - 1](theta)`` is
    ``float(torque_map.unit_current_torque(c, theta))`` for a float ``theta`` (rad), N·m, > 0,
    bit for bit; 0.34 µs per call instead of 2.3 µs (measured min, this machine). The curves
    copy the map's (immutable) tables."""
    # The map's own precomputed 1 A columns (same module).
    unit1, unit2 = torque_map._unit
    coil1 = ScalarUnitCurve(torque_map.coil1.angles_rad, unit1, mirrored=False)
    if torque_map.coil2 is not None:
        return coil1, ScalarUnitCurve(torque_map.coil2.angles_rad, unit2, mirrored=False)
    return coil1, ScalarUnitCurve(torque_map.coil1.angles_rad, unit2, mirrored=True)
