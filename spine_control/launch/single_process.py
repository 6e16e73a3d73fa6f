"""``--single-process``: every node of the graph in this process, in one executor
(:func:`run_single_process`)."""

from __future__ import annotations

import contextlib
import importlib
import os
import sys
from collections.abc import Sequence
from typing import Any

from spine_control.launch.config import NODE_MODULES, GraphConfig, ParameterValue


def node_classes(names: Sequence[str]) -> dict[str, type]:
    """The rclpy Node subclass of each node module (one class per module, by contract)."""
    from rclpy.node import Node

    classes = {}
    for name in names:
        module = importlib.import_module(NODE_MODULES[name])
        found = [
            obj
            for obj in vars(module).values()
            if isinstance(obj, type) and issubclass(obj, Node) and obj.__module__ == module.__name__
        ]
        if len(found) != 1:
            raise RuntimeError(
                f'{module.__name__}: expected exactly one rclpy Node subclass, found '
                f'{[cls.__name__ for cls in found]}'
            )
        classes[name] = found[0]
    return classes


def run_single_process(config: GraphConfig, *, quiet: bool = False) -> int:
    """Run every configured node in this process in one executor until SIGINT/SIGTERM.

    The params files and ``__ns`` remap are global arguments of the process's rclpy context,
    so every node receives its own section (and ``/**``) of the YAML files; the per-node
    extras of :meth:`GraphConfig.parameters_of` become ``parameter_overrides``. The executor
    and the signal handling are those of a node process
    (:func:`~spine_control.nodes.common.create_executor`,
    :class:`~spine_control.nodes.common.ShutdownRequest`).

    Returns:
        0 after a clean shutdown, 1 when a node could not be built (e.g. a bad parameter).
    """
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.parameter import Parameter
    from rclpy.signals import SignalHandlerOptions

    from spine_control.nodes.executors import (
        ShutdownRequest,
        create_executor,
        shutdown_executor,
        spin_until_shutdown,
    )

    args = ['spine_bringup', '--ros-args', '-r', f'__ns:={config.namespace}']
    for path in config.params_files:
        args += ['--params-file', str(path)]
    init_kwargs: dict[str, Any] = {'signal_handler_options': SignalHandlerOptions.NO}
    if config.domain_id is not None:
        init_kwargs['domain_id'] = config.domain_id
    nodes = []
    executor: Any = None
    with ShutdownRequest() as request:
        rclpy.init(args=args, **init_kwargs)
        try:
            try:
                classes = node_classes(config.nodes)
                for name in config.nodes:
                    overrides = [
                        Parameter(key, value=_parameter_value(value))
                        for key, value in config.parameters_of(name).items()
                    ]
                    nodes.append(classes[name](parameter_overrides=overrides))
            except (SystemExit, Exception) as error:
                print(f'[spine_bringup] could not start the graph: {error}', file=sys.stderr)
                return 1
            executor, kind = create_executor(config.executor, nodes)
            if not quiet:
                print(
                    f'[spine_bringup] single process (pid {os.getpid()}), {kind} executor: '
                    + ', '.join(node.get_fully_qualified_name() for node in nodes),
                    flush=True,
                )
            with contextlib.suppress(ExternalShutdownException):
                spin_until_shutdown(executor, request)
            return 0
        finally:
            if executor is not None:
                shutdown_executor(executor)
            for node in nodes:
                node.destroy_node()
            rclpy.try_shutdown()


def _parameter_value(value: ParameterValue) -> Any:
    if isinstance(value, list | tuple):
        return list(value)
    return value
