"""What graph to bring up, ROS-free: the node modules, the defaults, :class:`GraphConfig`
(every node's parameters from the command line and the params files) and the YAML and
``-p`` forms of parameter values."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from spine_control.core.params_file import node_pattern_matches, read_params_file
from spine_control.core.time_scale import check_time_scale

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
        check_time_scale(self.time_scale)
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


def params_yaml(sections: Mapping[str, Mapping[str, ParameterValue]]) -> str:
    """``node: ros__parameters: {...}`` YAML text for ``sections`` (node key → parameters)."""
    lines = []
    for node, values in sections.items():
        lines += [f'{node}:', '  ros__parameters:']
        lines += [f'    {key}: {format_parameter(value)}' for key, value in values.items()]
    return '\n'.join(lines) + '\n'
