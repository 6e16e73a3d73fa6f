"""The ``mcu_emulator`` command line.

Part of :mod:`spine_hw_bridge.mcu_emulator` (its docstring describes the whole emulator)."""

from __future__ import annotations

import argparse
import contextlib
import gc
import math
import os
import signal
import sys
from pathlib import Path
from typing import Any

from spine_control.core.time_scale import MIN_TIME_SCALE
from spine_hw_bridge.mcu_emulator.firmware import FirmwareOptions, McuFirmware
from spine_hw_bridge.mcu_emulator.link_faults import FaultInjector
from spine_hw_bridge.mcu_emulator.plant_access import make_default_plant
from spine_hw_bridge.mcu_emulator.runner import EmulatorRunner
from spine_hw_bridge.mcu_emulator.settings import (
    DEFAULT_BUS_VOLTAGE_V,
    DEFAULT_ENCODER_NOISE_COUNTS,
    LISTEN_PREFIX,
    STATS_PERIOD_S,
    STOP_DRAIN_S,
)
from spine_hw_bridge.mcu_emulator.transports import PtyTransport, TcpTransport
from spine_hw_bridge.protocol import (
    NUM_JOINTS,
    EncoderCalibration,
)


def raise_priority() -> str:
    """Give this process the scheduling priority a dedicated MCU would have; say what it got.

    The firmware's timing is only faithful if the emulator runs when its next sample is due.
    On a host shared with the ROS graph (a small machine: six busy processes on two cores)
    a normal-priority emulator wakes several milliseconds late, STATEs are replaced and the
    watchdog sees gaps that no real MCU would have. Tries ``SCHED_RR`` priority 10 (the
    process sleeps in ``select`` between samples, and the kernel's real-time throttling
    keeps 5 % of each core for others), then ``nice -10``; needs CAP_SYS_NICE (root) for
    either, otherwise it stays at normal priority.
    """
    with contextlib.suppress(AttributeError, OSError):
        os.sched_setscheduler(0, os.SCHED_RR, os.sched_param(10))
        return 'SCHED_RR priority 10'
    with contextlib.suppress(AttributeError, OSError):
        os.setpriority(os.PRIO_PROCESS, 0, -10)
        return 'nice -10'
    return 'normal priority (no permission to raise it: run as root or grant CAP_SYS_NICE)'


def load_calibrations(path: str) -> list[EncoderCalibration]:
    """Encoder calibrations from YAML: a list of up to 6 ``{offset, amplitude, gain}``
    mappings, or a mapping with keys ``joint_1`` .. ``joint_6`` (missing joints: defaults),
    optionally under a top-level ``encoder_calibration`` key."""
    import yaml

    data = yaml.safe_load(Path(path).read_text()) or {}
    if isinstance(data, dict) and 'encoder_calibration' in data:
        data = data['encoder_calibration']
    if isinstance(data, list):
        items = {f'joint_{k + 1}': v for k, v in enumerate(data)}
    elif isinstance(data, dict):
        items = data
    else:
        raise ValueError(f'{path}: expected a list or a mapping of joint calibrations')
    unknown = set(items) - {f'joint_{j}' for j in range(1, NUM_JOINTS + 1)}
    if unknown:
        raise ValueError(f'{path}: unknown keys {sorted(unknown)}')
    return [EncoderCalibration.from_mapping(dict(items.get(f'joint_{j}') or {}))
            for j in range(1, NUM_JOINTS + 1)]


def _fraction(text: str) -> float:
    value = float(text)
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f'{value} outside 0..1')
    return value


def _non_negative(text: str) -> float:
    value = float(text)
    if not (math.isfinite(value) and value >= 0):
        raise argparse.ArgumentTypeError(f'{value} must be a finite number >= 0')
    return value


def _positive(text: str) -> float:
    value = float(text)
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f'{value} must be a finite number > 0')
    return value


def _time_scale(text: str) -> float:
    value = float(text)
    if not (math.isfinite(value) and MIN_TIME_SCALE <= value <= 1.0):
        raise argparse.ArgumentTypeError(f'{value} must be in [{MIN_TIME_SCALE}, 1]')
    return value


def _joint(text: str) -> int:
    value = int(text)
    if not 1 <= value <= NUM_JOINTS:
        raise argparse.ArgumentTypeError(f'joint {value} outside 1..{NUM_JOINTS}')
    return value


