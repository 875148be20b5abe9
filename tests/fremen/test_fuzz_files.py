"""The map file readers under malformed input (fremen/storage.py through the grid and
hypothesis files, fremen/mapio.py): a value, StorageError or MapFormatError, never
another exception, and what loads predicts sound probabilities. Targets are
``fremen-nav bench fuzz``'s; checksum-sealed damage stands for a buggy writer."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fremen import mapio
from nodes.bench import fuzz

TARGETS = {t.name: t for t in fuzz.targets()}
FILES = ["FremenGrid.from_bytes", "MapGate hypothesis file", "mapio.load_map_yaml"]
FUZZ = settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@pytest.mark.parametrize("name", FILES)
@FUZZ
@given(seed=st.integers(0, 2**63 - 1))
def test_damaged_files_load_or_are_refused(name, seed):
    target = TARGETS[name]
    seeds = target.seeds()
    target.check(target.mutate(seeds[seed % len(seeds)], np.random.default_rng(seed)))


@FUZZ
@given(st.binary(max_size=400), st.binary(max_size=400))
def test_arbitrary_yaml_and_image_bytes(text, image):
    TARGETS["mapio.load_map_yaml"].check((text, image))


@pytest.mark.parametrize("text,message", [
    ("image: m.pgm\nresolution: " + "9" * 400 + "\norigin: [0, 0, 0]\n", "out of range"),
    ("? [a, b]\n: 1\nimage: m.pgm\n", "unhashable key"),
    ("image: " + "[" * 3000 + "\n", "nested too deeply"),
])
def test_map_yamls_that_crashed_the_reader_are_format_errors(tmp_path, text, message):
    path = tmp_path / "map.yaml"
    path.write_text(text)
    with pytest.raises(mapio.MapFormatError, match=message):
        mapio.load_map_yaml(path)
