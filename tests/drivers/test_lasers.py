"""The laser registry: sessions chosen by ``laser.kind``."""

from __future__ import annotations

import pytest

from drivers import lasers
from drivers.laser import ScipSession
from drivers.lasers import LaserDriverConfig
from drivers.s300_reader import S300Session


def test_registered_lasers_make_their_sessions() -> None:
    assert lasers.laser_kinds() == ("s300", "scip")
    scip = lasers.make_session(LaserDriverConfig(kind="scip", cluster=2))
    assert isinstance(scip, ScipSession) and scip.cluster == 2 and not scip.handshake
    urg = lasers.make_session(LaserDriverConfig(kind="scip", transport="serial", range_max_m=4.0))
    assert isinstance(urg, ScipSession) and urg.handshake and urg.range_max_m == 4.0
    s300 = lasers.make_session(LaserDriverConfig(kind="s300", s300_inverted=True))
    assert isinstance(s300, S300Session) and s300.inverted and s300.range_max_m == 30.0


def test_an_unregistered_kind_is_refused_by_name() -> None:
    with pytest.raises(ValueError, match=r"'lms' is not a registered laser \(registered: s300, scip\)"):
        LaserDriverConfig(kind="lms")


def test_a_new_laser_is_one_registration(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(lasers, "_SESSIONS", dict(lasers._SESSIONS))
    lasers.register_laser("fake", lambda c: S300Session(c.range_max_m))
    assert "fake" in lasers.laser_kinds()
    assert isinstance(lasers.make_session(LaserDriverConfig(kind="fake")), S300Session)
    with pytest.raises(ValueError, match="registered already"):
        lasers.register_laser("scip", lambda c: ScipSession())
