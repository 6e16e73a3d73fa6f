"""Tests of the ROS-free simulated plant (spine_sim.plant)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from spine_control.core.actuator import TorqueMap, default_torque_map
from spine_control.core.allocation import COIL_LAYOUT
from spine_control.core.dynamics import ExactModel
from spine_control.core.params import N_JOINTS, ConfigError, SpringSpec, load_spine_params
from spine_control.core.reluctance import ReluctanceModel
from spine_sim.plant import SpinePlant
from spine_sim.plant_config import (
    PLANT_CONFIG_FIELDS,
    CurrentLoopConfig,
    EncoderConfig,
    PlantConfig,
    plant_config_from_mapping,
)

PARAMS = load_spine_params()
MAP = default_torque_map()
RANGE = PARAMS.joint_range_rad
H = PlantConfig().physics_timestep_s
QUIET = EncoderConfig(noise_std_rad=0.0, resolution_rad=0.0, velocity_cutoff_hz=100.0)
EXACT = ExactModel(PARAMS, include_top_core=True)


def coils(**currents: float) -> np.ndarray:
    """Set-point vector from labels, e.g. ``coils(j1c1=1.0)``."""
    values = np.zeros(len(COIL_LAYOUT))
    for label, value in currents.items():
        values[COIL_LAYOUT.index(label)] = value
    return values


def map_torque(torque_map: TorqueMap, theta: np.ndarray, currents: np.ndarray) -> np.ndarray:
    pairs = np.asarray(currents, float).reshape(N_JOINTS, 2)
    return torque_map.torque(1, theta, pairs[:, 0]) + torque_map.torque(2, theta, pairs[:, 1])


def mechanical_energy(params, theta: np.ndarray, dtheta: np.ndarray) -> float:
    """Kinetic + gravitational + spring energy relative to straight at rest, J, from the
    analytic model (not MuJoCo)."""
    model = ExactModel(params, include_top_core=True)
    kinetic = 0.5 * dtheta @ model.mass_matrix(theta) @ dtheta
    masses = np.array([body.mass_kg for body in model.bodies])
    drop = model.com_positions(theta)[:, 1] - model.com_positions(np.zeros(N_JOINTS))[:, 1]
    springs = 0.5 * np.sum(params.spring_rates_nm_per_rad * theta**2)
    return float(kinetic + params.gravity_mps2 * masses @ drop + springs)


# --- passive mechanics --------------------------------------------------------------------


def test_straight_pose_is_an_equilibrium_without_current():
    plant = SpinePlant(PARAMS, MAP)
    plant.step(np.zeros(10), 1.0)
    theta, dtheta = plant.true_state()
    assert plant.time_s == pytest.approx(1.0)
    np.testing.assert_array_equal(theta, 0.0)
    np.testing.assert_array_equal(dtheta, 0.0)
    sample = plant.measure()
    np.testing.assert_array_equal(sample.coil_currents_a, 0.0)
    np.testing.assert_array_equal(sample.effort_nm, 0.0)
    assert not sample.at_hard_stop.any()


def test_free_response_returns_toward_straight_and_loses_exactly_the_damped_energy():
    theta0 = np.radians([2.0, 2.0, 2.0, 2.0, 2.0])
    plant = SpinePlant(PARAMS, MAP, PlantConfig(ideal_current=True, encoder=QUIET))
    plant.reset(theta0)
    energy0 = mechanical_energy(PARAMS, *plant.true_state())
    thetas, dissipated, previous_speed_sq = [], 0.0, 0.0
    for _ in range(round(1.5 / H)):
        plant.step(np.zeros(10), H)
        theta, dtheta = plant.true_state()
        speed_sq = float(np.sum(PARAMS.pin_damping_nms_per_rad * dtheta**2))
        dissipated += 0.5 * (speed_sq + previous_speed_sq) * H
        previous_speed_sq = speed_sq
        thetas.append(theta)
        assert not plant.measure().at_hard_stop.any()  # else the energy balance is void
    thetas = np.array(thetas)
    energy1 = mechanical_energy(PARAMS, *plant.true_state())
    # Springs pull the spine back: it oscillates about straight, not about the start pose.
    assert np.all(np.abs(thetas.mean(axis=0)) < 0.25 * theta0)
    assert np.all(thetas.min(axis=0) < 0.0)
    # Damped: energy falls, and by what the pin dampers dissipate (∫ b·θ̇² dt).
    assert energy1 < 0.95 * energy0
    assert energy0 - energy1 == pytest.approx(dissipated, rel=0.03)


@pytest.mark.parametrize(('label', 'sign'), [('c1', 1.0), ('c2', -1.0)])
def test_hard_stops_hold_at_the_range_under_the_strong_coil_at_3_a(label, sign):
    plant = SpinePlant(PARAMS, MAP)  # real current loops
    setpoints = coils(**{f'j{j}{label}': 3.0 for j in range(1, 6)})
    peak = 0.0
    held = []
    for step in range(round(0.4 / 1e-3)):
        plant.step(setpoints, 1e-3)
        theta, _ = plant.true_state()
        peak = max(peak, float(np.max(sign * theta)))
        if plant.time_s > 0.2:
            held.append(sign * theta)
            assert plant.measure().at_hard_stop.all(), step
    held = np.degrees(np.array(held))
    # Pressed by ≈ 2.8 N·m minus the spring: it stops at 4.5 deg and stays there (a rigid
    # stop: 2e-5 to 1.5e-4 deg in, measured).
    assert np.all(held >= 4.5 - 0.001)
    assert np.all(held <= 4.5 + 0.001)
    assert math.degrees(peak) < 4.5 + 0.05  # impacts at up to ~30 rad/s (0.008 deg measured)
    np.testing.assert_allclose(plant.measure().coil_currents_a, setpoints, atol=1e-6)


@pytest.mark.parametrize('label', ['j1c1', 'j3c2', 'j5c1'])
def test_a_joint_driven_into_its_stop_at_speed_stops_there_and_settles(label):
    """3 A on one coil from the opposite stop: the joint crosses its range in 10-70 ms and
    hits the stop at 2 (joint 1) to 31 rad/s (joint 5, the lightest), the links above it
    whipping. A rigid stop: no joint goes more than a few hundredths of a degree beyond
    ±range (old soft stop: 0.17-0.44 deg; one step of travel), and the joint ends at rest on
    the stop, where the plant reports it."""
    coil = COIL_LAYOUT.index(label)
    joint, side = coil // 2, (1.0 if label.endswith('c1') else -1.0)
    plant = SpinePlant(PARAMS, MAP)
    start = np.zeros(N_JOINTS)
    start[joint] = -side * RANGE
    plant.reset(start)
    assert plant.measure().at_hard_stop[joint]  # at the opposite stop
    setpoints = coils(**{label: 3.0})
    overshoot, left, impact_speed, previous_speed = 0.0, False, 0.0, 0.0
    for _ in range(round(0.4 / H)):
        plant.step(setpoints, H)
        theta, dtheta = plant.true_state()
        assert np.all(np.isfinite(theta)) and np.all(np.isfinite(dtheta))
        overshoot = max(overshoot, float(np.max(np.abs(theta))) - RANGE)
        at_stop = plant.measure().at_hard_stop[joint]
        left = left or not at_stop
        if left and at_stop and impact_speed == 0.0:
            impact_speed = previous_speed
        previous_speed = abs(dtheta[joint])
    print(f'{label}: impact {impact_speed:.1f} rad/s, overshoot {math.degrees(overshoot):.4f} deg')
    assert impact_speed > 1.0  # it did arrive at speed
    assert math.degrees(overshoot) < 0.05
    theta, dtheta = plant.true_state()
    assert side * theta[joint] == pytest.approx(RANGE, abs=math.radians(0.001))
    assert abs(dtheta[joint]) < 0.05  # at rest on the stop
    assert plant.measure().at_hard_stop[joint]


@pytest.mark.parametrize(('joint', 'speed'), [(0, 3.0), (2, 10.0), (4, 3.0)])
def test_a_free_impact_on_a_stop_never_gains_energy(joint, speed):
    """No current, the joint launched at its stop: the stop may only take energy out (no
    bounce growth, no NaN); springs, gravity and damping then settle the spine."""
    plant = SpinePlant(PARAMS, MAP, PlantConfig(ideal_current=True, encoder=QUIET))
    start = np.zeros(N_JOINTS)
    start[joint] = RANGE - 0.002
    plant.reset(start)
    plant.data.qvel[joint] = speed
    energy0 = mechanical_energy(PARAMS, *plant.true_state())
    energies, overshoot = [], 0.0
    for _ in range(round(1.0 / H)):
        plant.step(np.zeros(10), H)
        theta, dtheta = plant.true_state()
        assert np.all(np.isfinite(theta))
        energies.append(mechanical_energy(PARAMS, theta, dtheta))
        overshoot = max(overshoot, float(np.max(np.abs(theta))) - RANGE)
    energies = np.array(energies) / energy0
    print(f'joint {joint + 1}: max E/E0 {energies.max():.4f}, overshoot '
          f'{math.degrees(overshoot):.4f} deg')
    assert energies.max() <= 1.0
    assert energies[-1] < 0.5
    assert math.degrees(overshoot) < 0.05


def test_static_equilibrium_balances_spring_gravity_and_map_torque():
    # Damping does not move an equilibrium; more of it lets the test settle in 3 s.
    params = dataclasses.replace(PARAMS, pin_damping_nms_per_rad=0.3)
    setpoints = coils(j1c1=1.6, j2c2=1.4, j3c1=1.0, j5c2=0.5)
    plant = SpinePlant(params, MAP, PlantConfig(encoder=QUIET))  # real current loops
    plant.step(setpoints, 3.0)
    theta_sim, dtheta_sim = plant.true_state()

    # Independent solve: τ_map(θ, i) = K θ + g(θ) (ExactModel gravity, full TorqueMap).
    def residual(theta: np.ndarray) -> np.ndarray:
        rates = params.spring_rates_nm_per_rad
        return map_torque(MAP, theta, setpoints) - rates * theta - EXACT.gravity(theta)

    theta = np.zeros(N_JOINTS)
    for _ in range(30):
        jacobian = np.column_stack(
            [(residual(theta + 1e-7 * e) - residual(theta - 1e-7 * e)) / 2e-7 for e in np.eye(5)]
        )
        theta = theta - np.linalg.solve(jacobian, residual(theta))
    assert np.max(np.abs(residual(theta))) < 1e-12
    assert np.all(np.abs(theta) < np.radians(4.0))  # a true balance, not a hard stop
    assert np.all(np.abs(theta) > np.radians(0.1))  # and every joint visibly deflected
    # Tolerance: MuJoCo and ExactModel gravity agree to ~1e-9 N·m (test_dynamics) and the PI
    # integrator makes the current exact, so what is left is the transient after 3 s,
    # e^(-3 s / τ) with τ = 2M/b ≲ 0.16 s for the slowest mode: far below 1e-6 rad.
    np.testing.assert_allclose(theta_sim, theta, rtol=0.0, atol=1e-6)
    assert np.max(np.abs(dtheta_sim)) < 1e-5


# --- independent check against the analytic chain ----------------------------------------


def test_open_loop_motion_matches_exact_model_forward_dynamics():
    """No springs, no damping, inside the range: MuJoCo must integrate ExactModel's chain."""
    springless = SpringSpec(spring_1_count=(0,) * 5, spring_2_count=(0,) * 5)
    params = dataclasses.replace(PARAMS, springs=springless, pin_damping_nms_per_rad=0.0)
    assert np.all(params.spring_rates_nm_per_rad == 0.0)
    timestep = 1e-4
    config = PlantConfig(physics_timestep_s=timestep, ideal_current=True, encoder=QUIET)
    plant = SpinePlant(params, MAP, config)
    theta0 = np.radians([0.2, 0.0, 0.0, 0.0, 0.0])
    setpoints = coils(j1c1=0.2, j3c2=0.1, j5c1=0.05)
    plant.reset(theta0)

    def acceleration(theta, dtheta):
        return EXACT.forward_dynamics(theta, dtheta, map_torque(MAP, theta, setpoints))

    theta, dtheta = theta0.copy(), np.zeros(N_JOINTS)
    dt = timestep  # RK4 at the MuJoCo step: its error, ~(h/T)^4, is negligible here
    errors, displacement = [], []
    for _ in range(round(0.06 / timestep)):
        k1v, k1a = dtheta, acceleration(theta, dtheta)
        k2v = dtheta + 0.5 * dt * k1a
        k2a = acceleration(theta + 0.5 * dt * k1v, k2v)
        k3v = dtheta + 0.5 * dt * k2a
        k3a = acceleration(theta + 0.5 * dt * k2v, k3v)
        k4v = dtheta + dt * k3a
        k4a = acceleration(theta + dt * k3v, k4v)
        theta = theta + dt / 6 * (k1v + 2 * k2v + 2 * k3v + k4v)
        dtheta = dtheta + dt / 6 * (k1a + 2 * k2a + 2 * k3a + k4a)
        plant.step(setpoints, timestep)
        errors.append(plant.true_state()[0] - theta)
        displacement.append(theta - theta0)
    displacement = np.abs(np.array(displacement)).max()
    assert displacement > np.radians(0.5)  # the chain really moved (it is unstable)
    assert np.max(np.abs(theta)) < RANGE  # and never touched a stop
    # MuJoCo's semi-implicit Euler step is first order: its error is ~h/T of the motion.
    ratio = np.abs(np.array(errors)).max() / displacement
    print(f'open loop: max |theta_mujoco - theta_exact| = {ratio:.2e} of the motion')
    assert ratio < 0.01


