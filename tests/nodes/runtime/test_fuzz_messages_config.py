"""The CDR message paths and the config loader under malformed input
(nodes/runtime/messages.py, nodes/runtime/config.py): a value, MessageError or
ConfigError, never another exception. Targets are ``fremen-nav bench fuzz``'s."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from nodes.bench import fuzz
from nodes.runtime import config, keys, messages

TARGETS = {t.name: t for t in fuzz.targets()}
FUZZ = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def test_every_topic_and_service_type_and_every_node_config_is_a_target():
    types = {t.msgtype for t in keys.TOPICS} | {
        x for s in keys.SERVICES for x in (s.request_type, s.reply_type) if x}
    assert {f"messages.decode {t}" for t in types} <= set(TARGETS)
    assert {f"config.from_mapping {c.__name__}" for c in fuzz.config_classes()} <= set(TARGETS)
    assert {c.__name__ for c in fuzz.config_classes()} == {
        "StackConfig", "MapServerConfig", "SimNodeConfig", "DriverConfig", "LocaliserNodeConfig",
        "MapperNodeConfig", "PlannerConfig", "PatrolNodeConfig", "RecorderNodeConfig"}


@pytest.mark.parametrize("name", sorted(n for n in TARGETS if n.startswith("messages.")))
@FUZZ
@given(seed=st.integers(0, 2**63 - 1))
def test_mutated_cdr_decodes_or_is_a_message_error(name, seed):
    target = TARGETS[name]
    seeds = target.seeds()
    target.check(target.mutate(seeds[seed % len(seeds)], np.random.default_rng(seed)))


@pytest.mark.parametrize("typename", fuzz.message_types())
@FUZZ
@given(data=st.binary(max_size=200))
def test_arbitrary_bytes_decode_or_are_a_message_error(typename, data):
    TARGETS[f"messages.decode {typename}"].check(data)


def test_random_messages_round_trip():
    rng = np.random.default_rng(0)
    for t in fuzz.message_types():
        msg = fuzz.random_message(t, rng)
        assert messages.encode(messages.decode(messages.encode(msg, t), t), t) == \
            messages.encode(msg, t)


@pytest.mark.parametrize("name", sorted(n for n in TARGETS if n.startswith("config.")))
@FUZZ
@given(seed=st.integers(0, 2**63 - 1))
def test_mutated_configs_load_or_are_a_config_error(name, seed):
    target = TARGETS[name]
    seeds = target.seeds()
    target.check(target.mutate(seeds[seed % len(seeds)], np.random.default_rng(seed)))


@pytest.mark.parametrize("text,message", [
    (b"utc_offset_s: " + b"9" * 400 + b"\n", "out of range"),
    (b"namespace: r\xe7\xd4\n", "not UTF-8"),
    (b"nodes: " + b"[" * 3000 + b"\n", "nested too deeply"),
])
def test_configs_that_crashed_the_loader_are_config_errors(tmp_path, text, message):
    path = tmp_path / "stack.yaml"
    path.write_bytes(text)
    with pytest.raises(config.ConfigError, match=message):
        config.load_stack(path)
