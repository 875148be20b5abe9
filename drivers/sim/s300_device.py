"""A SICK S300 in continuous data output, as a pure state machine: scans in, telegrams out.

The S300 talks without being asked, one telegram per scan, so the device is its scan
counter and its telegram format; :class:`drivers.sim.lasers.SimulatedS300` writes the
telegrams to a pty or a TCP port.
"""

from __future__ import annotations

import numpy.typing as npt

from drivers import s300

__all__ = ["S300Device"]


class S300Device:
    """Numbers and encodes the scans of one S300 (:func:`drivers.s300.encode_telegram`)."""

    def __init__(self, device_address: int = 0x07,
                 protocol_version: int = s300.VERSION_1_03) -> None:
        self.device_address = device_address
        self.protocol_version = protocol_version
        self.scan_number = 0

    def telegram(
        self,
        distances_cm: npt.ArrayLike,
        *,
        protective: npt.ArrayLike | None = None,
        warning: npt.ArrayLike | None = None,
        reflector: npt.ArrayLike | None = None,
        status: int = 0,
        corrupt_crc: bool = False,
    ) -> bytes:
        """The next scan's telegram (advances the scan counter); ``corrupt_crc`` flips the
        CRC's last byte (fault injection)."""
        self.scan_number = (self.scan_number + 1) & 0xFFFFFFFF
        tel = s300.encode_telegram(
            distances_cm, reflector=reflector, protective=protective, warning=warning,
            scan_number=self.scan_number, telegram_number=self.scan_number & 0xFFFF,
            device_address=self.device_address, protocol_version=self.protocol_version,
            status=status)
        if corrupt_crc:
            tel = tel[:-1] + bytes((tel[-1] ^ 0xFF,))
        return tel

    def skip_scans(self, n: int) -> None:
        """Advance the scan counter by ``n`` without a telegram (scans lost on the line)."""
        self.scan_number = (self.scan_number + n) & 0xFFFFFFFF
