"""Tests for fremen.mapio: map_server PGM/PNG + YAML maps in trinary, scale and raw modes.

Expected values in the literal fixtures were worked out by hand from Nav2's map_io rules
(p = 1 − v/255, or v/255 with negate; strict threshold comparisons; rint in scale).
"""

from __future__ import annotations

import os
import stat
import tempfile
import warnings
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from PIL import Image

from fremen import mapio
from fremen.mapio import (
    MapFormatError,
    MapLossWarning,
    MapMeta,
    load_map_yaml,
    probabilities_to_occupancy,
    save_map_yaml,
)
from tests.helpers import MAPS, needs_maps

# --------------------------------------------------------------------------- helpers




def _map(name: str) -> Path:
    return MAPS / f"{name}.yaml"


def _write_pgm(path: Path, pixels: list[list[int]], maxval: int = 255) -> None:
    rows, cols = len(pixels), len(pixels[0])
    dtype = ">u2" if maxval > 255 else "u1"
    body = np.asarray(pixels, dtype=dtype).tobytes()
    path.write_bytes(b"P5\n%d %d\n%d\n" % (cols, rows, maxval) + body)


def _write_yaml(path: Path, image: object = "map.pgm", **fields: object) -> Path:
    doc: dict[str, object] = {
        "image": image,
        "resolution": 0.05,
        "origin": [1.0, -2.0, 0.5],
        "negate": 0,
        "occupied_thresh": 0.65,
        "free_thresh": 0.196,
    }
    doc.update(fields)
    doc = {k: v for k, v in doc.items() if v is not None}
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


def _fixture(tmp_path: Path, pixels: list[list[int]], **fields: object) -> Path:
    _write_pgm(tmp_path / "map.pgm", pixels)
    return _write_yaml(tmp_path / "map.yaml", **fields)


# 3 wide × 2 high, top image row first. Row 1 of the image is row 0 of the grid.
PIXELS = [[0, 205, 254], [255, 100, 128]]

# -------------------------------------------------------- tiny literal fixtures


@pytest.mark.parametrize(
    ("mode", "negate", "expected"),
    [
        # p: 0→1.0, 205→0.19608, 254→0.0039, 255→0, 100→0.6078, 128→0.498
        ("trinary", 0, [[0, -1, -1], [100, -1, 0]]),
        # negate, p = v/255: 0→0, 205→0.804, 254→0.996, 255→1, 100→0.392, 128→0.502
        ("trinary", 1, [[100, -1, -1], [0, 100, 100]]),
        # in between: rint(100·(p − 0.196)/0.454): 100→rint(90.71)=91, 128→rint(66.53)=67,
        # 205→rint(0.017)=0
        ("scale", 0, [[0, 91, 67], [100, 0, 0]]),
        ("scale", 1, [[100, 43, 67], [0, 100, 100]]),
        # raw: the pixel value, > 100 → unknown; negate is ignored (as in Nav2)
        ("raw", 0, [[-1, 100, -1], [0, -1, -1]]),
        ("raw", 1, [[-1, 100, -1], [0, -1, -1]]),
    ],
)
def test_literal_pgm_each_mode(tmp_path: Path, mode: str, negate: int, expected: list) -> None:
    grid, meta = load_map_yaml(_fixture(tmp_path, PIXELS, mode=mode, negate=negate))
    assert grid.dtype == np.int8
    assert grid.shape == (2, 3)
    assert grid.flags.c_contiguous
    np.testing.assert_array_equal(grid, np.array(expected, dtype=np.int8))
    assert meta == MapMeta(
        resolution_m=0.05,
        origin=(1.0, -2.0, 0.5),
        mode=mode,
        negate=bool(negate),
        occupied_thresh=0.65,
        free_thresh=0.196,
    )


def test_raw_values_pass_through(tmp_path: Path) -> None:
    grid, _ = load_map_yaml(_fixture(tmp_path, [[0, 1, 50], [100, 101, 255]], mode="raw"))
    np.testing.assert_array_equal(grid, [[100, -1, -1], [0, 1, 50]])


