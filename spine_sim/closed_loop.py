"""The control loop without ROS: the core controller and allocator on the MuJoCo plant with a
modelled loop latency (``tools/latency_study.py``, the tests, ``docs/control.md``).

Each loop period the plant is sampled (encoder model); the joint controller computes a
torque command from that sample exactly as the ``joint_controller`` node does (the shipped
``config/spine.yaml`` parameters unless overridden: Eq. 7 with the exact-model feed-forward
and, when ``delay_compensation`` is on, the observer and prediction of
:mod:`spine_control.core.prediction`); the allocator turns it into coil currents (Eq. 6 at
the command's angle). The command then *arrives* ``latency`` (± uniform jitter, never before
one period, in order) after its state, and the plant applies the newest arrived command from
its next step on, as ``sim_plant`` in paced mode does. Latency 0 is lockstep: the command
acts from its own state's time. The controller compensates the latency the plant measures
(``loop_latency``: the 90th percentile of the last second's state → application latencies,
refreshed every 0.1 s), unless ``latency_s`` is set.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import yaml
from numpy.typing import NDArray

from spine_control.core.actuator import TorqueMap, default_torque_map, scalar_unit_current_torques
from spine_control.core.allocation import allocate_currents
from spine_control.core.control import ControlOptions, Gains, JointController, make_dynamics_model
from spine_control.core.params import N_JOINTS, SpineParams, load_spine_params
from spine_control.core.prediction import (
    DEFAULT_POSITION_GAIN,
    DEFAULT_VELOCITY_GAIN,
    DelayCompensator,
)
from spine_control.core.resources import config_path
from spine_control.core.trajectory import Trajectory, WaveMotion
from spine_sim.plant import SpinePlant

LATENCY_REFRESH_S = 0.1
"""How often the modelled ``loop_latency`` is refreshed, s (sim_plant: 10 Hz)."""


def shipped_controller_parameters() -> dict[str, Any]:
    """The ``joint_controller`` section of the shipped ``config/spine.yaml``."""
    data = yaml.safe_load(config_path('spine.yaml').read_text())
    return dict(data['/**/joint_controller']['ros__parameters'])


@dataclass(frozen=True)
class LoopConfig:
    """One closed-loop run.

    Attributes:
        rate_hz: loop (and plant step) rate, Hz.
        latency_s: state → command arrival, s; 0 = lockstep (acts from the state's time).
        jitter_s: uniform ± jitter added to each command's latency, s.
        amplitude_rad, frequency_hz, phase_rad: the wave (the paper's 3 deg / 1 Hz; phase 0
            swing, π/3 the phase-shifted motion), started at 0.5 s with a one-period ramp.
        duration_s: simulated time, s.
        window_s: the interval whose RMS error is reported, s (the full-amplitude second).
        stop_at_s: when set, the wave is stopped (one-period ramp down) at this time.
        stall_s: ``(start, end)``: the controller computes nothing then (a stalled process);
            the plant zeroes a command older than ``input_timeout_s`` (its watchdog).
        foreign_s: ``(start, end)``: a foreign command (3 A on every coil 1) reaches the
            plant on every step then, after the controller's (the newest wins).
        input_timeout_s: the plant's stale-command timeout, s.
        controller: ``joint_controller`` parameter overrides on top of the shipped YAML.
        seed: jitter seed.
        playout: the plant plays each command out at its state's time + the playout latency
            (the 90th percentile of the last second's arrival ages in whole periods + one
            period, refreshed with ``loop_latency``, which then reports it), as the paced
            ``sim_plant`` does with ``command_playout``; a late command acts from the next
            step. False: the newest arrived command acts from the next step.
    """

    rate_hz: int = 1000
    latency_s: float = 0.001
    jitter_s: float = 0.0
    amplitude_rad: float = math.radians(3.0)
    frequency_hz: float = 1.0
    phase_rad: float = 0.0
    duration_s: float = 4.0
    window_s: tuple[float, float] = (1.5, 2.5)
    stop_at_s: float | None = None
    stall_s: tuple[float, float] | None = None
    foreign_s: tuple[float, float] | None = None
    input_timeout_s: float = 0.05
    controller: dict[str, Any] = field(default_factory=dict)
    seed: int = 1
    playout: bool = False


@dataclass(frozen=True)
class LoopResult:
    """What a run measured.

    Attributes:
        rms_percent: RMS of (true angle − reference) over the window, % of the amplitude,
            per joint.
        max_angle_deg: largest |true angle| of any joint, deg.
        latency_p50_ms, latency_p99_ms: the applied commands' state → application latency.
        times_s, angles_rad: true joint angles at every step (for plots and settling).
    """

    rms_percent: NDArray[np.float64]
    max_angle_deg: float
    latency_p50_ms: float
    latency_p99_ms: float
    times_s: NDArray[np.float64]
    angles_rad: NDArray[np.float64]


def _within(interval: tuple[float, float] | None, t: float) -> bool:
    return interval is not None and interval[0] <= t < interval[1]


def build_controller(
    params: SpineParams, torque_map: TorqueMap, values: dict[str, Any]
) -> tuple[JointController, DelayCompensator | None]:
    """The core controller (and compensator) of ``joint_controller`` parameters ``values``."""
    controller = JointController(
        make_dynamics_model(params, str(values['dynamics_model'])),
        params.spring_rates_nm_per_rad,
        Gains(kp=tuple(values['kp']), kd=tuple(values['kd'])),
        ControlOptions(gravity_compensation=bool(values['gravity_compensation']),
                       spring_compensation=bool(values['spring_compensation']),
                       inertial_feedforward=bool(values['inertial_feedforward']),
                       torque_limit_nm=float(values['torque_limit_nm']),
                       swing_damping_ratio=float(values.get('swing_damping_ratio', 0.0))),
    )
    compensator = None
    if values.get('delay_compensation', False):
        compensator = DelayCompensator(
            params, torque_map,
            position_gain=float(values.get('observer_position_gain', DEFAULT_POSITION_GAIN)),
            velocity_gain=float(values.get('observer_velocity_gain', DEFAULT_VELOCITY_GAIN)))
    return controller, compensator


def wave(config: LoopConfig) -> Trajectory:
    """The reference of ``config``: its wave from 0.5 s, stopped at ``stop_at_s`` if set."""
    motion = WaveMotion(config.amplitude_rad, config.frequency_hz, config.phase_rad,
                        start_time=0.5)
    if config.stop_at_s is not None:
        motion.stop(config.stop_at_s)
    return motion


def simulate(
    config: LoopConfig,
    params: SpineParams | None = None,
    torque_map: TorqueMap | None = None,
    reference: Trajectory | None = None,
) -> LoopResult:
    """Run the closed loop of ``config`` (module docstring)."""
    params = params if params is not None else load_spine_params()
    torque_map = torque_map if torque_map is not None else default_torque_map()
    values = {**shipped_controller_parameters(), **config.controller}
    controller, compensator = build_controller(params, torque_map, values)
    reference = reference if reference is not None else wave(config)
    plant = SpinePlant(params, torque_map)
    curves = scalar_unit_current_torques(torque_map)
    period = 1.0 / config.rate_hz
    fixed_latency = float(values.get('latency_s', -1.0))
    rng = np.random.default_rng(config.seed)

    in_flight: deque[tuple[float, float, list[float]]] = deque()  # arrival, stamp, currents
    applied_currents, applied_stamp, arrived_at = [0.0] * 2 * N_JOINTS, -1.0, 0.0
    zero = [0.0] * 2 * N_JOINTS
    foreign = [3.0, 0.0] * N_JOINTS
    latencies: list[float] = []
    recent: deque[float] = deque(maxlen=config.rate_hz)
    measured_latency = 0.0
    arrival_ages: deque[int] = deque(maxlen=config.rate_hz)  # whole periods (playout)
    pending: deque[tuple[float, list[float]]] = deque()  # stamp, currents (playout)
    playout_s = 0.0
    next_refresh = LATENCY_REFRESH_S
    last_arrival = -math.inf
    torque = [0.0] * N_JOINTS
    times, angles, errors = [], [], []
    def command(t: float, theta: list[float], dtheta: list[float]) -> list[float]:
        """The controller's and allocator's answer to the state measured at ``t``."""
        latency = fixed_latency if fixed_latency >= 0.0 else measured_latency
        horizon = 0.0
        if compensator is not None:
            theta, dtheta, horizon = compensator.predict(t, theta, dtheta, period, latency)
        point = reference.sample(t + horizon)
        controller.torque_into(theta, dtheta, point.positions.tolist(),
                               point.velocities.tolist(), point.accelerations.tolist(), torque)
        if compensator is not None:
            return list(compensator.commit(t, torque, theta))
        currents = [0.0] * 2 * N_JOINTS
        allocate_currents(torque, theta, curves, currents)
        return currents

    for k in range(round(config.duration_s * config.rate_hz)):
        t = k * period
        while in_flight and in_flight[0][0] <= t + 1e-12:
            arrival, stamp, currents = in_flight.popleft()
            if not config.playout:
                arrived_at, applied_stamp, applied_currents = arrival, stamp, currents
                latencies.append(t - applied_stamp)
                recent.append(t - applied_stamp)
                continue
            # Arrived during [t - period, t]: its age in whole periods at the state then.
            arrival_ages.append(max(0, round((t - stamp) / period) - 1))
            pending.append((stamp, currents))
        if config.playout:
            due = None
            while pending and pending[0][0] + playout_s <= t + 1e-12:
                due = pending.popleft()
            if due is not None:
                applied_stamp, applied_currents = due
                arrived_at = t
                latencies.append(t - applied_stamp)
        if t >= next_refresh:
            if config.playout and arrival_ages:
                ages = sorted(arrival_ages)
                playout_s = (ages[min(len(ages) - 1, int(0.9 * len(ages)))] + 1) * period
                measured_latency = playout_s
            elif recent:
                measured_latency = sorted(recent)[int(0.9 * (len(recent) - 1))]
            next_refresh += LATENCY_REFRESH_S
        sample = plant.measure()
        if not _within(config.stall_s, t):
            currents = command(t, sample.positions_rad.tolist(), sample.velocities_rad_s.tolist())
            if config.latency_s == 0.0:
                applied_currents, applied_stamp, arrived_at = currents, t, t
                latencies.append(0.0)
                recent.append(0.0)
            else:
                jitter = rng.uniform(-config.jitter_s, config.jitter_s) if config.jitter_s else 0.0
                arrival = max(t + max(config.latency_s + jitter, period), last_arrival)
                last_arrival = arrival
                in_flight.append((arrival, t, currents))
        acting = applied_currents
        if _within(config.foreign_s, t):
            acting, arrived_at = foreign, t
        elif t - arrived_at > config.input_timeout_s:
            acting = zero  # the plant's (the MCU's) watchdog
        true_theta = plant.true_state()[0]
        times.append(t)
        angles.append(true_theta)
        if config.window_s[0] <= t <= config.window_s[1]:
            errors.append(true_theta - reference.sample(t).positions)
        plant.step(acting, period)
    angles_array = np.array(angles)
    rms = (np.sqrt(np.mean(np.square(errors), axis=0)) / config.amplitude_rad * 100.0
           if errors else np.full(N_JOINTS, math.nan))
    p50, p99 = np.percentile(latencies, (50.0, 99.0)) if latencies else (math.nan, math.nan)
    return LoopResult(rms, float(np.degrees(np.max(np.abs(angles_array)))), float(p50) * 1e3,
                      float(p99) * 1e3, np.array(times), angles_array)
