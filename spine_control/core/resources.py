"""Locate the package's shipped data files (config, urdf) with or without an install tree.

An installed package (colcon, or pip with the ament index on ``AMENT_PREFIX_PATH``) finds
``share/spine_control`` through ``ament_index_python``; a source checkout falls back to the
repository folders beside this module.
"""

from __future__ import annotations

from pathlib import Path

PACKAGE = 'spine_control'
_SOURCE_ROOT = Path(__file__).resolve().parents[2]


def share_directory() -> Path | None:
    """The package's installed share directory, or ``None`` when it is not installed."""
    try:
        from ament_index_python.packages import (
            PackageNotFoundError,
            get_package_share_directory,
        )
    except ImportError:
        return None
    try:
        return Path(get_package_share_directory(PACKAGE))
    except (PackageNotFoundError, KeyError, ValueError):
        return None


def _find(folder: str, name: str) -> Path:
    source = _SOURCE_ROOT / folder / name
    if source.exists():
        return source
    share = share_directory()
    if share is not None and (share / folder / name).exists():
        return share / folder / name
    return source


def config_path(name: str) -> Path:
    """Path of a shipped file in ``config/`` (source checkout first, then the install)."""
    return _find('config', name)


def urdf_path(name: str = 'spine.urdf') -> Path:
    """Path of a shipped file in ``urdf/``."""
    return _find('urdf', name)