def test_unknown_grey_is_free_with_nav2_default_free_thresh(tmp_path: Path) -> None:
    # 205 is p = 50/255 ≈ 0.196 < 0.25: map_server loads map_saver's "unknown" as free.
    grid, meta = load_map_yaml(_fixture(tmp_path, PIXELS, free_thresh=0.25))
    np.testing.assert_array_equal(grid, [[0, -1, -1], [100, 0, 0]])
    assert meta.free_thresh == 0.25


def test_threshold_comparison_matches_nav2_rounding(tmp_path: Path) -> None:
    # Nav2 computes p = 1 − 204/255 = 0.19999999999999996 < 0.2 → free, whereas
    # (255 − 204)/255 would be exactly 0.2 → unknown.
    grid, _ = load_map_yaml(_fixture(tmp_path, [[204]], free_thresh=0.2))
    assert grid.tolist() == [[0]]
    # Strictly greater than occupied_thresh is needed: p = 1 − 51/255 = 0.8 exactly.
    grid, _ = load_map_yaml(_fixture(tmp_path, [[51], [50]], occupied_thresh=0.8))
    assert grid.tolist() == [[100], [-1]]


def test_defaults_when_optional_keys_absent(tmp_path: Path) -> None:
    path = _fixture(
        tmp_path, PIXELS, negate=None, occupied_thresh=None, free_thresh=None, mode=None
    )
    assert set(yaml.safe_load(path.read_text())) == {"image", "resolution", "origin"}
    grid, meta = load_map_yaml(path)
    assert (meta.mode, meta.negate, meta.occupied_thresh, meta.free_thresh) == (
        "trinary",
        False,
        0.65,
        0.25,
    )
    np.testing.assert_array_equal(grid, [[0, -1, -1], [100, 0, 0]])


def test_negate_accepts_yaml_bool(tmp_path: Path) -> None:
    _, meta = load_map_yaml(_fixture(tmp_path, PIXELS, negate=True))
    assert meta.negate is True


def test_plain_p2_pgm(tmp_path: Path) -> None:
    (tmp_path / "map.pgm").write_text("P2\n# a comment\n3 2\n255\n0 205 254\n255 100 128\n")
    grid, _ = load_map_yaml(_write_yaml(tmp_path / "map.yaml"))
    np.testing.assert_array_equal(grid, [[0, -1, -1], [100, -1, 0]])


def test_sixteen_bit_pgm_raw(tmp_path: Path) -> None:
    # 25700 / 65535 · 255 = 100 exactly; 65535 → 255 → unknown.
    _write_pgm(tmp_path / "map.pgm", [[0, 25700, 65535]], maxval=65535)
    grid, _ = load_map_yaml(_write_yaml(tmp_path / "map.yaml", mode="raw"))
    assert grid.tolist() == [[0, 100, -1]]


def test_png_grey(tmp_path: Path) -> None:
    Image.fromarray(np.array(PIXELS, dtype=np.uint8)).save(tmp_path / "map.png")
    grid, _ = load_map_yaml(_write_yaml(tmp_path / "map.yaml", image="map.png"))
    np.testing.assert_array_equal(grid, [[0, -1, -1], [100, -1, 0]])


def test_rgb_channels_are_averaged(tmp_path: Path) -> None:
    # (255, 0, 0) averages to 85: p = 0.667 > 0.65 → occupied. (10, 11, 11) → 10.67 → 11.
    rgb = np.array([[[255, 0, 0], [10, 11, 11], [254, 254, 254]]], dtype=np.uint8)
    Image.fromarray(rgb).save(tmp_path / "map.png")
    grid, _ = load_map_yaml(_write_yaml(tmp_path / "map.yaml", image="map.png"))
    assert grid.tolist() == [[100, 100, 0]]
    grid, _ = load_map_yaml(_write_yaml(tmp_path / "map.yaml", image="map.png", mode="raw"))
    assert grid.tolist() == [[85, 11, -1]]


