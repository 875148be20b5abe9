"""Stamping sensor data at the sensor: device clocks mapped onto the robot's clock.

A scan is worth only as much as its stamp. Stamped when the driver decodes it, it carries
every delay between the sensor and the decoder (a TCP buffer, a busy core, under sim time
the granularity of ``{ns}/clock``), and the localiser then pairs it with the odometry of
another instant: at 0.6 m/s, 50 ms of skew is 3 cm of error, and at a 10× real-time
factor every wall millisecond is ten. So each device's own timestamp is mapped onto the
robot's clock, in one of three ways (:class:`StampSource`):

* ``receipt``: the robot's clock when the data was decoded (no device clock is trusted).
* ``device``: the device's clock *is* the robot's clock, possibly modulo a counter width:
  a simulated device, or a sensor synchronised by PTP. The stamp is the instant nearest
  the receipt time that has the device's reading.
* ``estimate``: a free-running device clock (a Hokuyo's millisecond counter since power-up).
  The offset to the robot's clock is the lower envelope of ``receipt − device`` over a
  sliding window: transport delays only ever add to it, so the smallest value seen is the
  closest to the true offset. A jump of the offset (the sensor rebooted, the robot's
  clock was set) restarts the estimate.
"""

from __future__ import annotations

import collections
import math
from enum import Enum

__all__ = ["DeviceClock", "StampSource"]


class StampSource(Enum):
    RECEIPT = "receipt"
    DEVICE = "device"
    ESTIMATE = "estimate"


class DeviceClock:
    """Maps one device's timestamps onto the robot's clock.

    Args:
        source: how (see the module docstring).
        modulus_s: the device counter's period in seconds (a SCIP stamp is ms modulo
            2**24: 16777.216 s), or None for an absolute clock.
        window: ``estimate``: how many recent offsets the lower envelope spans.
        jump_s: ``estimate``: an offset this far below the envelope, or this far above it
            for ``confirm`` readings in a row (one late reading is a delay spike, ten are
            a clock step), restarts the estimate.
        confirm: see ``jump_s``.
    """

    def __init__(
        self,
        source: StampSource,
        modulus_s: float | None = None,
        window: int = 200,
        jump_s: float = 0.5,
        confirm: int = 10,
    ) -> None:
        if modulus_s is not None and not modulus_s > 0:
            raise ValueError("modulus_s must be positive")
        if window < 1 or confirm < 1 or not jump_s > 0:
            raise ValueError("window and confirm must be >= 1, jump_s > 0")
        self.source = source
        self.modulus_s = modulus_s
        self.window = window
        self.jump_s = jump_s
        self.confirm = confirm
        self._offsets: collections.deque[float] = collections.deque(maxlen=window)
        self._high_run = 0
        self.resets = 0

    def reset(self) -> None:
        """Forget the offset (a new connection to the device)."""
        self._offsets.clear()
        self._high_run = 0

    def stamp(self, device_s: float | None, receipt_s: float) -> float:
        """The robot-clock stamp of data the device stamped ``device_s`` (None: no
        device stamp) and the driver decoded at ``receipt_s`` (robot clock)."""
        if self.source is StampSource.RECEIPT or device_s is None or not math.isfinite(device_s):
            return receipt_s
        if self.source is StampSource.DEVICE:
            if self.modulus_s is None:
                return device_s
            m = self.modulus_s
            # The instant nearest receipt with the device's reading modulo m.
            d = (device_s - receipt_s) % m
            if d >= m / 2:
                d -= m
            return receipt_s + d
        offset = receipt_s - device_s
        if self.modulus_s is not None:
            # A wrap of the counter shows as an offset jump of one modulus: fold it away.
            if self._offsets:
                ref = min(self._offsets)
                offset = ref + ((offset - ref + self.modulus_s / 2) % self.modulus_s
                                - self.modulus_s / 2)
        if self._offsets:
            low = min(self._offsets)
            if offset < low - self.jump_s:
                self._restart()
            elif offset > low + self.jump_s:
                self._high_run += 1
                if self._high_run >= self.confirm:
                    self._restart()
            else:
                self._high_run = 0
        self._offsets.append(offset)
        # receipt − (this reading's delay beyond the least delay seen): the device
        # instant on the robot's clock, without unfolding the counter.
        return receipt_s - (offset - min(self._offsets))

    def _restart(self) -> None:
        self._offsets.clear()
        self._high_run = 0
        self.resets += 1
