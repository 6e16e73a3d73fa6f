"""``mcu_emulator``: a Python stand-in for the F28379D firmware, backed by the simulated spine.

It speaks wire protocol v1 (``docs/wire_protocol.md``) on a pseudo-terminal or a TCP port, so
the ``hw_bridge`` node and the whole graph can run through the real serial path without
hardware. Plain Python (no rclpy).

Structure:

* :class:`McuFirmware` — the firmware logic of §7 of the protocol document, transport-free and
  clock-injectable: :meth:`McuFirmware.receive` (bytes from the host at time ``now``) and
  :meth:`McuFirmware.tick` (advance to ``now``, return the bytes to send). ``now`` is any
  monotonic clock in seconds; the first call anchors MCU time 0. It owns a
  :class:`~spine_sim.plant.SpinePlant` (the same physics as ``sim_plant``, including the PI
  current loops on the 48 V bus with the 3 A converter clamp) and adds enable/disable, the
  CONFIG current limit and gains, set-point refusal (ACK LIMIT / DISABLED), the set-point
  watchdog, the over-current latch, under-voltage, encoder faults and STATE streaming.
* :class:`FaultInjector` — link faults on the outgoing bytes: drop / corrupt a fraction of
  frames, latency.
* :class:`PtyTransport`, :class:`TcpTransport` and :class:`EmulatorRunner` — the real-time
  loop of the executable.

Firmware timing model. The firmware advances in fixed samples of the plant's physics step
(0.5 ms by default). Each sample: watchdog check, fault injections, current loops and physics
(one ``SpinePlant.step``), over-current check and, when a STATE is due, an encoder sample
(the encoder fault rules run on these samples, i.e. at the STATE rate; ADC counts from the
plant's
*true* joint angles through :class:`~spine_hw_bridge.protocol.EncoderCalibration`, joint 6 at
0 rad, plus Gaussian ADC noise of ``encoder_noise_counts`` rms, rounded and clipped to
0..4095) and, when due, a STATE. STATEs are due every ``1 / state_rate_hz`` of MCU time (the
MCU's own clock, never the host's frames). If more than one STATE becomes due before the
bytes are collected (a late :meth:`McuFirmware.tick`), only the newest is sent: §7.10's
replacement rule, counted in ``states_replaced``; a replaced STATE gets no sequence number.

Catching up. ``tick(now)`` steps the plant for all the time elapsed since the last call, so
the simulated spine runs at wall-clock speed; a loop that wakes late just steps more samples at
once (and the replacement rule drops the stale STATEs). At most ``max_catch_up_s`` (20 ms,
below the shortest sensible watchdog period) is replayed per call: a longer stall (the process
starved of CPU or suspended) is not simulated, MCU time is re-anchored to ``now`` (counted in
``stalls``; the MCU appears paused). Replaying a long stall would trip the set-point watchdog
on SETPOINTs that are in fact waiting unread in the port buffer.

Slow motion (``--time-scale F``, F in [0.05, 1]). The runner hands the firmware the wall clock
slowed by F (:meth:`EmulatorRunner.mcu_clock`): all MCU time — the STATE rate, the watchdog,
the current loops and the spine's physics — passes F times as fast as wall time, so a host
that needs several ms per control cycle spends only F times that in MCU time. Emulator-only:
real firmware runs at F = 1. The link (wire time of ``--baud``, ``--latency-ms``, the
disconnect schedule) stays on the wall clock. Give the bridge ``clock_source: mcu`` so the
nodes follow the MCU's time; ``spine_bringup --emulator --time-scale F`` does all of it.

Approximations (documented so nobody mistakes them for firmware requirements):

* The over-current rule (§7.5, 1 ms above ``limit + 0.5 A``) is evaluated on the plant's
  current at the end of every physics step (0.5 ms), not at 20 kHz.
* Channels 10 and 11 (module 6) have no coil in the plant: their set-points are accepted and
  stored, and their measured current is 0 (plus ``current_noise_a``).
* STATE ``coil_currents_a`` is the mean of the per-sample currents since the previous STATE.
* The PI gains of CONFIG, the PI reset and the bus voltage are applied to the plant through
  :class:`PlantDriver` and SpinePlant's current-loop API (``set_current_loop``,
  ``reset_current_loops``).
* The encoder frozen rule is disabled when ``encoder_noise_counts`` is 0 (a noise-free count
  of a spine at rest would otherwise be reported frozen), like
  ``EncoderFaultDetector(frozen_time_s=0)``.

CPU cost. Every sample steps the plant (2 kHz at the default 0.5 ms physics step, whatever
the STATE rate), so the hot path is kept lean: the plant steps with a cached set-point array
(rebuilt only when the set-points, ENABLED or UNDER_VOLTAGE change); a due STATE keeps its raw
wire fields and is packed with one struct call when sent (:meth:`McuFirmware._state_frame`,
byte-equal to ``protocol.encode_frame``, tested); a lone whole SETPOINT frame is decoded by
:meth:`McuFirmware._receive_setpoint` (anything else goes through the protocol's
``FrameDecoder``, with identical results, tested); the runner reads the port only when
``select`` saw input and counts frame types without COBS decoding. Measured at a 1 kHz STATE
rate with a host answering every STATE: 24-30 % of one core on this 2-vCPU VM (before: 44-53
%), of which ~6 % are the ~2 wake-ups per STATE period themselves (~30 µs of CPU each here);
see the README's serial-loop benchmark.

Disconnect / reconnect (``--disconnect-after S [--reconnect-after S2]``) emulate unplugging the
LaunchPad's USB cable, which also powers the board: at S the port closes (the ``--link``
symlink is removed, a TCP client is dropped and the listener closed) and the firmware loses
power (:meth:`McuFirmware.power_cycle`: disabled, set-points 0, CONFIG defaults, MCU clock and
seq restart at 0) while the plant keeps moving with its coils off. Without
``--reconnect-after`` the emulator exits at S. With it, after S2 more seconds a new pty (its
path printed again; the ``--link`` symlink re-created pointing at it) or the same TCP port
comes back.
"""

from __future__ import annotations

import argparse
import contextlib
import errno
import fcntl
import gc
import json
import math
import os
import random
import select
import signal
import socket
import struct
import sys
import termios
import time
import tty
import zlib
from collections import Counter, deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from cobs import cobs
from numpy.typing import NDArray

from spine_hw_bridge.protocol import (
    ADC_MAX,
    DEFAULT_CURRENT_LIMIT_A,
    DEFAULT_PI_KI_V_PER_A_S,
    DEFAULT_PI_KP_V_PER_A,
    DEFAULT_STATE_RATE_HZ,
    DEFAULT_WATCHDOG_S,
    ENCODER_FROZEN_TIME_S,
    ENCODER_RAIL_TIME_S,
    HOST_TO_MCU,
    NUM_COILS,
    NUM_JOINTS,
    OVER_CURRENT_FILTER_S,
    OVER_CURRENT_MARGIN_A,
    PROTOCOL_VERSION,
    UNDER_VOLTAGE_CLEAR_V,
    UNDER_VOLTAGE_V,
    Ack,
    AckStatus,
    Config,
    Enable,
    EncoderCalibration,
    EncoderFaultDetector,
    FaultFlags,
    Frame,
    FrameDecoder,
    Heartbeat,
    HeartbeatAck,
    Message,
    MessageType,
    SequenceTracker,
    Setpoint,
    SetpointAt,
    State,
    encode_frame,
    wire_size,
)

PLANT_COILS = 10
"""Coils the plant models (modules 1..5); wire channels 10 and 11 (module 6) have none."""

PLANT_JOINTS = 5
"""Joints the plant models; joint 6 is welded at 0 rad."""

DEFAULT_ENCODER_NOISE_COUNTS = 2.0
"""Encoder ADC noise, counts rms (the protocol document's "about 2 LSB rms")."""

DEFAULT_BUS_VOLTAGE_V = 48.0
"""Bus supply, V (paper: 48 V)."""

