"""The command line of ``spine_demo``: options, the graph they ask for, the printed summary."""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from spine_control.experiment.bag_check import (
    DEFAULT_BAG,
    BagDirectoryError,
    bag_summary,
    format_bag,
    prepare_bag_dir,
)
from spine_control.experiment.evaluation import format_result
from spine_control.experiment.motions import paper_motions
from spine_control.experiment.run import (
    ExperimentRun,
    GraphFailedError,
    motion_summary,
    run_experiment,
    save_run,
)
from spine_control.launch.bringup import add_viewer_arguments, viewer_config
from spine_control.launch.config import (
    DEFAULT_DISCOVERY_RANGE,
    DISCOVERY_RANGE_VARIABLE,
    GraphConfig,
    ParameterValue,
)


def parse_set(items: Sequence[str]) -> dict[str, dict[str, ParameterValue]]:
    """``NODE.PARAM=VALUE`` items (VALUE in YAML: 1.5, true, [1.0, 2.0]) → node parameters."""
    import yaml

    out: dict[str, dict[str, ParameterValue]] = {}
    for item in items:
        key, sep, text = item.partition('=')
        node, dot, name = key.partition('.')
        if not (sep and dot and node and name):
            raise ValueError(f'--set {item!r}: expected NODE.PARAM=VALUE')
        out.setdefault(node, {})[name] = yaml.safe_load(text)
    return out


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog='spine_demo',
        description=(
            "Run the paper's experiment on the simulated spine (or, with --emulator, through "
            'the serial path to the emulated MCU): 3 deg / 1 Hz in-phase swing, rest, then '
            'the pi/3 phase-shifted motion; print per-joint RMS and peak tracking error, peak '
            'coil currents and limits hit; save the raw series.'
        ),
        epilog='Exit status: 0 ran (1 with --strict and a missed target), 2 graph failure.',
    )
    parser.add_argument('--mode', choices=('lockstep', 'paced'), default=None,
                        help='sim_plant mode (default lockstep: deterministic, fast; paced '
                        'with --emulator)')
    parser.add_argument('--amplitude-deg', type=float, default=3.0, help='amplitude, deg (3)')
    parser.add_argument('--frequency-hz', type=float, default=1.0, help='frequency, Hz (1)')
    parser.add_argument('--cycles', type=float, default=5.0, help='cycles per motion (5)')
    parser.add_argument('--rest-s', type=float, default=1.0, help='rest after each motion, s')
    parser.add_argument('--only', choices=('swing', 'phase'), default=None,
                        help='run only the swing or only the pi/3 motion')
    parser.add_argument('--rate-hz', type=int, default=None,
                        help='sim_plant rate, or with --emulator the MCU STATE rate, Hz')
    parser.add_argument('--emulator', action='store_true',
                        help='run the motions through the serial path: hw_bridge <-> pty <-> '
                        'mcu_emulator instead of sim_plant (spine_bringup --emulator)')
    parser.add_argument('--time-scale', type=float, default=1.0, metavar='F',
                        help='with --emulator: MCU seconds per wall second (default 1, real '
                        'time); e.g. --rate-hz 1000 --time-scale 0.1 on a 2-core machine')
    parser.add_argument('--params-file', action='append', type=Path, default=None,
                        metavar='YAML', help='ros__parameters YAML (repeatable)')
    parser.add_argument('--set', action='append', default=[], metavar='NODE.PARAM=VALUE',
                        help='extra node parameter, e.g. '
                        'joint_controller.gravity_compensation=false')
    parser.add_argument('--single-process', action='store_true',
                        help='run the nodes in one process')
    parser.add_argument('--domain-id', type=int, default=None, help='ROS_DOMAIN_ID')
    parser.add_argument('--output', type=Path, default=Path('output/demo_run.npz'),
                        help='raw series file (.npz)')
    parser.add_argument('--log-dir', type=Path, default=Path('output/demo_logs'),
                        help="nodes' output goes to DIR/<node>.log")
    bag = parser.add_mutually_exclusive_group()
    bag.add_argument('--bag', type=Path, default=None, metavar='DIR',
                     help=f'record the run into this rosbag2 bag directory (default '
                     f'{DEFAULT_BAG}, replaced on every run); an existing DIR you name is '
                     'refused, as ros2 bag record -o does, unless --replace-bag')
    bag.add_argument('--no-bag', action='store_true', help='do not record a bag')
    parser.add_argument('--replace-bag', action='store_true',
                        help='delete an existing bag at --bag DIR first (only if it is a bag)')
    parser.add_argument('--json', action='store_true', help='print the summary as JSON')
    parser.add_argument('--strict', action='store_true',
                        help='exit 1 when a motion misses the tracking/current target')
    parser.add_argument('--quiet', action='store_true', help='no progress lines')
    add_viewer_arguments(parser)
    return parser


