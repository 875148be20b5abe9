"""The emulated lasers: a device state machine on a transport, streaming given scans.

* :class:`ScipLaserServer` plays a UST-10LX over TCP: one :class:`~drivers.sim.scip_device.ScipLink`
  per client, all on one :class:`~drivers.sim.scip_device.ScipSensor`.
* :class:`SerialScipLaser` plays a URG-04LX on a pseudo-terminal (its USB-CDC serial
  port): it boots in SCIP 1.1 and needs the ``SCIP2.0`` handshake first. The mode and a
  running ``MD`` survive the driver closing and reopening the port, as on the real
  sensor; :meth:`~SerialScipLaser.power_cycle` returns it to its boot state.
* :class:`SimulatedS300` plays a SICK S300 in continuous data output, on a pty or a TCP
  port, with fault injection (garbage, corrupted CRCs, lost scans).

The caller paces the scans (``publish``); the command handling runs on a thread per
connection. One lock per device orders a command's reply before any scan it starts.
"""

from __future__ import annotations

import socket
import threading
from typing import Any

import numpy.typing as npt

from drivers import s300, scip
from drivers.sim.s300_device import S300Device
from drivers.sim.scip_device import ScipLink, ScipSensor
from drivers.sim.transports import BroadcastServer, PtyPort, TcpClient, TcpServer

__all__ = ["ScipLaserServer", "SerialScipLaser", "SimulatedS300"]


class _LaserClient(TcpClient):
    def __init__(self, sock: socket.socket, link: ScipLink) -> None:
        super().__init__(sock)
        self.link = link


class ScipLaserServer(TcpServer[_LaserClient]):
    """A UST-10LX on ``host:port`` (0: any free), streaming the scans it is given."""

    def __init__(
        self,
        params: scip.SensorParams = scip.UST_10LX,
        host: str = "127.0.0.1",
        port: int = 0,
    ) -> None:
        self.sensor = ScipSensor(params, scip2_at_boot=True)
        self.params = params
        self._device_lock = threading.Lock()
        super().__init__(host, port, "scip")

    def _new_client(self, sock: socket.socket, addr: Any) -> _LaserClient:
        with self._device_lock:
            return _LaserClient(sock, self.sensor.link())

    def _serve(self, client: _LaserClient) -> None:
        client.sock.settimeout(0.5)
        try:
            while not self._stop.is_set() and client.alive:
                try:
                    chunk = client.sock.recv(4096)
                except TimeoutError:
                    continue
                if not chunk:
                    break
                with self._device_lock:
                    reply = client.link.feed(chunk)
                    if reply:
                        client.send(reply)
        except OSError:
            pass
        finally:
            self._remove(client)

    def publish(self, steps_mm: npt.ArrayLike, timestamp_ms: int) -> None:
        """A new scan: ``n_steps`` ranges in mm (AMIN..AMAX), the sensor's ms clock."""
        dead = []
        with self._device_lock:
            self.sensor.new_scan(steps_mm, timestamp_ms)
            if not self.sensor.laser_on:
                return
            for c in self._client_list():
                data = c.link.scan_reply()
                if data is None:
                    continue
                try:
                    c.send(data)
                    self.sensor.scans_sent += 1
                except OSError:
                    dead.append(c)
        for c in dead:
            self._remove(c)


class SerialScipLaser:
    """A URG-04LX on a pseudo-terminal, streaming the scans it is given.

    The driver opens :attr:`device` with pyserial as it would ``/dev/ttyACM0``. It boots
    in SCIP 1.1 unless ``scip2_at_boot`` (see :mod:`drivers.sim.scip_device`).
    """

    def __init__(
        self, params: scip.SensorParams = scip.URG_04LX, *, scip2_at_boot: bool = False
    ) -> None:
        self.params = params
        self.sensor = ScipSensor(params, scip2_at_boot=scip2_at_boot)
        self._link = self.sensor.link()  # one line, whoever opens it
        self.port = PtyPort()
        self.device = self.port.device
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, name="urg-pty", daemon=True)
        self._thread.start()

    @property
    def streaming(self) -> bool:
        """An ``MD``/``MS`` is running."""
        with self._lock:
            return self._link.streaming

    @property
    def handshakes(self) -> int:
        return self.sensor.handshakes

    @property
    def ignored_scip1(self) -> int:
        return self.sensor.ignored_scip1

    def _serve(self) -> None:
        while not self._stop.is_set():
            data = self.port.read(0.05)
            if not data:
                continue
            with self._lock:
                reply = self._link.feed(data)
                if reply:
                    self.port.write(reply)

    def publish(self, steps_mm: npt.ArrayLike, timestamp_ms: int) -> bool:
        """A new scan (``n_steps`` ranges in mm, AMIN..AMAX); sends it if ``MD`` is
        running. Returns whether a scan reply was written."""
        with self._lock:
            self.sensor.new_scan(steps_mm, timestamp_ms)
            data = self._link.scan_reply()
            if data is None:
                return False
            ok = self.port.write(data)
            if ok:
                self.sensor.scans_sent += 1
        return ok

    def inject(self, data: bytes) -> bool:
        """Write raw bytes to the line (fault injection: noise, a corrupted reply)."""
        return self.port.write(data)

    def power_cycle(self) -> None:
        """Switch the sensor off and on: back to its boot mode, laser off, no stream."""
        with self._lock:
            self.sensor.power_cycle()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=1.0)
        self.port.close()