MAX_CATCH_UP_S = 0.02
"""Longest interval :meth:`McuFirmware.tick` replays at once, s; longer stalls re-anchor."""

STATS_PERIOD_S = 0.5
"""Period of the ``--stats-file`` rewrite while running, s."""

STOP_DRAIN_S = 0.5
"""At a normal exit (signal, ``--duration``), the longest wait for the frames still queued
(``--latency-ms``, ``--baud``, a full port) to be written and for the client to read them, s:
closing a pty master discards whatever the slave has not read yet."""

MIN_TIME_SCALE = 0.05
"""Slowest ``--time-scale``: 1 MCU second per 20 wall seconds."""

TX_BUFFER_LIMIT = 65536
"""Largest backlog of unwritten bytes a transport keeps; older whole frames are dropped, B."""

LISTEN_PREFIX = 'mcu_emulator: listening on '
"""First line on stdout, followed by the pty path or ``tcp://127.0.0.1:PORT``."""

_STATE_PAYLOAD = struct.Struct('<BBH' + State.STRUCT.format.lstrip('<'))
"""Header + body of a STATE payload (CRC excluded), packed in one call by the firmware's fast
STATE path (:meth:`McuFirmware._state_frame`); the test compares its frames with
``protocol.encode_frame``."""

_CRC = struct.Struct('<I')

_SETPOINT_PAYLOAD = struct.Struct('<BBH' + Setpoint.STRUCT.format.lstrip('<') + 'I')
"""A whole SETPOINT payload (header, body, CRC): the firmware's fast receive path."""

_SETPOINT_WIRE_SIZE = wire_size(MessageType.SETPOINT)

_SETPOINT_AT_PAYLOAD = struct.Struct('<BBH' + SetpointAt.STRUCT.format.lstrip('<') + 'I')
"""A whole SETPOINT_AT payload: the fast receive path, as for SETPOINT."""

_SETPOINT_AT_WIRE_SIZE = wire_size(MessageType.SETPOINT_AT)

TIMED_QUEUE_CAPACITY = 64
"""SETPOINT_ATs the firmware holds until their release time (the oldest dropped beyond)."""

_OVER_CURRENT_BIT = int(FaultFlags.OVER_CURRENT)
_WATCHDOG_BIT = int(FaultFlags.WATCHDOG)
_UNDER_VOLTAGE_BIT = int(FaultFlags.UNDER_VOLTAGE)
_ENABLED_BIT = int(FaultFlags.ENABLED)


# --------------------------------------------------------------------------------------------
# Plant access
# --------------------------------------------------------------------------------------------


class PlantDriver:
    """The firmware's view of a :class:`~spine_sim.plant.SpinePlant`: 12 wire channels in,
    currents and true angles out, plus the loop controls of CONFIG (PI gains, PI reset, bus
    voltage) through the plant's public current-loop API.

    Args:
        plant: the plant (anything with SpinePlant's ``step``, ``set_current_loop``,
            ``reset_current_loops``, ``coil_currents_a``, ``joint_positions_rad`` and
            ``physics_timestep_s``).
    """

    def __init__(self, plant: Any) -> None:
        self.plant = plant

    @property
    def step_s(self) -> float:
        """Physics step, s (the firmware sample period)."""
        return float(self.plant.physics_timestep_s)

    def set_gains(self, kp_v_per_a: float, ki_v_per_a_s: float) -> None:
        """Current-loop gains of all coils, V/A and V/(A·s), from the next sample."""
        self.plant.set_current_loop(kp_v_per_a=kp_v_per_a, ki_v_per_a_s=ki_v_per_a_s)

    def set_bus_voltage(self, volts: float) -> None:
        """Converter supply, V (the PI output clamp; the plant takes at least 1 V)."""
        self.plant.set_current_loop(bus_voltage_v=max(0.0, float(volts)))

    def reset_integrators(self) -> None:
        """Zero the PI integrators (with a zero set-point the PWM is then off)."""
        self.plant.reset_current_loops()

    def step(self, coil_setpoints_a: NDArray[np.float64], duration_s: float) -> list[float]:
        """Run the plant for ``duration_s`` with the set-points of the 10 plant coils, A;
        return the 10 coil currents at the end of the step, A (channels 10, 11 have no
        coil: 0)."""
        self.plant.step(coil_setpoints_a, duration_s)
        return self.plant.coil_currents_a

    def true_angles_rad(self) -> list[float]:
        """True joint angles 1..6, rad (joint 6 = 0)."""
        return [*self.plant.joint_positions_rad, 0.0]


def make_default_plant(params_path: str | None = None) -> Any:
    """A SpinePlant with the shipped (or given) spine parameters and torque map."""
    from spine_control.core.actuator import default_torque_map
    from spine_control.core.params import load_spine_params
    from spine_sim.plant import SpinePlant

    return SpinePlant(load_spine_params(params_path), default_torque_map())


# --------------------------------------------------------------------------------------------
# Firmware
# --------------------------------------------------------------------------------------------


@dataclass
class FirmwareOptions:
    """Emulation options of :class:`McuFirmware` (not part of the protocol).

    Attributes:
        calibrations: per-joint encoder calibration, joints 1..6 (``None`` = defaults).
        encoder_noise_counts: Gaussian ADC noise, counts rms, ≥ 0 (0 disables the frozen rule).
        current_noise_a: Gaussian current-sensor noise per STATE value, A rms, ≥ 0.
        bus_voltage_v: bus supply at power-up, V.
        freeze_encoder: joint (1..6) whose count stops changing at ``freeze_at_s``, or None.
        freeze_at_s: MCU time of the freeze, s.
        over_current_at_s: force an over-current trip at the first sample at or after this
            MCU time while ENABLED (once), s, or None.
        max_catch_up_s: longest interval replayed by one call, s.
        seed: seed of the noise generators.
    """

    calibrations: Sequence[EncoderCalibration] | None = None
    encoder_noise_counts: float = DEFAULT_ENCODER_NOISE_COUNTS
    current_noise_a: float = 0.0
    bus_voltage_v: float = DEFAULT_BUS_VOLTAGE_V
    freeze_encoder: int | None = None
    freeze_at_s: float = 0.0
    over_current_at_s: float | None = None
    max_catch_up_s: float = MAX_CATCH_UP_S
    seed: int = 0

    def __post_init__(self) -> None:
        if self.calibrations is None:
            self.calibrations = [EncoderCalibration()] * NUM_JOINTS
        if len(self.calibrations) != NUM_JOINTS:
            raise ValueError(f'calibrations: expected {NUM_JOINTS}, got {len(self.calibrations)}')
        if self.freeze_encoder is not None and not 1 <= self.freeze_encoder <= NUM_JOINTS:
            raise ValueError(f'freeze_encoder: joint {self.freeze_encoder} outside 1..6')
        if self.encoder_noise_counts < 0 or self.current_noise_a < 0:
            raise ValueError('encoder_noise_counts and current_noise_a must be >= 0')


@dataclass
class _Config:
    """The applied CONFIG (SI units)."""

    current_limit_a: float = DEFAULT_CURRENT_LIMIT_A
    pi_kp_v_per_a: float = DEFAULT_PI_KP_V_PER_A
    pi_ki_v_per_a_s: float = DEFAULT_PI_KI_V_PER_A_S
    watchdog_s: float = DEFAULT_WATCHDOG_S
    state_rate_hz: int = DEFAULT_STATE_RATE_HZ


