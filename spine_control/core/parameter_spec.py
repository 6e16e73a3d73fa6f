"""A node's ROS parameters written once: a table of :class:`ParameterSpec`.

The table is the single source of a parameter's name, type (from its default, or
:attr:`ParameterSpec.kind` for one declared without a default), default, range, list length,
description and read-only flag (read-only parameters are read at start; every other one can
be changed at run time with ``ros2 param set``). From it come the declarations
(:func:`spine_control.nodes.parameters.declare_table`), the set-parameters validation of list
parameters (:func:`list_ranges`, :func:`list_lengths`), the ``parameters:`` part of the
node's ``--help`` (:func:`render_help`) and the check of a parameter file's values
(:func:`value_problem`). ROS-free: nothing here imports rclpy.
"""

from __future__ import annotations

import math
import textwrap
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

KINDS = ('bool', 'integer', 'double', 'string', 'bool_array', 'integer_array', 'double_array',
         'string_array')
"""Parameter types by their rclpy ``Parameter.Type`` name, lower case."""

RCLPY_PARAMETERS: tuple[tuple[str, str], ...] = (
    ('use_sim_time', 'follow /clock'),
    ('start_type_description_service', "serve ~/get_type_description (rclpy's default)"),
)
"""The parameters rclpy declares on every node, with the --help note of each."""

_HELP_WIDTH = 92
_HELP_INDENT = '      '


@dataclass(frozen=True)
class ParameterSpec:
    """One ROS parameter of a node.

    Attributes:
        name: the parameter name.
        default: its default value (bool, int, float, str or a list of one of them); ``None``
            declares it typed (:attr:`kind`) without a value, unset until given.
        description: the descriptor's description, units included (``ros2 param describe``).
        value_range: inclusive ``(low, high)``: enforced by rclpy for a number (an integer
            range for an int, a floating-point range for a float); for a list, element-wise
            by the node's set-parameters callback and stated in the descriptor's
            ``additional_constraints``. Ignored for bool and str.
        read_only: read at start only (``ros2 param set`` refuses it).
        length: a list parameter's required number of elements (checked on set).
        kind: the type of a parameter without a default (one of :data:`KINDS`).
        constraints: the descriptor's ``additional_constraints`` when not derived from
            ``value_range``.
    """

    name: str
    default: Any
    description: str
    value_range: tuple[float, float] | None = None
    read_only: bool = False
    length: int | None = None
    kind: str | None = None
    constraints: str = ''

    def __post_init__(self) -> None:
        if self.kind is not None and self.kind not in KINDS:
            raise ValueError(f'{self.name}: kind {self.kind!r} is not one of {KINDS}')
        if self.default is None and self.kind is None:
            raise ValueError(f'{self.name}: a parameter without a default needs a kind')

    @property
    def type_name(self) -> str:
        """The parameter's type, one of :data:`KINDS`."""
        if self.kind is not None:
            return self.kind
        return _kind_of(self.default)

    @property
    def is_list(self) -> bool:
        return self.type_name.endswith('_array')

    @property
    def additional_constraints(self) -> str:
        """What ``ros2 param describe`` shows as the additional constraints."""
        if self.constraints:
            return self.constraints
        if self.value_range is not None and self.is_list:
            low, high = self.value_range
            return f'each element in [{low}, {high}]'
        return ''


def _kind_of(value: Any) -> str:
    if isinstance(value, bool):
        return 'bool'
    if isinstance(value, int):
        return 'integer'
    if isinstance(value, float):
        return 'double'
    if isinstance(value, str):
        return 'string'
    if isinstance(value, list | tuple) and value:
        return _kind_of(value[0]) + '_array'
    raise ValueError(f'no parameter type for {value!r}')


def list_ranges(table: Sequence[ParameterSpec]) -> dict[str, tuple[float, float]]:
    """Element ranges of the table's list parameters (validated on set, element-wise)."""
    return {spec.name: spec.value_range for spec in table
            if spec.is_list and spec.value_range is not None}


