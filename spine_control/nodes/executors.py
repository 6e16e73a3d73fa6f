"""Running a spine node process: executors, SIGINT/SIGTERM, the shared ``main``.

:func:`run_node` is the ``main`` of every node executable: argparse for ``--help`` and
``--executor`` before ROS starts, the parameter-file checks, spinning until a signal
(:class:`ShutdownRequest`) and a clean shutdown.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from rclpy.node import Node

from spine_control.core.params_file import ParamsFileError, params_files, read_params_file
from spine_control.nodes.parameters import ParameterError, undeclared_parameters

EXECUTORS: tuple[str, ...] = ('events', 'single', 'multi')
"""Executors a spine process can spin: rclpy's ``experimental.EventsExecutor`` (callbacks
dispatched from C++; measured here at a third of the SingleThreadedExecutor's CPU per message),
``SingleThreadedExecutor`` and ``MultiThreadedExecutor``."""

DEFAULT_EXECUTOR = 'events'
"""What every node process and ``spine_bringup --single-process`` spin by default."""

SPIN_SLICE_S = 0.1
"""Longest single ``spin`` call, s. A signal handler only runs when Python code runs in the main
thread, so this bounds how late an idle executor notices SIGINT/SIGTERM. It is also needed:
rclpy 7.1's EventsExecutor busy-waits (a whole core) when spun without a timeout."""


class ShutdownRequest:
    """SIGINT and SIGTERM, while in its ``with`` block, complete :attr:`future` (with the
    signal number) instead of raising or shutting rclpy down from the signal handler.

    The spinning executor is then stopped by the future (see :func:`spin_until_shutdown`) and
    the context is shut down after it, never under it. rclpy's own handlers shut the context
    down from the signal and then raise KeyboardInterrupt, which under the EventsExecutor
    mostly lands inside a callback: the executor logs it as a FATAL callback exception with
    its traceback, and a publish or take in progress fails on the invalid context. The first
    signal restores the previous handlers, so a second one acts as usual (Ctrl-C twice
    forces a KeyboardInterrupt, a second SIGTERM terminates).
    """

    def __init__(self) -> None:
        import signal

        from rclpy.task import Future

        self.future = Future()
        self._signals = (signal.SIGINT, signal.SIGTERM)
        self._previous: dict[int, Any] = {}

    def __enter__(self) -> ShutdownRequest:
        import signal

        self._previous = {signum: signal.signal(signum, self._handle) for signum in self._signals}
        return self

    def __exit__(self, *exc_info: object) -> None:
        self._restore()

    def _handle(self, signum: int, _frame: object) -> None:
        self._restore()
        if not self.future.done():
            self.future.set_result(signum)

    def _restore(self) -> None:
        import signal

        for signum, handler in self._previous.items():
            signal.signal(signum, handler)
        self._previous = {}


def create_executor(kind: str, nodes: Sequence[Node]) -> tuple[Any, str]:
    """An executor of ``kind`` (one of :data:`EXECUTORS`) with ``nodes`` added to it, and the
    kind actually used.

    rclpy 7.1's EventsExecutor refuses guard conditions (it raises on its first spin), so for
    a node that has one 'events' falls back to 'single', which the node logs (none of the
    spine's nodes has one: ``hw_bridge`` wakes its executor with a timer).

    Raises:
        ValueError: ``kind`` is not one of :data:`EXECUTORS`.
    """
    from rclpy.executors import MultiThreadedExecutor, SingleThreadedExecutor

    if kind not in EXECUTORS:
        raise ValueError(f'executor: expected one of {", ".join(EXECUTORS)}, got {kind!r}')
    guarded = [node for node in nodes if list(node.guards)]
    if kind == 'events' and guarded:
        guarded[0].get_logger().info(
            'spinning with the SingleThreadedExecutor: this rclpy\'s EventsExecutor does not '
            'support guard conditions')
        kind = 'single'
    executor: Any
    context = nodes[0].context if nodes else None  # the nodes' (the default one normally)
    if kind == 'events':
        from rclpy.experimental import EventsExecutor

        executor = EventsExecutor(context=context)
    elif kind == 'multi':
        executor = MultiThreadedExecutor(context=context)
    else:
        executor = SingleThreadedExecutor(context=context)
    for node in nodes:
        executor.add_node(node)
    return executor, kind


def spin_until_shutdown(executor: Any, request: ShutdownRequest) -> None:
    """Spin ``executor`` until ``request`` sees SIGINT/SIGTERM or its context is shut down.

    The EventsExecutor spins until the request's future completes (it stops at once when the
    signal handler runs inside one of its callbacks); rclpy's Python executors spin one
    callback at a time, as ``rclpy.spin`` does (their ``spin_until_future_complete`` would
    leave two done-callbacks on the future per call).

    Raises:
        ExternalShutdownException: the context was shut down while spinning (EventsExecutor).
    """
    from rclpy.executors import Executor

    while not request.future.done() and executor.context.ok():
        if isinstance(executor, Executor):
            executor.spin_once(timeout_sec=SPIN_SLICE_S)
        else:
            executor.spin_until_future_complete(request.future, timeout_sec=SPIN_SLICE_S)


