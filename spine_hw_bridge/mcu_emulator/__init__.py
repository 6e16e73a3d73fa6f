"""``mcu_emulator``: a Python stand-in for the F28379D firmware, backed by the simulated spine.

It speaks wire protocol v1 (``docs/wire_protocol.md``) on a pseudo-terminal or a TCP port, so
the ``hw_bridge`` node and the whole graph can run through the real serial path without
hardware. Plain Python (no rclpy). :class:`McuFirmware` is the firmware logic of §7 of the
protocol document, transport-free and clock-injectable (``now`` in seconds of any monotonic
clock; MCU time in µs from the first call); :class:`FaultInjector` the link faults;
:class:`PtyTransport`, :class:`TcpTransport` and :class:`EmulatorRunner` the real-time loop
of the executable. docs/mcu_emulator.md describes the structure, the firmware timing model,
catching up, slow motion, the approximations, the hot path and disconnect/reconnect.
"""

from __future__ import annotations

from spine_control.core.time_scale import MIN_TIME_SCALE
from spine_hw_bridge.mcu_emulator.cli import build_parser, load_calibrations, main, raise_priority
from spine_hw_bridge.mcu_emulator.firmware import McuFirmware
from spine_hw_bridge.mcu_emulator.link_faults import (
    FaultInjector,
    UartWire,
    corrupt_frame,
    frame_type,
    split_frames,
)
from spine_hw_bridge.mcu_emulator.options import FirmwareCounters, FirmwareOptions
from spine_hw_bridge.mcu_emulator.plant_access import PlantDriver, make_default_plant
from spine_hw_bridge.mcu_emulator.runner import EmulatorRunner
from spine_hw_bridge.mcu_emulator.settings import (
    DEFAULT_BUS_VOLTAGE_V,
    DEFAULT_ENCODER_NOISE_COUNTS,
    LISTEN_PREFIX,
    MAX_CATCH_UP_S,
    PLANT_COILS,
    PLANT_JOINTS,
    STATS_PERIOD_S,
    STOP_DRAIN_S,
    TIMED_QUEUE_CAPACITY,
    TX_BUFFER_LIMIT,
)
from spine_hw_bridge.mcu_emulator.transports import PtyTransport, TcpTransport

__all__ = [
    'DEFAULT_BUS_VOLTAGE_V',
    'DEFAULT_ENCODER_NOISE_COUNTS',
    'LISTEN_PREFIX',
    'MAX_CATCH_UP_S',
    'MIN_TIME_SCALE',
    'PLANT_COILS',
    'PLANT_JOINTS',
    'STATS_PERIOD_S',
    'STOP_DRAIN_S',
    'TIMED_QUEUE_CAPACITY',
    'TX_BUFFER_LIMIT',
    'EmulatorRunner',
    'FaultInjector',
    'FirmwareCounters',
    'FirmwareOptions',
    'McuFirmware',
    'PlantDriver',
    'PtyTransport',
    'TcpTransport',
    'UartWire',
    'build_parser',
    'corrupt_frame',
    'frame_type',
    'load_calibrations',
    'main',
    'make_default_plant',
    'raise_priority',
    'split_frames',
]
