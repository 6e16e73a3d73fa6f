#!/usr/bin/env python3
"""Benchmark the wire-protocol codec (not a test; prints what it measured).

Measured in one run, single thread, on this machine:

* encode throughput: ``encode_frame`` calls per second, for STATE (what the emulator/MCU side
  encodes) and SETPOINT (what the bridge encodes), each frame with different values;
* decode throughput: frames per second through ``FrameDecoder.feed`` when the stream is fed
  in chunks of ``--chunk`` bytes (a serial read returns a few frames at a time), STATE and
  SETPOINT;
* the ratio of each to the 1 kHz loop requirement (one frame of each type per millisecond);
* the theoretical limit of the link from the frame sizes: the highest back-to-back frame rate
  at 921,600 and 3,000,000 baud (8N1, 10 bit times per byte), and the utilisation at 1 kHz.

Usage::

    python tools/benchmark_codec.py [--frames 20000] [--repeats 3] [--chunk 256]
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from spine_hw_bridge.protocol import (
    FaultFlags,
    FrameDecoder,
    MessageType,
    Setpoint,
    State,
    encode_frame,
    link_utilisation,
    max_frame_rate_hz,
    wire_size,
)

REQUIRED_HZ = 1000.0
BAUDS = (921_600, 3_000_000)


def _messages(kind: MessageType, n: int) -> list:
    if kind is MessageType.SETPOINT:
        return [Setpoint([(i * 7 + k) % 3000 / 1000 for k in range(12)]) for i in range(n)]
    return [State(i * 1000, [(2048 + i + k) % 4096 for k in range(6)],
                  [((i + k) % 3000 - 100) / 1000 for k in range(12)], 48.0 + (i % 50) / 100,
                  int(FaultFlags.ENABLED), i % 65536) for i in range(n)]


def _best_rate(run: Callable[[], int], repeats: int) -> float:
    best = 0.0
    for _ in range(repeats):
        start = time.perf_counter()
        count = run()
        elapsed = time.perf_counter() - start
        best = max(best, count / elapsed)
    return best


def measure(kind: MessageType, frames: int, repeats: int, chunk: int) -> tuple[float, float]:
    """(encode frames/s, decode frames/s) for ``frames`` frames of ``kind``, best of
    ``repeats``."""
    messages = _messages(kind, frames)

    def encode() -> int:
        for seq, message in enumerate(messages):
            encode_frame(message, seq % 65536)
        return len(messages)

    stream = b''.join(encode_frame(m, s % 65536) for s, m in enumerate(messages))

    def decode() -> int:
        decoder = FrameDecoder()
        count = 0
        for k in range(0, len(stream), chunk):
            count += len(decoder.feed(stream[k:k + chunk]))
        if count != len(messages) or decoder.crc_errors or decoder.framing_errors:
            raise RuntimeError(f'decoder lost frames: {count} of {len(messages)}')
        return count

    return _best_rate(encode, repeats), _best_rate(decode, repeats)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description='Encode/decode throughput of the wire-protocol codec and the theoretical '
                    'loop-rate limit of the serial link from the frame sizes.')
    parser.add_argument('--frames', type=int, default=20000,
                        help='frames per measurement (default 20000)')
    parser.add_argument('--repeats', type=int, default=3,
                        help='repetitions, the best is reported (default 3)')
    parser.add_argument('--chunk', type=int, default=256,
                        help='bytes per FrameDecoder.feed call (default 256)')
    args = parser.parse_args(argv)
    if args.frames < 1 or args.repeats < 1 or args.chunk < 1:
        parser.error('--frames, --repeats and --chunk must be >= 1')

    print(f'codec throughput ({args.frames} frames, best of {args.repeats}, '
          f'decode fed {args.chunk} B at a time; requirement {REQUIRED_HZ:.0f} frames/s)')
    print(f'{"frame":<10}{"wire B":>7}{"encode /s":>13}{"x 1 kHz":>9}'
          f'{"decode /s":>13}{"x 1 kHz":>9}')
    for kind in (MessageType.STATE, MessageType.SETPOINT):
        enc, dec = measure(kind, args.frames, args.repeats, args.chunk)
        print(f'{kind.name:<10}{wire_size(kind):>7}{enc:>13,.0f}{enc / REQUIRED_HZ:>9.1f}'
              f'{dec:>13,.0f}{dec / REQUIRED_HZ:>9.1f}')

    print('\ntheoretical link limit (8N1 = 10 bit/byte; one STATE up and one SETPOINT down '
          'per cycle, full duplex)')
    print(f'{"baud":>10}{"STATE max Hz":>14}{"SETPOINT max Hz":>17}{"loop max Hz":>13}'
          f'{"STATE @1kHz":>13}{"SETPOINT @1kHz":>16}')
    for baud in BAUDS:
        state_max = max_frame_rate_hz(MessageType.STATE, baud)
        setpoint_max = max_frame_rate_hz(MessageType.SETPOINT, baud)
        print(f'{baud:>10,}{state_max:>14,.0f}{setpoint_max:>17,.0f}'
              f'{min(state_max, setpoint_max):>13,.0f}'
              f'{link_utilisation(MessageType.STATE, REQUIRED_HZ, baud):>13.1%}'
              f'{link_utilisation(MessageType.SETPOINT, REQUIRED_HZ, baud):>16.1%}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