def test_alpha_in_scale_and_trinary(tmp_path: Path) -> None:
    # Grey + alpha. Scale: any pixel that is not fully opaque is unknown (Nav2).
    la = np.array([[[0, 0], [0, 254], [0, 255], [254, 255], [254, 0]]], dtype=np.uint8)
    Image.fromarray(la, mode="LA").save(tmp_path / "map.png")
    grid, _ = load_map_yaml(_write_yaml(tmp_path / "map.yaml", image="map.png", mode="scale"))
    assert grid.tolist() == [[-1, -1, 100, 0, -1]]
    # Trinary averages alpha in as a fourth channel: (3·254 + 0)/4 = 190.5 → p = 0.253
    # → unknown; (3·0 + 255)/4 = 63.75 → p = 0.75 → occupied.
    grid, _ = load_map_yaml(_write_yaml(tmp_path / "map.yaml", image="map.png"))
    assert grid.tolist() == [[100, 100, 100, 0, -1]]
    # Raw ignores alpha.
    grid, _ = load_map_yaml(_write_yaml(tmp_path / "map.yaml", image="map.png", mode="raw"))
    assert grid.tolist() == [[0, 0, 0, -1, -1]]


def test_image_relative_to_yaml_folder_not_cwd(tmp_path: Path, monkeypatch) -> None:
    sub = tmp_path / "maps"
    sub.mkdir()
    path = _fixture(sub, PIXELS)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    grid, _ = load_map_yaml(os.path.relpath(path, elsewhere))
    assert grid.shape == (2, 3)


def test_absolute_image_path(tmp_path: Path) -> None:
    img_dir = tmp_path / "images"
    img_dir.mkdir()
    _write_pgm(img_dir / "m.pgm", PIXELS)
    path = _write_yaml(tmp_path / "map.yaml", image=str(img_dir / "m.pgm"))
    grid, _ = load_map_yaml(path)
    np.testing.assert_array_equal(grid, [[0, -1, -1], [100, -1, 0]])


# ------------------------------------------------------------------ strict errors


def test_unknown_key_names_key_and_file(tmp_path: Path) -> None:
    path = _fixture(tmp_path, PIXELS, occupied_threshold=0.7)
    with pytest.raises(MapFormatError) as err:
        load_map_yaml(path)
    assert "occupied_threshold" in str(err.value)
    assert str(path) in str(err.value)


@pytest.mark.parametrize("key", ["image", "resolution", "origin"])
def test_missing_required_key(tmp_path: Path, key: str) -> None:
    path = _fixture(tmp_path, PIXELS, **{key: None})
    with pytest.raises(MapFormatError, match=f"missing required key.*{key}") as err:
        load_map_yaml(path)
    assert str(path) in str(err.value)


@pytest.mark.parametrize(
    ("fields", "match"),
    [
        ({"mode": "Trinary"}, "mode"),
        ({"mode": "ternary"}, "mode"),
        ({"negate": 2}, "negate"),
        ({"negate": "no"}, "negate"),
        ({"negate": 1.0}, "negate"),
        ({"origin": [0.0, 0.0]}, "origin"),
        ({"origin": "0 0 0"}, "origin"),
        ({"origin": [0.0, "a", 0.0]}, "origin"),
        ({"resolution": 0.0}, "resolution"),
        ({"resolution": -0.05}, "resolution"),
        ({"resolution": True}, "resolution"),
        ({"resolution": ".05"}, "resolution"),
        ({"resolution": float("nan")}, "resolution"),
        ({"free_thresh": 0.7}, "thresh"),
        ({"occupied_thresh": 1.5}, "thresh"),
        ({"image": ""}, "image"),
        ({"image": 5}, "image"),
    ],
)
def test_bad_values(tmp_path: Path, fields: dict, match: str) -> None:
    path = _fixture(tmp_path, PIXELS, **fields)
    with pytest.raises(MapFormatError, match=match) as err:
        load_map_yaml(path)
    assert str(path) in str(err.value)


def test_duplicate_key_rejected(tmp_path: Path) -> None:
    _write_pgm(tmp_path / "map.pgm", PIXELS)
    path = tmp_path / "map.yaml"
    path.write_text("image: map.pgm\nresolution: 0.05\norigin: [0, 0, 0]\nresolution: 0.1\n")
    with pytest.raises(MapFormatError, match="duplicate key 'resolution'"):
        load_map_yaml(path)


