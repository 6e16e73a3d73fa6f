"""Numerics on a recorded run, ROS-free: the acceleration from the recorded velocity
(:func:`estimate_acceleration`) and the inverse dynamics of the MuJoCo multibody chain
(:class:`MultibodyInverseDynamics`)."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
from numpy.typing import ArrayLike, NDArray

from spine_control.core.params import N_JOINTS, SpineParams

FloatArray = NDArray[np.float64]

DEFAULT_SMOOTHING_S = 0.1
"""Window of the velocity fit that gives θ̈ from a recording, s (see
:func:`estimate_acceleration`)."""


def _neighbours(count: int, half: int) -> Iterator[tuple[NDArray[np.intp], FloatArray]]:
    """For each offset ``-half..half``: every sample's neighbour at that offset (its index,
    clipped to the series) and 1.0 where that neighbour exists, else 0.0."""
    index = np.arange(count)
    for offset in range(-half, half + 1):
        other = index + offset
        valid = ((other >= 0) & (other < count)).astype(float)
        yield np.clip(other, 0, count - 1), valid


def estimate_acceleration(
    times_s: ArrayLike, velocities: ArrayLike, smoothing_s: float = DEFAULT_SMOOTHING_S
) -> tuple[FloatArray, FloatArray]:
    """Smoothed velocity and acceleration from a recorded velocity series.

    At every sample a least-squares straight line is fitted to the velocity samples within
    ``±smoothing_s / 2`` (by sample count from the median step: ``h = round(smoothing_s /
    (2·median Δt))`` samples each side, fewer at the ends, where the window is one-sided).
    The line's slope is θ̈ and its value at the sample the smoothed θ̇. This rejects the
    encoder velocity noise (≈ 0.06 rad/s rms at 2 kHz, which a plain finite difference
    would turn into tens of rad/s²), is exact for a linear velocity, and scales a sinusoid's
    acceleration by ``3(sin x − x cos x)/x³`` with ``x = π f · smoothing_s``: 0.990 at 1 Hz
    and 0.961 at 2 Hz for the default 0.1 s.

    Args:
        times_s: s, (N,), non-decreasing.
        velocities: rad/s, (N, 5).
        smoothing_s: window length, s, > 0.

    Returns:
        ``(velocity rad/s, acceleration rad/s²)``, each (N, 5).
    """
    t = np.asarray(times_s, dtype=float)
    v = np.asarray(velocities, dtype=float)
    count = t.size
    if count < 2:
        return v.copy(), np.zeros_like(v)
    steps = np.diff(t)
    positive = steps[steps > 0.0]
    step = float(np.median(positive)) if positive.size else 1.0
    half = max(1, round(smoothing_s / (2.0 * step)))
    weight = np.zeros(count)
    sum_t = np.zeros(count)
    sum_v = np.zeros_like(v)
    for other, valid in _neighbours(count, half):
        weight += valid
        sum_t += valid * t[other]
        sum_v += valid[:, None] * v[other]
    mean_t = sum_t / weight
    mean_v = sum_v / weight[:, None]
    s_tt = np.zeros(count)
    s_tv = np.zeros_like(v)
    for other, valid in _neighbours(count, half):
        dt = valid * (t[other] - mean_t)
        s_tt += dt * dt
        s_tv += dt[:, None] * (v[other] - mean_v)
    with np.errstate(invalid='ignore', divide='ignore'):
        slope = np.where(s_tt[:, None] > 0.0, s_tv / s_tt[:, None], 0.0)
    smoothed = mean_v + slope * (t - mean_t)[:, None]
    return smoothed, slope


class MultibodyInverseDynamics:
    """Joint torques of the MuJoCo multibody chain (``mujoco.mj_inverse``), N·m.

    The chain is :func:`spine_sim.chain_model.build_mjcf` — the model the simulated plant
    integrates — without springs, damping or hard stops, so ``qfrc_inverse = M(θ) θ̈ + c + g``
    is the torque the joints must supply, in the sign convention of
    :class:`~spine_control.core.dynamics.ExactModel`. An engine independent of our analytic
    chain: it plays the part of the paper's Simscape model. Satisfies the
    :class:`~spine_control.core.dynamics.DynamicsModel` protocol (batched, ``(..., 5)``).
    """

    def __init__(self, params: SpineParams, include_top_core: bool = True) -> None:
        import mujoco

        from spine_sim.chain_model import build_mjcf

        self._mujoco = mujoco
        self.model = mujoco.MjModel.from_xml_string(build_mjcf(
            params, include_top_core=include_top_core, springs=False, damping=False,
            joint_limits=False))
        self.data = mujoco.MjData(self.model)

    def _rows(self, *arrays: ArrayLike) -> tuple[tuple[int, ...], list[FloatArray]]:
        broadcast = np.broadcast_arrays(*(np.asarray(a, dtype=float) for a in arrays))
        shape = broadcast[0].shape
        if not shape or shape[-1] != N_JOINTS:
            raise ValueError(f'expected shape (..., {N_JOINTS}), got {shape}')
        return shape, [a.reshape(-1, N_JOINTS) for a in broadcast]

    def inverse_dynamics(
        self, theta: ArrayLike, dtheta: ArrayLike, ddtheta: ArrayLike
    ) -> FloatArray:
        """τ = M(θ) θ̈ + c(θ, θ̇) + g(θ) by ``mj_inverse``, N·m, shape ``(..., 5)``."""
        shape, (q, dq, ddq) = self._rows(theta, dtheta, ddtheta)
        out = np.empty_like(q)
        for row in range(q.shape[0]):
            self.data.qpos[:], self.data.qvel[:], self.data.qacc[:] = q[row], dq[row], ddq[row]
            self._mujoco.mj_inverse(self.model, self.data)
            out[row] = self.data.qfrc_inverse
        return out.reshape(shape)

    def gravity(self, theta: ArrayLike) -> FloatArray:
        """g(θ), N·m (inverse dynamics at rest)."""
        zeros = np.zeros_like(np.asarray(theta, dtype=float))
        return self.inverse_dynamics(theta, zeros, zeros)

    def coriolis(self, theta: ArrayLike, dtheta: ArrayLike) -> FloatArray:
        """c(θ, θ̇), N·m."""
        theta = np.asarray(theta, dtype=float)
        zeros = np.zeros(np.broadcast_shapes(theta.shape, np.shape(dtheta)))
        return self.inverse_dynamics(theta, dtheta, zeros) - self.gravity(theta + zeros)

    def mass_matrix(self, theta: ArrayLike) -> FloatArray:
        """M(θ), kg·m², ``(..., 5, 5)`` (``mj_fullM``)."""
        shape, (q,) = self._rows(theta)
        out = np.empty((q.shape[0], N_JOINTS, N_JOINTS))
        for row in range(q.shape[0]):
            self.data.qpos[:] = q[row]
            self._mujoco.mj_forward(self.model, self.data)
            self._mujoco.mj_fullM(self.model, out[row], self.data.qM)
        return out.reshape(*shape, N_JOINTS)