@dataclass
class FirmwareCounters:
    """Cumulative firmware event counters (survive :meth:`McuFirmware.power_cycle`)."""

    states_sent: int = 0
    states_replaced: int = 0
    acks: Counter[str] = field(default_factory=Counter)
    heartbeat_acks: int = 0
    setpoints_applied: int = 0
    both_coils_refused: int = 0
    """SETPOINTs refused because both coils of a module were non-zero (ACK BOTH_COILS)."""
    setpoints_stale: int = 0
    timed_setpoints: int = 0
    """SETPOINT_ATs accepted (queued, or applied at once when already due)."""
    late_setpoints: int = 0
    """SETPOINT_ATs that arrived at or after their release time (applied on arrival)."""
    timed_dropped: int = 0
    """Queued SETPOINT_ATs dropped: superseded by a newer one due no later, by a plain
    SETPOINT, or by a full queue (:data:`TIMED_QUEUE_CAPACITY`)."""
    watchdog_trips: int = 0
    last_watchdog_gap_ms: float | None = None
    """MCU time from the last valid SETPOINT to the last watchdog trip, ms."""
    over_current_trips: int = 0
    stalls: int = 0
    stalled_s: float = 0.0
    power_cycles: int = 0


class McuFirmware:
    """The firmware side of protocol v1 over a simulated spine; transport-free, clock-injected.

    Call :meth:`receive` with whatever bytes arrived and :meth:`tick` regularly (at least at the
    state rate); both take ``now``, a monotonic time in s (the first call anchors MCU time 0).

    Args:
        plant: a SpinePlant (default: :func:`make_default_plant`).
        options: emulation options.

    Public state (read-only by convention): :attr:`enabled`, :attr:`faults`,
    :attr:`setpoints_a` (12 stored set-points, A), :attr:`config`, :attr:`time_s` (MCU time),
    :attr:`last_setpoint_seq`, :attr:`decoder` (receive counters), :attr:`counters`.
    """

    def __init__(self, plant: Any = None, options: FirmwareOptions | None = None) -> None:
        self.options = options if options is not None else FirmwareOptions()
        self.driver = PlantDriver(plant if plant is not None else make_default_plant())
        self._h_us = round(self.driver.step_s * 1e6)
        self._rng = np.random.default_rng(self.options.seed)
        self._noise: list[list[float]] = []
        self._noise_index = 0
        self.decoder = FrameDecoder(accept=HOST_TO_MCU)
        self.counters = FirmwareCounters()
        self._bus_voltage_v = float(self.options.bus_voltage_v)
        self._over_current_done = False
        self._outputs = np.zeros(PLANT_COILS)
        self._outputs_key: tuple[list[float], bool, bool] | None = None
        self._calibrations = [(c.offset, c.amplitude, c.gain) for c in self.options.calibrations]
        self._power_up()

    # --- state --------------------------------------------------------------------------------

    def _power_up(self) -> None:
        """Reset-state of §7.1 (the plant itself is not reset)."""
        self.config = _Config()
        self.enabled = False
        self.over_current = False
        self.watchdog_tripped = False
        self.under_voltage = self._bus_voltage_v < UNDER_VOLTAGE_V
        self.setpoints_a = [0.0] * NUM_COILS
        self.last_setpoint_seq = 0
        self._slack_us = 0
        self._timed: deque[tuple[int, int, list[float], int]] = deque()
        """Queued SETPOINT_ATs, due time increasing: (due µs unwrapped, seq, A, slack µs)."""
        self.encoder_faults = [False] * NUM_JOINTS
        self._encoder_fault_bits = 0
        self._t0: float | None = None
        self._steps = 0
        self._last_valid_us = 0
        self._over_us = 0
        self._tx_seq = 0
        self._rx_seq = SequenceTracker()
        self._replies: list[Message] = []
        self._pending_state: tuple[int, ...] | None = None
        self._next_state_us = 1e6 / self.config.state_rate_hz
        self._last_state_sample_us = 0
        self._sum_currents = [0.0] * PLANT_COILS
        self._sum_n = 0
        self._currents = [0.0] * PLANT_COILS
        self._counts = self._sample_counts(None)
        self._encoder_us = 0
        self._frozen_counts: int | None = None
        self._detector = EncoderFaultDetector(
            rail_time_s=ENCODER_RAIL_TIME_S,
            frozen_time_s=ENCODER_FROZEN_TIME_S if self.options.encoder_noise_counts > 0 else 0.0)
        self.decoder.reset()
        self.driver.set_gains(self.config.pi_kp_v_per_a, self.config.pi_ki_v_per_a_s)
        self.driver.set_bus_voltage(self._bus_voltage_v)
        self.driver.reset_integrators()

    def power_cycle(self, now: float | None = None) -> None:
        """Emulate a board reset: power-up state, MCU clock and seq restart (anchored at
        ``now``, s, or at the next call). The plant keeps its physical state."""
        self.counters.power_cycles += 1
        self._power_up()
        if now is not None:
            self._t0 = now

    @property
    def time_s(self) -> float:
        """MCU time since power-up, s."""
        return self._steps * self._h_us * 1e-6

    @property
    def mcu_time_us(self) -> int:
        """MCU time, µs modulo 2³² (the STATE/HEARTBEAT_ACK field)."""
        return (self._steps * self._h_us) & 0xFFFFFFFF

    @property
    def bus_voltage_v(self) -> float:
        """Measured bus voltage, V."""
        return self._bus_voltage_v

    def set_bus_voltage(self, volts: float) -> None:
        """Change the emulated bus supply, V (under-voltage below 40 V, clears at ≥ 42 V)."""
        self._bus_voltage_v = float(volts)
        self.driver.set_bus_voltage(volts)

    @property
    def faults(self) -> FaultFlags:
        """The STATE fault word now."""
        return FaultFlags(self._fault_word())

    def _fault_word(self) -> int:
        word = self._encoder_fault_bits
        if self.over_current:
            word |= _OVER_CURRENT_BIT
        if self.watchdog_tripped:
            word |= _WATCHDOG_BIT
        if self.under_voltage:
            word |= _UNDER_VOLTAGE_BIT
        if self.enabled:
            word |= _ENABLED_BIT
        return word

    @property
    def outputs_a(self) -> list[float]:
        """Set-points the current loops regulate to now, A (0 while disabled/under-voltage)."""
        if self.enabled and not self.under_voltage:
            return list(self.setpoints_a)
        return [0.0] * NUM_COILS

    def measured_currents_a(self) -> list[float]:
        """Coil currents at the end of the last sample, A, 12 channels."""
        return [*self._currents, 0.0, 0.0]

    def seconds_until_next_state(self, now: float) -> float:
        """Time from ``now`` until the next STATE is due, s (≥ 0)."""
        if self._t0 is None:
            return 0.0
        due = self._t0 + math.ceil(self._next_state_us / self._h_us) * self._h_us * 1e-6
        return max(0.0, due - now)

    # --- public I/O ---------------------------------------------------------------------------

    def receive(self, data: bytes, now: float) -> None:
        """Advance to ``now`` (s), then process the bytes received from the host."""
        self._advance(now)
        if self._receive_setpoint(data):
            return
        for frame in self.decoder.feed(data):
            self._handle(frame)
        rejected = self.decoder.rejected_types
        while rejected:
            seq, raw_type = rejected.popleft()
            self._reply(Ack(seq, raw_type, AckStatus.BAD_TYPE))

    def tick(self, now: float) -> bytes:
        """Advance to ``now`` (s); return the encoded frames to send (replies, then the newest
        due STATE), each ``COBS(payload) + 0x00``; sequence numbers are assigned here."""
        self._advance(now)
        out = b''
        if self._replies:
            for message in self._replies:
                out += encode_frame(message, self._tx_seq)
                self._tx_seq = (self._tx_seq + 1) & 0xFFFF
            self._replies.clear()
        if self._pending_state is not None:
            out += self._state_frame(self._pending_state, self._tx_seq)
            self._tx_seq = (self._tx_seq + 1) & 0xFFFF
            self._pending_state = None
            self.counters.states_sent += 1
        return out

    @staticmethod
    def _state_frame(fields: tuple[int, ...], seq: int) -> bytes:
        """The wire frame of a STATE whose raw fields (in range by construction) are
        ``fields``: what ``encode_frame(State(...), seq)`` gives, without its per-field
        validation (one pack, one CRC, one COBS encode)."""
        head = _STATE_PAYLOAD.pack(PROTOCOL_VERSION, MessageType.STATE, seq, *fields)
        return cobs.encode(head + _CRC.pack(zlib.crc32(head))) + b'\x00'

    def force_over_current(self) -> None:
        """Trip the over-current latch now (as the firmware's comparator would)."""
        self._trip_over_current()

    def freeze_encoder(self, joint: int) -> None:
        """From the next sample, joint ``joint`` (1..6) repeats its current count."""
        self.options.freeze_encoder = joint
        self.options.freeze_at_s = 0.0
        self._frozen_counts = self._counts[joint - 1]

    def stats(self) -> dict[str, Any]:
        """JSON-friendly counters and state."""
        c = self.counters
        return {
            'mcu_time_us': self.mcu_time_us,
            'enabled': self.enabled,
            'faults': int(self.faults),
            'fault_names': [f.name for f in FaultFlags if f & self.faults],
            'frames_in': self.decoder.frames_ok,
            'crc_errors_in': self.decoder.crc_errors,
            'framing_errors_in': self.decoder.framing_errors,
            'rx_seq_dropped': self._rx_seq.dropped,
            'states_sent': c.states_sent,
            'states_replaced': c.states_replaced,
            'acks': dict(c.acks),
            'heartbeat_acks': c.heartbeat_acks,
            'setpoints_applied': c.setpoints_applied,
            'both_coils_refused': c.both_coils_refused,
            'timed_setpoints': c.timed_setpoints,
            'late_setpoints': c.late_setpoints,
            'timed_dropped': c.timed_dropped,
            'setpoints_stale': c.setpoints_stale,
            'last_setpoint_seq': self.last_setpoint_seq,
            'watchdog_trips': c.watchdog_trips,
            'last_watchdog_gap_ms': c.last_watchdog_gap_ms,
            'over_current_trips': c.over_current_trips,
            'stalls': c.stalls,
            'stalled_s': round(c.stalled_s, 3),
            'power_cycles': c.power_cycles,
        }

    # --- frame handling -----------------------------------------------------------------------

    def _reply(self, message: Message) -> None:
        self._replies.append(message)
        if isinstance(message, Ack):
            self.counters.acks[AckStatus(message.status).name] += 1
        else:
            self.counters.heartbeat_acks += 1

    def _receive_setpoint(self, data: bytes) -> bool:
        """Fast path of :meth:`receive` for the common input, exactly one whole valid
        SETPOINT or SETPOINT_AT frame with nothing buffered: decoded and checked here (COBS,
        length, CRC, version, type; what :func:`~spine_hw_bridge.protocol.decode_payload`
        checks) and counted in the decoder's ``frames_ok`` as the decoder would. Anything
        else returns False with the decoder untouched, for :meth:`FrameDecoder.feed`."""
        size = len(data) if type(data) is bytes else 0
        if size == _SETPOINT_WIRE_SIZE:
            layout, expected = _SETPOINT_PAYLOAD, MessageType.SETPOINT
        elif size == _SETPOINT_AT_WIRE_SIZE:
            layout, expected = _SETPOINT_AT_PAYLOAD, MessageType.SETPOINT_AT
        else:
            return False
        if data.find(0) != size - 1 or self.decoder.buffered:
            return False
        try:
            payload = cobs.decode(data[:-1])
        except cobs.DecodeError:
            return False
        if len(payload) != layout.size:
            return False
        version, kind, seq, *raw, crc = layout.unpack(payload)
        if (version != PROTOCOL_VERSION or kind != expected
                or zlib.crc32(payload[:-_CRC.size]) != crc):
            return False
        self.decoder.frames_ok += 1
        if not self._rx_seq.update(seq).is_new:
            self.counters.setpoints_stale += 1
        elif expected == MessageType.SETPOINT:
            self._on_setpoint(seq, tuple([value / 1000 for value in raw]))
        else:
            self._on_setpoint_at(seq, raw[0], tuple([value / 1000 for value in raw[1:]]))
        return True

    def _handle(self, frame: Frame) -> None:
        result = self._rx_seq.update(frame.seq)
        message = frame.message
        if isinstance(message, Setpoint | SetpointAt):
            if not result.is_new:
                self.counters.setpoints_stale += 1
            elif isinstance(message, SetpointAt):
                self._on_setpoint_at(frame.seq, message.release_mcu_time_us, message.currents_a)
            else:
                self._on_setpoint(frame.seq, message.currents_a)
        elif isinstance(message, Enable):
            self._rx_seq.reset()
            self._set_enabled(bool(message.enabled))
            self._reply(Ack(frame.seq, MessageType.ENABLE, AckStatus.OK))
        elif isinstance(message, Heartbeat):
            self._reply(HeartbeatAck(message.host_time_us, self.mcu_time_us))
        elif isinstance(message, Config):
            self._on_config(frame.seq, message)

    def _refused(self, seq: int, kind: MessageType, currents_a: tuple[float, ...]) -> bool:
        """§7.4 checks 2-4 of a SETPOINT or SETPOINT_AT; True (and the ACK sent) if refused."""
        if not self.enabled:
            self._reply(Ack(seq, kind, AckStatus.DISABLED))
            return True
        # round() is monotonic: the largest value decides (values are whole mA on the wire).
        if round(max(currents_a) * 1000) > round(self.config.current_limit_a * 1000):
            self._reply(Ack(seq, kind, AckStatus.LIMIT))
            return True
        for index in range(0, len(currents_a), 2):
            if currents_a[index] > 0.0 and currents_a[index + 1] > 0.0:
                # Never both coils of a module: the whole frame is refused, as for LIMIT.
                self.counters.both_coils_refused += 1
                self._reply(Ack(seq, kind, AckStatus.BOTH_COILS))
                return True
        return False

    def _apply(self, seq: int, currents_a: Sequence[float], slack_us: int) -> None:
        self.setpoints_a = list(currents_a)
        self._last_valid_us = self._steps * self._h_us
        self.watchdog_tripped = False
        self.last_setpoint_seq = seq
        self._slack_us = min(0x7FFF, max(-0x8000, slack_us))
        self.counters.setpoints_applied += 1

    def _on_setpoint(self, seq: int, currents_a: tuple[float, ...]) -> None:
        if self._refused(seq, MessageType.SETPOINT, currents_a):
            return
        if self._timed:  # a plain set-point (a stop, the stale-input zeros) acts now, alone
            self.counters.timed_dropped += len(self._timed)
            self._timed.clear()
        self._apply(seq, currents_a, 0)

    def _on_setpoint_at(self, seq: int, release_us: int, currents_a: tuple[float, ...]) -> None:
        if self._refused(seq, MessageType.SETPOINT_AT, currents_a):
            return
        self.counters.timed_setpoints += 1
        now_us = self._steps * self._h_us
        ahead = (release_us - now_us) & 0xFFFFFFFF
        if ahead == 0 or ahead >= 0x80000000:  # due or past (u32 MCU time wraps)
            self.counters.late_setpoints += int(ahead != 0)
            self._apply(seq, currents_a, ahead - (1 << 32) if ahead else 0)
            return
        timed = self._timed
        due_us = now_us + ahead
        while timed and timed[-1][0] >= due_us:  # superseded: this one is newer, due no later
            timed.pop()
            self.counters.timed_dropped += 1
        if len(timed) == TIMED_QUEUE_CAPACITY:
            timed.popleft()
            self.counters.timed_dropped += 1
        timed.append((due_us, seq, list(currents_a), ahead))

    def _release_due(self, now_us: int) -> None:
        """Apply the queued SETPOINT_ATs due by ``now_us`` (the newest of them acts)."""
        timed = self._timed
        due = None
        while timed and timed[0][0] <= now_us:
            if due is not None:
                self.counters.timed_dropped += 1  # due in the same sample: never acted
            due = timed.popleft()
        if due is not None:
            self._apply(due[1], due[2], due[3])

    def _on_config(self, seq: int, message: Config) -> None:
        if message.mcu_range_errors():
            self._reply(Ack(seq, MessageType.CONFIG, AckStatus.RANGE))
            return
        self.config = _Config(message.current_limit_a, message.pi_kp_v_per_a,
                              message.pi_ki_v_per_a_s, message.watchdog_s,
                              int(message.state_rate_hz))
        self.driver.set_gains(message.pi_kp_v_per_a, message.pi_ki_v_per_a_s)
        limit = self.config.current_limit_a
        self.setpoints_a = [min(v, limit) for v in self.setpoints_a]
        self._next_state_us = self._last_state_sample_us + 1e6 / self.config.state_rate_hz
        self._reply(Ack(seq, MessageType.CONFIG, AckStatus.OK))

    def _set_enabled(self, enabled: bool) -> None:
        self.setpoints_a = [0.0] * NUM_COILS
        self._timed.clear()
        self.driver.reset_integrators()
        self.watchdog_tripped = False
        self._over_us = 0
        if enabled:
            self.over_current = False
            self._last_valid_us = self._steps * self._h_us
        self.enabled = enabled

    def _trip_over_current(self) -> None:
        self._set_enabled(False)
        self.over_current = True
        self.counters.over_current_trips += 1

    # --- time ---------------------------------------------------------------------------------

    def _advance(self, now: float) -> None:
        """Run whole samples up to ``now`` (s)."""
        if self._t0 is None:
            self._t0 = now
            return
        h_s = self._h_us * 1e-6
        behind = now - self._t0 - self._steps * h_s
        if behind > self.options.max_catch_up_s:
            self._t0 += behind - self.options.max_catch_up_s
            self.counters.stalls += 1
            self.counters.stalled_s += behind - self.options.max_catch_up_s
        target = math.floor((now - self._t0) / h_s + 1e-9)
        while self._steps < target:
            self._sample()

    def _sample(self) -> None:
        """One firmware sample (one physics step)."""
        start_us = self._steps * self._h_us
        if self._timed:
            self._release_due(start_us)
        self._check_watchdog(start_us)
        self._check_injections(start_us * 1e-6)
        self._check_under_voltage()
        if not (self.enabled and not self.under_voltage):
            self.driver.reset_integrators()
        currents = self.driver.step(self._plant_outputs(), self._h_us * 1e-6)
        self._steps += 1
        self._currents = currents
        self._sum_currents = [total + value
                              for total, value in zip(self._sum_currents, currents, strict=True)]
        self._sum_n += 1
        self._check_over_current()
        now_us = self._steps * self._h_us
        if now_us >= self._next_state_us - 1e-6:
            self._update_encoders(now_us)
            self._emit_state()

    def _plant_outputs(self) -> NDArray[np.float64]:
        """:attr:`outputs_a` of the 10 plant coils as the array the plant steps with, rebuilt
        only when the set-points, ENABLED or UNDER_VOLTAGE changed."""
        key = (self.setpoints_a, self.enabled, self.under_voltage)
        if key != self._outputs_key:
            self._outputs = np.array(self.outputs_a[:PLANT_COILS])
            self._outputs_key = (list(self.setpoints_a), self.enabled, self.under_voltage)
        return self._outputs

    def _check_watchdog(self, now_us: int) -> None:
        if not self.enabled or self.watchdog_tripped:
            return
        if now_us - self._last_valid_us >= round(self.config.watchdog_s * 1e6):
            self.setpoints_a = [0.0] * NUM_COILS
            self.watchdog_tripped = True
            self.counters.watchdog_trips += 1
            self.counters.last_watchdog_gap_ms = (now_us - self._last_valid_us) / 1000

    def _check_injections(self, now_s: float) -> None:
        at = self.options.over_current_at_s
        if at is not None and not self._over_current_done and self.enabled and now_s >= at:
            self._over_current_done = True
            self._trip_over_current()

    def _check_under_voltage(self) -> None:
        if self._bus_voltage_v < UNDER_VOLTAGE_V:
            self.under_voltage = True
        elif self._bus_voltage_v >= UNDER_VOLTAGE_CLEAR_V:
            self.under_voltage = False

    def _check_over_current(self) -> None:
        if not self.enabled:
            self._over_us = 0
            return
        threshold = self.config.current_limit_a + OVER_CURRENT_MARGIN_A
        if max(self._currents) > threshold:  # channels 10, 11 (no coil) are 0
            self._over_us += self._h_us
            if self._over_us >= round(OVER_CURRENT_FILTER_S * 1e6):
                self._trip_over_current()
        else:
            self._over_us = 0

    # --- sensors ------------------------------------------------------------------------------

    def _next_noise(self) -> list[float]:
        if self._noise_index >= len(self._noise):
            self._noise = self._rng.standard_normal((1024, NUM_JOINTS + NUM_COILS)).tolist()
            self._noise_index = 0
        row = self._noise[self._noise_index]
        self._noise_index += 1
        return row

    def _sample_counts(self, noise: list[float] | None) -> list[int]:
        """ADC counts of the true joint angles (calibrations read at construction), with
        ``noise`` (standard normal, one per joint) scaled to ``encoder_noise_counts``."""
        angles = self.driver.true_angles_rad()
        sigma = self.options.encoder_noise_counts if noise is not None else 0.0
        sin, floor = math.sin, math.floor
        counts = []
        for j, (offset, amplitude, gain) in enumerate(self._calibrations):
            value = offset + amplitude * sin(gain * angles[j])
            if sigma > 0.0:
                value += sigma * noise[j]
            count = floor(value + 0.5)
            counts.append(0 if count < 0 else ADC_MAX if count > ADC_MAX else count)
        return counts

    def _update_encoders(self, now_us: int) -> None:
        dt_s = (now_us - self._encoder_us) * 1e-6
        self._encoder_us = now_us
        counts = self._sample_counts(self._next_noise())
        joint = self.options.freeze_encoder
        if joint is not None and self.time_s >= self.options.freeze_at_s:
            if self._frozen_counts is None:
                self._frozen_counts = self._counts[joint - 1]
            counts[joint - 1] = self._frozen_counts
        self._counts = counts
        mask = self._detector.update(counts, dt_s)
        if any(mask) or self._encoder_fault_bits:
            self.encoder_faults = [bool(b) for b in mask]
            self._encoder_fault_bits = int(FaultFlags.from_encoder_mask(mask))

    def _emit_state(self) -> None:
        n = max(1, self._sum_n)
        currents = [s / n for s in self._sum_currents] + [0.0, 0.0]
        sigma = self.options.current_noise_a
        if sigma > 0:
            noise = self._next_noise()[NUM_JOINTS:]
            currents = [c + sigma * z for c, z in zip(currents, noise, strict=True)]
        self._sum_currents = [0.0] * PLANT_COILS
        self._sum_n = 0
        if self._pending_state is not None:
            self.counters.states_replaced += 1
        now_us = self._steps * self._h_us
        # The STATE's raw wire fields (State.STRUCT), saturated to their ranges: i16 mA,
        # u16 10 mV; packed with the sequence number when the frame is sent.
        raws = [round(c * 1000) for c in currents]
        if max(raws) > 0x7FFF or min(raws) < -0x8000:
            raws = [min(0x7FFF, max(-0x8000, raw)) for raw in raws]
        self._pending_state = (
            now_us & 0xFFFFFFFF,
            *self._counts,
            *raws,
            min(0xFFFF, max(0, round(self._bus_voltage_v * 100))),
            self._fault_word(),
            self.last_setpoint_seq,
            self._slack_us,
        )
        self._last_state_sample_us = now_us
        period_us = 1e6 / self.config.state_rate_hz
        while self._next_state_us <= now_us + 1e-6:
            self._next_state_us += period_us