@pytest.mark.parametrize("text", ["[1, 2, 3]\n", "image: [unclosed\n", "", "just a string\n"])
def test_not_a_mapping_or_invalid_yaml(tmp_path: Path, text: str) -> None:
    path = tmp_path / "map.yaml"
    path.write_text(text)
    with pytest.raises(MapFormatError) as err:
        load_map_yaml(path)
    assert str(path) in str(err.value)


def test_missing_yaml_is_file_not_found(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError):
        load_map_yaml(tmp_path / "nope.yaml")


def test_missing_image_names_path(tmp_path: Path) -> None:
    path = _write_yaml(tmp_path / "map.yaml", image="gone.pgm")
    with pytest.raises(MapFormatError, match="not found") as err:
        load_map_yaml(path)
    assert str(tmp_path / "gone.pgm") in str(err.value)


@pytest.mark.parametrize(
    "payload",
    [
        b"this is not an image at all",
        b"P5\n3 2\n255\n\x00\x01",  # truncated pixel data
        b"P5\n3 2\n",  # truncated header
        b"",
    ],
)
def test_corrupt_image_names_path(tmp_path: Path, payload: bytes) -> None:
    (tmp_path / "map.pgm").write_bytes(payload)
    path = _write_yaml(tmp_path / "map.yaml")
    with pytest.raises(MapFormatError) as err:
        load_map_yaml(path)
    assert str(tmp_path / "map.pgm") in str(err.value)


def test_map_meta_validates() -> None:
    with pytest.raises(ValueError, match="resolution"):
        MapMeta(resolution_m=0.0)
    with pytest.raises(ValueError, match="mode"):
        MapMeta(resolution_m=0.05, mode="binary")
    with pytest.raises(ValueError, match="thresh"):
        MapMeta(resolution_m=0.05, occupied_thresh=0.2, free_thresh=0.3)
    with pytest.raises(ValueError, match="origin"):
        MapMeta(resolution_m=0.05, origin=(0.0, float("inf"), 0.0))


# ------------------------------------------------------------------------- saving


def test_save_writes_expected_files(tmp_path: Path) -> None:
    meta = MapMeta(resolution_m=0.025, origin=(-1.5, 2.25, 0.1), free_thresh=0.196)
    grid = np.array([[0, 100, -1], [50, 19, 20]], dtype=np.int8)  # row 0 = bottom
    image = save_map_yaml(grid, meta, tmp_path / "out.yaml")
    assert image == tmp_path / "out.pgm"
    data = image.read_bytes()
    assert data.startswith(b"P5\n3 2\n255\n")
    # Image top row is grid row 1: 50 → 205 (between), 19 → 254, 20 → 254 (≤ rint(19.6));
    # bottom row is grid row 0: 0 → 254 (free), 100 → 0 (occupied), −1 → 205.
    assert list(data[-6:]) == [205, 254, 254, 254, 0, 205]
    doc = yaml.safe_load((tmp_path / "out.yaml").read_text())
    assert doc == {
        "image": "out.pgm",
        "mode": "trinary",
        "resolution": 0.025,
        "origin": [-1.5, 2.25, 0.1],
        "negate": 0,
        "occupied_thresh": 0.65,
        "free_thresh": 0.196,
    }
    # Files are readable by other tools and no temp files are left behind.
    assert stat.S_IMODE(image.stat().st_mode) == 0o644
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.pgm", "out.yaml"]


def test_save_scale_and_raw_pixels(tmp_path: Path) -> None:
    meta = MapMeta(resolution_m=0.05, free_thresh=0.196)
    grid = np.array([[0, 10, 50, 100, -1]], dtype=np.int8)
    with pytest.warns(MapLossWarning, match="1 unknown cell"):
        save_map_yaml(grid, meta, tmp_path / "s.yaml", mode="scale")
    # 255 − rint(2.55·v): 0→255, 10→255−rint(25.5)=229, 50→255−rint(127.5)=127, 100→0.
    assert list((tmp_path / "s.pgm").read_bytes()[-5:]) == [255, 229, 127, 0, 205]
    save_map_yaml(grid, meta, tmp_path / "r.yaml", mode="raw")
    assert list((tmp_path / "r.pgm").read_bytes()[-5:]) == [0, 10, 50, 100, 255]


