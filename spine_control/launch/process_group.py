"""A small supervisor for a group of child processes (the nodes of a launchless bringup).

ROS-free on purpose: the bringup script, the demo, the system tests, the benchmark and the
hardware bringup all start their nodes through :class:`ProcessGroup`, so they share one way
of starting children, noticing an unexpected exit and stopping everything.

Every child runs in its own session (``start_new_session=True``), hence its own process
group: a Ctrl-C in the terminal reaches only the supervisor, which then stops the children
itself, in order, and a child's own sub-processes are signalled with it. Stopping is
escalating: SIGINT (what ``ros2 run`` users press; rclpy shuts down cleanly on it), wait,
then SIGTERM, wait, then SIGKILL. Nothing is left running after :meth:`ProcessGroup.stop_all`.

Example::

    with ProcessGroup(env=env) as group:
        group.start('talker', [sys.executable, '-m', 'my_pkg.talker'])
        group.wait_ready(lambda: graph_has('talker'), timeout_s=10.0)
        ...
    # every child is stopped here, also when the block raised
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

DEFAULT_INTERRUPT_TIMEOUT_S = 5.0
"""Time a child gets to exit after SIGINT before it is sent SIGTERM, s."""

DEFAULT_TERMINATE_TIMEOUT_S = 2.0
"""Time a child gets to exit after SIGTERM before it is sent SIGKILL, s."""

_POLL_PERIOD_S = 0.02


class ChildExited(RuntimeError):  # noqa: N818 - it is an event, not a programming error
    """A child process exited while it was expected to run.

    Attributes:
        name: the child's name in the group.
        returncode: its exit status (negative: killed by that signal number).
    """

    def __init__(self, name: str, returncode: int, log_tail: str = '') -> None:
        self.name = name
        self.returncode = returncode
        self.log_tail = log_tail
        text = f'{name} exited unexpectedly with {describe_returncode(returncode)}'
        if log_tail:
            text += f'; last output:\n{log_tail}'
        else:
            text += ' (its reason, if it gave one, is in its output above)'
        super().__init__(text)


def describe_returncode(returncode: int) -> str:
    """'exit code 3' or 'signal SIGKILL' for a Popen return code."""
    if returncode < 0:
        try:
            return f'signal {signal.Signals(-returncode).name}'
        except ValueError:
            return f'signal {-returncode}'
    return f'exit code {returncode}'


@dataclass
class Child:
    """One supervised process.

    Attributes:
        name: unique name in the group (e.g. the node name).
        argv: the command line it was started with.
        process: the running (or finished) process.
        log_path: where its stdout and stderr go, or ``None`` when inherited.
        expected_exit: True once the supervisor stopped it on purpose (or was told it may
            exit), so :meth:`ProcessGroup.poll` does not report it.
    """

    name: str
    argv: list[str]
    process: subprocess.Popen[bytes]
    log_path: Path | None = None
    expected_exit: bool = False
    _log_file: IO[bytes] | None = field(default=None, repr=False)

    @property
    def pid(self) -> int:
        """Process id (also the id of its process group)."""
        return self.process.pid

    @property
    def running(self) -> bool:
        """True while the process has not exited."""
        return self.process.poll() is None

    def log_tail(self, lines: int = 20) -> str:
        """The last ``lines`` lines of its log file ('' when the output is inherited)."""
        if self.log_path is None or not self.log_path.exists():
            return ''
        text = self.log_path.read_text(errors='replace').splitlines()
        return '\n'.join(text[-lines:])


class ProcessGroup:
    """Starts named child processes, watches them, and stops them all.

    Args:
        env: environment of the children (the supervisor's own when omitted).
        log_dir: when given, each child's stdout+stderr goes to ``<log_dir>/<name>.log``;
            otherwise the children inherit the supervisor's terminal.
        interrupt_timeout_s: grace period after SIGINT, s.
        terminate_timeout_s: grace period after SIGTERM, s.
    """

    def __init__(
        self,
        env: Mapping[str, str] | None = None,
        *,
        log_dir: str | Path | None = None,
        interrupt_timeout_s: float = DEFAULT_INTERRUPT_TIMEOUT_S,
        terminate_timeout_s: float = DEFAULT_TERMINATE_TIMEOUT_S,
    ) -> None:
        self.env = dict(env) if env is not None else dict(os.environ)
        self.log_dir = Path(log_dir) if log_dir is not None else None
        self.interrupt_timeout_s = interrupt_timeout_s
        self.terminate_timeout_s = terminate_timeout_s
        self._children: dict[str, Child] = {}

    # ------------------------------------------------------------------ queries

    @property
    def children(self) -> dict[str, Child]:
        """The children by name, in start order (a copy)."""
        return dict(self._children)

    def __getitem__(self, name: str) -> Child:
        return self._children[name]

    def __contains__(self, name: object) -> bool:
        return name in self._children

    def pids(self) -> dict[str, int]:
        """Process id of every child by name."""
        return {name: child.pid for name, child in self._children.items()}

    def running(self) -> list[str]:
        """Names of the children still running."""
        return [name for name, child in self._children.items() if child.running]

    # ------------------------------------------------------------------ lifecycle

    def start(self, name: str, argv: Sequence[str], env: Mapping[str, str] | None = None) -> Child:
        """Start ``argv`` as child ``name`` in a new process group and return it.

        A finished child of the same name is replaced (this is how a crashed node is
        restarted); a running one is an error.

        Args:
            name: unique name of the child.
            argv: command line (``argv[0]`` is looked up on PATH).
            env: extra environment variables on top of the group's.

        Raises:
            ValueError: a child of that name is still running.
            OSError: the program cannot be started.
        """
        old = self._children.get(name)
        if old is not None and old.running:
            raise ValueError(f'a child named {name!r} is already running (pid {old.pid})')
        if old is not None:
            self._close_log(old)
        child_env = dict(self.env)
        if env:
            child_env.update(env)
        log_path: Path | None = None
        log_file: IO[bytes] | None = None
        if self.log_dir is not None:
            self.log_dir.mkdir(parents=True, exist_ok=True)
            log_path = self.log_dir / f'{name}.log'
            log_file = open(log_path, 'ab')  # noqa: SIM115 - closed in _close_log
        process = subprocess.Popen(
            list(argv),
            env=child_env,
            stdin=subprocess.DEVNULL,
            stdout=log_file,
            stderr=subprocess.STDOUT if log_file is not None else None,
            start_new_session=True,
        )
        child = Child(name, list(argv), process, log_path, _log_file=log_file)
        self._children[name] = child
        return child

    def poll(self) -> list[tuple[str, int]]:
        """Children that exited although nobody stopped them: ``[(name, returncode)]``."""
        exited = []
        for name, child in self._children.items():
            code = child.process.poll()
            if code is not None and not child.expected_exit:
                exited.append((name, code))
        return exited

    def check(self) -> None:
        """Raise :class:`ChildExited` for the first child that exited unexpectedly."""
        for name, code in self.poll():
            raise ChildExited(name, code, self._children[name].log_tail())

    def wait_ready(
        self,
        ready: Callable[[], bool] | None = None,
        timeout_s: float = 20.0,
        *,
        settle_s: float = 0.0,
    ) -> None:
        """Wait until ``ready()`` is true while checking that every child still runs.

        Args:
            ready: predicate polled every 20 ms (e.g. "all nodes are in the ROS graph");
                ``None`` means "ready once the children survived ``settle_s``".
            timeout_s: give up after this long, s.
            settle_s: after ``ready()`` turned true, keep watching for this long, s (catches a
                child that fails right after start-up, e.g. on a bad parameter).

        Raises:
            ChildExited: a child exited meanwhile.
            TimeoutError: ``ready()`` did not become true in time.
        """
        deadline = time.monotonic() + timeout_s
        while ready is not None and not ready():
            self.check()
            if time.monotonic() > deadline:
                raise TimeoutError(
                    f'children not ready after {timeout_s:.1f} s (running: {self.running()})'
                )
            time.sleep(_POLL_PERIOD_S)
        end = time.monotonic() + settle_s
        while True:
            self.check()
            if time.monotonic() >= end:
                return
            time.sleep(_POLL_PERIOD_S)

    def signal(self, name: str, signum: int = signal.SIGKILL, *, expected: bool = True) -> None:
        """Send ``signum`` to child ``name``'s process group (fault injection, restarts).

        Args:
            expected: mark the exit that follows as intended, so :meth:`poll` ignores it.
        """
        child = self._children[name]
        child.expected_exit = expected
        _killpg(child.pid, signum)

    def stop(self, name: str) -> int | None:
        """Stop one child (SIGINT, then SIGTERM, then SIGKILL) and return its exit code."""
        child = self._children[name]
        child.expected_exit = True
        if child.running:
            self._escalate([child])
        self._close_log(child)
        return child.process.poll()

    def stop_all(self) -> dict[str, int | None]:
        """Stop every child (in reverse start order, all signalled together at each stage).

        Returns:
            Exit code per child name (``None`` only if even SIGKILL did not end it).
        """
        children = list(reversed(self._children.values()))
        for child in children:
            child.expected_exit = True
        self._escalate([child for child in children if child.running])
        for child in children:
            self._close_log(child)
        return {child.name: child.process.poll() for child in children}

    def _escalate(self, children: list[Child]) -> None:
        stages = (
            (signal.SIGINT, self.interrupt_timeout_s),
            (signal.SIGTERM, self.terminate_timeout_s),
            (signal.SIGKILL, self.terminate_timeout_s),
        )
        pending = children
        for signum, timeout in stages:
            if not pending:
                break
            for child in pending:
                _killpg(child.pid, signum)
            deadline = time.monotonic() + timeout
            while pending and time.monotonic() < deadline:
                pending = [child for child in pending if child.process.poll() is None]
                if pending:
                    time.sleep(_POLL_PERIOD_S)
        # Reap whatever else of each child's process group is left (grandchildren).
        for child in children:
            _killpg(child.pid, signal.SIGKILL)

    @staticmethod
    def _close_log(child: Child) -> None:
        if child._log_file is not None:
            child._log_file.close()
            child._log_file = None

    # ------------------------------------------------------------------ context manager

    def __enter__(self) -> ProcessGroup:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.stop_all()


def cpu_seconds(pid: int) -> float:
    """User + system CPU time process ``pid`` has used so far, s (``/proc/<pid>/stat``,
    Linux); the difference over a window divided by its wall time is the cores it used.

    Raises:
        OSError: there is no such process.
    """
    # The command name (field 2) may hold spaces and parentheses: split after its ')'.
    fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def _killpg(pgid: int, signum: int) -> None:
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(pgid, signum)
