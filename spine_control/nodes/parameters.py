"""Declaring and validating a node's ROS parameters from its table.

A node's parameters are written once, as a tuple of
:class:`~spine_control.core.parameter_spec.ParameterSpec` (ROS-free; the spine_control
nodes' tables are in :mod:`spine_control.nodes.parameter_tables`). To put a node on its
table:

1. write the table: one ``ParameterSpec(name, default, description, value_range=...,
   read_only=..., length=...)`` per ``declare(...)`` call, with the same arguments (a
   parameter declared typed without a default: ``default=None, kind='double_array'``);
2. in the node's ``__init__``: ``declare_table(self, TABLE)`` in place of the ``declare``
   calls (it returns the values by name);
3. in its set-parameters callback: ``check_table(parameters, TABLE)`` in place of
   ``check_ranges(parameters, LIST_RANGES, LIST_LENGTHS)`` (the list ranges and lengths
   come from the table);
4. in its ``--help`` epilog: the hand-written topics, then
   :func:`~spine_control.core.parameter_spec.render_help` of the table;
5. register it in :data:`spine_control.nodes.parameter_tables.TABLES` under the node's
   name (the table itself may live in a ROS-free module of the node's own package): the
   test of config/spine.yaml (test/test_node_cli.py) then checks the shipped values against
   it; add the node's class and module to that file's ``--help`` test, which requires every
   registered table to be covered.

A parameter whose value rclpy cannot range-check (a list, a string) is validated by the
node's set-parameters callback; a cross-parameter rule stays in that callback too.
"""

from __future__ import annotations

import array
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    SetParametersResult,
)
from rclpy.node import Node
from rclpy.parameter import Parameter

from spine_control.core.actuator import TorqueMap, default_torque_map, load_torque_map_csv
from spine_control.core.parameter_spec import ParameterSpec, list_lengths, list_ranges
from spine_control.core.params import ConfigError
from spine_control.core.params_file import node_pattern_matches


class ParameterError(ValueError):
    """A parameter value is refused at start; the text names the parameter and the range."""


def float_range(low: float, high: float) -> list[FloatingPointRange]:
    return [FloatingPointRange(from_value=float(low), to_value=float(high), step=0.0)]


def int_range(low: int, high: int) -> list[IntegerRange]:
    return [IntegerRange(from_value=int(low), to_value=int(high), step=1)]


def declare(
    node: Node,
    name: str,
    default: Any,
    description: str,
    *,
    value_range: tuple[float, float] | None = None,
    read_only: bool = False,
) -> Any:
    """Declare a parameter with a description and range; return its (validated) value.

    rclpy enforces ``value_range`` for scalars on ``ros2 param set``; list parameters are
    checked element-wise by :func:`check_ranges` from the node's set-parameters callback.
    """
    descriptor = ParameterDescriptor(description=description, read_only=read_only)
    if value_range is not None:
        low, high = value_range
        if isinstance(default, bool):
            pass
        elif isinstance(default, int):
            descriptor.integer_range = int_range(int(low), int(high))
        elif isinstance(default, float):
            descriptor.floating_point_range = float_range(low, high)
        else:
            descriptor.additional_constraints = f'each element in [{low}, {high}]'
    return node.declare_parameter(name, default, descriptor).value


def declare_spec(node: Node, spec: ParameterSpec) -> Any:
    """Declare one parameter of a table (as :func:`declare` does); return its value
    (``None`` for a typed parameter without a default that is not set)."""
    if spec.default is not None and not spec.constraints:
        return declare(node, spec.name, spec.default, spec.description,
                       value_range=spec.value_range, read_only=spec.read_only)
    descriptor = ParameterDescriptor(description=spec.description, read_only=spec.read_only,
                                     additional_constraints=spec.additional_constraints)
    value = spec.default if spec.default is not None else Parameter.Type[spec.type_name.upper()]
    return node.declare_parameter(spec.name, value, descriptor).value


def declare_table(node: Node, table: Sequence[ParameterSpec]) -> dict[str, Any]:
    """Declare every parameter of ``table`` on ``node``, in order; their values by name."""
    return {spec.name: declare_spec(node, spec) for spec in table}


def check_ranges(
    parameters: Sequence[Parameter],
    ranges: dict[str, tuple[float, float]],
    lengths: dict[str, int] | None = None,
) -> SetParametersResult:
    """Validate list parameters element-wise (finite, in range, right length).

    Returns a failed :class:`SetParametersResult` whose ``reason`` names the parameter and
    element; rclpy then refuses the whole set and keeps the old values.
    """
    lengths = lengths or {}
    for parameter in parameters:
        value = parameter.value
        if isinstance(value, array.array):  # array parameters set via the service arrive so
            value = list(value)
        if parameter.name in lengths and (
            not isinstance(value, list | tuple) or len(value) != lengths[parameter.name]
        ):
            size = len(value) if isinstance(value, list | tuple) else 1
            return SetParametersResult(
                successful=False,
                reason=f'{parameter.name}: expected {lengths[parameter.name]} values, got {size}',
            )
        if parameter.name not in ranges:
            continue
        low, high = ranges[parameter.name]
        values = value if isinstance(value, list | tuple) else [value]
        for index, item in enumerate(values):
            is_number = isinstance(item, int | float) and not isinstance(item, bool)
            if not is_number or not math.isfinite(item):
                return SetParametersResult(
                    successful=False, reason=f'{parameter.name}[{index}]: not a finite number'
                )
            if not low <= item <= high:
                return SetParametersResult(
                    successful=False,
                    reason=f'{parameter.name}[{index}]: {item} outside [{low}, {high}]',
                )
    return SetParametersResult(successful=True)


def check_table(parameters: Sequence[Parameter],
                table: Sequence[ParameterSpec]) -> SetParametersResult:
    """:func:`check_ranges` with the list ranges and lengths of ``table``."""
    return check_ranges(parameters, list_ranges(table), list_lengths(table))


def undeclared_parameters(node: Node, sections: dict[str, dict[str, Any]]) -> list[str]:
    """Keys of parameter-file sections that name ``node`` (their last token is its name, not
    a wildcard) and match no parameter it declared: a typo, or a key for another node."""
    name = node.get_fully_qualified_name()
    unknown = []
    for pattern, values in sections.items():
        if pattern.rsplit('/', 1)[-1] != node.get_name() or not node_pattern_matches(pattern, name):
            continue
        unknown += [f'{pattern}: {key}' for key in values if not node.has_parameter(key)]
    return unknown


def load_torque_map(path: str, coil2_path: str = '') -> TorqueMap:
    """The torque map of the parameters ``torque_map_file`` / ``torque_map_coil2_file``:
    the shipped map for ``''``, else the CSV file(s) (coil 2 mirrored without its own).

    Raises:
        ParameterError: naming the parameter: a missing or malformed file, a coil-2 map
            without a coil-1 map.
    """
    if not path:
        if coil2_path:
            raise ParameterError('torque_map_coil2_file: needs torque_map_file as well')
        return default_torque_map()
    for name, value in (('torque_map_file', path), ('torque_map_coil2_file', coil2_path)):
        if value and not Path(value).is_file():
            raise ParameterError(f'{name}: no such file {value!r}')
    try:
        return load_torque_map_csv(path, coil2_path or None)
    except ConfigError as error:
        raise ParameterError(f'torque_map_file: {error}') from None
