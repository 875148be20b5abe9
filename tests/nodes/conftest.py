"""Fixtures for node tests: an in-process router on a free loopback port."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

from nodes.runtime.config import StackConfig, ZenohConfig
from nodes.runtime.node import free_tcp_port, open_router, zenoh_config

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture
def endpoint() -> str:
    return f"tcp/127.0.0.1:{free_tcp_port()}"


@pytest.fixture
def router(endpoint: str) -> Iterator[zenoh.Session]:
    r = open_router((endpoint,))
    yield r
    r.close()


@pytest.fixture
def stack(endpoint: str) -> StackConfig:
    return StackConfig(namespace="t", zenoh=ZenohConfig(router_listen=(endpoint,)))


@pytest.fixture
def client(router: zenoh.Session, stack: StackConfig) -> Iterator[zenoh.Session]:
    s = zenoh.open(zenoh_config(stack.zenoh))
    yield s
    s.close()