def test_save_treats_out_of_range_integers_as_unknown(tmp_path: Path) -> None:
    meta = MapMeta(resolution_m=0.05)
    grid = np.array([[-5, 101, 255, 356, 7]], dtype=np.int16)
    save_map_yaml(grid, meta, tmp_path / "r.yaml", mode="raw")
    back, _ = load_map_yaml(tmp_path / "r.yaml")
    assert back.tolist() == [[-1, -1, -1, -1, 7]]


def test_save_rejects_bad_input(tmp_path: Path) -> None:
    meta = MapMeta(resolution_m=0.05)
    with pytest.raises(ValueError, match="mode"):
        save_map_yaml(np.zeros((2, 2), np.int8), meta, tmp_path / "a.yaml", mode="binary")
    with pytest.raises(ValueError, match="2-D"):
        save_map_yaml(np.zeros(4, np.int8), meta, tmp_path / "a.yaml")
    with pytest.raises(ValueError, match="dtype"):
        save_map_yaml(np.zeros((2, 2), bool), meta, tmp_path / "a.yaml")
    with pytest.raises(ValueError, match="image_format"):
        save_map_yaml(np.zeros((2, 2), np.int8), meta, tmp_path / "a.yaml", image_format="jpg")
    assert list(tmp_path.iterdir()) == []


def test_save_is_atomic_on_failure(tmp_path: Path, monkeypatch) -> None:
    meta = MapMeta(resolution_m=0.05)
    save_map_yaml(np.zeros((2, 2), np.int8), meta, tmp_path / "m.yaml")
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}

    def boom(src: object, dst: object) -> None:
        raise OSError("disk on fire")

    monkeypatch.setattr(mapio.os, "replace", boom)
    with pytest.raises(OSError, match="disk on fire"):
        save_map_yaml(np.full((3, 3), 100, np.int8), meta, tmp_path / "m.yaml")
    after = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    assert after == before  # old files intact, temp file removed


def test_trinary_unknowns_warn_with_nav2_default_free_thresh(tmp_path: Path) -> None:
    grid = np.array([[-1, 0, 100]], dtype=np.int8)
    with pytest.warns(MapLossWarning, match="1 unknown cell.*would load back as 0"):
        save_map_yaml(grid, MapMeta(resolution_m=0.05), tmp_path / "m.yaml")
    back, _ = load_map_yaml(tmp_path / "m.yaml")
    assert back.tolist() == [[0, 0, 100]]  # exactly what Nav2's map_server would give


def test_scale_png_keeps_unknowns(tmp_path: Path) -> None:
    meta = MapMeta(resolution_m=0.05, occupied_thresh=1.0, free_thresh=0.0)
    grid = np.array([[-1, 0, 37], [100, 99, -1]], dtype=np.int8)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        image = save_map_yaml(grid, meta, tmp_path / "m.yaml", mode="scale", image_format="png")
    assert image.name == "m.png"
    back, back_meta = load_map_yaml(tmp_path / "m.yaml")
    assert back_meta.mode == "scale"
    np.testing.assert_array_equal(back, grid)


def test_probabilities_to_occupancy() -> None:
    p = np.array([[0.0, 0.004, 0.005, 0.015, 0.5], [0.994, 0.996, 1.0, np.nan, 0.333]])
    out = probabilities_to_occupancy(p)
    assert out.dtype == np.int8
    # rint rounds halves to even: 0.5 → 0, 1.5 → 2.
    assert out.tolist() == [[0, 0, 0, 2, 50], [99, 100, 100, -1, 33]]
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        probabilities_to_occupancy(np.array([1.01]))
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        probabilities_to_occupancy(np.array([-np.inf]))
    with pytest.raises(ValueError, match="float"):
        probabilities_to_occupancy(np.array([1, 0]))