def shutdown_executor(executor: Any) -> None:
    """Shut ``executor`` down after the callbacks it is still running have returned.

    rclpy 7.1's ``Executor.shutdown`` skips its wait for running callbacks, and the
    MultiThreadedExecutor runs them in a thread pool it never joins: a callback still running
    then fails on the executor's destroyed guard condition or the node destroyed after it
    ("cannot use Destroyable because destruction was requested", printed at exit as an
    exception never retrieved). Its pool is joined first.
    """
    from concurrent.futures import ThreadPoolExecutor

    workers = getattr(executor, '_executor', None)  # the MultiThreadedExecutor's pool
    if isinstance(workers, ThreadPoolExecutor):
        workers.shutdown(wait=True)
    executor.shutdown()


def _unknown_option_hint(unknown: Sequence[str]) -> str:
    ros_like = [arg for arg in unknown if arg in ('--params-file', '-p', '--param', '-r',
                                                   '--remap', '--log-level')
                or ':=' in arg]
    if ros_like:
        return (f'ROS arguments go after --ros-args: did you mean --ros-args '
                f'{" ".join(unknown)}?')
    return 'see --help for the options; ROS arguments go after --ros-args'


def run_node(
    factory: Callable[[], Node],
    args: Sequence[str] | None,
    description: str,
    epilog: str = '',
) -> int:
    """The shared ``main`` of the spine nodes; returns the process exit code.

    ``args`` is a full argv (program name first), default ``sys.argv``. Parses ``--help`` and
    ``--executor`` (one of :data:`EXECUTORS`, default :data:`DEFAULT_EXECUTOR`) with argparse
    before ROS starts (everything else goes to rclpy), builds the node with ``factory``, spins
    until SIGINT/SIGTERM (:class:`ShutdownRequest`) and shuts down cleanly (exit 0). Exit code
    2, with the reason on stderr: an option this executable does not know (ROS arguments
    belong after ``--ros-args``), a ``--params-file`` that is missing or not valid YAML, ROS
    arguments rcl refuses, a parameter refused at start (out of range, wrong length,
    unreadable file). Keys of a parameter file that name this node but match none of its
    parameters are warned about. rclpy's spin can race its own shutdown (``RCLError: ...
    context is not valid``) after the node has been destroyed: a clean exit (0) too.
    """
    from rclpy.impl.implementation_singleton import rclpy_implementation

    try:
        return _run_node(factory, args, description, epilog)
    except rclpy_implementation.RCLError as error:
        if 'context' not in str(error):
            raise
        return 0


def _run_node(
    factory: Callable[[], Node],
    args: Sequence[str] | None,
    description: str,
    epilog: str,
) -> int:
    """:func:`run_node` without its handling of the shutdown race."""
    import argparse
    import sys

    import rclpy
    from rclpy.exceptions import (
        InvalidParameterTypeException,
        InvalidParameterValueException,
        ParameterException,
    )
    from rclpy.executors import ExternalShutdownException
    from rclpy.impl.implementation_singleton import rclpy_implementation
    from rclpy.signals import SignalHandlerOptions

    RCLError = rclpy_implementation.RCLError  # noqa: N806 - an exception class

    argv = list(sys.argv if args is None else args)
    parser = argparse.ArgumentParser(
        prog=Path(argv[0]).name if argv else None,
        description=description,
        epilog=epilog,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        '--executor', choices=EXECUTORS, default=DEFAULT_EXECUTOR,
        help=f'rclpy executor to spin with (default {DEFAULT_EXECUTOR}: EventsExecutor)')
    # Only the arguments before --ros-args are ours; ROS arguments go to rclpy untouched.
    ros_start = argv.index('--ros-args') if '--ros-args' in argv else len(argv)
    options, unknown = parser.parse_known_args(argv[1:ros_start])
    if unknown:
        parser.error(f'unrecognized arguments: {" ".join(unknown)} '
                     f'({_unknown_option_hint(unknown)})')
    ros_args = argv[ros_start:]
    sections: dict[str, dict[str, Any]] = {}
    try:
        for path in params_files(ros_args):
            for pattern, values in read_params_file(path).items():
                sections.setdefault(pattern, {}).update(values)
    except ParamsFileError as error:
        print(f'[ERROR] {error}', file=sys.stderr)
        return 2
    node: Node | None = None
    executor: Any = None
    code = 0
    initialised = False
    with ShutdownRequest() as request:
        try:
            try:
                rclpy.init(args=[argv[0] if argv else 'node', *ros_args],
                           signal_handler_options=SignalHandlerOptions.NO)
            except RCLError as error:
                print(f'[ERROR] ROS arguments refused ({" ".join(ros_args)}): {error}',
                      file=sys.stderr)
                return 2
            initialised = True
            node = factory()
            for key in undeclared_parameters(node, sections):
                node.get_logger().warning(
                    f'parameter file key matches no parameter of this node: {key}')
            executor, _ = create_executor(options.executor, [node])
            spin_until_shutdown(executor, request)
        except ExternalShutdownException:
            pass
        except (RCLError, RuntimeError):
            # A context shut down by other means than our signals (a callback) can leave a
            # publish or take failing on the invalid context: not an error then.
            if rclpy.ok() or not initialised:
                raise
        except (
            ParameterError,
            InvalidParameterValueException,
            InvalidParameterTypeException,
            ParameterException,
        ) as error:
            print(f'[ERROR] parameter refused: {error}', file=sys.stderr)
            code = 2
        finally:
            if executor is not None:
                shutdown_executor(executor)
            if node is not None:
                node.destroy_node()
            rclpy.try_shutdown()
    return code
