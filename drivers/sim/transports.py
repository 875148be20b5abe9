"""The emulated devices' transports: loopback TCP servers, socketcand framing, a pty.

The device state machines (:mod:`drivers.sim.base_device`, :mod:`drivers.sim.scip_device`,
:mod:`drivers.sim.s300_device`) know nothing of sockets; these carry their bytes.

* :class:`TcpServer` accepts clients on a loopback port, one thread each.
* :class:`SocketcandServer` speaks the socketcand ASCII protocol for one CAN channel: it
  greets a client with ``< hi >``, answers ``< open CHANNEL >`` and ``< rawmode >`` with
  ``< ok >``, then sends every bus frame as ``< frame ID SECS.USECS DATA >`` and accepts
  ``< send ID DLC B0 B1 ... >``. Like a real bus it relays each client's frames to the
  other clients. Malformed input is counted in ``drops`` and ignored.
* :class:`BroadcastServer` sends the same bytes to every client (a sensor that talks
  without being asked, behind a serial-to-Ethernet converter).
* :class:`PtyPort` is the device end of a pseudo-terminal, which a driver opens with
  pyserial as it would ``/dev/ttyACM0``.
"""

from __future__ import annotations

import logging
import os
import select
import socket
import threading
import time
import tty
from collections import Counter
from collections.abc import Callable
from typing import Any, Generic, TypeVar

__all__ = [
    "RAWMODE_SETTLE_S",
    "BroadcastServer",
    "PtyPort",
    "SocketcandServer",
    "TcpClient",
    "TcpServer",
    "format_frame",
    "parse_send",
]

log = logging.getLogger("fremen_nav.sim.transports")

#: Pause between the ``< ok >`` of ``< rawmode >`` and the first frame. python-can's
#: socketcand client reads its handshake replies with single ``recv`` calls and expects
#: each to be exactly ``< ok >``, so a frame must not share a TCP segment with it.
RAWMODE_SETTLE_S = 0.05
_MAX_COMMAND = 256


class TcpClient:
    """One connection to an emulated device; sends are serialised per client."""

    def __init__(self, sock: socket.socket) -> None:
        self.sock = sock
        self.lock = threading.Lock()
        self.alive = True

    def send(self, data: bytes) -> None:
        with self.lock:
            self.sock.sendall(data)


C = TypeVar("C", bound=TcpClient)


class TcpServer(Generic[C]):
    """A loopback TCP server for an emulated device: accepts clients, one thread each.

    Subclasses set their own state first, then call ``super().__init__`` (which starts
    accepting), and implement :meth:`_new_client` and :meth:`_serve`.
    """

    def __init__(self, host: str, port: int, name: str) -> None:
        self._clients: list[C] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self.connections = 0
        self._name = name
        self._sock = socket.create_server((host, port))
        self._sock.settimeout(0.2)
        self.host, self.port = self._sock.getsockname()[:2]
        self._thread = threading.Thread(target=self._accept, name=name, daemon=True)
        self._thread.start()

    @property
    def clients(self) -> int:
        with self._lock:
            return len(self._clients)

    def _client_list(self) -> list[C]:
        with self._lock:
            return list(self._clients)

    def _new_client(self, sock: socket.socket, addr: Any) -> C:
        raise NotImplementedError

    def _serve(self, client: C) -> None:
        raise NotImplementedError

    def _accept(self) -> None:
        while not self._stop.is_set():
            try:
                sock, addr = self._sock.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            client = self._new_client(sock, addr)
            with self._lock:
                self._clients.append(client)
                self.connections += 1
            threading.Thread(target=self._serve, args=(client,), name=f"{self._name}-client",
                             daemon=True).start()

    def _remove(self, client: C) -> None:
        client.alive = False
        with self._lock:
            if client in self._clients:
                self._clients.remove(client)
        try:
            client.sock.close()
        except OSError:
            pass

    def drop_clients(self) -> None:
        """Close every client connection (fault injection: a pulled cable)."""
        for c in self._client_list():
            try:
                c.sock.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            self._remove(c)

    def close(self) -> None:
        self._stop.set()
        self._sock.close()
        self.drop_clients()
        self._thread.join(timeout=1.0)


# --------------------------------------------------------------------- socketcand


def format_frame(can_id: int, data: bytes, t_s: float) -> bytes:
    """``< frame ID SECS.USECS DATA >``: 3 hex digits for 11-bit IDs, 8 for 29-bit."""
    ident = f"{can_id:03X}" if can_id <= 0x7FF else f"{can_id:08X}"
    secs = int(t_s)
    usecs = int(round((t_s - secs) * 1e6))
    if usecs >= 1_000_000:
        secs, usecs = secs + 1, usecs - 1_000_000
    return f"< frame {ident} {secs}.{usecs:06d} {data.hex().upper()} >".encode("ascii")


