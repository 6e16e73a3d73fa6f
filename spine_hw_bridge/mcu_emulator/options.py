"""What the emulated firmware is set up with (:class:`FirmwareOptions`, emulation options
that are not part of the protocol) and what it counts (:class:`FirmwareCounters`).

Part of :mod:`spine_hw_bridge.mcu_emulator` (its docstring describes the whole emulator)."""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field

from spine_hw_bridge.mcu_emulator.settings import (
    DEFAULT_BUS_VOLTAGE_V,
    DEFAULT_ENCODER_NOISE_COUNTS,
    MAX_CATCH_UP_S,
)
from spine_hw_bridge.protocol import NUM_JOINTS, EncoderCalibration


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
        fast_receive: decode a lone whole SETPOINT/SETPOINT_AT frame without the
            ``FrameDecoder`` (:func:`~spine_hw_bridge.mcu_emulator.fast_wire.decode_setpoint_frame`;
            identical results); False sends every input through the decoder.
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
    fast_receive: bool = True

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
    SETPOINT, or by a full queue
    (:data:`~spine_hw_bridge.mcu_emulator.settings.TIMED_QUEUE_CAPACITY`)."""
    watchdog_trips: int = 0
    last_watchdog_gap_ms: float | None = None
    """MCU time from the last valid SETPOINT to the last watchdog trip, ms."""
    over_current_trips: int = 0
    stalls: int = 0
    stalled_s: float = 0.0
    power_cycles: int = 0
