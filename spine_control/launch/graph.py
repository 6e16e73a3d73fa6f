"""The graph as supervised processes (:class:`SpineGraph`): the node, emulator and viewer
children, their command lines, start-up in order and shutdown (the package's
:mod:`~spine_control.launch.bringup` docstring says what each mode starts)."""

from __future__ import annotations

import contextlib
import os
import signal
import sys
import tempfile
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

from spine_control.launch.config import (
    AUX_MODULES,
    DEFAULT_DISCOVERY_RANGE,
    DISCOVERY_RANGE_VARIABLE,
    EMULATOR_CHILD,
    EMULATOR_MODULE,
    NODE_MODULES,
    GraphConfig,
    ParameterValue,
    format_parameter,
    params_yaml,
)
from spine_control.launch.process_group import ProcessGroup


class SpineGraph:
    """The graph as supervised processes (see :mod:`spine_control.launch.bringup`).

    In emulator mode the first child is ``mcu_emulator`` (on a pty linked at
    :attr:`emulator_port`); :meth:`start` waits for that link before starting the nodes.

    Args:
        config: what to start.
        env: base environment of the children (``os.environ`` when omitted); the config's
            ``domain_id`` and ``PYTHONUNBUFFERED=1`` are added.
    """

    def __init__(self, config: GraphConfig, env: Mapping[str, str] | None = None) -> None:
        self.config = config
        child_env = dict(os.environ if env is None else env)
        # This machine only unless the user chose otherwise (README, "Running on two machines").
        child_env.setdefault(DISCOVERY_RANGE_VARIABLE, DEFAULT_DISCOVERY_RANGE)
        if config.domain_id is not None:
            child_env['ROS_DOMAIN_ID'] = str(config.domain_id)
        child_env['PYTHONUNBUFFERED'] = '1'
        self.group = ProcessGroup(child_env, log_dir=config.log_dir)
        self._tmp: tempfile.TemporaryDirectory[str] | None = None
        self._emulator_port: Path | None = None

    @property
    def emulator_port(self) -> Path | None:
        """The emulator's pty (a symlink in a private temporary directory), or ``None``."""
        if self.config.emulator and self._emulator_port is None:
            self._emulator_port = self._tmp_dir() / 'mcu_pty'
        return self._emulator_port

    @property
    def port(self) -> str | None:
        """The serial port ``hw_bridge`` opens (``None`` with ``sim_plant``)."""
        if self.config.emulator:
            return str(self.emulator_port)
        return self.config.port

    def _tmp_dir(self) -> Path:
        if self._tmp is None:
            self._tmp = tempfile.TemporaryDirectory(prefix='spine_bringup_')
        return Path(self._tmp.name)

    @property
    def env(self) -> dict[str, str]:
        """Environment of the children."""
        return self.group.env

    @property
    def domain_id(self) -> int:
        """ROS domain the graph runs in."""
        return int(self.env.get('ROS_DOMAIN_ID', '0') or 0)

    def node_argv(self, name: str) -> list[str]:
        """Command line of node ``name`` as a separate process."""
        argv = [sys.executable, '-m', NODE_MODULES[name], '--executor', self.config.executor,
                '--ros-args']
        argv += ['-r', f'__ns:={self.config.namespace}']
        for path in self.config.params_files:
            argv += ['--params-file', str(path)]
        parameters = self.config.parameters_of(name)
        if name == 'hw_bridge' and self.config.emulator:
            parameters['port'] = self.port
        for key, value in parameters.items():
            argv += ['-p', f'{key}:={format_parameter(value)}']
        return argv

    def aux_argv(self, name: str) -> list[str]:
        """Command line of the :data:`AUX_MODULES` child ``name``."""
        argv = [sys.executable, '-m', AUX_MODULES[name], '--ros-args', '-r',
                f'__ns:={self.config.namespace}']
        for key, value in self.config.aux_parameters(name).items():
            argv += ['-p', f'{key}:={format_parameter(value)}']
        return argv

    def emulator_argv(self, args: Sequence[str] | None = None) -> list[str]:
        """Command line of ``mcu_emulator`` (emulator mode), with ``args`` or the config's
        ``emulator_args``. ``--realtime`` is always given: the emulated MCU shares the host
        with the graph and keeps its timing only at a raised priority (it falls back to
        normal priority, with a note in its log, without the permission)."""
        argv = [sys.executable, '-m', EMULATOR_MODULE, '--pty', '--link', str(self.emulator_port),
                '--realtime']
        if self.config.time_scale != 1.0:
            argv += ['--time-scale', repr(self.config.time_scale)]
        return argv + list(self.config.emulator_args if args is None else args)

    def single_process_argv(self) -> list[str]:
        """Command line of the one child that runs every node (``--single-process``)."""
        argv = [sys.executable, '-m', 'spine_control.launch.bringup', '--single-process', '--quiet']
        argv += ['--namespace', self.config.namespace, '--mode', self.config.mode]
        argv += ['--executor', self.config.executor]
        for path in self.config.params_files:
            argv += ['--params-file', str(path)]
        extra = self._overrides_file(include_generated=False)
        if extra is not None:
            argv += ['--params-file', str(extra)]
        if self.config.use_sim_time:
            argv.append('--use-sim-time')
        if self.config.rate_hz is not None:
            argv += ['--rate-hz', str(int(self.config.rate_hz))]
        if self.port is not None:
            argv += ['--port', self.port]  # the emulator (if any) is this process's child
        argv += ['--nodes', *self.config.nodes]
        return argv

    def _overrides_file(self, *, include_generated: bool = True) -> Path | None:
        """A params YAML with the per-node parameters (fully qualified node keys)."""
        sections: dict[str, dict[str, ParameterValue]] = {}
        for name in self.config.nodes:
            values = (
                self.config.parameters_of(name)
                if include_generated
                else dict(self.config.node_parameters.get(name, {}))
            )
            if values:
                sections[f'{self.config.namespace}/{name}'] = values
        if not sections:
            return None
        path = self._tmp_dir() / 'overrides.yaml'
        path.write_text(params_yaml(sections))
        return path

    # ------------------------------------------------------------------ lifecycle

    def start(self, emulator_timeout_s: float = 30.0) -> None:
        """Start every configured node (or the single-process child), after the emulator.

        Raises:
            ChildExited: the emulator exited before its pty appeared.
            TimeoutError: the emulator's pty did not appear within ``emulator_timeout_s``.
        """
        if self.config.emulator:
            self.start_emulator(emulator_timeout_s)
        if self.config.single_process:
            self.group.start('spine_graph', self.single_process_argv())
        else:
            for name in self.config.nodes:
                self.start_node(name)
        for name in self.config.aux_nodes:  # after the loop: never in its way
            self.group.start(name, self.aux_argv(name))

    def start_emulator(self, timeout_s: float = 30.0, args: Sequence[str] | None = None) -> None:
        """Start (or restart) ``mcu_emulator`` and wait until its pty link exists.

        Args:
            timeout_s: how long the emulator may take to open its pty, s.
            args: emulator options instead of the config's ``emulator_args`` (a restart
                with other fault injection, for instance).
        """
        link = self.emulator_port
        if link is None:
            raise RuntimeError('not in emulator mode (GraphConfig.emulator is false)')
        with contextlib.suppress(FileNotFoundError):
            link.unlink()
        self.group.start(EMULATOR_CHILD, self.emulator_argv(args))
        self.group.wait_ready(link.exists, timeout_s, settle_s=0.0)

    def start_node(self, name: str) -> None:
        """Start (or restart, after it exited) node ``name`` as its own process."""
        if self.config.single_process:
            raise RuntimeError('single-process mode: nodes cannot be started one by one')
        self.group.start(name, self.node_argv(name))

    def kill_node(self, name: str, signum: int = signal.SIGKILL) -> None:
        """Send ``signum`` to node ``name`` (fault injection) and wait for it to exit."""
        self.group.signal(name, signum, expected=True)
        process = self.group[name].process
        try:
            process.wait(timeout=10.0)
        except Exception:
            self.group.signal(name, signal.SIGKILL, expected=True)
            process.wait(timeout=5.0)

    def wait_ready(
        self,
        ready: Callable[[], bool] | None = None,
        timeout_s: float = 30.0,
        settle_s: float = 0.2,
    ) -> None:
        """Wait until ``ready()`` (e.g. :meth:`GraphProbe.ready`) while watching the children.

        Raises:
            ChildExited: a node exited (e.g. refused its parameters).
            TimeoutError: not ready in time.
        """
        self.group.wait_ready(ready, timeout_s, settle_s=settle_s)

    def check(self) -> None:
        """Raise :class:`ChildExited` if a node exited unexpectedly."""
        self.group.check()

    def stop(self) -> dict[str, int | None]:
        """Stop every child; returns their exit codes.

        ``hw_bridge`` goes first, while the MCU (or emulator) still listens to its zero
        set-point and ENABLE 0.
        """
        bridge = {}
        if 'hw_bridge' in self.group and self.group['hw_bridge'].running:
            bridge['hw_bridge'] = self.group.stop('hw_bridge')
        codes = {**self.group.stop_all(), **bridge}
        if self._tmp is not None:
            self._tmp.cleanup()
            self._tmp = None
        return codes

    def __enter__(self) -> SpineGraph:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.stop()