class SimulatedS300:
    """A SICK S300 in continuous data output, sending :func:`drivers.s300.encode_telegram`.

    ``transport="pty"``: on a pseudo-terminal; the driver opens :attr:`device`.
    ``transport="tcp"``: on ``host:port`` (0: any free), as a serial-to-Ethernet converter
    would present the RS-422 line; every client gets every telegram.

    A telegram goes out on each :meth:`publish` (the caller paces them: 25 Hz on the
    robot, as fast as a test needs here), with the scan counter incremented each time.
    Faults: :meth:`inject` writes raw bytes (garbage between telegrams),
    ``publish(corrupt_crc=True)`` sends a telegram with a wrong CRC, :meth:`skip_scans`
    makes the counter jump as if scans were lost, :meth:`drop_clients` (TCP) pulls the
    cable.
    """

    def __init__(
        self,
        transport: str = "pty",
        *,
        host: str = "127.0.0.1",
        port: int = 0,
        device_address: int = 0x07,
        protocol_version: int = s300.VERSION_1_03,
    ) -> None:
        if transport not in ("pty", "tcp"):
            raise ValueError(f"transport must be 'pty' or 'tcp', not {transport!r}")
        self.transport = transport
        self.scanner = S300Device(device_address, protocol_version)
        self.telegrams_sent = 0
        self.pty: PtyPort | None = None
        self.server: BroadcastServer | None = None
        self.device = ""
        self.host, self.port = host, port
        if transport == "pty":
            self.pty = PtyPort()
            self.device = self.pty.device
        else:
            self.server = BroadcastServer(host, port, "s300")
            self.host, self.port = self.server.host, self.server.port

    @property
    def scan_number(self) -> int:
        return self.scanner.scan_number

    @property
    def clients(self) -> int:
        """TCP clients connected (always 0 on a pty)."""
        return 0 if self.server is None else self.server.clients

    def telegram(self, distances_cm: npt.ArrayLike) -> bytes:
        """The next scan's telegram (advances the scan counter), without sending it."""
        return self.scanner.telegram(distances_cm)

    def _write(self, data: bytes) -> bool:
        if self.pty is not None:
            return self.pty.write(data)
        assert self.server is not None
        return self.server.send(data) > 0

    def publish(
        self,
        distances_cm: npt.ArrayLike,
        *,
        protective: npt.ArrayLike | None = None,
        warning: npt.ArrayLike | None = None,
        reflector: npt.ArrayLike | None = None,
        status: int = 0,
        corrupt_crc: bool = False,
    ) -> bool:
        """Send one scan's telegram; returns whether it went out (to any client)."""
        tel = self.scanner.telegram(distances_cm, protective=protective, warning=warning,
                                    reflector=reflector, status=status,
                                    corrupt_crc=corrupt_crc)
        ok = self._write(tel)
        if ok:
            self.telegrams_sent += 1
        return ok

    def inject(self, data: bytes) -> bool:
        """Write raw bytes to the line (fault injection)."""
        return self._write(data)

    def skip_scans(self, n: int) -> None:
        """Advance the scan counter by ``n`` without sending (scans lost on the line)."""
        self.scanner.skip_scans(n)

    def drop_clients(self) -> None:
        """Close every TCP client (a pulled cable); no effect on a pty."""
        if self.server is not None:
            self.server.drop_clients()

    def close(self) -> None:
        if self.pty is not None:
            self.pty.close()
        if self.server is not None:
            self.server.close()