def test_coil_torque_is_the_full_two_dimensional_map():
    rng = np.random.default_rng(4)
    theta = rng.uniform(-1.2 * RANGE, 1.2 * RANGE, (200, N_JOINTS))
    currents = rng.uniform(0.0, 6.5, (200, 10)) * (rng.random((200, 10)) < 0.7)
    separate = TorqueMap.from_arrays(
        MAP.angles_rad,
        MAP.currents_a,
        MAP.coil1.torque_nm,
        -0.8 * MAP.coil1.torque_nm[::-1],  # a coil 2 that is not the mirror
    )
    for torque_map in (MAP, separate):
        plant = SpinePlant(PARAMS, torque_map)
        for angles, amps in zip(theta, currents, strict=True):
            np.testing.assert_allclose(
                plant.coil_torques(angles, amps),
                map_torque(torque_map, angles, amps),
                rtol=0.0,
                atol=1e-14,
            )
    # Not the 1 A curve scaled by i²: above the knee the map saturates.
    plant = SpinePlant(PARAMS, MAP)
    at_stop = np.full(N_JOINTS, RANGE)
    quadratic = 9.0 * MAP.unit_current_torque(1, RANGE)
    assert plant.coil_torques(at_stop, coils(j1c1=3.0))[0] < 0.95 * quadratic


