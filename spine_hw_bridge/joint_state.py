"""The ``joint_states`` the bridge publishes, ROS-free: joint angles from encoder counts,
efforts from the measured coil currents, each STATE's serialized outputs
(:class:`StateOutput`), and the memory of the published stamps' MCU times that times the
commands answering them."""

from __future__ import annotations

import collections
from collections.abc import Callable, Sequence

from spine_control.core.cdr import Float64MultiArrayCodec, JointStateCodec
from spine_control.core.params import N_COILS, N_JOINTS
from spine_control.core.stamps import NS_PER_S
from spine_hw_bridge.bridge_status import BridgeStatus
from spine_hw_bridge.protocol import EncoderCalibration, State
from spine_hw_bridge.timing import LoopLatency

STAMP_MEMORY = 512
"""Published states whose MCU time the bridge remembers, to time the commands answering them."""

CoilTorque = Callable[[float, float], float]
"""Torque of one coil at a joint angle (rad) and coil current (A), N·m."""

Velocity = Callable[[int, Sequence[float]], list[float]]
"""A velocity filter's update: MCU time (µs) and joint angles (rad) → velocities (rad/s)."""


def joint_positions(calibrations: Sequence[EncoderCalibration],
                    counts: Sequence[int]) -> list[float]:
    """Angles of joints 1..5 from their encoder counts (channel 6 is not a joint), rad."""
    return [calibrations[j].to_angle(counts[j]) for j in range(N_JOINTS)]


def coil_efforts(coil_torques: tuple[CoilTorque, CoilTorque], position: Sequence[float],
                 currents: Sequence[float]) -> list[float]:
    """Net coil torque per joint ``tau1(θ, i₁) + tau2(θ, i₂)``, N·m, from the measured
    currents (A, COIL_LAYOUT order; negative readings count as 0 A)."""
    tau1, tau2 = coil_torques
    return [tau1(theta, max(currents[2 * j], 0.0)) + tau2(theta, max(currents[2 * j + 1], 0.0))
            for j, theta in enumerate(position)]


class StateTimes:
    """The MCU time of the last :data:`STAMP_MEMORY` published states, by their stamp.

    One thread appends (the reader) while another looks up (the executor)."""

    def __init__(self, maxlen: int = STAMP_MEMORY) -> None:
        self._times: collections.deque[tuple[int, int]] = collections.deque(maxlen=maxlen)

    def append(self, stamp_ns: int, mcu_time_us: int) -> None:
        """Remember a published state: its ``joint_states`` stamp, ns, and MCU time, µs."""
        self._times.append((stamp_ns, mcu_time_us))

    def mcu_time(self, stamp_ns: int) -> int | None:
        """MCU time (µs) of the published state stamped ``stamp_ns``, or None if it is not
        among the remembered ones (the reader thread appends meanwhile)."""
        times = self._times
        # By index, not by iterating: the reader thread appends meanwhile (an iterator would
        # raise); the deque never shrinks, so every index up to the length read here exists.
        for back in range(1, len(times) + 1):
            stamp, mcu_us = times[-back]
            if stamp == stamp_ns:
                return mcu_us
            if stamp < stamp_ns:
                return None
        return None


class StateOutput:
    """Each STATE's outputs (on the link's reader thread): ``joint_states`` (joints 1..5:
    angle rad, velocity rad/s, effort N·m or none) and ``coil_currents`` (modules 1..5, A)
    serialized and handed to the publish callables; the stamp remembered with its MCU time,
    the latency sample taken and the MCU status noted.

    Args:
        status: takes the MCU status of each STATE.
        latency: takes the ``last_setpoint_seq`` of each STATE.
        state_times: remembers each published stamp's MCU time.
        velocity: the velocity filter's update.
        publish_state: publishes a serialized ``joint_states``.
        publish_currents: publishes a serialized ``coil_currents``.
        joint_names: ``joint_states`` names; coil_labels: ``coil_currents`` labels.
        calibrations: the joints' encoder calibrations.

    Attributes:
        calibrations: as given; replace it to apply new ones.
    """

    def __init__(self, status: BridgeStatus, latency: LoopLatency, state_times: StateTimes,
                 velocity: Velocity, publish_state: Callable[[bytes], None],
                 publish_currents: Callable[[bytes], None], joint_names: Sequence[str],
                 coil_labels: Sequence[str],
                 calibrations: Sequence[EncoderCalibration]) -> None:
        self.calibrations = calibrations
        self._status = status
        self._latency = latency
        self._state_times = state_times
        self._velocity = velocity
        self._publish_state = publish_state
        self._publish_currents = publish_currents
        self._joint_names = tuple(joint_names)
        self._coil_torques: tuple[CoilTorque, CoilTorque] | None = None
        self._state_codec = JointStateCodec(self._joint_names, velocity=True, effort=True)
        self._currents_codec = Float64MultiArrayCodec.labelled(tuple(coil_labels))

    def set_coil_torques(self, coil_torques: tuple[CoilTorque, CoilTorque] | None) -> None:
        """The coils' torques for the efforts; None: ``joint_states`` without effort."""
        self._coil_torques = coil_torques
        self._state_codec = JointStateCodec(self._joint_names, velocity=True,
                                            effort=coil_torques is not None)

    def publish(self, state: State, stamp_ns: int) -> list[str] | None:
        """Publish the outputs of ``state`` stamped ``stamp_ns`` (ns); returns
        :meth:`BridgeStatus.mcu_state` (None: the fault word is unchanged)."""
        position = joint_positions(self.calibrations, state.encoder_counts)
        velocity = self._velocity(state.mcu_time_us, position)
        currents = state.coil_currents_a[:N_COILS]
        effort = ([] if self._coil_torques is None
                  else coil_efforts(self._coil_torques, position, currents))
        sec, nanosec = divmod(stamp_ns, NS_PER_S)
        self._publish_state(self._state_codec.encode(sec, nanosec, position, velocity, effort))
        self._publish_currents(self._currents_codec.encode(currents))
        self._state_times.append(stamp_ns, state.mcu_time_us)
        self._latency.applied(state.last_setpoint_seq, stamp_ns, state.setpoint_slack_us)
        return self._status.mcu_state(state)
