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

:class:`~spine_control.launch.graph.SpineGraph` is the reusable part (the demo, the system
tests and the benchmark start the graph through it);
:class:`~spine_control.launch.process_group.ProcessGroup` does the process management. The
parts: :mod:`.config` (:class:`~spine_control.launch.config.GraphConfig`), :mod:`.graph`,
:mod:`.probe` (the readiness probe), :mod:`.single_process`; this module is the command line.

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
import os
import shlex
import signal
import sys
import time
from pathlib import Path
from typing import Any

from spine_control.launch.config import (
    DEFAULT_DISCOVERY_RANGE,
    DEFAULT_NAMESPACE,
    DEFAULT_VIEWER_HOST,
    DEFAULT_VIEWER_PORT,
    DISCOVERY_RANGE_VARIABLE,
    EXECUTORS,
    NODE_MODULES,
    GraphConfig,
)
from spine_control.launch.graph import SpineGraph
from spine_control.launch.probe import GraphProbe
from spine_control.launch.process_group import ChildExited, describe_returncode
from spine_control.launch.single_process import run_single_process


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


def main(args: list[str] | None = None) -> int:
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
    raise SystemExit(main())