def test_save_float_probabilities(tmp_path: Path) -> None:
    meta = MapMeta(resolution_m=0.05, free_thresh=0.196)
    p = np.array([[np.nan, 0.1, 0.9], [0.4, 0.0, 1.0]], dtype=np.float32)
    save_map_yaml(p, meta, tmp_path / "p.yaml", mode="raw")
    back, _ = load_map_yaml(tmp_path / "p.yaml")
    assert back.tolist() == [[-1, 10, 90], [40, 0, 100]]
    save_map_yaml(p, meta, tmp_path / "t.yaml")
    back, _ = load_map_yaml(tmp_path / "t.yaml")
    assert back.tolist() == [[-1, 0, 100], [-1, 0, 100]]


# ------------------------------------------------------------- the shared maps


@needs_maps
@pytest.mark.parametrize(
    ("name", "shape", "meta", "counts"),
    [
        (
            "tb3_sandbox",
            (384, 384),
            MapMeta(0.05, (-10.0, -10.0, 0.0), "trinary", False, 0.65, 0.196),
            {-1: 138683, 0: 7903, 100: 870},
        ),
        (
            # free_thresh 0.25 turns all 8894 grey-205 pixels into free cells.
            "depot",
            (307, 604),
            MapMeta(0.05, (0.0, 0.0, 0.0), "trinary", False, 0.65, 0.25),
            {0: 170587 + 8894, 100: 5947},
        ),
    ],
)
def test_shared_map_known_contents(name: str, shape: tuple, meta: MapMeta, counts: dict) -> None:
    grid, got_meta = load_map_yaml(_map(name))
    assert grid.shape == shape
    assert grid.dtype == np.int8
    assert got_meta == meta
    values, n = np.unique(grid, return_counts=True)
    assert dict(zip(values.tolist(), n.tolist(), strict=True)) == counts
    # Row 0 of the grid is the bottom row of the image.
    pixels = np.asarray(Image.open(MAPS / f"{name}.pgm"))  # type: ignore[operator]
    np.testing.assert_array_equal(grid == 100, pixels[::-1] == 0)
    np.testing.assert_array_equal(grid[0] == 100, pixels[-1] == 0)


@needs_maps
def test_shared_map_known_cells() -> None:
    tb3, _ = load_map_yaml(_map("tb3_sandbox"))
    # The first black pixel in the image is at (image row 132, col 178).
    assert tb3[384 - 1 - 132, 178] == 100
    # Image (row 133, col 180) is the first free pixel.
    assert tb3[384 - 1 - 133, 180] == 0
    # World (0.0 m, -0.85 m) is cell (row 183, col 200) given origin (-10, -10) and 5 cm
    # cells: image row 200 (free); the unflipped row 183 of the image is unknown.
    assert tb3[183, 200] == 0 and tb3[200, 200] == -1
    assert tb3[0, 0] == -1 and tb3[-1, -1] == -1
    depot, _ = load_map_yaml(_map("depot"))
    # The image's top row has a wall at col 157; its bottom row (at the origin) is all
    # grey 205, which free_thresh 0.25 makes free.
    assert depot[306, 157] == 100
    assert depot[0, 157] == 0
    assert (depot[0] == 0).all()


@needs_maps
@pytest.mark.parametrize("name", ["tb3_sandbox", "depot"])
@pytest.mark.parametrize("mode", ["trinary", "raw"])
def test_shared_map_round_trip_exact(tmp_path: Path, name: str, mode: str) -> None:
    grid, meta = load_map_yaml(_map(name))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        save_map_yaml(grid, meta, tmp_path / f"{name}.yaml", mode=mode)
    back, back_meta = load_map_yaml(tmp_path / f"{name}.yaml")
    np.testing.assert_array_equal(back, grid)
    assert back_meta == MapMeta(
        meta.resolution_m, meta.origin, mode, False, meta.occupied_thresh, meta.free_thresh
    )


@needs_maps
def test_shared_map_trinary_round_trip_is_byte_identical_for_tb3(tmp_path: Path) -> None:
    grid, meta = load_map_yaml(_map("tb3_sandbox"))
    save_map_yaml(grid, meta, tmp_path / "tb3.yaml")
    ours = np.asarray(Image.open(tmp_path / "tb3.pgm"))
    theirs = np.asarray(Image.open(_map("tb3_sandbox").with_suffix(".pgm")))
    np.testing.assert_array_equal(ours, theirs)


