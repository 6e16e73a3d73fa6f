"""The encoder calibration model and the fault rules of wire protocol v1
(spine_hw_bridge.protocol: :class:`EncoderCalibration`, :class:`EncoderFaultDetector`,
:class:`FaultFlags`)."""

import math

import numpy as np
import pytest
from hypothesis import given
from wire_cases import FAST, floats

from spine_hw_bridge.protocol import (
    ADC_MAX,
    EncoderCalibration,
    EncoderFaultDetector,
    FaultFlags,
    counts_at_rail,
)

# --------------------------------------------------------------------------------------------
# Encoder calibration and faults
# --------------------------------------------------------------------------------------------

DEG = math.pi / 180.0


def _quantisation_bound(cal: EncoderCalibration, theta: np.ndarray) -> np.ndarray:
    """Half a count through the steepest asin slope within ±0.5 count of the sample."""
    x = np.abs(cal.offset + cal.amplitude * np.sin(cal.gain * theta) - cal.offset) + 0.5
    return 0.5 / (cal.gain * np.sqrt(cal.amplitude**2 - x**2))


def test_default_calibration_inverse_within_quantisation():
    cal = EncoderCalibration()
    theta = np.linspace(-4.5 * DEG, 4.5 * DEG, 20001)
    counts = cal.to_counts(theta)
    assert counts.dtype == np.int64 and counts.shape == theta.shape
    assert counts.min() == 775 and counts.max() == 3321
    error = np.abs(cal.to_angle(counts) - theta)
    assert np.all(error <= _quantisation_bound(cal, theta) * (1 + 1e-9))
    assert error.max() > 0.3 * _quantisation_bound(cal, theta).max()  # the bound is tight
    assert cal.resolution_rad() == pytest.approx(1 / 18000)
    assert cal.max_angle_rad == pytest.approx(9 * DEG)


@FAST
@given(floats(500, 3500), floats(50, 2000), floats(1, 15), floats(-1, 1))
def test_calibration_inverse_hypothesis(offset, amplitude, gain, fraction):
    amplitude = min(amplitude, offset - 1, ADC_MAX - offset - 1)
    cal = EncoderCalibration(offset, amplitude, gain)
    theta = fraction * min(4.5 * DEG, 0.9 * cal.max_angle_rad)
    counts = cal.to_counts(theta)
    assert isinstance(counts, int) and 0 <= counts <= ADC_MAX
    back = cal.to_angle(counts)
    assert isinstance(back, float)
    assert abs(back - theta) <= _quantisation_bound(cal, np.array(theta)) * (1 + 1e-9)


def test_calibration_clipping_and_scalars():
    cal = EncoderCalibration(2048, 1800, 10)
    assert cal.to_counts(0.0) == 2048
    assert cal.to_angle(4095) == pytest.approx(cal.max_angle_rad)
    assert cal.to_angle(0) == pytest.approx(-cal.max_angle_rad)
    many = cal.to_counts(np.linspace(-1, 1, 1001))
    assert many.min() >= 0 and many.max() <= ADC_MAX
    assert cal.to_angle(np.array([[2048, 3848]])).shape == (1, 2)
    assert EncoderCalibration.from_mapping({'offset': 2000}).offset == 2000.0


@pytest.mark.parametrize(('kwargs', 'match'), [
    ({'amplitude': 0.0}, 'amplitude'),
    ({'gain': -1.0}, 'gain'),
    ({'offset': math.nan}, 'offset'),
    ({'offset': 2048, 'amplitude': 2048}, 'strictly inside'),
    ({'offset': 3000, 'amplitude': 1095}, 'strictly inside'),
    ({'gain': '10'}, 'gain'),
])
def test_calibration_validation(kwargs, match):
    with pytest.raises(ValueError, match=match):
        EncoderCalibration(**kwargs)
    with pytest.raises(ValueError, match='unknown keys'):
        EncoderCalibration.from_mapping({'ofset': 1})


def test_counts_at_rail():
    assert counts_at_rail(0) and counts_at_rail(4095) and not counts_at_rail(1)
    assert not counts_at_rail(4094)
    assert counts_at_rail(np.array([0, 1, 2048, 4094, 4095])).tolist() == [
        True, False, False, False, True]


def test_encoder_fault_detector_rail_and_frozen():
    det = EncoderFaultDetector(rail_time_s=0.005, frozen_time_s=0.1)
    rng = np.random.default_rng(0)
    dt = 0.001

    def live():
        return 2048 + rng.integers(-3, 4, size=6) * np.array([1, 1, 1, 1, 1, 1]) + np.arange(6)

    for _ in range(50):
        assert not any(det.update(live(), dt))
    # Joint 3 goes to the 4095 rail: fault after 5 ms, not before.
    masks = []
    for _ in range(7):
        c = live()
        c[2] = 4095
        masks.append(det.update(c, dt)[2])
    assert masks == [False, False, False, False, True, True, True]
    # Back to life: clears at once.
    c = live()
    assert not det.update(c, dt)[2]
    # Joint 5 frozen: fault after 100 ms of identical counts.
    frozen_mask = []
    for _ in range(101):
        c = live()
        c[4] = 2222
        frozen_mask.append(det.update(c, dt)[4])
    assert not any(frozen_mask[:99]) and frozen_mask[100]
    flags = det.flags(det.update(np.array([2048, 2048, 0, 2048, 2049, 2050]), 0.01))
    assert flags & FaultFlags.ENCODER_J3 and flags & FaultFlags.ENCODER
    assert FaultFlags.encoder_fault_joints(flags) == [3]
    no_frozen = EncoderFaultDetector(frozen_time_s=0.0)
    for _ in range(500):
        assert not any(no_frozen.update([2048] * 6, dt))


def test_fault_flag_bits():
    assert FaultFlags.encoder_joint(1) == 0x100 and FaultFlags.encoder_joint(6) == 0x2000
    with pytest.raises(ValueError):
        FaultFlags.encoder_joint(7)
    assert (FaultFlags.OVER_CURRENT, FaultFlags.WATCHDOG, FaultFlags.UNDER_VOLTAGE,
            FaultFlags.ENCODER, FaultFlags.ENABLED) == (1, 2, 4, 8, 16)
    assert FaultFlags.from_encoder_mask([False, True, False, False, False, True]) == (
        FaultFlags.ENCODER | FaultFlags.ENCODER_J2 | FaultFlags.ENCODER_J6)
