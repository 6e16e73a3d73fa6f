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
wire fields and is packed with one struct call when sent (:func:`~.fast_wire.state_frame`,
byte-equal to ``protocol.encode_frame``, tested); a lone whole SETPOINT frame is decoded by
:func:`~.fast_wire.decode_setpoint_frame` (anything else goes through the protocol's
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

The package's modules follow the firmware's parts: :mod:`~.settings` (shared constants),
:mod:`~.plant_access` (the plant behind :class:`PlantDriver`), :mod:`~.firmware`,
:mod:`~.link_faults` (fault injection and the UART wire), :mod:`~.transports` (pty, TCP),
:mod:`~.runner` (the real-time loop), :mod:`~.cli` (the executable, process priority,
calibration files).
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