def list_lengths(table: Sequence[ParameterSpec]) -> dict[str, int]:
    """Required lengths of the table's list parameters that have one."""
    return {spec.name: spec.length for spec in table if spec.length is not None}


def find(table: Sequence[ParameterSpec], name: str) -> ParameterSpec:
    """The spec called ``name``.

    Raises:
        KeyError: the table has none.
    """
    for spec in table:
        if spec.name == name:
            return spec
    raise KeyError(name)


def value_problem(spec: ParameterSpec, value: Any) -> str:
    """Why ``value`` (as read from a parameter file) is not valid for ``spec``; '' if it is.

    Checks what rclpy and the node would refuse at start: the type (an int is not a double,
    as for rclpy), the range (each element of a list), the length of a list. An empty list
    is valid for a list parameter: it leaves the parameter unset.
    """
    kind = spec.type_name
    if kind.endswith('_array'):
        if not isinstance(value, list | tuple):
            return f'{spec.name}: expected a list of {kind[:-6]}, got {value!r}'
        if not value:
            return ''
        items = list(value)
        if spec.length is not None and len(items) != spec.length:
            return f'{spec.name}: expected {spec.length} values, got {len(items)}'
        for index, item in enumerate(items):
            problem = _scalar_problem(f'{spec.name}[{index}]', kind[:-6], item, spec.value_range)
            if problem:
                return problem
        return ''
    return _scalar_problem(spec.name, kind, value, spec.value_range)


def _scalar_problem(field: str, kind: str, value: Any,
                    value_range: tuple[float, float] | None) -> str:
    try:
        actual = _kind_of(value)
    except ValueError:
        actual = type(value).__name__
    if actual != kind:
        return f'{field}: expected a {kind}, got {value!r}'
    if kind in ('integer', 'double') and value_range is not None:
        low, high = value_range
        if not math.isfinite(value) or not low <= value <= high:
            return f'{field}: {value} outside [{low}, {high}]'
    return ''


def format_value(value: Any) -> str:
    """A value as it is written in a parameter file (YAML): true, 0.05, '', [1.0, 2.0]."""
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, str):
        return repr(value)
    if isinstance(value, float):
        return f'{value:g}' if abs(value) >= 1e6 else repr(value)
    if isinstance(value, list | tuple):
        return '[' + ', '.join(format_value(item) for item in value) + ']'
    return str(value)


def _format_bound(value: float) -> str:
    return str(value) if isinstance(value, int) else f'{value:.10g}'


def render_help(table: Sequence[ParameterSpec],
                title: str = 'parameters (run-time changeable unless read only)',
                rclpy_notes: Sequence[tuple[str, str]] = RCLPY_PARAMETERS) -> str:
    """The ``parameters:`` part of a node's ``--help``: per parameter its default, range
    (list length), read-only flag, then its description, wrapped; last the parameters
    rclpy declares (``rclpy_notes``: name and note)."""
    lines = [f'{title}:']
    for spec in table:
        facts = []
        if spec.value_range is not None and spec.type_name not in ('bool', 'string'):
            low, high = spec.value_range
            bounds = f'[{_format_bound(low)}, {_format_bound(high)}]'
            facts.append(f'each in {bounds}' if spec.is_list else bounds)
        if spec.length is not None:
            facts.append(f'{spec.length} values')
        if spec.default is None:
            facts.append(spec.type_name.replace('_array', ' list'))
        if spec.read_only:
            facts.append('read only')
        value = 'unset' if spec.default is None else format_value(spec.default)
        lines.append(f'  {spec.name} = {value}' + ''.join(f'  {fact}' for fact in facts))
        lines += textwrap.wrap(spec.description, _HELP_WIDTH, initial_indent=_HELP_INDENT,
                               subsequent_indent=_HELP_INDENT)
    lines += [f'  {name} (rclpy): {note}' for name, note in rclpy_notes]
    return '\n'.join(lines) + '\n'