def parse_send(body: str) -> tuple[int, bytes]:
    """Parse the inside of ``< send ID DLC B0 ... >`` (without the angle brackets).

    Raises ``ValueError`` for anything malformed: a bad ID, a DLC above 8 or one that
    disagrees with the number of data bytes.
    """
    parts = body.split()
    if len(parts) < 3 or parts[0] != "send":
        raise ValueError(f"not a send command: {body!r}")
    if len(parts[1]) not in (3, 8):
        raise ValueError(f"bad CAN id {parts[1]!r}")
    can_id = int(parts[1], 16)
    dlc = int(parts[2], 16)
    data = bytes(int(b, 16) for b in parts[3:])
    if not 0 <= dlc <= 8 or len(data) != dlc:
        raise ValueError(f"DLC {dlc} with {len(data)} data bytes")
    if can_id < 0 or (len(parts[1]) == 3 and can_id > 0x7FF) or can_id > 0x1FFFFFFF:
        raise ValueError(f"CAN id {parts[1]} out of range")
    return can_id, data


class _CanClient(TcpClient):
    def __init__(self, sock: socket.socket, addr: Any) -> None:
        super().__init__(sock)
        self.addr = addr
        self.raw_from: float | None = None  # monotonic time from which frames flow


class SocketcandServer(TcpServer[_CanClient]):
    """A socketcand-protocol server for one CAN channel, on ``host:port`` (0: any free).

    ``on_frame(can_id, data)`` is called (on a client thread) for every well-formed
    ``< send >``; :meth:`broadcast` sends frames to every client in raw mode. Relayed
    frames are stamped with ``clock()`` (the simulator passes its sim time).
    """

    def __init__(
        self,
        on_frame: Callable[[int, bytes], None],
        host: str = "127.0.0.1",
        port: int = 0,
        channel: str = "vcan0",
        clock: Callable[[], float] = time.time,
    ) -> None:
        self.channel = channel
        self._on_frame = on_frame
        self._clock = clock
        self.drops: Counter[str] = Counter()
        self.frames_in = 0
        self.frames_out = 0
        super().__init__(host, port, "socketcand")

    def _new_client(self, sock: socket.socket, addr: Any) -> _CanClient:
        return _CanClient(sock, addr)

    @property
    def raw_clients(self) -> int:
        """Clients in raw mode that frames are flowing to."""
        now = time.monotonic()
        return sum(1 for c in self._client_list() if c.raw_from is not None and now >= c.raw_from)

    def _serve(self, client: _CanClient) -> None:
        buf = b""
        try:
            client.send(b"< hi >")
            client.sock.settimeout(0.5)
            while not self._stop.is_set() and client.alive:
                try:
                    chunk = client.sock.recv(4096)
                except TimeoutError:
                    continue
                if not chunk:
                    break
                buf += chunk
                while True:
                    start = buf.find(b"<")
                    if start < 0:
                        if buf.strip():
                            self.drops["garbage"] += 1
                        buf = b""
                        break
                    end = buf.find(b">", start)
                    if end < 0:
                        if len(buf) - start > _MAX_COMMAND:
                            self.drops["overflow"] += 1
                            buf = b""
                        else:
                            buf = buf[start:]
                        break
                    if buf[:start].strip():
                        self.drops["garbage"] += 1
                    self._command(client, buf[start + 1 : end])
                    buf = buf[end + 1 :]
        except OSError:
            pass
        finally:
            self._remove(client)

    def _command(self, client: _CanClient, raw: bytes) -> None:
        try:
            body = raw.decode("ascii").strip()
        except UnicodeDecodeError:
            self.drops["non_ascii"] += 1
            return
        word = body.split(" ", 1)[0]
        if word == "open":
            if body.split()[1:] == [self.channel]:
                client.send(b"< ok >")
            else:
                self.drops["bad_channel"] += 1
                client.send(b"< error could not open bus >")
        elif word == "rawmode":
            client.send(b"< ok >")
            client.raw_from = time.monotonic() + RAWMODE_SETTLE_S
        elif word == "echo":
            client.send(b"< echo >")
        elif word == "send":
            try:
                can_id, data = parse_send(body)
            except ValueError:
                self.drops["bad_send"] += 1
                return
            self.frames_in += 1
            try:
                self._on_frame(can_id, data)
            except Exception:  # the emulated base must outlive a bad frame
                self.drops["handler_error"] += 1
                log.exception("CAN frame handler failed")
            # A bus: every other node sees the frame too.
            self._send_all([format_frame(can_id, data, self._clock())], exclude=client)
        else:
            self.drops["unknown_command"] += 1
            client.send(b"< error unknown command >")

    def _send_all(self, frames: list[bytes], exclude: _CanClient | None = None) -> None:
        if not frames:
            return
        payload = b"".join(frames)
        now = time.monotonic()
        targets = [c for c in self._client_list()
                   if c is not exclude and c.raw_from is not None and now >= c.raw_from]
        for c in targets:
            try:
                c.send(payload)
                self.frames_out += len(frames)
            except OSError:
                self._remove(c)

    def broadcast(self, frames: list[tuple[int, bytes]], t_s: float) -> None:
        """Send ``(can_id, data)`` frames, stamped ``t_s``, to every client in raw mode."""
        self._send_all([format_frame(i, d, t_s) for i, d in frames])

    def broadcast_cycles(self, cycles: list[tuple[float, list[tuple[int, bytes]]]]) -> None:
        """Send several bus cycles at once: ``(t_s, frames)`` each, every frame stamped
        with its cycle's time."""
        self._send_all([format_frame(i, d, t) for t, frames in cycles for i, d in frames])


