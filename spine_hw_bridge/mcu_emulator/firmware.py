"""The emulated firmware: watchdog, current loops and physics per sample, faults, STATE
streaming, the SETPOINT_AT queue.

Part of :mod:`spine_hw_bridge.mcu_emulator` (its docstring describes the whole emulator)."""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from spine_hw_bridge.mcu_emulator.fast_wire import decode_setpoint_frame, state_frame
from spine_hw_bridge.mcu_emulator.options import FirmwareCounters, FirmwareOptions
from spine_hw_bridge.mcu_emulator.plant_access import PlantDriver, make_default_plant
from spine_hw_bridge.mcu_emulator.settings import (
    _ENABLED_BIT,
    _OVER_CURRENT_BIT,
    _UNDER_VOLTAGE_BIT,
    _WATCHDOG_BIT,
    PLANT_COILS,
    TIMED_QUEUE_CAPACITY,
)
from spine_hw_bridge.protocol import (
    ADC_MAX,
    ENCODER_FROZEN_TIME_S,
    ENCODER_RAIL_TIME_S,
    HOST_TO_MCU,
    NUM_COILS,
    NUM_JOINTS,
    OVER_CURRENT_FILTER_S,
    OVER_CURRENT_MARGIN_A,
    UNDER_VOLTAGE_CLEAR_V,
    UNDER_VOLTAGE_V,
    Ack,
    AckStatus,
    Config,
    Enable,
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
    encode_frame,
)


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
        self.config = Config()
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
        if self.options.fast_receive and self._receive_setpoint(data):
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
            out += state_frame(self._pending_state, self._tx_seq)
            self._tx_seq = (self._tx_seq + 1) & 0xFFFF
            self._pending_state = None
            self.counters.states_sent += 1
        return out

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
        SETPOINT or SETPOINT_AT frame with nothing buffered (:func:`decode_setpoint_frame`),
        counted in the decoder's ``frames_ok`` as the decoder would. Anything else returns
        False with the decoder untouched, for :meth:`FrameDecoder.feed`."""
        decoded = None if self.decoder.buffered else decode_setpoint_frame(data)
        if decoded is None:
            return False
        kind, seq, raw = decoded
        self.decoder.frames_ok += 1
        if not self._rx_seq.update(seq).is_new:
            self.counters.setpoints_stale += 1
        elif kind == MessageType.SETPOINT:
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
        self.config = Config(message.current_limit_a, message.pi_kp_v_per_a,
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
