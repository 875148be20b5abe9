"""Device clocks onto the robot's clock: receipt, synchronised devices, estimated offsets."""

from __future__ import annotations

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from drivers.timesync import DeviceClock, StampSource

SCIP_MODULUS_S = 2**24 / 1000.0


def test_receipt_ignores_the_device() -> None:
    assert DeviceClock(StampSource.RECEIPT).stamp(5.0, 7.0) == 7.0


@given(st.floats(1e9, 2e9), st.floats(-2.0, 2.0))
def test_a_synchronised_counter_is_unwrapped_near_receipt(t: float, lag: float) -> None:
    """The device read t (ms modulo 2**24); the robot's clock read t + lag at receipt,
    late by transport or early by a coarse sim clock."""
    clock = DeviceClock(StampSource.DEVICE, modulus_s=SCIP_MODULUS_S)
    reading = round(t * 1000.0) % 2**24 / 1000.0
    assert abs(clock.stamp(reading, t + lag) - round(t * 1000.0) / 1000.0) < 1e-6


def test_an_absolute_device_clock_is_used_as_is() -> None:
    assert DeviceClock(StampSource.DEVICE).stamp(12.5, 13.0) == 12.5


def test_estimated_offset_is_the_lower_envelope_of_delays() -> None:
    rng = np.random.default_rng(0)
    clock = DeviceClock(StampSource.ESTIMATE, window=100)
    offset = 1000.0
    errors = []
    for i in range(300):
        device = 0.025 * i
        delay = 0.002 + rng.exponential(0.01)  # never negative
        stamped = clock.stamp(device, device + offset + delay)
        errors.append(stamped - (device + offset))
    late = np.array(errors[100:])
    assert np.all(late >= 0) and np.all(late < 0.004)


def test_estimate_follows_a_step_but_not_a_spike() -> None:
    clock = DeviceClock(StampSource.ESTIMATE, window=50, jump_s=0.5, confirm=5)
    for i in range(50):
        clock.stamp(0.1 * i, 0.1 * i + 10.0)
    # One reading 3 s late is a delay spike: stamped with the old offset.
    assert abs(clock.stamp(5.0, 18.0) - 15.0) < 1e-9
    # The sensor rebooted: its counter restarts at 0 while the robot's clock runs on.
    stamps = [clock.stamp(0.1 * i, 20.0 + 0.1 * i) for i in range(10)]
    assert abs(stamps[-1] - (20.0 + 0.9)) < 1e-9
    assert clock.resets == 1


def test_estimate_unwraps_a_counter_wrap() -> None:
    clock = DeviceClock(StampSource.ESTIMATE, modulus_s=SCIP_MODULUS_S)
    base = SCIP_MODULUS_S - 1.0
    for i in range(80):  # crosses the wrap after 40 readings
        device = (base + 0.025 * i) % SCIP_MODULUS_S
        t = 500.0 + 0.025 * i
        assert abs(clock.stamp(device, t + 0.001) - (t + 0.0)) < 0.002
    assert clock.resets == 0


def test_lasers_map_their_own_counters() -> None:
    from drivers.lasers import LaserDriverConfig, make_clock

    scip_clock = make_clock(LaserDriverConfig(kind="scip", stamp="device"))
    assert scip_clock.modulus_s == SCIP_MODULUS_S
    t = 1_457_330_400.125
    assert abs(scip_clock.stamp(round(t * 1000) % 2**24 / 1000.0, t + 0.2) - t) < 1e-6
    assert make_clock(LaserDriverConfig(kind="s300")).modulus_s is None



def test_a_warp_of_hours_is_followed_by_the_raw_counter() -> None:
    """The simulator warps by hours while the robot charges; SCIP's unwrapper cannot tell
    such a jump from a step back, so the raw counter is what is mapped."""
    from drivers import scip
    from drivers.laser import LaserScanData

    clock = DeviceClock(StampSource.DEVICE, modulus_s=SCIP_MODULUS_S)
    unwrap = scip.TimestampUnwrapper()
    for t in (1_457_535_600.0, 1_457_535_600.1, 1_457_550_000.0):  # 15:00, then 19:00
        raw = round(t * 1000) % 2**24
        d = LaserScanData(np.zeros(1, np.float32), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0,
                          timestamp_ms=unwrap.update(raw), raw_timestamp_ms=raw)
        assert abs(clock.stamp(d.device_timestamp_ms / 1000.0, t + 0.05) - t) < 1e-6
    assert unwrap.backward_steps == 1  # the unwrapped value froze at the warp