@needs_maps
@pytest.mark.parametrize("name", ["tb3_sandbox", "depot"])
def test_shared_map_round_trip_scale(tmp_path: Path, name: str) -> None:
    grid, meta = load_map_yaml(_map(name))
    known = grid >= 0
    # PGM: known cells (0 / 100 here) come back exactly; unknowns cannot be stored.
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        save_map_yaml(grid, meta, tmp_path / "s.yaml", mode="scale")
    assert [w.category for w in caught] == ([MapLossWarning] if (~known).any() else [])
    back, _ = load_map_yaml(tmp_path / "s.yaml")
    np.testing.assert_array_equal(back[known], grid[known])
    # PNG with alpha: everything comes back.
    save_map_yaml(grid, meta, tmp_path / "p.yaml", mode="scale", image_format="png")
    back, _ = load_map_yaml(tmp_path / "p.yaml")
    np.testing.assert_array_equal(back, grid)


# ------------------------------------------------------------------- properties

_SHAPES = st.tuples(st.integers(1, 9), st.integers(1, 9))
_SETTINGS = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@_SETTINGS
@given(arrays(np.int8, _SHAPES, elements=st.integers(-1, 100)))
def test_property_raw_round_trip_exact(grid: np.ndarray) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        save_map_yaml(grid, MapMeta(resolution_m=0.05), Path(tmp) / "m.yaml", mode="raw")
        back, _ = load_map_yaml(Path(tmp) / "m.yaml")
    np.testing.assert_array_equal(back, grid)


@_SETTINGS
@given(
    arrays(np.int8, _SHAPES, elements=st.sampled_from([-1, 0, 100])),
    st.floats(0.01, 0.196),
    st.floats(0.5, 0.99),
)
def test_property_trinary_round_trip_exact(grid: np.ndarray, free: float, occ: float) -> None:
    meta = MapMeta(resolution_m=0.05, occupied_thresh=occ, free_thresh=free)
    with tempfile.TemporaryDirectory() as tmp:
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            save_map_yaml(grid, meta, Path(tmp) / "m.yaml")
        back, back_meta = load_map_yaml(Path(tmp) / "m.yaml")
    np.testing.assert_array_equal(back, grid)
    assert (back_meta.free_thresh, back_meta.occupied_thresh) == (free, occ)


@_SETTINGS
@given(arrays(np.int8, _SHAPES, elements=st.integers(0, 100)))
def test_property_scale_round_trip_exact_with_unit_thresholds(grid: np.ndarray) -> None:
    # With thresholds 0 and 1 the scale mapping is the identity up to 8-bit quantisation,
    # whose error (≤ 0.5/255) is below half a percent, so values come back exactly.
    meta = MapMeta(resolution_m=0.05, occupied_thresh=1.0, free_thresh=0.0)
    with tempfile.TemporaryDirectory() as tmp:
        save_map_yaml(grid, meta, Path(tmp) / "m.yaml", mode="scale")
        back, _ = load_map_yaml(Path(tmp) / "m.yaml")
    np.testing.assert_array_equal(back, grid)


@_SETTINGS
@given(arrays(np.int8, _SHAPES, elements=st.integers(0, 100)))
def test_property_scale_round_trip_within_quantisation(grid: np.ndarray) -> None:
    # With real thresholds scale is lossy by design: map_saver writes p = v/100 linearly
    # and map_server rescales (free, occ) onto 0..100. Check against that model.
    meta = MapMeta(resolution_m=0.05, occupied_thresh=0.65, free_thresh=0.25)
    with tempfile.TemporaryDirectory() as tmp:
        save_map_yaml(grid, meta, Path(tmp) / "m.yaml", mode="scale")
        back, _ = load_map_yaml(Path(tmp) / "m.yaml")
    p = grid / 100.0
    ideal = np.clip((p - 0.25) / (0.65 - 0.25) * 100.0, 0, 100)
    # One 8-bit step is 1/255 in p, i.e. 100/(255·0.4) ≈ 0.98 percent after rescaling.
    assert np.all(np.abs(back - ideal) <= 0.5 + 0.5 * 100 / (255 * 0.4) + 1e-9)
    assert np.all(back[p > 0.66] == 100) and np.all(back[p < 0.24] == 0)
