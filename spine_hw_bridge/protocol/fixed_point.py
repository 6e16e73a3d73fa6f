"""Wire protocol v1: the fixed-point fields and integer checks of the message codecs.

A field's SI value is ``raw / divisor`` (round to nearest LSB on encoding); every check raises
``ValueError`` naming the field, e.g. ``'currents_a[3]: 70.0 A outside 0..65.535 A'``."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from decimal import Decimal
from typing import Any

import numpy as np


def _fmt_decimal(value: Decimal) -> str:
    text = format(value.normalize(), 'f')
    return text


@dataclass(frozen=True)
class Fixed:
    """A fixed-point field: SI value = raw / divisor, raw in [raw_min, raw_max]."""

    lsb: str          # LSB in SI units, as a decimal string ('0.001')
    raw_min: int
    raw_max: int
    unit: str
    divisor: int = field(init=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, 'divisor', round(1 / float(self.lsb)))

    def range_text(self) -> str:
        lsb = Decimal(self.lsb)
        lo = _fmt_decimal(Decimal(self.raw_min) * lsb)
        hi = _fmt_decimal(Decimal(self.raw_max) * lsb)
        return f'{lo}..{hi} {self.unit}'

    def to_raw(self, name: str, value: float) -> int:
        """Raw integer of one value (round to nearest); ``ValueError`` naming ``name``."""
        try:
            number = float(value)
        except (TypeError, ValueError):
            raise ValueError(f'{name}: {value!r} is not a number') from None
        if not math.isfinite(number):
            raise ValueError(f'{name}: {number!r} {self.unit} is not finite')
        raw = round(number * self.divisor)
        if not self.raw_min <= raw <= self.raw_max:
            raise ValueError(f'{name}: {number!r} {self.unit} outside {self.range_text()}')
        return raw

    def to_raws(self, name: str, values: tuple[Any, ...]) -> list[int]:
        """Raw integers of ``values`` (errors name ``name[i]``); fast path for valid input."""
        div = self.divisor
        try:
            raws = [round(float(v) * div) for v in values]
        except (TypeError, ValueError, OverflowError):
            raws = None
        if raws is None or min(raws) < self.raw_min or max(raws) > self.raw_max:
            raws = [self.to_raw(f'{name}[{i}]', v) for i, v in enumerate(values)]
        return raws

    def to_si(self, raw: int) -> float:
        return raw / self.divisor


MILLI_U16 = Fixed('0.001', 0, 0xFFFF, 'A')
MILLI_I16 = Fixed('0.001', -0x8000, 0x7FFF, 'A')
CENTI_U16_V = Fixed('0.01', 0, 0xFFFF, 'V')
KP_FIXED = Fixed('0.001', 0, 0xFFFF, 'V/A')
KI_FIXED = Fixed('0.001', 0, 0xFFFFFFFF, 'V/(A·s)')
WATCHDOG_FIXED = Fixed('0.001', 0, 0xFFFF, 's')


def to_int(name: str, value: Any, lo: int, hi: int, unit: str = '') -> int:
    suffix = f' {unit}' if unit else ''
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        if isinstance(value, float | np.floating) and float(value).is_integer():
            value = int(value)
        else:
            raise ValueError(f'{name}: {value!r} is not an integer')
    number = int(value)
    if not lo <= number <= hi:
        raise ValueError(f'{name}: {number}{suffix} outside {lo}..{hi}{suffix}')
    return number


def to_ints(name: str, values: tuple[Any, ...], lo: int, hi: int) -> list[int]:
    """Integers of ``values`` (errors name ``name[i]``); fast path for valid Python ints."""
    if all(type(v) is int for v in values) and lo <= min(values) and max(values) <= hi:
        return list(values)
    return [to_int(f'{name}[{i}]', v, lo, hi) for i, v in enumerate(values)]


def as_tuple(name: str, values: Any, length: int) -> tuple[Any, ...]:
    try:
        items = tuple(np.asarray(values).reshape(-1).tolist()) if isinstance(
            values, np.ndarray) else tuple(values)
    except TypeError:
        raise ValueError(
            f'{name}: expected a sequence of {length} values, got {values!r}') from None
    if len(items) != length:
        raise ValueError(f'{name}: expected {length} values, got {len(items)}')
    return items
