"""The emulated SICK S300: numbered telegrams and its faults (no sockets)."""

from __future__ import annotations

import numpy as np
import pytest

from drivers import s300
from drivers.sim.s300_device import S300Device


def test_telegrams_count_scans_and_can_be_corrupted() -> None:
    dev = S300Device(device_address=0x07)
    parser = s300.S300StreamParser()
    scans = parser.feed(dev.telegram(np.full(541, 250)))
    assert [s.scan_number for s in scans] == [1] and scans[0].device_address == 0x07
    dev.skip_scans(3)
    assert parser.feed(dev.telegram(np.full(541, 250)))[0].scan_number == 5
    bad = dev.telegram(np.full(541, 250), corrupt_crc=True)
    with pytest.raises(s300.S300CrcError):
        s300.decode_telegram(bad)
