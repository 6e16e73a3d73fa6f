"""The emulator's UART wire model (``mcu_emulator --baud``) and the scalar torque-map paths of
the plant and the bridge's effort estimate: ROS-free unit tests."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from spine_control.core.actuator import (
    ScalarTorqueGrid,
    default_torque_map,
    scalar_coil_torques,
)
from spine_hw_bridge.mcu_emulator import UartWire, split_frames
from spine_hw_bridge.protocol import (
    FaultFlags,
    MessageType,
    Setpoint,
    State,
    encode_frame,
    max_frame_rate_hz,
    wire_size,
)

BAUD = 921_600


def _state(seq: int) -> bytes:
    return encode_frame(State(seq * 1000, [2048] * 6, [0.0] * 12, 48.0,
                              int(FaultFlags.ENABLED), seq), seq)


def test_a_frame_arrives_after_its_time_on_the_wire() -> None:
    wire = UartWire(BAUD)
    frame = _state(1)
    assert len(frame) == wire_size(MessageType.STATE)
    wire.push(frame, now=1.0)
    on_wire = len(frame) * 10 / BAUD  # 8N1: 629 µs for the 58-byte STATE
    assert on_wire == pytest.approx(1 / max_frame_rate_hz(MessageType.STATE, BAUD))
    assert wire.pop_due(1.0 + on_wire * 0.99) == b''
    assert wire.next_due() == pytest.approx(1.0 + on_wire)
    assert wire.pop_due(1.0 + on_wire) == frame
    assert wire.next_due() is None


def test_frames_handed_over_together_leave_one_after_the_other() -> None:
    wire = UartWire(BAUD)
    frames = [encode_frame(Setpoint([0.1 * k] * 12), k) for k in range(1, 4)]
    wire.push(b''.join(frames), now=0.0)  # host direction: one chunk, no replacement
    total = sum(len(f) for f in frames) * 10 / BAUD
    assert wire.pop_due(total * 0.999) == b''
    assert wire.pop_due(total) == b''.join(frames)


def test_a_state_waiting_for_the_wire_is_replaced_by_the_next_one() -> None:
    wire = UartWire(BAUD, replace_states=True)
    first, second, third = _state(1), _state(2), _state(3)
    wire.push(first, now=0.0)      # on the wire at once
    wire.push(second, now=0.0001)  # waits behind the first
    wire.push(third, now=0.0002)   # replaces the waiting second (§7.10)
    assert wire.replaced == 1
    out = wire.pop_due(1.0)
    assert split_frames(out) == [first, third]


def test_a_stream_faster_than_the_wire_settles_at_the_wire_rate() -> None:
    wire = UartWire(BAUD, replace_states=True)
    delivered, period, t = 0, 1 / 2000, 0.0  # 2 kHz asked, the wire carries 1,589 Hz
    for k in range(2000):
        t = k * period
        wire.push(_state(k % 65535 + 1), now=t)
        delivered += len(split_frames(wire.pop_due(t)))
    rate = delivered / t
    assert rate == pytest.approx(max_frame_rate_hz(MessageType.STATE, BAUD), rel=0.02)
    assert wire.replaced > 0


def test_a_bad_baud_is_refused() -> None:
    with pytest.raises(ValueError, match='baud'):
        UartWire(0)


@settings(max_examples=200, deadline=None)
@given(theta=st.floats(-0.2, 0.2), current=st.floats(-4.0, 4.0))
def test_scalar_grid_equals_the_vectorised_interpolation(theta: float, current: float) -> None:
    grid = default_torque_map().coil1
    assert ScalarTorqueGrid(grid)(theta, current) == pytest.approx(
        float(grid.interpolate(theta, current)), abs=1e-12)


@settings(max_examples=100, deadline=None)
@given(theta=st.lists(st.floats(-0.08, 0.08), min_size=5, max_size=5),
       currents=st.lists(st.floats(0.0, 3.0), min_size=10, max_size=10))
def test_scalar_coil_torques_equal_the_torque_map(theta: list[float],
                                                  currents: list[float]) -> None:
    torque_map = default_torque_map()
    tau1, tau2 = scalar_coil_torques(torque_map)
    effort = [tau1(t, currents[2 * j]) + tau2(t, currents[2 * j + 1])
              for j, t in enumerate(theta)]
    expected = (torque_map.torque(1, np.array(theta), np.array(currents[0::2]))
                + torque_map.torque(2, np.array(theta), np.array(currents[1::2])))
    assert effort == pytest.approx(expected.tolist(), abs=1e-12)
