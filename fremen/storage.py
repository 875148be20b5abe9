"""Crash-safe, versioned, checksummed files.

Every file the stack persists (the FreMEn grid, hypothesis maps) goes through
:func:`atomic_write_bytes`, so a crash at any point leaves either the old file or
the new one on disk, never a torn mix. The container adds a magic string, a format
version and a SHA-256 of the payload, so a corrupt or truncated file is detected on
load instead of silently producing a wrong map.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

MAGIC = b"FREMEN-NAV\x00"


class StorageError(Exception):
    """A file is missing, corrupt, of another kind, or of an unsupported version."""


class StorageWriteError(StorageError, OSError):
    """A file could not be written (read-only store, full disk, ...); the file that was
    there before, if any, is unchanged. Also an OSError, for callers that catch those."""

    def __str__(self) -> str:
        return str(self.strerror)


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> None:
    """Write ``data`` to ``path`` atomically: temp file, fsync, rename, fsync dir.

    The temporary file lives in the destination folder because ``os.replace`` is only
    atomic within one file system.

    Raises:
        StorageWriteError: naming the file and the reason; the old file is intact.
    """
    dest = Path(path)
    tmp: str | None = None
    try:
        dest.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{dest.name}.", suffix=".tmp", dir=dest.parent)
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        # mkstemp makes the file private (0600); saved maps are meant to be shared.
        os.chmod(tmp, 0o644)
        os.replace(tmp, dest)
    except BaseException as exc:
        # Leave no stray temp files behind, whatever went wrong.
        if tmp is not None:
            try:
                os.unlink(tmp)
            except OSError:
                pass
        if isinstance(exc, OSError):
            raise StorageWriteError(
                exc.errno, f"{dest}: cannot write ({exc.strerror or exc})"
            ) from exc
        raise
    _fsync_dir(dest.parent)


def remove_stale_temps(path: str | os.PathLike[str]) -> list[Path]:
    """Remove the temporary files that :func:`atomic_write_bytes` left beside ``path``
    when its process was killed mid-write (the rename never happened, so ``path`` holds
    the previous complete file). Call only where no other writer of ``path`` runs, e.g.
    when its one writer starts. Returns the files removed."""
    dest = Path(path)
    removed = []
    for tmp in dest.parent.glob(f".{dest.name}.*.tmp"):
        try:
            tmp.unlink()
            removed.append(tmp)
        except OSError:
            pass
    return removed


def _fsync_dir(folder: Path) -> None:
    # The rename is durable only once the directory entry itself is on disk.
    try:
        dfd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(dfd)
    except OSError:
        pass
    finally:
        os.close(dfd)


def pack(kind: str, version: int, meta: dict[str, Any], arrays: dict[str, np.ndarray]) -> bytes:
    """Serialise arrays and JSON metadata into one checksummed container.

    Layout: ``MAGIC | header-length (8 bytes LE) | header JSON | payload``, where the
    payload is an uncompressed ``.npz`` and the header holds the kind, the version, the
    metadata, a SHA-256 of those three, and the payload's SHA-256.
    """
    buf = io.BytesIO()
    np.savez(buf, **arrays)  # type: ignore[arg-type]
    payload = buf.getvalue()
    described = {"kind": kind, "version": version, "meta": meta}
    header = json.dumps(
        {
            **described,
            "header_sha256": _digest(described),
            "payload_sha256": hashlib.sha256(payload).hexdigest(),
            "payload_bytes": len(payload),
        },
        sort_keys=True,
    ).encode()
    return MAGIC + len(header).to_bytes(8, "little") + header + payload


def _digest(described: dict[str, Any]) -> str:
    # The metadata (a grid's resolution, origin, Ω) matters as much as the arrays: a
    # flipped digit there would put the whole map in the wrong place.
    return hashlib.sha256(json.dumps(described, sort_keys=True).encode()).hexdigest()


def unpack(
    data: bytes, kind: str, versions: tuple[int, ...], source: str = "<bytes>"
) -> tuple[int, dict[str, Any], dict[str, np.ndarray]]:
    """Verify and decode a container written by :func:`pack`.

    Raises :class:`StorageError` naming ``source`` on a wrong magic, kind or version,
    a truncated file, or a checksum mismatch.
    """
    if not data.startswith(MAGIC):
        raise StorageError(f"{source}: not a fremen-nav file (bad magic)")
    off = len(MAGIC)
    if len(data) < off + 8:
        raise StorageError(f"{source}: truncated header")
    hlen = int.from_bytes(data[off : off + 8], "little")
    off += 8
    if hlen <= 0 or len(data) < off + hlen:
        raise StorageError(f"{source}: truncated header")
    try:
        header = json.loads(data[off : off + hlen])
    except ValueError as exc:
        raise StorageError(f"{source}: corrupt header ({exc})") from exc
    payload = data[off + hlen :]
    if not isinstance(header, dict):
        raise StorageError(f"{source}: corrupt header (not an object)")
    described = {k: header.get(k) for k in ("kind", "version", "meta")}
    if header.get("header_sha256") != _digest(described):
        raise StorageError(f"{source}: header checksum mismatch, the file is corrupt")
    if header.get("kind") != kind:
        raise StorageError(f"{source}: holds a {header.get('kind')!r}, expected {kind!r}")
    version = header.get("version")
    if version not in versions:
        raise StorageError(
            f"{source}: format version {version} is not supported (supported: {versions})"
        )
    if len(payload) != header.get("payload_bytes"):
        raise StorageError(
            f"{source}: truncated payload ({len(payload)} of {header.get('payload_bytes')} bytes)"
        )
    if hashlib.sha256(payload).hexdigest() != header.get("payload_sha256"):
        raise StorageError(f"{source}: checksum mismatch, the file is corrupt")
    try:
        with np.load(io.BytesIO(payload), allow_pickle=False) as npz:
            arrays = {k: npz[k] for k in npz.files}
    except Exception as exc:  # a valid checksum over a bad npz: written by a buggy writer
        raise StorageError(f"{source}: unreadable payload ({exc})") from exc
    meta = header.get("meta")
    if not isinstance(meta, dict):
        raise StorageError(f"{source}: corrupt header (meta is not an object)")
    return int(version), dict(meta), arrays


def read_file(path: str | os.PathLike[str]) -> bytes:
    """Read a whole file, turning OS errors into :class:`StorageError`."""
    try:
        return Path(path).read_bytes()
    except OSError as exc:
        raise StorageError(f"{path}: cannot read ({exc.strerror or exc})") from exc
