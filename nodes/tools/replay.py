"""``fremen-nav replay FILE.rrd``: a recorded session back on Zenoh (see
:mod:`nodes.recording.playback` for the timing, the clock and lockstep), on an embedded
router (``--listen``) or through one (``--connect``).
"""

from __future__ import annotations

from collections.abc import Callable

import zenoh

from nodes.recording.archive import read_archive
from nodes.recording.playback import Player, ReplayOptions, ReplayResult, schedule
from nodes.runtime.config import ZenohConfig
from nodes.runtime.node import open_router, zenoh_config

__all__ = ["Player", "ReplayOptions", "ReplayResult", "replay_session", "run_replay", "schedule"]


def replay_session(listen: str | None, connect: str | None) -> zenoh.Session:
    """A Zenoh session: an embedded router on ``listen``, or a client of ``connect``
    (default: the stack's default router endpoint)."""
    if listen:
        return open_router((listen,))
    zc = ZenohConfig()
    return zenoh.open(zenoh_config(zc, connect=(connect,) if connect else zc.router_listen))


def run_replay(path: str, opts: ReplayOptions, *, listen: str | None = None,
               connect: str | None = None, allow_truncated: bool = False,
               on_ready: Callable[[Player], None] | None = None) -> ReplayResult:
    """Read ``path`` and replay it (the ``fremen-nav replay`` command).

    Raises ArchiveError (bad file) or ValueError (bad options) before anything is published.
    """
    archive = read_archive(path, allow_truncated=allow_truncated)
    events = schedule(archive, opts)
    session = replay_session(listen, connect)
    player = Player(session, events, opts)
    try:
        if on_ready is not None:
            on_ready(player)
        return player.play()
    finally:
        player.close()
        session.close()
