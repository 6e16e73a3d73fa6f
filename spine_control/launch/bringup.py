"""Launchless bringup of the spine graph (executable ``spine_bringup``).

Starts ``trajectory_generator``, ``joint_controller``, ``current_allocator`` and a plant node
either as separate processes (default; each ``python -m <module> --ros-args -r __ns:=/spine
--params-file config/spine.yaml ...``) or all in one process and one executor
(``--single-process``), waits until every node is in the ROS graph and the plant publishes
``joint_states``, prints where everything is and what to try next, and on Ctrl-C / SIGTERM
stops every child (SIGINT, then SIGTERM, then SIGKILL; each child in its own process group).
If a child dies on its own, it says which one and stops the rest with a non-zero exit code.
Every node process, and the one process of ``--single-process``, spins rclpy's EventsExecutor
unless ``--executor`` says otherwise (:func:`spine_control.nodes.common.create_executor`).

:class:`SpineGraph` is the reusable part (the demo, the system tests and the benchmark start
the graph through it); :class:`~spine_control.launch.process_group.ProcessGroup` does the process
management.

Lockstep mode (``--mode lockstep``) advances the plant by one control period per received
current command, so simulated time runs as fast as the graph does, not at wall-clock pace:
every node must then follow ``/clock``, and ``use_sim_time`` is switched on for the three
control nodes automatically.

Plants. By default the plant is ``sim_plant`` (MuJoCo). ``--port PATH_OR_URL`` (hardware mode)
starts ``hw_bridge`` on that serial device or pyserial URL instead, and ``--emulator`` starts
``mcu_emulator`` on a fresh pseudo-terminal and points ``hw_bridge`` at it, so the whole graph
runs through the real serial path and wire protocol without hardware. ``--rate-hz`` is then
the MCU's STATE rate. Lockstep needs ``sim_plant``: the MCU runs on its own clock. With
``--use-sim-time`` the bridge publishes the MCU's time on ``/clock`` (``clock_source: mcu``)
and the control nodes follow it. ``--emulator --time-scale F`` (F < 1) runs the emulated MCU in
slow motion (``mcu_emulator --time-scale``, F MCU seconds per wall second), implies
``--use-sim-time``, and stretches the wall-clock timeouts that guard it (the bridge's
``link_timeout_s``, the nodes' ``input_timeout_s``) by 1/F, so they keep their params-file
values (50 ms by default) in MCU time: a
host too slow for the real-time loop then has 1/F as much wall time per control period.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import math
import os
import shlex
import signal
import sys
import tempfile
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from spine_control.core.params_file import node_pattern_matches, read_params_file
from spine_control.launch.process_group import ChildExited, ProcessGroup, describe_returncode

NODE_MODULES: dict[str, str] = {
    'trajectory_generator': 'spine_control.nodes.trajectory_generator',
    'joint_controller': 'spine_control.nodes.joint_controller',
    'current_allocator': 'spine_control.nodes.current_allocator',
    'sim_plant': 'spine_sim.sim_plant_node',
    'hw_bridge': 'spine_hw_bridge.hw_bridge_node',
}
"""Node name → Python module (with a ``main()`` and one rclpy Node subclass) of the graph, in
start order: the plant last, so the loop closes once everyone listens. A graph runs one of
the two plants, ``sim_plant`` or ``hw_bridge``."""

PLANT_NODES: tuple[str, ...] = ('sim_plant', 'hw_bridge')
"""The interchangeable plant nodes: same topics, same units."""

AUX_MODULES: dict[str, str] = {
    'robot_description': 'spine_control.nodes.robot_description',
    'spine_viewer': 'spine_control.nodes.spine_viewer',
}
"""Optional children outside the control loop, started after it: ``robot_description`` (the
URDF, latched; ``--robot-description``) and ``spine_viewer`` (the Foxglove WebSocket view,
its own process; ``--viewer``, which implies ``robot_description``)."""

DISCOVERY_RANGE_VARIABLE = 'ROS_AUTOMATIC_DISCOVERY_RANGE'
DEFAULT_DISCOVERY_RANGE = 'LOCALHOST'
"""The graph's discovery range unless ``ROS_AUTOMATIC_DISCOVERY_RANGE`` is set: this machine
only (Jazzy's own default is SUBNET); reaching other machines is an explicit choice."""

DEFAULT_VIEWER_HOST = '127.0.0.1'
DEFAULT_VIEWER_PORT = 8765

EMULATOR_MODULE = 'spine_hw_bridge.mcu_emulator'
"""Module of the firmware emulator child (a plain process, not a ROS node)."""

EMULATOR_CHILD = 'mcu_emulator'
"""Name of the emulator child in the process group."""

CONTROL_NODES: tuple[str, ...] = ('trajectory_generator', 'joint_controller', 'current_allocator')
"""Nodes that follow ``/clock`` when ``use_sim_time`` is on (the plant publishes it)."""

DEFAULT_NAMESPACE = '/spine'
Mode = Literal['paced', 'lockstep']
ExecutorKind = Literal['events', 'single', 'multi']
EXECUTORS: tuple[str, ...] = ('events', 'single', 'multi')
"""The executor kinds (:data:`spine_control.nodes.common.EXECUTORS`, not imported: ``--help``
stays light)."""

ParameterValue = bool | int | float | str | Sequence[bool] | Sequence[int] | Sequence[float]


def default_params_file() -> Path:
    """``config/spine.yaml`` of the package (installed share/ or the source tree)."""
    from spine_control.core.resources import config_path

    return config_path('spine.yaml')


def yaml_parameter(params_files: Sequence[Path], namespace: str, node: str,
                   name: str) -> Any:
    """The value of parameter ``name`` that node ``namespace/node`` gets from ``params_files``
    (ROS 2 rules, :mod:`spine_control.core.params_file`: later keys and later files win), or
    ``None`` when none sets it.

    Raises:
        ParamsFileError: (a ``ValueError``) a file is missing or not a ROS 2 parameter file.
    """
    fqn = f'{namespace.rstrip("/")}/{node}'
    found = None
    for path in params_files:
        for pattern, values in read_params_file(str(path)).items():
            if name in values and node_pattern_matches(pattern, fqn):
                found = values[name]
    return found


def format_parameter(value: ParameterValue) -> str:
    """A parameter value as the YAML text of ``-p name:=value`` (floats keep their dot)."""
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            return {math.inf: '.inf', -math.inf: '-.inf'}.get(value, '.nan')
        return repr(value)
    if isinstance(value, str):
        safe = value and all(ch.isalnum() or ch in '_-./' for ch in value)
        return value if safe and value not in ('true', 'false') else repr(value)
    return '[' + ', '.join(format_parameter(item) for item in value) + ']'


MIN_TIME_SCALE = 0.05
"""Slowest ``--time-scale`` (``mcu_emulator``'s own limit, not imported: ``--help`` stays
light)."""

STALE_INPUT_MCU_S = 0.05
"""The nodes' declared default of the timeouts a slowed emulator stretches, s (used when no
params file sets them)."""

STRETCHED_TIMEOUTS: dict[tuple[str, str], float] = {
    ('joint_controller', 'input_timeout_s'): 1.0,
    ('current_allocator', 'input_timeout_s'): 1.0,
    ('hw_bridge', 'link_timeout_s'): 5.0,
}
"""(node, parameter) → the parameter's declared maximum, s: the wall-clock timeouts that
``--time-scale F`` divides by F so they keep their params-file value in MCU time."""


@dataclass
class GraphConfig:
    """How to bring the simulated graph up.

    Attributes:
        params_files: ``--params-file`` YAML files, later ones override earlier ones;
            ``config/spine.yaml`` when empty.
        namespace: namespace of every node (``/spine``).
        mode: ``sim_plant`` mode, 'paced' (wall-time steps) or 'lockstep'.
        use_sim_time: control nodes follow ``/clock`` (forced on in lockstep mode).
        rate_hz: ``sim_plant`` step rate override, Hz, integer (the YAML value when ``None``).
        single_process: all nodes in one process and one executor.
        executor: what every node process (``--executor`` of the nodes) or the single
            process spins: 'events' (rclpy.experimental.EventsExecutor, the default),
            'single' (SingleThreadedExecutor) or 'multi' (MultiThreadedExecutor); see
            :func:`spine_control.nodes.common.create_executor`.
        domain_id: ROS_DOMAIN_ID of the children (inherited when ``None``).
        node_parameters: extra parameters per node name, e.g.
            ``{'joint_controller': {'gravity_compensation': False}}``.
        nodes: which nodes to start (default: the three control nodes and the plant).
        log_dir: write each child's output to ``<log_dir>/<name>.log`` instead of the
            terminal.
        port: hardware mode: serial device path or pyserial URL of the MCU; ``hw_bridge``
            replaces ``sim_plant``.
        emulator: emulator mode: start ``mcu_emulator`` on a pty and ``hw_bridge`` on it.
        emulator_args: extra ``mcu_emulator`` options, e.g. ``['--corrupt-fraction', '0.05']``.
        time_scale: emulator mode: MCU seconds per wall second (``mcu_emulator
            --time-scale``), in [0.05, 1]; below 1 implies ``use_sim_time`` (see the module
            docstring).
        robot_description: also start ``robot_description`` (the URDF of the plant's model
            file on ``robot_description``, transient local).
        viewer: also start ``spine_viewer`` (implies ``robot_description``).
        viewer_host, viewer_port: where the viewer's WebSocket server listens (port 0: any
            free one, in its log).
        viewer_rate_hz: the viewer's send rate, Hz.
    """

    params_files: list[Path] = field(default_factory=list)
    namespace: str = DEFAULT_NAMESPACE
    mode: Mode = 'paced'
    use_sim_time: bool = False
    rate_hz: int | None = None
    single_process: bool = False
    executor: ExecutorKind = 'events'
    domain_id: int | None = None
    node_parameters: dict[str, dict[str, ParameterValue]] = field(default_factory=dict)
    nodes: tuple[str, ...] = ()
    log_dir: Path | None = None
    port: str | None = None
    emulator: bool = False
    emulator_args: list[str] = field(default_factory=list)
    time_scale: float = 1.0
    robot_description: bool = False
    viewer: bool = False
    viewer_host: str = DEFAULT_VIEWER_HOST
    viewer_port: int = DEFAULT_VIEWER_PORT
    viewer_rate_hz: float = 50.0

    def __post_init__(self) -> None:
        if self.viewer:
            self.robot_description = True
        if not 0 <= self.viewer_port <= 65535:
            raise ValueError(f'viewer_port: {self.viewer_port} is outside [0, 65535]')
        if not (math.isfinite(self.viewer_rate_hz) and 1.0 <= self.viewer_rate_hz <= 500.0):
            raise ValueError(f'viewer_rate_hz: {self.viewer_rate_hz!r} is outside [1, 500]')
        if self.mode not in ('paced', 'lockstep'):
            raise ValueError(f"mode: expected 'paced' or 'lockstep', got {self.mode!r}")
        if self.executor not in EXECUTORS:
            raise ValueError(f'executor: expected one of {", ".join(EXECUTORS)}, got '
                             f'{self.executor!r}')
        if self.port is not None and self.emulator:
            raise ValueError('port: --port and --emulator exclude each other (the emulator '
                             'brings its own pty)')
        if self.port is not None and not self.port.strip():
            raise ValueError('port: empty; give a device path (/dev/ttyACM0) or a pyserial URL')
        if self.emulator_args and not self.emulator:
            raise ValueError('emulator_args: only with --emulator')
        if self.hardware and self.mode == 'lockstep':
            raise ValueError('mode: lockstep needs sim_plant (the MCU runs on its own clock); '
                             'with --emulator, --time-scale F slows the emulated MCU instead')
        if not MIN_TIME_SCALE <= self.time_scale <= 1.0:
            raise ValueError(f'time_scale: {self.time_scale!r} is outside [{MIN_TIME_SCALE}, 1]')
        if self.time_scale != 1.0 and not self.emulator:
            raise ValueError('time_scale: only with --emulator (it slows the emulated MCU)')
        if not self.nodes:
            self.nodes = (*CONTROL_NODES, self.plant_node)
        if not self.namespace.startswith('/'):
            self.namespace = '/' + self.namespace
        named = (*self.nodes, *self.node_parameters)
        unknown = [name for name in named if name not in NODE_MODULES]
        if unknown:
            raise ValueError(f'unknown node {unknown[0]!r} (known: {", ".join(NODE_MODULES)})')
        if self.domain_id is not None and not 0 <= self.domain_id <= 232:
            raise ValueError(f'domain_id: must be in [0, 232], got {self.domain_id}')
        plants = [name for name in self.nodes if name in PLANT_NODES]
        if len(plants) > 1:
            raise ValueError(f'nodes: one plant at a time, got {", ".join(plants)}')
        if plants and plants[0] != self.plant_node:
            hint = 'give --port or --emulator' if plants[0] == 'hw_bridge' else 'drop --port'
            raise ValueError(f'nodes: {plants[0]} does not fit this plant mode ({hint})')
        if not self.params_files:
            self.params_files = [default_params_file()]
        self.params_files = [Path(path).resolve() for path in self.params_files]
        for path in self.params_files:
            if not path.is_file():
                raise ValueError(f'params file not found: {path}')
            read_params_file(str(path))  # ParamsFileError names the file and the YAML error
        self._stretched = self._stretch_timeouts()

    def _stretch_timeouts(self) -> dict[tuple[str, str], float]:
        """Wall-clock values of :data:`STRETCHED_TIMEOUTS` for this ``time_scale`` (none at
        real time); a value the user sets in ``node_parameters`` is theirs, not stretched."""
        if self.time_scale == 1.0:
            return {}
        stretched = {}
        for (node, name), maximum in STRETCHED_TIMEOUTS.items():
            if name in self.node_parameters.get(node, {}):
                continue
            mcu_s = yaml_parameter(self.params_files, self.namespace, node, name)
            mcu_s = STALE_INPUT_MCU_S if mcu_s is None else float(mcu_s)
            wall_s = mcu_s / self.time_scale
            if wall_s > maximum * (1 + 1e-9):
                raise ValueError(
                    f'time_scale: {node} {name} {mcu_s:g} s of MCU time is {wall_s:g} s of '
                    f'wall time at x{self.time_scale:g}, above its maximum {maximum:g} s; give '
                    f'a larger --time-scale or a shorter {name}')
            stretched[node, name] = wall_s
        return stretched

    @property
    def aux_nodes(self) -> tuple[str, ...]:
        """The :data:`AUX_MODULES` children this config starts."""
        return tuple(name for name, wanted in (('robot_description', self.robot_description),
                                               ('spine_viewer', self.viewer)) if wanted)

    def aux_parameters(self, name: str) -> dict[str, ParameterValue]:
        """Parameters of an :data:`AUX_MODULES` child: the plant's ``model_file`` (so the URDF
        and the viewer's frames are the simulated geometry) and the viewer's address."""
        values: dict[str, ParameterValue] = {}
        model = self.node_parameters.get('sim_plant', {}).get('model_file') or yaml_parameter(
            self.params_files, self.namespace, 'sim_plant', 'model_file')
        if model:
            values['model_file'] = str(model)
        if name == 'spine_viewer':
            values.update(host=self.viewer_host, port=int(self.viewer_port),
                          rate_hz=float(self.viewer_rate_hz))
        return values

    @property
    def hardware(self) -> bool:
        """Whether ``hw_bridge`` is the plant (hardware or emulator mode)."""
        return self.port is not None or self.emulator

    @property
    def plant_node(self) -> str:
        """``hw_bridge`` in hardware and emulator mode, else ``sim_plant``."""
        return 'hw_bridge' if self.hardware else 'sim_plant'

    @property
    def sim_time(self) -> bool:
        """Whether the control nodes follow ``/clock`` (always in lockstep mode and with a
        slowed emulator)."""
        return self.use_sim_time or self.mode == 'lockstep' or self.time_scale != 1.0

    def parameters_of(self, name: str) -> dict[str, ParameterValue]:
        """Every parameter this bringup sets on node ``name`` on top of the YAML files."""
        values: dict[str, ParameterValue] = {}
        if name in CONTROL_NODES and self.sim_time:
            values['use_sim_time'] = True
        if name == 'joint_controller' and self.mode == 'lockstep':
            values['wait_for_reference'] = True  # the generator joins the lockstep step
        for (node, parameter), wall_s in self._stretched.items():
            if node == name:
                values[parameter] = wall_s
        if name == 'trajectory_generator' and (
                self.mode == 'lockstep' or (self.hardware and self.sim_time)):
            # A timer samples a fast, irregular /clock unevenly; the plant's stamps are exact.
            values['follow_joint_states'] = True
        if name == 'sim_plant':
            values['mode'] = self.mode
            if self.rate_hz is not None:
                values['rate_hz'] = int(self.rate_hz)
        if name == 'hw_bridge':
            if self.sim_time:
                values['clock_source'] = 'mcu'  # /clock from the MCU's STATE times
            if self.port is not None:
                values['port'] = self.port
            if self.rate_hz is not None:
                values['state_rate_hz'] = int(self.rate_hz)
        values.update(self.node_parameters.get(name, {}))
        return values


class SpineGraph:
    """The graph as supervised processes (see the module docstring).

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


def params_yaml(sections: Mapping[str, Mapping[str, ParameterValue]]) -> str:
    """``node: ros__parameters: {...}`` YAML text for ``sections`` (node key → parameters)."""
    lines = []
    for node, values in sections.items():
        lines += [f'{node}:', '  ros__parameters:']
        lines += [f'    {key}: {format_parameter(value)}' for key, value in values.items()]
    return '\n'.join(lines) + '\n'


# ---------------------------------------------------------------------- ROS helpers


class GraphProbe:
    """An rclpy node in its own context that tells when the graph is up.

    Ready means: every expected node is in the ROS graph under the namespace and at least one
    ``joint_states`` message arrived (so the plant runs and its topics are matched).

    Args:
        namespace: the graph's namespace.
        nodes: node names to wait for.
        domain_id: ROS domain (``ROS_DOMAIN_ID`` of this process when ``None``).
    """

    def __init__(
        self,
        namespace: str = DEFAULT_NAMESPACE,
        nodes: Sequence[str] = tuple(NODE_MODULES),
        domain_id: int | None = None,
    ) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions
        from sensor_msgs.msg import JointState

        from spine_control.nodes.common import CONTROL_QOS

        self.namespace = namespace
        self.expected = tuple(nodes)
        self.context = rclpy.Context()
        init_kwargs: dict[str, Any] = {'context': self.context}
        if domain_id is not None:
            init_kwargs['domain_id'] = domain_id
        rclpy.init(signal_handler_options=SignalHandlerOptions.NO, **init_kwargs)
        self.node = rclpy.create_node(
            'spine_bringup_probe',
            namespace=namespace,
            context=self.context,
            start_parameter_services=False,
        )
        self.states_received = 0
        self._subscription = self.node.create_subscription(
            JointState, 'joint_states', self._on_state, CONTROL_QOS
        )
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def _on_state(self, _msg: object) -> None:
        self.states_received += 1

    def missing_nodes(self) -> list[str]:
        """Expected nodes not (yet) in the graph."""
        present = {
            (ns.rstrip('/') or '/', name) for name, ns in self.node.get_node_names_and_namespaces()
        }
        want = self.namespace.rstrip('/') or '/'
        return [name for name in self.expected if (want, name) not in present]

    def ready(self) -> bool:
        """Spin briefly; True once all nodes are present and a joint state arrived."""
        self.executor.spin_once(timeout_sec=0.01)
        return self.states_received > 0 and not self.missing_nodes()

    def close(self) -> None:
        """Destroy the node and shut the probe's context down."""
        self.executor.shutdown()
        self.node.destroy_node()
        self.context.try_shutdown()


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

    from spine_control.nodes.common import (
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


# ---------------------------------------------------------------------- command line


def try_next_text(config: GraphConfig, domain_id: int | None) -> str:
    """The 'what to try next' block of the banner (copy-paste ready)."""
    ns = config.namespace.rstrip('/')
    env = f'ROS_DOMAIN_ID={domain_id} ' if domain_id else ''
    lines = [
        'Try (in another terminal with ROS 2 sourced):',
        '  # 3 deg, 1 Hz in-phase swing, 5 cycles',
        '  # (data: [amplitude_rad, frequency_hz, phase_shift_rad, cycles]; cycles 0 = until stop)',
        f'  {env}ros2 topic pub --once {ns}/motion_command std_msgs/msg/Float64MultiArray '
        '"{data: [0.0524, 1.0, 0.0, 5.0]}"',
        "  # the paper's pi/3 phase-shifted motion, until stopped",
        f'  {env}ros2 topic pub --once {ns}/motion_command std_msgs/msg/Float64MultiArray '
        '"{data: [0.0524, 1.0, 1.0472, 0.0]}"',
        '  # decelerate and hold',
        f'  {env}ros2 service call {ns}/trajectory_generator/stop std_srvs/srv/Trigger',
        f'  {env}ros2 topic echo {ns}/joint_states',
        f'  {env}ros2 topic echo /diagnostics',
        f'  {env}ros2 bag record -o spine_run {ns}/joint_states {ns}/joint_reference '
        f'{ns}/joint_torque_command {ns}/coil_current_command {ns}/coil_currents /diagnostics'
        + (' /clock' if config.sim_time else ''),
        '  # or without a ROS install: spine_demo (runs the paper experiment and reports)',
    ]
    if config.hardware:
        lines += [
            '  # the MCU link: disable (zero currents) / enable again, link health',
            f'  {env}ros2 lifecycle set {ns}/hw_bridge deactivate',
            f'  {env}ros2 service call {ns}/hw_bridge/enable std_srvs/srv/SetBool "{{data: true}}"',
            f'  {env}ros2 topic echo /diagnostics --field status',
        ]
    return '\n'.join(lines)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog='spine_bringup',
        description=(
            'Start the spine graph (trajectory_generator, joint_controller, '
            'current_allocator and a plant) without ros2 launch. The plant is sim_plant '
            '(MuJoCo) by default, hw_bridge on the real MCU with --port, or hw_bridge on '
            'mcu_emulator with --emulator. Separate processes by default; Ctrl-C stops all '
            'of them.'
        ),
        epilog=(
            'Topics (namespace /spine): motion_command, joint_trajectory, setpoint (in), '
            'joint_reference, joint_states, joint_torque_command, coil_current_command, '
            'coil_currents, /diagnostics, /clock. Service: trajectory_generator/stop. '
            'Exit status: 0 after Ctrl-C/SIGTERM, 1 if a node failed.'
        ),
    )
    parser.add_argument(
        '--params-file',
        action='append',
        type=Path,
        default=None,
        metavar='YAML',
        help='ros__parameters YAML (repeatable; later files win). Default: config/spine.yaml',
    )
    parser.add_argument('--namespace', default=DEFAULT_NAMESPACE, help='node namespace (/spine)')
    parser.add_argument(
        '--mode',
        choices=('paced', 'lockstep'),
        default='paced',
        help='sim_plant mode: paced to wall time (default) or lockstep (implies --use-sim-time)',
    )
    parser.add_argument(
        '--use-sim-time', action='store_true',
        help='control nodes follow /clock (from sim_plant, or the MCU time via hw_bridge)'
    )
    parser.add_argument(
        '--rate-hz', type=int, default=None,
        help='sim_plant step rate, or with --port/--emulator the MCU STATE rate, Hz',
    )
    plant = parser.add_mutually_exclusive_group()
    plant.add_argument(
        '--port', metavar='PATH_OR_URL', default=None,
        help='hardware mode: run hw_bridge on this serial device or pyserial URL '
        '(/dev/ttyACM0, socket://host:port) instead of sim_plant',
    )
    plant.add_argument(
        '--emulator', action='store_true',
        help='emulator mode: start mcu_emulator on a pty and hw_bridge on it',
    )
    parser.add_argument(
        '--time-scale', type=float, default=1.0, metavar='F',
        help='with --emulator: MCU seconds per wall second, in [0.05, 1] (default 1, real '
        'time); below 1 the emulated spine runs in slow motion, the nodes follow its time on '
        '/clock and the stale-input/link timeouts stretch by 1/F',
    )
    parser.add_argument(
        '--emulator-args', default='', metavar='"OPTIONS"',
        help='extra mcu_emulator options in one quoted string, e.g. '
        '"--corrupt-fraction 0.05 --stats-file mcu.json" (see mcu_emulator --help)',
    )
    parser.add_argument(
        '--single-process', action='store_true', help='run all nodes in this process'
    )
    parser.add_argument(
        '--executor',
        choices=EXECUTORS,
        default='events',
        help='rclpy executor of every node process, or of the one process with '
        '--single-process: events (EventsExecutor, default), single (SingleThreaded), multi '
        '(MultiThreaded)',
    )
    parser.add_argument(
        '--domain-id', type=int, default=None, help='ROS_DOMAIN_ID (default: inherited)'
    )
    parser.add_argument(
        '--nodes', nargs='+', choices=tuple(NODE_MODULES), default=None,
        help='start only these nodes (default: the three control nodes and the plant)',
    )
    parser.add_argument(
        '--log-dir', type=Path, default=None, help='write each node\'s output to DIR/<node>.log'
    )
    parser.add_argument(
        '--ready-timeout', type=float, default=30.0, help='seconds to wait for the graph (30)'
    )
    parser.add_argument(
        '--keep-going',
        action='store_true',
        help='if a node dies, report it but keep the others running',
    )
    add_viewer_arguments(parser)
    parser.add_argument(
        '--robot-description', action='store_true',
        help='also start robot_description: the URDF on <namespace>/robot_description '
        '(latched), for RViz / robot_state_publisher (implied by --viewer)',
    )
    parser.add_argument('--quiet', action='store_true', help='no banner')
    return parser


def add_viewer_arguments(parser: argparse.ArgumentParser) -> None:
    """``--viewer``, ``--viewer-host``, ``--viewer-port``, ``--viewer-rate-hz`` (shared with
    ``spine_demo``)."""
    parser.add_argument(
        '--viewer', action='store_true',
        help='also start spine_viewer (own process): the graph live on a Foxglove WebSocket '
        'server (and robot_description); open Foxglove and connect to ws://localhost:8765',
    )
    parser.add_argument('--viewer-host', default=DEFAULT_VIEWER_HOST,
                        help=f'address the viewer binds ({DEFAULT_VIEWER_HOST}: this machine '
                        'only; 0.0.0.0: every interface)')
    parser.add_argument('--viewer-port', type=int, default=DEFAULT_VIEWER_PORT,
                        help=f'TCP port of the viewer ({DEFAULT_VIEWER_PORT}; 0: any free one)')
    parser.add_argument('--viewer-rate-hz', type=float, default=50.0,
                        help='rate of what the viewer sends, Hz (50)')


def viewer_config(options: argparse.Namespace) -> dict[str, Any]:
    """The :class:`GraphConfig` fields of :func:`add_viewer_arguments`' options."""
    return {'viewer': options.viewer, 'viewer_host': options.viewer_host,
            'viewer_port': options.viewer_port, 'viewer_rate_hz': options.viewer_rate_hz}


def config_from_args(args: argparse.Namespace) -> GraphConfig:
    return GraphConfig(
        params_files=list(args.params_file or []),
        namespace=args.namespace,
        mode=args.mode,
        use_sim_time=args.use_sim_time,
        rate_hz=args.rate_hz,
        single_process=args.single_process,
        executor=args.executor,
        domain_id=args.domain_id,
        nodes=tuple(args.nodes or ()),
        log_dir=args.log_dir,
        port=args.port,
        emulator=args.emulator,
        emulator_args=shlex.split(args.emulator_args),
        time_scale=args.time_scale,
        robot_description=args.robot_description,
        **viewer_config(args),
    )


class _StopRequest:
    """SIGINT/SIGTERM → a flag the supervision loop polls (children are stopped in order)."""

    def __init__(self) -> None:
        self.signum: int | None = None
        self._previous = {
            signum: signal.signal(signum, self._handle)
            for signum in (signal.SIGINT, signal.SIGTERM)
        }

    def _handle(self, signum: int, _frame: object) -> None:
        self.signum = signum

    def restore(self) -> None:
        for signum, handler in self._previous.items():
            signal.signal(signum, handler)


SUPERVISE_POLL_S = 0.2
"""Period at which the supervisor checks its children once the graph is up, s."""


def supervise(config: GraphConfig, *, ready_timeout_s: float, keep_going: bool, quiet: bool) -> int:
    """Start the separate-process graph, print the banner, watch it until asked to stop.

    The :class:`GraphProbe` lives only until the graph is ready: kept, it would take every
    ``joint_states`` message (1 kHz) for nothing. After that the supervisor only polls its
    children every :data:`SUPERVISE_POLL_S` (it is a plain process again, no ROS).
    """
    stop = _StopRequest()
    graph = SpineGraph(config)
    probe: GraphProbe | None = None
    code = 0
    try:
        graph.start()
        probe = GraphProbe(config.namespace, config.nodes, graph.domain_id)
        deadline = time.monotonic() + ready_timeout_s
        while not probe.ready():
            graph.check()
            if stop.signum is not None:
                return 0
            if time.monotonic() > deadline:
                missing = probe.missing_nodes()
                print(
                    f'[spine_bringup] graph not ready after {ready_timeout_s:.0f} s '
                    f'(missing nodes: {missing or "none"}, joint_states received: '
                    f'{probe.states_received})',
                    file=sys.stderr,
                )
                return 1
        probe.close()
        probe = None
        if not quiet:
            print(banner(graph), flush=True)
        while stop.signum is None:
            time.sleep(SUPERVISE_POLL_S)
            exited = graph.group.poll()
            for name, returncode in exited:
                graph.group[name].expected_exit = True
                print(
                    f'[spine_bringup] {name} exited unexpectedly '
                    f'({describe_returncode(returncode)})',
                    file=sys.stderr,
                    flush=True,
                )
                code = 1
            if exited and not keep_going:
                print('[spine_bringup] stopping the other nodes', file=sys.stderr)
                break
            if keep_going and not graph.group.running():
                break
        return code
    except ChildExited as error:
        print(f'[spine_bringup] {error}', file=sys.stderr)
        return 1
    finally:
        if probe is not None:
            probe.close()
        codes = graph.stop()
        stop.restore()
        left = graph.group.running()
        if not quiet:
            summary = ', '.join(
                f'{name}: {"?" if rc is None else describe_returncode(rc)}'
                for name, rc in codes.items()
            )
            print(f'[spine_bringup] stopped ({summary}); still running: {left or "nothing"}')


def plant_text(graph: SpineGraph) -> str:
    """What drives the joints, in words."""
    if graph.config.emulator:
        return f'hw_bridge <-> mcu_emulator on {graph.port} (emulated MCU, real serial path)'
    if graph.config.port is not None:
        return f'hw_bridge on {graph.port} (hardware)'
    return 'sim_plant (MuJoCo simulation)'


def banner(graph: SpineGraph) -> str:
    """Where everything is (PIDs, namespace, domain, params files) and what to try next."""
    config = graph.config
    lines = ['', f'[spine_bringup] spine graph is up: {plant_text(graph)}']
    for name, pid in graph.group.pids().items():
        lines.append(f'  {name:<22} pid {pid:<8} {shlex.join(graph.group[name].argv[1:5])}')
    lines += [
        f'  namespace       {config.namespace}',
        f'  ROS_DOMAIN_ID   {graph.domain_id}',
        f'  discovery       {graph.env[DISCOVERY_RANGE_VARIABLE]}'
        + (' (this machine only; README, "Running on two machines")'
           if graph.env[DISCOVERY_RANGE_VARIABLE] == DEFAULT_DISCOVERY_RANGE else ''),
        f'  params files    {", ".join(str(path) for path in config.params_files)}',
    ]
    if not config.hardware:
        lines.append(
            f'  plant mode      {config.mode}'
            + ('  (control nodes on /clock)' if config.sim_time else '')
        )
    else:
        lines.append(f'  serial port     {graph.port}')
        if config.time_scale != 1.0:
            lines.append(f'  MCU time        x{config.time_scale:g} of wall time (slow motion)')
        if config.sim_time:
            lines.append("  clock           control nodes on /clock (the MCU's time)")
    if config.log_dir is not None:
        lines.append(f'  logs            {config.log_dir}/<node>.log')
    if config.viewer:
        lines.append(f'  viewer          ws://{config.viewer_host}:{config.viewer_port} '
                     '(Foxglove: Open connection -> Foxglove WebSocket; layout '
                     'config/foxglove_layout.json)')
    lines += ['', try_next_text(config, graph.domain_id), '', 'Ctrl-C stops every node.']
    return '\n'.join(lines)


def main(args: Sequence[str] | None = None) -> int:
    """Entry point of ``spine_bringup``."""
    os.environ.setdefault(DISCOVERY_RANGE_VARIABLE, DEFAULT_DISCOVERY_RANGE)
    parser = build_parser()
    options = parser.parse_args(args)
    try:
        config = config_from_args(options)
    except ValueError as error:
        parser.error(str(error))
    if options.single_process and not config.aux_nodes:
        return run_single_process(config, quiet=options.quiet)
    # With --viewer / --robot-description a --single-process graph is one supervised child
    # beside theirs.
    return supervise(
        config,
        ready_timeout_s=options.ready_timeout,
        keep_going=options.keep_going,
        quiet=options.quiet,
    )


if __name__ == '__main__':
    sys.exit(main())