# --------------------------------------------------------------------------------------------
# Link faults
# --------------------------------------------------------------------------------------------


def split_frames(data: bytes) -> list[bytes]:
    """Split concatenated wire frames into frames, each ending with its ``0x00``."""
    parts = data.split(b'\x00')
    return [p + b'\x00' for p in parts[:-1] if p]


def corrupt_frame(frame: bytes, rng: random.Random) -> bytes:
    """Flip one random bit of the payload and re-encode (COBS + delimiter): the receiver sees a
    well-framed payload of the right length whose CRC fails, i.e. exactly one CRC error
    (CRC-32 detects every single-bit error)."""
    payload = bytearray(cobs.decode(frame[:-1]))
    index = rng.randrange(len(payload))
    payload[index] ^= 1 << rng.randrange(8)
    return cobs.encode(bytes(payload)) + b'\x00'


def frame_type(frame: bytes) -> int | None:
    """Message type octet of a wire frame (None if it does not COBS-decode)."""
    # Version and type are never 0, so in a well-formed frame the first COBS block holds
    # both (code byte >= 3): the type is then the frame's third byte, no decoding needed.
    if len(frame) > 3 and 3 <= frame[0] < len(frame):
        return frame[2]
    try:
        payload = cobs.decode(frame[:-1])
    except cobs.DecodeError:
        return None
    return payload[1] if len(payload) > 1 else None