# ------------------------------------------------------------------ broadcast


class BroadcastServer(TcpServer[TcpClient]):
    """A TCP server sending the same bytes to every client; what they send is discarded."""

    def _new_client(self, sock: socket.socket, addr: Any) -> TcpClient:
        sock.settimeout(0.5)
        return TcpClient(sock)

    def _serve(self, client: TcpClient) -> None:
        # Only to notice a client that hung up.
        while not self._stop.is_set():
            try:
                if not client.sock.recv(4096):
                    break
            except TimeoutError:
                continue
            except OSError:
                break
        self._remove(client)

    def send(self, data: bytes) -> int:
        """Send to every client; returns how many got it."""
        n = 0
        for c in self._client_list():
            try:
                c.send(data)
                n += 1
            except OSError:
                self._remove(c)
        return n


# ------------------------------------------------------------------------ pty


class PtyPort:
    """The device end of a pseudo-terminal: what a sensor behind a serial adapter sees.

    The driver opens :attr:`device` (``/dev/pts/N``) with pyserial, as it would open
    ``/dev/ttyACM0``. This side keeps the slave open as well, so the line stays up (no
    EIO on the master) while the driver closes and reopens it, as a real sensor stays
    powered across a reconnect; and it makes the line raw at once, so bytes written
    before the driver opens it are neither echoed nor translated. Writes are atomic with
    respect to each other and never block for long: when nobody reads and the kernel's
    buffer stays full for ``write_timeout_s``, the rest is dropped and counted in
    ``overruns``, like a UART whose FIFO overflows.
    """

    def __init__(self, write_timeout_s: float = 0.5) -> None:
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        os.set_blocking(self._master, False)
        self.device = os.ttyname(self._slave)
        self.write_timeout_s = write_timeout_s
        self._wlock = threading.Lock()
        self.closed = False
        self.overruns = 0
        self.bytes_written = 0

    def write(self, data: bytes) -> bool:
        """Send ``data`` to the driver; False if (part of) it was dropped."""
        view = memoryview(data)
        with self._wlock:
            deadline = time.monotonic() + self.write_timeout_s
            while view:
                if self.closed:
                    return False
                try:
                    n = os.write(self._master, view)
                except BlockingIOError:
                    n = 0
                except OSError:
                    return False
                view = view[n:]
                self.bytes_written += n
                if view:
                    left = deadline - time.monotonic()
                    if left <= 0:
                        self.overruns += 1
                        return False
                    select.select([], [self._master], [], min(left, 0.05))
        return True

    def read(self, timeout_s: float) -> bytes:
        """What the driver sent, waiting up to ``timeout_s``; ``b""`` if nothing.

        Call from one thread only, and not after :meth:`close`."""
        if self.closed:
            return b""
        try:
            ready, _, _ = select.select([self._master], [], [], timeout_s)
            return os.read(self._master, 65536) if ready else b""
        except (BlockingIOError, InterruptedError):
            return b""
        except (OSError, ValueError):
            return b""

    def close(self) -> None:
        """Close both ends: the device disappears (the driver's next read fails)."""
        with self._wlock:
            if self.closed:
                return
            self.closed = True
            for fd in (self._master, self._slave):
                try:
                    os.close(fd)
                except OSError:
                    pass