def test_effort_is_the_applied_coil_torque():
    plant = SpinePlant(PARAMS, MAP, PlantConfig(ideal_current=True))
    setpoints = coils(j1c1=1.0, j2c2=2.0, j4c1=0.7)
    plant.step(setpoints, 0.05)
    theta_before, _ = plant.true_state()
    plant.step(setpoints, H)
    np.testing.assert_allclose(
        plant.measure().effort_nm, map_torque(MAP, theta_before, setpoints), atol=1e-14
    )


# --- current loops ------------------------------------------------------------------------


def reference_current_loop(
    coil_model: ReluctanceModel,
    loop: CurrentLoopConfig,
    substeps: int,
    timestep: float,
    theta: np.ndarray,
    dtheta: np.ndarray,
    setpoints: np.ndarray,
    current: np.ndarray,
    integral: np.ndarray,
    limit_a: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Vectorised numpy version of the documented coil model (independent of the plant)."""
    sign = np.tile([1.0, -1.0], N_JOINTS)
    coil_range = math.radians(coil_model.range_deg)
    coil_theta = np.clip(sign * np.repeat(theta, 2), -coil_range, coil_range)
    inductance = coil_model.inductance(coil_theta)
    eps = 1e-7
    slope = sign * (
        coil_model.inductance(coil_theta + eps) - coil_model.inductance(coil_theta - eps)
    )
    slope /= 2 * eps
    r_eff = coil_model.resistance_ohm + slope * np.repeat(dtheta, 2)
    dt = timestep / substeps
    decay = np.exp(-r_eff * dt / inductance)
    gain = (1.0 - decay) / r_eff
    voltage = np.zeros(10)
    for _ in range(substeps):
        error = setpoints - current
        output = loop.kp_v_per_a * error + integral
        voltage = np.clip(output, 0.0, loop.bus_voltage_v)
        trip = np.maximum((limit_a - decay * current) / gain, 0.0)  # voltage that ends at 3 A
        tripped = voltage > trip
        voltage = np.minimum(voltage, trip)
        saturated = (output >= loop.bus_voltage_v) | tripped
        frozen = (saturated & (error >= 0)) | ((output <= 0) & (error <= 0))
        integral = np.where(
            frozen,
            integral,
            np.clip(integral + loop.ki_v_per_a_s * dt * error, 0.0, loop.bus_voltage_v),
        )
        current = decay * current + gain * voltage
    return current, integral, voltage


def test_current_loop_matches_an_independent_vectorised_model():
    plant = SpinePlant(PARAMS, MAP, PlantConfig(encoder=QUIET))
    loop, substeps = plant.config.current_loop, plant.config.electrical_substeps
    rng = np.random.default_rng(7)
    current, integral = np.zeros(10), np.zeros(10)
    setpoints = coils(j1c1=2.5, j2c2=1.0, j3c1=0.2, j4c2=3.0, j5c1=0.8)
    for step in range(400):
        if step % 40 == 0:  # new set-points: steps up, steps down, coils switched off
            setpoints = np.where(rng.random(10) < 0.5, rng.uniform(0.0, 3.0, 10), 0.0)
        theta, dtheta = plant.true_state()
        current, integral, voltage = reference_current_loop(
            plant.coil_model, loop, substeps, H, theta, dtheta, setpoints, current, integral, 3.0
        )
        plant.step(setpoints, H)
        # The reference's dL/dθ is a finite difference: agreement to ~1e-9 A, not bits.
        np.testing.assert_allclose(plant.measure().coil_currents_a, current, atol=1e-8)
        np.testing.assert_allclose(plant.coil_voltages_v, voltage, atol=1e-5)


def test_current_step_is_voltage_limited_settles_fast_and_respects_the_clamps():
    plant = SpinePlant(PARAMS, MAP, PlantConfig(encoder=QUIET))
    bus = plant.config.current_loop.bus_voltage_v
    resistance = plant.coil_model.resistance_ohm
    inductance0 = float(plant.coil_model.inductance(0.0))
    target = 2.0
    history = []
    for _ in range(round(0.02 / H)):
        plant.step(coils(j1c1=target), H)
        history.append((plant.measure().coil_currents_a[0], plant.coil_voltages_v.copy()))
        assert np.all((plant.coil_voltages_v >= 0.0) & (plant.coil_voltages_v <= bus))
    current = np.array([i for i, _ in history])
    # First 0.5 ms: full bus voltage, i ≤ V·t/L (and not much less: the clamp is what limits).
    bound = bus * H / inductance0
    assert 0.85 * bound < current[0] <= bound
    settled = np.flatnonzero(np.abs(current - target) > 0.02 * target).max() + 1
    assert settled * H <= 2e-3  # within 2 % after 2 ms
    assert abs(current[-1] - target) < 0.002 * target  # and to 0.2 % after 20 ms
    assert current.max() < 1.01 * target

    # Switch-off: a buck cannot reverse, so the current only free-wheels down (v = 0),
    # no faster than the smallest L/R allows, and never below zero.
    i0 = current[-1]
    plant.step(coils(), 2e-3)
    smallest_inductance = float(plant.coil_model.inductance(-RANGE))
    floor = i0 * math.exp(-2e-3 * resistance / smallest_inductance)
    assert floor < plant.measure().coil_currents_a[0] < 0.95 * i0
    assert plant.coil_voltages_v[0] == 0.0
    plant.step(coils(), 0.5)
    assert 0.0 <= plant.measure().coil_currents_a[0] < 1e-3


@pytest.mark.parametrize('ideal', [False, True])
def test_set_points_are_clamped_to_the_3_a_firmware_limit(ideal):
    plant = SpinePlant(PARAMS, MAP, PlantConfig(ideal_current=ideal))
    peak = 0.0
    for _ in range(round(0.03 / 1e-3)):
        plant.step(coils(j2c2=10.0, j3c1=2.0), 1e-3)
        peak = max(peak, plant.measure().coil_currents_a.max())
        np.testing.assert_array_equal(plant.current_limited, coils(j2c2=1.0).astype(bool))
    assert peak <= PARAMS.current_limit_a + 1e-9
    assert plant.measure().coil_currents_a[3] == pytest.approx(3.0, abs=1e-3)
    if ideal:
        np.testing.assert_array_equal(plant.measure().coil_currents_a, coils(j2c2=3.0, j3c1=2.0))


# --- encoder ------------------------------------------------------------------------------


def test_encoder_quantises_to_its_resolution():
    resolution = EncoderConfig().resolution_rad
    assert resolution == pytest.approx(math.radians(10.0) / 4096)
    config = PlantConfig(encoder=EncoderConfig(noise_std_rad=0.0, resolution_rad=resolution))
    plant = SpinePlant(PARAMS, MAP, config)
    plant.reset(np.radians([1.0, -2.0, 3.3, 0.01, -4.5]))
    for _ in range(50):
        plant.step(np.zeros(10), H)
        measured = plant.measure().positions_rad
        true, _ = plant.true_state()
        counts = measured / resolution
        np.testing.assert_allclose(counts, np.round(counts), atol=1e-9)
        assert np.all(np.abs(measured - true) <= 0.5 * resolution + 1e-15)


def test_encoder_noise_statistics_and_seeding():
    sigma = 1e-4
    encoder = EncoderConfig(noise_std_rad=sigma, resolution_rad=1e-7, velocity_cutoff_hz=100.0)
    plant = SpinePlant(PARAMS, MAP, PlantConfig(encoder=encoder))  # rests exactly at 0

    def record(p: SpinePlant, count: int) -> tuple[np.ndarray, np.ndarray]:
        positions, velocities = [], []
        for _ in range(count):
            p.step(np.zeros(10), H)
            sample = p.measure()
            positions.append(sample.positions_rad)
            velocities.append(sample.velocities_rad_s)
        return np.array(positions), np.array(velocities)

    positions, velocities = record(plant, 4000)
    assert positions.std() == pytest.approx(sigma, rel=0.03)  # 20 000 samples: ±0.5 % (1σ)
    assert abs(positions.mean()) < 4 * sigma / math.sqrt(positions.size)
    correlation = np.corrcoef(positions.T)
    assert np.max(np.abs(correlation - np.eye(5))) < 0.1  # independent joints
    lag1 = np.corrcoef(positions[:-1, 0], positions[1:, 0])[0, 1]
    assert abs(lag1) < 0.1  # independent samples
    # Velocity: low-passed difference of white noise, std σ/h·α·sqrt(2/(2 − α)).
    alpha = 1.0 - math.exp(-2 * math.pi * 100.0 * H)
    expected = sigma / H * alpha * math.sqrt(2.0 / (2.0 - alpha))
    assert velocities[100:].std() == pytest.approx(expected, rel=0.05)

    same = SpinePlant(PARAMS, MAP, PlantConfig(encoder=encoder))
    np.testing.assert_array_equal(record(same, 50)[0], positions[:50])
    same.reset()
    np.testing.assert_array_equal(record(same, 50)[0], positions[:50])  # reset = restart
    other = SpinePlant(PARAMS, MAP, PlantConfig(encoder=dataclasses.replace(encoder, seed=1)))
    assert not np.array_equal(record(other, 50)[0], positions[:50])


def test_velocity_estimate_is_the_documented_filtered_difference():
    cutoff = 40.0
    encoder = EncoderConfig(noise_std_rad=0.0, resolution_rad=0.0, velocity_cutoff_hz=cutoff)
    plant = SpinePlant(PARAMS, MAP, PlantConfig(ideal_current=True, encoder=encoder))
    plant.reset(np.radians([2.0, -1.0, 1.5, -2.0, 1.0]))
    alpha = 1.0 - math.exp(-2 * math.pi * cutoff * H)
    previous, estimate = plant.true_state()[0], np.zeros(N_JOINTS)
    true_speed = []
    for _ in range(600):
        plant.step(coils(j1c1=0.5), H)
        theta, dtheta = plant.true_state()
        estimate = estimate + alpha * ((theta - previous) / H - estimate)
        previous = theta
        np.testing.assert_allclose(plant.measure().velocities_rad_s, estimate, atol=1e-12)
        true_speed.append(dtheta)
    assert np.max(np.abs(true_speed)) > 0.5  # it did measure a motion


def test_measurement_is_an_immutable_snapshot():
    plant = SpinePlant(PARAMS, MAP)
    plant.step(coils(j1c1=1.0, j4c2=2.0), 0.02)
    sample = plant.measure()
    assert plant.measure() is sample  # no step in between: the same sample
    kept = {name: getattr(sample, name).copy() for name in (
        'positions_rad', 'velocities_rad_s', 'effort_nm', 'coil_currents_a', 'at_hard_stop')}
    for name in kept:
        array = getattr(sample, name)
        assert not array.flags.writeable
        with pytest.raises(ValueError):
            array[0] = 1.0
    with pytest.raises(AttributeError):
        sample.time_s = 0.0
    assert sample == sample and sample != plant.measure()._replace()  # identity, not values
    plant.step(coils(j1c1=3.0, j4c2=0.0), 0.02)
    later = plant.measure()
    assert later is not sample and later.time_s == pytest.approx(sample.time_s + 0.02)
    for name, values in kept.items():
        np.testing.assert_array_equal(getattr(sample, name), values)  # unchanged by the step
    assert not np.array_equal(later.coil_currents_a, sample.coil_currents_a)
    np.testing.assert_array_equal(later.coil_currents_a, plant.coil_currents_a)


def test_set_current_loop_changes_gains_and_bus_from_the_next_step():
    plant = SpinePlant(PARAMS, MAP, PlantConfig(encoder=QUIET))
    assert plant.current_loop_gains == pytest.approx((45.0, 6000.0, 48.0))
    plant.set_current_loop(bus_voltage_v=12.0)
    plant.step(coils(j1c1=2.0), H)
    assert plant.coil_voltages_v[0] == pytest.approx(12.0)  # saturated at the new bus
    plant.set_current_loop(kp_v_per_a=30.0, ki_v_per_a_s=4000.0, bus_voltage_v=0.2)
    assert plant.current_loop_gains == pytest.approx((30.0, 4000.0, 1.0))  # bus >= 1 V
    with pytest.raises(ValueError, match='ki_v_per_a_s'):
        plant.set_current_loop(ki_v_per_a_s=-1.0)
    plant.reset_current_loops()
    plant.step(coils(), 0.5)
    assert max(plant.coil_currents_a) < 1e-3 and plant.coil_voltages_v.max() == 0.0


# --- validation ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    ('setpoints', 'message'),
    [
        (coils(j2c2=float('nan')), r'current_setpoints_a\[3\] \(j2c2\)'),
        (coils(j5c2=-0.1), r'current_setpoints_a\[9\] \(j5c2\).*>= 0'),
        (coils(j1c1=float('inf')), r'current_setpoints_a\[0\] \(j1c1\)'),
        (np.zeros(9), r'expected 10 set-points'),
        (np.zeros((5, 2)), r'expected 10 set-points'),
        (['a'] * 10, r'current_setpoints_a'),
    ],
)
def test_bad_set_points_raise_naming_the_element_and_leave_the_plant_alone(setpoints, message):
    plant = SpinePlant(PARAMS, MAP)
    plant.step(coils(j1c1=1.0), 0.01)
    before = plant.true_state()[0], plant.time_s
    with pytest.raises(ValueError, match=message):
        plant.step(setpoints, 1e-3)
    assert plant.time_s == before[1]
    np.testing.assert_array_equal(plant.true_state()[0], before[0])


def test_bad_duration_and_reset_pose_raise():
    plant = SpinePlant(PARAMS, MAP)
    for duration in (-1e-3, float('nan'), 'x'):
        with pytest.raises(ValueError, match='duration_s'):
            plant.step(np.zeros(10), duration)
    with pytest.raises(ValueError, match=r'positions_rad\[2\] \(joint_3\)'):
        plant.reset([0.0, 0.0, 0.1, 0.0, 0.0])
    with pytest.raises(ValueError, match='positions_rad'):
        plant.reset([0.0] * 4)
    with pytest.raises(ValueError, match=r'joint_5'):
        SpinePlant(PARAMS, MAP, PlantConfig(initial_positions_rad=(0, 0, 0, 0, -0.2)))


def test_step_advances_a_whole_number_of_physics_steps():
    plant = SpinePlant(PARAMS, MAP)
    plant.step(np.zeros(10), 1e-3)
    assert plant.time_s == pytest.approx(1e-3, abs=1e-15)
    plant.step(np.zeros(10), 0.7e-3)  # rounds to 1 step
    assert plant.time_s == pytest.approx(1.5e-3, abs=1e-15)
    plant.step(np.zeros(10), 0.2e-3)  # rounds to none
    assert plant.time_s == pytest.approx(1.5e-3, abs=1e-15)
    plant.reset()
    assert plant.time_s == 0.0


def test_plant_config_from_mapping_accepts_dotted_and_nested_keys():
    defaults = {field.name: field.default for field in PLANT_CONFIG_FIELDS}
    built = plant_config_from_mapping(defaults)
    assert built == dataclasses.replace(PlantConfig(), initial_positions_rad=(0.0,) * 5)
    nested = plant_config_from_mapping(
        {'current_loop': {'kp_v_per_a': 30.0}, 'encoder.seed': 5, 'initial_positions_rad': []}
    )
    assert nested.current_loop.kp_v_per_a == 30.0
    assert nested.encoder.seed == 5
    assert nested.initial_positions_rad is None
    assert plant_config_from_mapping({}) == PlantConfig()


@pytest.mark.parametrize(
    ('mapping', 'message'),
    [
        ({'current_loop.kp_v_per_a': -1.0}, r'^current_loop\.kp_v_per_a'),
        ({'current_loop': {'bus_voltage_v': 'high'}}, r'^current_loop\.bus_voltage_v'),
        ({'encoder.noise_std_rad': float('nan')}, r'^encoder\.noise_std_rad'),
        ({'encoder.seed': 1.5}, r'^encoder\.seed'),
        ({'physics_timestep_s': 0.0}, r'^physics_timestep_s'),
        ({'ideal_current': 'yes'}, r'^ideal_current'),
        ({'initial_positions_rad': [0.0, 0.0]}, r'^initial_positions_rad'),
        ({'initial_positions_rad': [0.0, 0.0, float('inf'), 0.0, 0.0]}, r'positions_rad\[2\]'),
        ({'current_loop.rate_hz': 15000.0}, r'^current_loop\.rate_hz.*whole multiple'),
        ({'encoder.colour': 1}, r'^encoder\.colour: unknown'),
        ({'speed': 1}, r'^speed: unknown'),
    ],
)
def test_plant_config_from_mapping_refuses_bad_values_naming_the_field(mapping, message):
    with pytest.raises(ConfigError, match=message):
        plant_config_from_mapping(mapping)