class FaultInjector:
    """Outgoing link faults: drop and corrupt fractions of frames, latency with jitter.

    Args:
        drop_fraction: probability that a STATE frame is dropped (never written; its seq is
            used, so the host counts it as a gap), 0..1.
        corrupt_fraction: probability that a frame is corrupted with :func:`corrupt_frame`,
            0..1 (a frame is first considered for dropping, then for corruption).
        latency_s: delay of every outgoing frame, s, ≥ 0.
        jitter_s: uniform ± jitter on each write's delay, s, in [0, ``latency_s``]; frames
            stay in order (a write is never released before the one before it).
        all_types: apply drop/corrupt to every frame type, not only STATE (ACK and
            HEARTBEAT_ACK are spared by default so configuration handshakes still work).
        seed: seed of the fault generator.

    Counters: ``dropped``, ``corrupted``, ``frames`` (seen: the 0x00 delimiters pushed).
    """

    def __init__(self, drop_fraction: float = 0.0, corrupt_fraction: float = 0.0,
                 latency_s: float = 0.0, all_types: bool = False, seed: int = 0,
                 jitter_s: float = 0.0) -> None:
        for name, value in (('drop_fraction', drop_fraction),
                            ('corrupt_fraction', corrupt_fraction)):
            if not 0.0 <= value <= 1.0:
                raise ValueError(f'{name}: {value} outside 0..1')
        if latency_s < 0:
            raise ValueError(f'latency_s: {latency_s} s must be >= 0')
        if not 0.0 <= jitter_s <= latency_s:
            raise ValueError(f'jitter_s: {jitter_s} s must be in [0, latency_s = {latency_s}]')
        self.drop_fraction = drop_fraction
        self.corrupt_fraction = corrupt_fraction
        self.latency_s = latency_s
        self.jitter_s = jitter_s
        self._last_due = -math.inf
        self.all_types = all_types
        self._rng = random.Random(seed)
        self._queue: deque[tuple[float, bytes]] = deque()
        self.dropped = 0
        self.corrupted = 0
        self.frames = 0

    def push(self, data: bytes, now: float) -> None:
        """Queue the frames of ``data`` (sent at ``now``, s) through the faults."""
        due = now + self.latency_s
        if self.jitter_s:
            due = max(due + self._rng.uniform(-self.jitter_s, self.jitter_s), self._last_due)
            self._last_due = due
        if not (self.drop_fraction or self.corrupt_fraction):  # delay only: no per-frame work
            self.frames += data.count(0)
            self._queue.append((due, data))
            return
        for frame in split_frames(data):
            self.frames += 1
            eligible = self.all_types or frame_type(frame) == MessageType.STATE
            if eligible and self.drop_fraction and self._rng.random() < self.drop_fraction:
                self.dropped += 1
                continue
            if eligible and self.corrupt_fraction and self._rng.random() < self.corrupt_fraction:
                frame = corrupt_frame(frame, self._rng)
                self.corrupted += 1
            self._queue.append((due, frame))

    def pop_due(self, now: float) -> bytes:
        """Frames whose latency has elapsed at ``now`` (s), concatenated."""
        out = []
        while self._queue and self._queue[0][0] <= now:
            out.append(self._queue.popleft()[1])
        return b''.join(out)

    def next_due(self) -> float | None:
        """Release time of the oldest queued frame, s, or None."""
        return self._queue[0][0] if self._queue else None

    def clear(self) -> int:
        """Drop every queued frame (disconnect); return how many."""
        n = len(self._queue)
        self._queue.clear()
        return n


