"""The set-points of a ``coil_current_command`` checked, ROS-free.

One check for every consumer of the command (``hw_bridge`` clamps what is above its limit,
``sim_plant`` refuses it: each keeps its own policy).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from spine_control.core.allocation import COIL_LAYOUT
from spine_control.core.errors import MessageError
from spine_control.core.params import N_COILS


def coil_currents(
    data: Sequence[float], *, limit_a: float | None = None, tolerance_a: float = 0.0
) -> list[float]:
    """The 10 set-points of a ``coil_current_command`` (its ``effort``, in
    :data:`COIL_LAYOUT` order) as floats, A.

    With ``limit_a``, a set-point above ``limit_a + tolerance_a`` is refused too.

    Raises:
        MessageError: naming the element (index and coil label) that is missing, not
            finite, negative (or above ``limit_a``).
    """
    if len(data) != N_COILS:
        raise MessageError(
            f'effort: expected {N_COILS} coil currents ({",".join(COIL_LAYOUT)}), '
            f'got {len(data)}')
    currents = [float(value) for value in data]
    ceiling = math.inf if limit_a is None else limit_a + tolerance_a
    if min(currents) >= 0.0 and max(currents) <= ceiling and math.isfinite(sum(currents)):
        return currents
    for index, value in enumerate(currents):
        where = f'effort[{index}] ({COIL_LAYOUT[index]})'
        if not math.isfinite(value):
            raise MessageError(f'{where}: not a finite number ({value})')
        if value < 0.0:
            raise MessageError(
                f'{where}: negative current {value:g} A (set-points are magnitudes; '
                'coil 1 pushes positive, coil 2 negative)'
            )
        if value > ceiling:
            raise MessageError(f'{where}: {value:g} A above the {limit_a:g} A limit')
    return currents