def build_parser() -> argparse.ArgumentParser:
    """The command-line interface."""
    parser = argparse.ArgumentParser(
        prog='mcu_emulator',
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description=(
            'Emulate the F28379D firmware of the spine (wire protocol v1, '
            'docs/wire_protocol.md) on a pseudo-terminal or TCP port, backed by the simulated '
            'spine (SpinePlant with PI current loops).\n\n'
            f'The first stdout line is "{LISTEN_PREFIX}<path or tcp://127.0.0.1:PORT>"; open it '
            'with pyserial (a pty path, or socket://127.0.0.1:PORT). Counters are printed at '
            'exit (SIGINT/SIGTERM: clean exit; frames already produced are delivered first, '
            f'waiting at most {STOP_DRAIN_S:g} s for the client to read them; link removed).'),
    )
    where = parser.add_mutually_exclusive_group()
    where.add_argument('--pty', action='store_true', help='serve on a new pseudo-terminal '
                       '(default)')
    where.add_argument('--tcp', type=int, metavar='PORT', help='serve on TCP 127.0.0.1:PORT '
                       '(one client at a time; 0 = any free port)')
    parser.add_argument('--link', metavar='PATH', help='symlink PATH to the pty slave '
                        '(re-pointed on reconnect, removed at exit)')
    parser.add_argument('--drop-fraction', type=_fraction, default=0.0, metavar='F',
                        help='drop this fraction of outgoing STATE frames (default 0)')
    parser.add_argument('--corrupt-fraction', type=_fraction, default=0.0, metavar='F',
                        help='flip one payload bit (then re-COBS) in this fraction of outgoing '
                        'STATE frames: one CRC error each at the host (default 0)')
    parser.add_argument('--fault-all-types', action='store_true',
                        help='apply --drop/--corrupt-fraction to ACK and HEARTBEAT_ACK too')
    parser.add_argument('--latency-ms', type=_non_negative, default=0.0, metavar='MS',
                        help='delay every outgoing frame by MS milliseconds (default 0)')
    parser.add_argument('--jitter-ms', type=_non_negative, default=0.0, metavar='MS',
                        help='uniform +-MS ms of jitter on that delay, frames kept in order '
                        '(default 0; at most --latency-ms)')
    parser.add_argument('--disconnect-after', type=_non_negative, metavar='S',
                        help='after S s close the port and power-cycle the MCU; exit unless '
                        '--reconnect-after')
    parser.add_argument('--reconnect-after', type=_non_negative, metavar='S2',
                        help='reopen the port S2 s after the disconnect (same --link / port)')
    parser.add_argument('--freeze-encoder', type=_joint, metavar='J',
                        help='joint J (1..6) encoder count stops changing (ENCODER fault after '
                        '100 ms)')
    parser.add_argument('--freeze-at', type=_non_negative, default=0.0, metavar='S',
                        help='MCU time of the freeze, s (default 0)')
    parser.add_argument('--over-current-at', type=_non_negative, metavar='S',
                        help='force an over-current trip at the first sample at or after MCU '
                        'time S while enabled (latched until ENABLE 1)')
    parser.add_argument('--bus-voltage', type=_non_negative, default=DEFAULT_BUS_VOLTAGE_V,
                        metavar='V', help='bus supply, V (default 48; < 40 = UNDER_VOLTAGE)')
    parser.add_argument('--encoder-noise-counts', type=_non_negative,
                        default=DEFAULT_ENCODER_NOISE_COUNTS, metavar='N',
                        help='encoder ADC noise, counts rms (default 2; 0 disables the '
                        'frozen-encoder rule)')
    parser.add_argument('--current-noise-a', type=_non_negative, default=0.0, metavar='A',
                        help='current-sensor noise in STATE, A rms (default 0)')
    parser.add_argument('--calibration', metavar='YAML',
                        help='encoder calibrations used to generate counts (e.g. a deliberate '
                        'miscalibration); default offset 2048, amplitude 1800, gain 10')
    parser.add_argument('--params', metavar='YAML', help='spine model parameters (default: '
                        'shipped config/spine_model.yaml)')
    parser.add_argument('--baud', type=_positive, metavar='BAUD',
                        help='emulate a UART at this rate (8N1) in both directions: bytes take '
                        'their time on the wire, a STATE waiting for the wire is replaced by a '
                        'newer one (default: pty/socket speed)')
    parser.add_argument('--time-scale', type=_time_scale, default=1.0, metavar='F',
                        help='MCU seconds per wall second (default 1 = real time; down to '
                        f'{MIN_TIME_SCALE}): below 1 the MCU and the spine run in slow motion, '
                        'so a slow host has 1/F as much wall time per STATE period; with '
                        'hw_bridge clock_source:=mcu the nodes follow the MCU time on /clock')
    parser.add_argument('--realtime', action='store_true',
                        help='raise the scheduling priority (SCHED_RR, else nice -10) so the '
                        'emulated MCU keeps its timing on a busy host; needs CAP_SYS_NICE')
    parser.add_argument('--seed', type=int, default=0, help='seed of noise and fault injection')
    parser.add_argument('--stats-file', metavar='PATH', help='write counters as JSON every '
                        f'{STATS_PERIOD_S} s and at exit')
    parser.add_argument('--duration', type=_non_negative, metavar='S',
                        help='exit after S s (default: run until SIGINT/SIGTERM)')
    return parser


