"""Constants shared by the emulator's parts: plant size, defaults, timing, fault bits.

Part of :mod:`spine_hw_bridge.mcu_emulator` (its docstring describes the whole emulator)."""

from __future__ import annotations

from spine_control.core.params import N_COILS, N_JOINTS
from spine_hw_bridge.protocol import FaultFlags

PLANT_COILS = N_COILS
"""Coils the plant models (modules 1..5); wire channels 10 and 11 (module 6) have none."""

PLANT_JOINTS = N_JOINTS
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

TX_BUFFER_LIMIT = 65536
"""Largest backlog of unwritten bytes a transport keeps; older whole frames are dropped, B."""

LISTEN_PREFIX = 'mcu_emulator: listening on '
"""First line on stdout, followed by the pty path or ``tcp://127.0.0.1:PORT``."""

TIMED_QUEUE_CAPACITY = 64
"""SETPOINT_ATs the firmware holds until their release time (the oldest dropped beyond)."""

_OVER_CURRENT_BIT = int(FaultFlags.OVER_CURRENT)
_WATCHDOG_BIT = int(FaultFlags.WATCHDOG)
_UNDER_VOLTAGE_BIT = int(FaultFlags.UNDER_VOLTAGE)
_ENABLED_BIT = int(FaultFlags.ENABLED)