class UartWire:
    """The time a UART at ``baud`` (8N1, 10 bit times per octet) takes to carry the bytes.

    A pty or a TCP socket moves bytes as fast as the processes run; a real serial line does
    not. One :class:`UartWire` per direction delays each chunk until its last bit would have
    arrived: a chunk handed over at ``now`` starts when the wire is free (``max(now,
    free_at)``) and is delivered ``10·len/baud`` later. Transmit side only (the firmware's
    STATE stream): a STATE still waiting for the wire when a newer STATE arrives is replaced
    by it, the firmware's §7.10 rule (``replaced``), so a stream faster than the wire
    degrades to the wire's rate instead of building a backlog.

    Args:
        baud: line rate, baud (> 0).
        replace_states: apply the replacement rule (the MCU → host direction).
    """

    BITS_PER_OCTET = 10

    def __init__(self, baud: float, replace_states: bool = False) -> None:
        if not (math.isfinite(baud) and baud > 0):
            raise ValueError(f'baud: must be > 0, got {baud}')
        self.baud = float(baud)
        self.replace_states = replace_states
        self._queue: deque[list[Any]] = deque()  # [start_s, due_s, bytes, is_state]
        self._free_at = 0.0
        self.replaced = 0
        self.octets = 0

    def octet_time_s(self, n: int) -> float:
        """Time on the wire of ``n`` octets, s."""
        return n * self.BITS_PER_OCTET / self.baud

    def push(self, data: bytes, now: float) -> None:
        """Hand ``data`` to the wire at ``now`` (s)."""
        chunks = split_frames(data) if self.replace_states else [data]
        for chunk in chunks:
            if not chunk:
                continue
            is_state = self.replace_states and frame_type(chunk) == MessageType.STATE
            if is_state and self._replace_waiting_state(chunk, now):
                continue
            start = max(now, self._free_at)
            self._free_at = start + self.octet_time_s(len(chunk))
            self._queue.append([start, self._free_at, chunk, is_state])
            self.octets += len(chunk)

    def _replace_waiting_state(self, frame: bytes, now: float) -> bool:
        for entry in reversed(self._queue):
            if entry[3] and entry[0] > now and len(entry[2]) == len(frame):
                entry[2] = frame
                self.replaced += 1
                return True
        return False

    def pop_due(self, now: float) -> bytes:
        """Bytes fully across the wire at ``now`` (s), concatenated."""
        out = []
        while self._queue and self._queue[0][1] <= now:
            out.append(self._queue.popleft()[2])
        return b''.join(out)

    def next_due(self) -> float | None:
        """Delivery time of the oldest chunk on the wire, s, or None."""
        return self._queue[0][1] if self._queue else None

    def clear(self) -> int:
        """Drop everything on the wire (disconnect); return how many chunks."""
        n = len(self._queue)
        self._queue.clear()
        self._free_at = 0.0
        return n


# --------------------------------------------------------------------------------------------
# Transports
# --------------------------------------------------------------------------------------------


class _TxBuffer:
    """Unwritten outgoing bytes, bounded: when over :data:`TX_BUFFER_LIMIT`, whole frames are
    dropped from the front (``overflow_frames``)."""

    def __init__(self) -> None:
        self.data = bytearray()
        self.overflow_frames = 0

    def add(self, data: bytes) -> None:
        self.data += data
        while len(self.data) > TX_BUFFER_LIMIT:
            end = self.data.find(0)
            self.overflow_frames += 1
            del self.data[:end + 1 if end >= 0 else len(self.data)]

    def clear(self) -> None:
        self.data.clear()