def _build(args: argparse.Namespace) -> EmulatorRunner:
    calibrations = load_calibrations(args.calibration) if args.calibration else None
    options = FirmwareOptions(
        calibrations=calibrations, encoder_noise_counts=args.encoder_noise_counts,
        current_noise_a=args.current_noise_a, bus_voltage_v=args.bus_voltage,
        freeze_encoder=args.freeze_encoder, freeze_at_s=args.freeze_at,
        over_current_at_s=args.over_current_at, seed=args.seed)
    firmware = McuFirmware(make_default_plant(args.params), options)
    transport: PtyTransport | TcpTransport = (
        TcpTransport(args.tcp) if args.tcp is not None else PtyTransport(args.link))
    injector = FaultInjector(args.drop_fraction, args.corrupt_fraction, args.latency_ms / 1000,
                             args.fault_all_types, args.seed + 1, args.jitter_ms / 1000)
    return EmulatorRunner(firmware, transport, injector, args.disconnect_after,
                          args.reconnect_after, args.duration, args.stats_file, args.baud,
                          args.time_scale)


def _summary(stats: dict[str, Any]) -> str:
    keys = ('uptime_s', 'connections', 'frames_in', 'crc_errors_in', 'framing_errors_in',
            'frames_out', 'states_sent', 'states_replaced', 'injected_drops',
            'injected_corruptions', 'frames_discarded_no_client', 'setpoints_applied',
            'watchdog_trips', 'over_current_trips', 'acks')
    return 'mcu_emulator: summary ' + ' '.join(f'{k}={stats[k]}' for k in keys)


def main(args: list[str] | None = None) -> int:
    """Entry point of ``mcu_emulator``; ``args`` without the program name (default
    ``sys.argv[1:]``); returns the exit code."""
    parser = build_parser()
    options = parser.parse_args(args)
    if options.reconnect_after is not None and options.disconnect_after is None:
        parser.error('--reconnect-after needs --disconnect-after')
    if options.link and options.tcp is not None:
        parser.error('--link applies to --pty only')
    if options.jitter_ms > options.latency_ms:
        parser.error(f'--jitter-ms {options.jitter_ms:g} exceeds '
                     f'--latency-ms {options.latency_ms:g}')
    try:
        runner = _build(options)
    except (OSError, ValueError) as error:
        print(f'mcu_emulator: {error}', file=sys.stderr)
        return 2
    signal.signal(signal.SIGINT, runner.request_stop)
    signal.signal(signal.SIGTERM, runner.request_stop)
    if options.realtime:
        print(f'mcu_emulator: scheduling: {raise_priority()}', file=sys.stderr, flush=True)
    try:
        runner.run()
    except OSError as error:
        print(f'mcu_emulator: {error}', file=sys.stderr)
        return 1
    print(_summary(runner.stats()), flush=True)
    # Stopped cleanly: a second stop signal must not turn the exit into a kill, and the exit
    # skips the interpreter's final garbage collection over numba's large object graph
    # (measured 0.3-1.5 s of exit on this machine, 0.05 s frozen).
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    gc.freeze()
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