def _raise_interrupt(_signum: int, _frame: object) -> None:
    raise KeyboardInterrupt


def _bag_dir(options: argparse.Namespace) -> Path | None:
    """The bag directory of this run, ready for the recorder (``None`` with ``--no-bag``).

    Raises:
        BagDirectoryError: it exists and may not be replaced.
    """
    if options.no_bag:
        return None
    bag = options.bag if options.bag is not None else DEFAULT_BAG
    prepare_bag_dir(bag, replace=options.replace_bag or options.bag is None)
    return bag


def print_summary(run: ExperimentRun, options: argparse.Namespace, config: GraphConfig,
                  elapsed_s: float) -> None:
    """The human-readable end of the run: timing, files, bag, one block per motion."""
    data = run.data
    sim_span = float(data['state_t'][-1] - data['state_t'][0]) if data['state_t'].size else 0
    print()
    print(f'[spine_demo] {sim_span:.1f} s of simulated time in {elapsed_s:.1f} s of wall time '
          f'({config.mode}); raw series: {options.output}; node logs: {options.log_dir}')
    if run.bag is not None:
        print(format_bag(run.bag, config.namespace))
    for result in run.results:
        print()
        print(format_result(result))
        if run.bag is not None and not run.bag.error:
            begin, end = run.bag.window(data, result.tracking.window_s)
            print(f'  the same from the bag: spine_analyze report {run.bag.path} '
                  f'--window {begin:.4f} {end:.4f}')


def graph_config(options: argparse.Namespace) -> GraphConfig:
    """The graph the command line asks for: lockstep ``sim_plant`` by default; with
    ``--emulator`` the serial path (paced: the emulated MCU keeps its own time).

    Raises:
        ValueError: an option the graph refuses (e.g. ``--time-scale`` without
            ``--emulator``), naming it.
    """
    return GraphConfig(
        params_files=list(options.params_file or []),
        mode=options.mode or ('paced' if options.emulator else 'lockstep'),
        rate_hz=options.rate_hz,
        emulator=options.emulator,
        time_scale=options.time_scale,
        single_process=options.single_process,
        domain_id=options.domain_id,
        node_parameters=parse_set(options.set),
        log_dir=options.log_dir,
        **viewer_config(options),
    )


def main(args: list[str] | None = None) -> int:
    """Entry point of ``spine_demo``."""
    os.environ.setdefault(DISCOVERY_RANGE_VARIABLE, DEFAULT_DISCOVERY_RANGE)  # and its observer
    parser = build_parser()
    options = parser.parse_args(args)
    try:
        config = graph_config(options)
    except ValueError as error:
        parser.error(str(error))
    motions = paper_motions(options.amplitude_deg, options.frequency_hz, options.cycles)
    if options.only == 'swing':
        motions = motions[:1]
    elif options.only == 'phase':
        motions = motions[1:]
    try:
        bag = _bag_dir(options)
    except BagDirectoryError as error:
        print(f'[spine_demo] {error}', file=sys.stderr)
        return 2
    started = time.monotonic()
    # SIGTERM (e.g. `timeout`, CI) unwinds like Ctrl-C so the graph is always stopped.
    signal.signal(signal.SIGTERM, _raise_interrupt)
    try:
        run = run_experiment(
            config, motions, rest_s=options.rest_s, progress=not options.quiet, bag=bag
        )
    except KeyboardInterrupt:
        print('[spine_demo] interrupted; the graph was stopped', file=sys.stderr)
        return 130
    except GraphFailedError as error:
        print(f'[spine_demo] graph failed: {error}', file=sys.stderr)
        print(f'[spine_demo] node logs: {options.log_dir}', file=sys.stderr)
        return 2
    except ValueError as error:
        print(f'[spine_demo] analysis failed: {error}', file=sys.stderr)
        return 2
    save_run(options.output, run, config)
    if options.json:
        print(json.dumps({
            'motions': [motion_summary(result, run.data, run.bag) for result in run.results],
            'bag': bag_summary(run.bag) if run.bag is not None else None,
        }, indent=2, default=str))
    else:
        print_summary(run, options, config, time.monotonic() - started)
    if run.bag is not None and run.bag.error:
        print(f'[spine_demo] bag failed: {run.bag.error}', file=sys.stderr)
        return 2
    if options.strict and not all(result.meets_target for result in run.results):
        return 1
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