def _unread_bytes(fd: int) -> int:
    """Bytes waiting to be read on terminal ``fd`` (``TIOCINQ``)."""
    return struct.unpack('i', fcntl.ioctl(fd, termios.TIOCINQ, b'\0' * 4))[0]


class PtyTransport:
    """A pseudo-terminal: the emulator holds the master, a client opens the slave path.

    The slave is set to raw mode and closed again, so a read of the master returns EIO while
    no client has the slave open (``connected`` False: output is discarded, nothing piles up
    for a later client). When a client appears a lone 0x00 is sent first (§2).

    Args:
        link: optional symlink path pointed at the slave (replaced atomically; removed at
            close).
    """

    def __init__(self, link: str | None = None) -> None:
        self.link = link
        self.master: int | None = None
        self.path = ''
        self.connected = False
        self.connections = 0
        self.tx = _TxBuffer()

    @property
    def address(self) -> str:
        return self.path

    def open(self) -> None:
        master, slave = os.openpty()
        tty.setraw(slave)
        self.path = os.ttyname(slave)
        os.close(slave)
        flags = fcntl.fcntl(master, fcntl.F_GETFL)
        fcntl.fcntl(master, fcntl.F_SETFL, flags | os.O_NONBLOCK)
        self.master = master
        self.connected = False
        if self.link:
            tmp = f'{self.link}.tmp{os.getpid()}'
            if os.path.lexists(tmp):
                os.unlink(tmp)
            os.symlink(self.path, tmp)
            os.replace(tmp, self.link)

    def read_fds(self) -> list[int]:
        """Descriptors to wait on (none while disconnected: a hung-up master is always
        readable)."""
        return [self.master] if self.master is not None and self.connected else []

    def read(self) -> bytes:
        """Non-blocking read; updates ``connected``."""
        if self.master is None:
            return b''
        try:
            data = os.read(self.master, 4096)
        except BlockingIOError:
            data = b''
        except OSError as error:
            if error.errno != errno.EIO:
                raise
            self._set_connected(False)
            return b''
        self._set_connected(True)
        return data

    def _set_connected(self, connected: bool) -> None:
        if connected and not self.connected:
            self.connections += 1
            self.tx.clear()
            self.tx.add(b'\x00')
        elif not connected:
            self.tx.clear()
        self.connected = connected

    def write(self, data: bytes) -> None:
        """Queue and write as much as the pty takes now."""
        if self.master is None or not self.connected:
            return
        self.tx.add(data)
        try:
            written = os.write(self.master, bytes(self.tx.data))
        except BlockingIOError:
            return
        except OSError as error:
            if error.errno != errno.EIO:
                raise
            self._set_connected(False)
            return
        del self.tx.data[:written]

    def flush(self, deadline: float) -> None:
        """Write what is queued and wait until the client has read it all (or has gone), at
        most until ``deadline`` (monotonic s)."""
        if self.master is None or not self.connected:
            return
        try:
            slave = os.open(self.path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        except OSError:
            return
        try:
            while time.monotonic() < deadline:
                self.read()  # keeps the client's writes flowing; notices a hang-up
                self.write(b'')
                if not self.connected or (not self.tx.data and _unread_bytes(slave) == 0):
                    return
                time.sleep(0.002)
        finally:
            os.close(slave)

    def close(self) -> None:
        if self.master is not None:
            os.close(self.master)
            self.master = None
        self.connected = False
        if self.link and os.path.islink(self.link):
            os.unlink(self.link)


class TcpTransport:
    """TCP server on 127.0.0.1:``port`` (pyserial ``socket://127.0.0.1:PORT``), one client at a
    time: a second client is accepted and closed at once.

    Args:
        port: TCP port (0 = any free port; see ``port`` after :meth:`open`).
    """

    def __init__(self, port: int) -> None:
        self.port = port
        self.server: socket.socket | None = None
        self.client: socket.socket | None = None
        self.connections = 0
        self.rejected = 0
        self.tx = _TxBuffer()

    @property
    def address(self) -> str:
        return f'tcp://127.0.0.1:{self.port}'

    @property
    def connected(self) -> bool:
        return self.client is not None

    def open(self) -> None:
        server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        server.bind(('127.0.0.1', self.port))
        server.listen(1)
        server.setblocking(False)
        self.port = server.getsockname()[1]
        self.server = server

    def read_fds(self) -> list[int]:
        fds = [self.server.fileno()] if self.server is not None else []
        return fds + ([self.client.fileno()] if self.client is not None else [])

    def _accept(self) -> None:
        if self.server is None:
            return
        while True:
            try:
                conn, _ = self.server.accept()
            except (BlockingIOError, InterruptedError):
                return
            if self.client is not None:
                conn.close()
                self.rejected += 1
                continue
            conn.setblocking(False)
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self.client = conn
            self.connections += 1
            self.tx.clear()
            self.tx.add(b'\x00')

    def read(self) -> bytes:
        self._accept()
        if self.client is None:
            return b''
        try:
            data = self.client.recv(4096)
        except BlockingIOError:
            return b''
        except OSError:
            data = b''
        if not data:
            self._drop_client()
        return data

    def _drop_client(self) -> None:
        if self.client is not None:
            self.client.close()
            self.client = None
        self.tx.clear()

    def write(self, data: bytes) -> None:
        if self.client is None:
            return
        self.tx.add(data)
        try:
            sent = self.client.send(bytes(self.tx.data))
        except BlockingIOError:
            return
        except OSError:
            self._drop_client()
            return
        del self.tx.data[:sent]

    def flush(self, deadline: float) -> None:
        """Write what is queued (the kernel delivers what it accepted after the close), at
        most until ``deadline`` (monotonic s)."""
        while self.client is not None and self.tx.data and time.monotonic() < deadline:
            self.write(b'')
            time.sleep(0.002)

    def close(self) -> None:
        self._drop_client()
        if self.server is not None:
            self.server.close()
            self.server = None


# --------------------------------------------------------------------------------------------
# Real-time runner
# --------------------------------------------------------------------------------------------


class EmulatorRunner:
    """Steady-clock loop: wait (select on the port) until the next STATE is due, a frame
    arrives, a delayed frame is released or a scheduled event; then read, run the firmware to
    ``time.monotonic()``, apply link faults and write.

    Args:
        firmware: the firmware.
        transport: a :class:`PtyTransport` or :class:`TcpTransport` (not yet opened).
        injector: outgoing link faults.
        disconnect_after_s: close the port at this time after start, s (None = never).
        reconnect_after_s: reopen this long after the disconnect, s (None = exit instead).
        duration_s: stop after this long, s (None = until a signal).
        stats_file: JSON file written every :data:`STATS_PERIOD_S` and at exit.
        baud: emulate a UART at this rate in both directions (:class:`UartWire`); ``None``
            moves bytes at pty/socket speed.
        time_scale: MCU seconds per wall second, in [:data:`MIN_TIME_SCALE`, 1] (1 = real
            time). Below 1 the firmware, and with it the spine, runs in slow motion: every
            MCU time (STATE rate, watchdog, current loops, physics) is stretched on the wall
            clock by ``1 / time_scale``, so a host's wall-clock latency is that much shorter
            in MCU time. The link (wire time, ``--latency-ms``, disconnect schedule) stays on
            the wall clock.
    """

    def __init__(self, firmware: McuFirmware, transport: PtyTransport | TcpTransport,
                 injector: FaultInjector, disconnect_after_s: float | None = None,
                 reconnect_after_s: float | None = None, duration_s: float | None = None,
                 stats_file: str | None = None, baud: float | None = None,
                 time_scale: float = 1.0) -> None:
        if not MIN_TIME_SCALE <= time_scale <= 1.0:
            raise ValueError(f'time_scale: {time_scale!r} is outside [{MIN_TIME_SCALE}, 1]')
        self.firmware = firmware
        self.time_scale = float(time_scale)
        self.baud = baud
        self.tx_wire = UartWire(baud, replace_states=True) if baud else None
        self.rx_wire = UartWire(baud) if baud else None
        self.transport = transport
        self.injector = injector
        self.disconnect_after_s = disconnect_after_s
        self.reconnect_after_s = reconnect_after_s
        self.duration_s = duration_s
        self.stats_file = stats_file
        self.stop_requested = False
        self.port_open = False
        self._frames_out: Counter[int | None] = Counter()
        self._readable = True
        self.bytes_out = 0
        self.frames_discarded = 0
        self.corruptions_written = 0
        self.disconnects = 0
        self._start = 0.0

    @property
    def frames_out(self) -> Counter[str]:
        """Frames written to the port, by message type name."""
        return Counter({_type_name(kind): count for kind, count in self._frames_out.items()})

    def request_stop(self, *_: Any) -> None:
        """Signal handler: finish the current iteration and exit."""
        self.stop_requested = True

    def _open(self) -> None:
        self.transport.open()
        self.port_open = True
        print(f'{LISTEN_PREFIX}{self.transport.address}', flush=True)

    def _close(self) -> None:
        self.transport.close()
        self.port_open = False
        self.frames_discarded += self.injector.clear()
        for wire in (self.tx_wire, self.rx_wire):
            if wire is not None:
                wire.clear()

    def run(self) -> None:
        """Run until a signal, ``duration_s`` or a final disconnect."""
        self._start = time.monotonic()
        self._open()
        next_stats = self._start
        reconnect_at: float | None = None
        try:
            while not self.stop_requested:
                now = time.monotonic()
                elapsed = now - self._start
                if self.duration_s is not None and elapsed >= self.duration_s:
                    break
                if self._disconnect_due(elapsed):
                    self._disconnect()
                    if self.reconnect_after_s is None:
                        break
                    reconnect_at = now + self.reconnect_after_s
                if reconnect_at is not None and now >= reconnect_at:
                    reconnect_at = None
                    self._open()
                self._iterate(now)
                if self.stats_file and now >= next_stats:
                    self.write_stats()
                    next_stats = now + STATS_PERIOD_S
                self._wait(next_stats, reconnect_at)
            if self.port_open:
                self._drain()
        finally:
            if self.port_open:
                self._close()
            if self.stats_file:
                self.write_stats()

    def mcu_clock(self, wall_s: float) -> float:
        """The firmware's clock at wall time ``wall_s`` (monotonic s): slowed by
        ``time_scale`` from the start of :meth:`run`."""
        return self._start + (wall_s - self._start) * self.time_scale

    def _disconnect_due(self, elapsed: float) -> bool:
        due = self.disconnect_after_s is not None and elapsed >= self.disconnect_after_s
        return due and self.disconnects == 0

    def _disconnect(self) -> None:
        self.disconnects += 1
        self._close()
        self.firmware.power_cycle()
        print('mcu_emulator: disconnected', flush=True)

    def _iterate(self, now: float) -> None:
        # Read when select() saw input; without a client, poll (the read notices one).
        poll = self.port_open and (self._readable or not self.transport.connected)
        data = self.transport.read() if poll else b''
        if self.rx_wire is not None:
            if data:
                self.rx_wire.push(data, now)
            data = self.rx_wire.pop_due(now)
        if data:
            self.firmware.receive(data, self.mcu_clock(now))
        out = self.firmware.tick(self.mcu_clock(now))
        if out and not (self.port_open and self.transport.connected):
            self.frames_discarded += out.count(0)
            out = b''
        if out:
            before = self.injector.corrupted
            self.injector.push(out, now)
            self.corruptions_written += self.injector.corrupted - before
        self._write_due(now)

    def _write_due(self, now: float) -> None:
        """Move the frames due by ``now`` through the link faults and the wire to the port."""
        due = self.injector.pop_due(now)
        if self.tx_wire is not None:
            if due:
                self.tx_wire.push(due, now)
            due = self.tx_wire.pop_due(now)
        if due and self.port_open:
            for frame in split_frames(due):
                self._frames_out[frame_type(frame)] += 1
            self.bytes_out += len(due)
            self.transport.write(due)

    def _drain(self) -> None:
        """Normal exit: no more STATEs; write the frames still queued as they come due and
        let the client read them (at most :data:`STOP_DRAIN_S`)."""
        deadline = time.monotonic() + STOP_DRAIN_S
        while True:
            now = time.monotonic()
            self._write_due(now)
            pending = [release for queue in (self.injector, self.tx_wire) if queue is not None
                       and (release := queue.next_due()) is not None]
            if not pending or now >= deadline:
                break
            time.sleep(max(0.0002, min(min(pending), deadline) - now))
        self.transport.flush(deadline)

    def _wait(self, next_stats: float, reconnect_at: float | None) -> None:
        now = time.monotonic()
        deadlines = [now + self.firmware.seconds_until_next_state(self.mcu_clock(now))
                     / self.time_scale]
        if self.stats_file:
            deadlines.append(next_stats)
        if reconnect_at is not None:
            deadlines.append(reconnect_at)
        for queue in (self.injector, self.tx_wire, self.rx_wire):
            release = queue.next_due() if queue is not None else None
            if release is not None:
                deadlines.append(release)
        if self.disconnect_after_s is not None and self.disconnects == 0:
            deadlines.append(self._start + self.disconnect_after_s)
        timeout = min(deadlines) - now
        fds = self.transport.read_fds() if self.port_open else []
        if self.port_open and not self.transport.connected:
            timeout = min(timeout, 0.005)  # poll for a client (a pty has no accept event)
        timeout = max(0.0002, min(timeout, 0.05))
        if fds:
            self._readable = bool(select.select(fds, [], [], timeout)[0])
        else:
            self._readable = False
            time.sleep(timeout)

    def stats(self) -> dict[str, Any]:
        """All counters: firmware, link faults, transport."""
        transport = self.transport
        out = {
            'uptime_s': round(time.monotonic() - self._start, 3),
            'address': transport.address,
            'connected': bool(self.port_open and transport.connected),
            'connections': transport.connections,
            'disconnects': self.disconnects,
            'frames_out': sum(self.frames_out.values()),
            'frames_out_by_type': dict(self.frames_out),
            'bytes_out': self.bytes_out,
            'frames_discarded_no_client': self.frames_discarded,
            'tx_overflow_frames': transport.tx.overflow_frames,
            'injected_drops': self.injector.dropped,
            'injected_corruptions': self.corruptions_written,
            'baud': self.baud,
            'wire_states_replaced': self.tx_wire.replaced if self.tx_wire else 0,
            'time_scale': self.time_scale,
        }
        out.update(self.firmware.stats())
        return out

    def write_stats(self) -> None:
        """Write :meth:`stats` to ``stats_file`` atomically."""
        if not self.stats_file:
            return
        path = Path(self.stats_file)
        tmp = path.with_name(path.name + '.tmp')
        tmp.write_text(json.dumps(self.stats(), indent=1, sort_keys=True) + '\n')
        os.replace(tmp, path)


def _type_name(kind: int | None) -> str:
    try:
        return MessageType(kind).name if kind is not None else 'INVALID'
    except ValueError:
        return f'0x{kind:02X}'


# --------------------------------------------------------------------------------------------
# Command line
# --------------------------------------------------------------------------------------------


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


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``mcu_emulator``; returns the exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.reconnect_after is not None and args.disconnect_after is None:
        parser.error('--reconnect-after needs --disconnect-after')
    if args.link and args.tcp is not None:
        parser.error('--link applies to --pty only')
    if args.jitter_ms > args.latency_ms:
        parser.error(f'--jitter-ms {args.jitter_ms:g} exceeds --latency-ms {args.latency_ms:g}')
    try:
        runner = _build(args)
    except (OSError, ValueError) as error:
        print(f'mcu_emulator: {error}', file=sys.stderr)
        return 2
    signal.signal(signal.SIGINT, runner.request_stop)
    signal.signal(signal.SIGTERM, runner.request_stop)
    if args.realtime:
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
    sys.exit(main())
