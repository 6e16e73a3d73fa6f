"""ROS 2 parameter files (``--params-file``) read as rcl reads them, ROS-free.

The node executables check their ``--params-file`` with it before rcl does (rcl reports only
"Failed to parse global arguments") and warn about keys no parameter of theirs matches;
``spine_bringup`` reads the values it needs from the same files.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import yaml


class ParamsFileError(ValueError):
    """A ``--params-file`` that cannot be used: missing, unreadable or not a ROS 2
    parameter file; the message names the file and what is wrong."""


def params_files(ros_args: Sequence[str]) -> list[str]:
    """The ``--params-file`` paths among ROS arguments (``--params-file PATH``), in order."""
    return [ros_args[k + 1] for k, arg in enumerate(ros_args[:-1]) if arg == '--params-file']


def read_params_file(path: str) -> dict[str, dict[str, Any]]:
    """Read a ROS 2 parameter file as rcl does: node name patterns (nesting allowed,
    ``/**`` and ``*`` wildcards) → ``ros__parameters`` mapping; returns pattern → flat
    parameters (nested names joined with ``.``).

    Raises:
        ParamsFileError: naming the file and the YAML error (line and column) or the entry
            that is not a parameter section.
    """
    try:
        text = Path(path).read_text()
    except OSError as error:
        raise ParamsFileError(f'--params-file {path}: cannot read it ({error.strerror})') from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as error:
        where = getattr(error, 'problem_mark', None)
        at = f' at line {where.line + 1}, column {where.column + 1}' if where else ''
        problem = getattr(error, 'problem', None) or str(error)
        raise ParamsFileError(f'--params-file {path}: not valid YAML{at}: {problem}') from None
    if not isinstance(data, dict) or not data:
        raise ParamsFileError(f'--params-file {path}: expected a mapping of node names to '
                              "'ros__parameters' sections, got "
                              f'{type(data).__name__ if data is not None else "an empty file"}')
    sections: dict[str, dict[str, Any]] = {}

    def flatten(prefix: str, values: dict[str, Any], out: dict[str, Any]) -> None:
        for key, value in values.items():
            name = f'{prefix}{key}'
            if isinstance(value, dict):
                flatten(f'{name}.', value, out)
            else:
                out[name] = value

    def walk(prefix: str, entry: Any) -> None:
        if not isinstance(entry, dict):
            raise ParamsFileError(f"--params-file {path}: '{prefix or '/'}' must be a mapping "
                                  f"with a 'ros__parameters' section, got {entry!r}")
        for key, value in entry.items():
            if key == 'ros__parameters':
                if not isinstance(value, dict):
                    raise ParamsFileError(f"--params-file {path}: '{prefix}/ros__parameters' "
                                          f'must be a mapping, got {value!r}')
                flat: dict[str, Any] = {}
                flatten('', value, flat)
                sections.setdefault(prefix, {}).update(flat)
            else:
                walk(f'{prefix}/{str(key).strip("/")}', value)

    walk('', data)
    return sections


def node_pattern_matches(pattern: str, fully_qualified_name: str) -> bool:
    """Whether a parameter-file node pattern (``/**`` any namespaces, ``*`` one token; a
    pattern without a leading ``/`` is in the root namespace) matches a node's fully
    qualified name, as rcl matches them."""
    regex = ''
    for token in pattern.strip('/').split('/'):
        regex += '(/[^/]+)*' if token == '**' else '/[^/]+' if token == '*' else '/' + re.escape(
            token)
    return re.fullmatch(regex, fully_qualified_name) is not None
