"""Load and save ROS ``map_server`` maps: an image (PGM/PNG) plus a YAML description.

The semantics follow Nav2's ``nav2_map_server`` (``map_io``), which in turn keeps the
ROS 1 ``map_server`` file format. Where the two differ, Nav2 wins; the differences are
noted next to the code.

Conventions
-----------
* Grids are ``int8`` arrays of shape ``(height, width)`` in ROS ``nav_msgs/OccupancyGrid``
  order: row 0 is the row of cells at the map origin, i.e. the BOTTOM row of the image
  (images are stored top row first, so rows are flipped on load and on save). Cell
  values are −1 (unknown) or 0..100 (occupancy probability in percent).
* ``MapMeta.origin`` is ``(x_m, y_m, yaw_rad)``: the pose of the lower-left corner of
  cell (row 0, col 0) in the ``map`` frame, exactly as written in the YAML.
* ``MapMeta.resolution_m`` is the cell edge length in metres.

Loading, for a pixel with channel values averaged to ``shade`` ∈ [0, 1]
(``shade = v / 255`` for 8-bit images) and ``p = 1 − shade`` (``p = shade`` if
``negate``):

* ``trinary``: ``p > occupied_thresh`` → 100, ``p < free_thresh`` → 0, else −1.
* ``scale``: a pixel that is not fully opaque → −1; otherwise as trinary for the two
  ends, and in between ``rint(100 · (p − free_thresh) / (occupied_thresh − free_thresh))``.
* ``raw``: the value is ``round(255 · shade)`` (the pixel value); values above 100 → −1.
  ``negate`` is ignored, as in Nav2.

Saving follows ``nav2_map_saver``; see :func:`save_map_yaml`.

Only numpy, Pillow and PyYAML are used, so this module can be imported anywhere.
"""

from __future__ import annotations

import io
import math
import os
import warnings
from collections.abc import Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from PIL import Image

from fremen import storage

__all__ = [
    "DEFAULT_FREE_THRESH",
    "DEFAULT_OCCUPIED_THRESH",
    "MODES",
    "MapFormatError",
    "MapLossWarning",
    "MapMeta",
    "load_map_yaml",
    "probabilities_to_occupancy",
    "save_map_yaml",
]

#: The three map_server modes.
MODES = ("trinary", "scale", "raw")

#: Nav2's defaults (``nav2_map_saver``'s ``checkSaveParameters``); ROS 1 map_saver
#: used 0.65 / 0.196, which is why many TurtleBot maps carry ``free_thresh: 0.196``.
DEFAULT_OCCUPIED_THRESH = 0.65
DEFAULT_FREE_THRESH = 0.25

UNKNOWN = -1
FREE = 0
OCCUPIED = 100

# Grey levels written by map_saver in trinary mode.
_PIXEL_OCCUPIED = 0
_PIXEL_FREE = 254
_PIXEL_UNKNOWN = 205
# Raw mode has no "unknown" value of its own; map_saver writes white, which loads
# back as unknown because it is above 100.
_PIXEL_RAW_UNKNOWN = 255

_REQUIRED_KEYS = ("image", "resolution", "origin")
_OPTIONAL_KEYS = ("mode", "negate", "occupied_thresh", "free_thresh")
_ALLOWED_KEYS = frozenset(_REQUIRED_KEYS + _OPTIONAL_KEYS)

_IMAGE_FORMATS = ("pgm", "png")


class MapFormatError(ValueError):
    """A map YAML or its image is malformed, incomplete or unreadable.

    The message always names the offending file.
    """


class MapLossWarning(UserWarning):
    """A saved map will not load back as written (e.g. unknown cells would become free).

    The file is still written, exactly as map_saver would write it.
    """


@dataclass(frozen=True)
class MapMeta:
    """The metadata of a map_server map, as written in its YAML.

    Attributes:
        resolution_m: Cell edge length in metres (> 0).
        origin: ``(x_m, y_m, yaw_rad)`` of the lower-left corner of cell (0, 0) in the
            ``map`` frame. Yaw is counter-clockwise; most consumers ignore it.
        mode: One of ``"trinary"``, ``"scale"``, ``"raw"``: how pixels map to cells.
        negate: If true, white means occupied and black free (trinary and scale only).
        occupied_thresh: Probability above which a cell is occupied, in [0, 1].
        free_thresh: Probability below which a cell is free, in [0, 1], below
            ``occupied_thresh``.
    """

    resolution_m: float
    origin: tuple[float, float, float] = (0.0, 0.0, 0.0)
    mode: str = "trinary"
    negate: bool = False
    occupied_thresh: float = DEFAULT_OCCUPIED_THRESH
    free_thresh: float = DEFAULT_FREE_THRESH

    def __post_init__(self) -> None:
        # Validate here so that every MapMeta in the program is usable, whether it
        # came from a file or was built by hand.
        if not (math.isfinite(self.resolution_m) and self.resolution_m > 0):
            raise ValueError(f"resolution_m must be a finite number > 0, got {self.resolution_m!r}")
        if len(self.origin) != 3 or not all(math.isfinite(v) for v in self.origin):
            raise ValueError(
                f"origin must be 3 finite numbers (x_m, y_m, yaw_rad), got {self.origin!r}"
            )
        if self.mode not in MODES:
            raise ValueError(f"mode must be one of {', '.join(MODES)}, got {self.mode!r}")
        if not (0.0 <= self.free_thresh < self.occupied_thresh <= 1.0):
            raise ValueError(
                "thresholds must satisfy 0 <= free_thresh < occupied_thresh <= 1, got "
                f"free_thresh={self.free_thresh!r}, occupied_thresh={self.occupied_thresh!r}"
            )


# --------------------------------------------------------------------------- loading


class _StrictLoader(yaml.SafeLoader):
    """A SafeLoader that rejects duplicate keys (PyYAML silently keeps the last one)."""


def _construct_mapping_no_duplicates(
    loader: yaml.SafeLoader, node: yaml.MappingNode
) -> dict[Any, Any]:
    loader.flatten_mapping(node)
    out: dict[Any, Any] = {}
    for key_node, value_node in node.value:
        key = loader.construct_object(key_node, deep=True)
        try:
            hash(key)
        except TypeError:
            raise yaml.constructor.ConstructorError(
                None, None, f"unhashable key {key!r}", key_node.start_mark
            ) from None
        if key in out:
            raise yaml.constructor.ConstructorError(
                None, None, f"duplicate key {key!r}", key_node.start_mark
            )
        out[key] = loader.construct_object(value_node, deep=True)
    return out


_StrictLoader.add_constructor(
    yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _construct_mapping_no_duplicates
)


def _as_float(value: Any, key: str, source: Path) -> float:
    # bool is an int subclass; "resolution: true" is a typo, not 1.0.
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise MapFormatError(f"{source}: '{key}' must be a number, got {value!r}")
    try:
        out = float(value)
    except OverflowError:
        raise MapFormatError(f"{source}: '{key}' is out of range, got {value!r}") from None
    if not math.isfinite(out):
        raise MapFormatError(f"{source}: '{key}' must be finite, got {value!r}")
    return out


def _parse_yaml(path: Path) -> tuple[dict[str, Any], Path]:
    """Parse and validate the YAML; return its fields and the resolved image path."""
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise MapFormatError(f"{path}: not UTF-8 text ({exc})") from exc
    try:
        doc = yaml.load(text, Loader=_StrictLoader)  # a SafeLoader subclass: no arbitrary objects
    except yaml.YAMLError as exc:
        raise MapFormatError(f"{path}: invalid YAML ({exc})") from exc
    except RecursionError:
        raise MapFormatError(f"{path}: invalid YAML (nested too deeply)") from None
    if not isinstance(doc, Mapping):
        raise MapFormatError(f"{path}: expected a YAML mapping, got {type(doc).__name__}")

    # Strict: a misspelt key (e.g. "occupied_threshold") would otherwise be ignored and
    # the default used silently, which changes which cells are obstacles.
    for key in doc:
        if key not in _ALLOWED_KEYS:
            raise MapFormatError(
                f"{path}: unknown key {key!r} (allowed: {', '.join(sorted(_ALLOWED_KEYS))})"
            )
    missing = [key for key in _REQUIRED_KEYS if key not in doc]
    if missing:
        raise MapFormatError(f"{path}: missing required key(s): {', '.join(missing)}")

    image = doc["image"]
    if not isinstance(image, str) or not image.strip():
        raise MapFormatError(f"{path}: 'image' must be a non-empty file name, got {image!r}")
    image_path = Path(image)
    if not image_path.is_absolute():
        # map_server resolves the image relative to the YAML's folder, not the cwd.
        image_path = path.parent / image_path

    origin = doc["origin"]
    if not isinstance(origin, list | tuple) or len(origin) != 3:
        raise MapFormatError(f"{path}: 'origin' must be a list [x_m, y_m, yaw_rad], got {origin!r}")
    origin_t = (
        _as_float(origin[0], "origin", path),
        _as_float(origin[1], "origin", path),
        _as_float(origin[2], "origin", path),
    )

    mode = doc.get("mode", "trinary")
    if mode not in MODES:
        raise MapFormatError(f"{path}: 'mode' must be one of {', '.join(MODES)}, got {mode!r}")

    # Nav2 reads negate as an int, falling back to a bool; accept exactly 0/1/false/true.
    negate = doc.get("negate", 0)
    if negate not in (0, 1) or isinstance(negate, float):
        raise MapFormatError(f"{path}: 'negate' must be 0 or 1, got {negate!r}")

    fields = {
        "resolution_m": _as_float(doc["resolution"], "resolution", path),
        "origin": origin_t,
        "mode": mode,
        "negate": bool(negate),
        "occupied_thresh": _as_float(
            doc.get("occupied_thresh", DEFAULT_OCCUPIED_THRESH), "occupied_thresh", path
        ),
        "free_thresh": _as_float(doc.get("free_thresh", DEFAULT_FREE_THRESH), "free_thresh", path),
    }
    return fields, image_path


def _read_image(image_path: Path) -> tuple[np.ndarray, np.ndarray | None, float]:
    """Read an image as float channels.

    Returns ``(colour, alpha, max_value)``: ``colour`` has shape (rows, cols, 1 or 3)
    with the top image row first, ``alpha`` is (rows, cols) or None, and ``max_value``
    is the value of full white / full opacity (255 or 65535).
    """
    try:
        with Image.open(image_path) as img:
            img.load()
            mode = img.mode
            if mode == "1":
                img_c = img.convert("L")
            elif mode == "P":
                img_c = img.convert("RGBA" if "transparency" in img.info else "RGB")
            elif mode == "PA":
                img_c = img.convert("RGBA")
            else:
                img_c = img
            data = np.asarray(img_c)
            mode = img_c.mode
    except FileNotFoundError as exc:
        raise MapFormatError(f"{image_path}: image file not found") from exc
    except (OSError, ValueError, SyntaxError, Image.DecompressionBombError) as exc:
        # Pillow reports truncated or unrecognised files as OSError subclasses.
        raise MapFormatError(f"{image_path}: cannot read image ({exc})") from exc

    if mode in ("L", "RGB"):
        colour, alpha, max_value = data, None, 255.0
    elif mode in ("LA", "RGBA"):
        colour, alpha, max_value = data[..., :-1], data[..., -1], 255.0
    elif mode == "I" or mode.startswith("I;16"):
        # 16-bit greyscale (PGM with maxval > 255, 16-bit PNG).
        if data.size and (data.min() < 0 or data.max() > 65535):
            raise MapFormatError(f"{image_path}: pixel values outside 0..65535")
        colour, alpha, max_value = data, None, 65535.0
    else:
        raise MapFormatError(f"{image_path}: unsupported image mode {mode!r}")

    colour = np.asarray(colour, dtype=np.float64)
    if colour.ndim == 2:
        colour = colour[..., np.newaxis]
    if colour.shape[0] == 0 or colour.shape[1] == 0:
        raise MapFormatError(f"{image_path}: image is empty")
    alpha_f = None if alpha is None else np.asarray(alpha, dtype=np.float64)
    return colour, alpha_f, max_value


def _pixels_to_cells(
    colour: np.ndarray, alpha: np.ndarray | None, max_value: float, meta: MapMeta
) -> np.ndarray:
    """Apply the map_server rules to image-ordered pixels; returns image-ordered int8."""
    if meta.mode == "trinary" and alpha is not None:
        # Nav2 averages the alpha (opacity) channel into the grey level in trinary mode
        # "to preserve existing behaviour", so a transparent pixel counts as darker.
        # Magick reports a grey pixel as R = G = B, hence the grey is counted three times.
        rgb = np.broadcast_to(colour, (*colour.shape[:2], 3))
        channels = np.concatenate([rgb, alpha[..., np.newaxis]], axis=-1)
    else:
        # The alpha channel plays no part in the grey level in scale and raw modes.
        channels = colour
    shade = (channels.sum(axis=-1) / channels.shape[-1]) / max_value

    out = np.empty(shade.shape, dtype=np.int8)
    if meta.mode == "raw":
        # std::round rounds halves away from zero; values are >= 0 here.
        value = np.floor(shade * 255.0 + 0.5)
        out[...] = np.where((value >= FREE) & (value <= OCCUPIED), value, UNKNOWN)
        return out

    # Nav2 computes 1 - shade (not (255 - v) / 255); the two differ by one ulp exactly at
    # a threshold such as free_thresh = 0.2, v = 204, and we match Nav2 there.
    occ = shade if meta.negate else 1.0 - shade
    occupied = meta.occupied_thresh < occ
    free = occ < meta.free_thresh
    if meta.mode == "trinary":
        out[...] = UNKNOWN
    else:
        ratio = (occ - meta.free_thresh) / (meta.occupied_thresh - meta.free_thresh)
        # np.rint rounds halves to even, like std::rint in the default rounding mode.
        out[...] = np.clip(np.rint(ratio * 100.0), FREE, OCCUPIED)
    out[free] = FREE
    out[occupied] = OCCUPIED
    if meta.mode == "scale" and alpha is not None:
        # Nav2: any pixel that is not fully opaque is unknown in scale mode.
        out[alpha != max_value] = UNKNOWN
    return out


def load_map_yaml(path: str | os.PathLike[str]) -> tuple[np.ndarray, MapMeta]:
    """Load a map_server map.

    Args:
        path: The map's YAML file. Its ``image`` is resolved relative to the YAML's
            folder unless absolute.

    Returns:
        ``(grid, meta)``: ``grid`` is an ``int8`` array of shape ``(height, width)`` in
        OccupancyGrid order (row 0 = bottom image row = the row at ``meta.origin``),
        with −1 unknown and 0..100 occupancy in percent.

    Raises:
        FileNotFoundError: the YAML file does not exist.
        MapFormatError: the YAML is invalid, has unknown keys, misses ``image``,
            ``resolution`` or ``origin``, has out-of-range values, or the image is
            missing, corrupt or of an unsupported pixel format.
    """
    yaml_path = Path(path)
    fields, image_path = _parse_yaml(yaml_path)
    try:
        meta = MapMeta(**fields)
    except ValueError as exc:
        raise MapFormatError(f"{yaml_path}: {exc}") from exc
    colour, alpha, max_value = _read_image(image_path)
    cells = _pixels_to_cells(colour, alpha, max_value, meta)
    # Images are stored top row first; OccupancyGrid rows start at the origin (bottom).
    return np.ascontiguousarray(cells[::-1]), meta


# ---------------------------------------------------------------------------- saving


def probabilities_to_occupancy(p: np.ndarray) -> np.ndarray:
    """Convert occupancy probabilities to OccupancyGrid values.

    Args:
        p: Float array of probabilities in [0, 1]; NaN means unknown.

    Returns:
        ``int8`` array of the same shape: ``rint(100 · p)`` (halves to even), NaN → −1.

    Raises:
        ValueError: ``p`` is not a float array, or has values outside [0, 1] or ±inf.
    """
    arr = np.asarray(p)
    if not np.issubdtype(arr.dtype, np.floating):
        raise ValueError(f"probabilities must be a float array, got dtype {arr.dtype}")
    known = ~np.isnan(arr)
    if np.any((arr[known] < 0.0) | (arr[known] > 1.0)):
        raise ValueError("probabilities must lie in [0, 1] (NaN for unknown)")
    out = np.full(arr.shape, UNKNOWN, dtype=np.int8)
    out[known] = np.rint(arr[known] * 100.0).astype(np.int8)
    return out


def _as_occupancy(grid: np.ndarray) -> np.ndarray:
    arr = np.asarray(grid)
    if arr.ndim != 2 or arr.shape[0] == 0 or arr.shape[1] == 0:
        raise ValueError(
            f"grid must be a non-empty 2-D array (height, width), got shape {arr.shape}"
        )
    if np.issubdtype(arr.dtype, np.floating):
        return probabilities_to_occupancy(arr)
    if arr.dtype == np.bool_ or not np.issubdtype(arr.dtype, np.integer):
        raise ValueError(
            f"grid must be int8 occupancy or float probabilities, got dtype {arr.dtype}"
        )
    # Like map_saver, anything outside 0..100 is unknown. Widen first so that e.g. a
    # uint8 255 is not mistaken for int8 -1 or an int16 356 for 100.
    wide = arr.astype(np.int64)
    return np.where((wide >= FREE) & (wide <= OCCUPIED), wide, UNKNOWN).astype(np.int8)


def _cells_to_pixels(cells: np.ndarray, mode: str, meta: MapMeta) -> tuple[np.ndarray, np.ndarray]:
    """OccupancyGrid-ordered int8 cells → (grey, alpha) uint8 pixels in the same order."""
    known = (cells >= FREE) & (cells <= OCCUPIED)
    grey = np.empty(cells.shape, dtype=np.uint8)
    alpha = np.full(cells.shape, 255, dtype=np.uint8)
    if mode == "trinary":
        # map_saver compares against the thresholds rounded to whole percent, free first.
        free_int = int(np.rint(meta.free_thresh * 100.0))
        occupied_int = int(np.rint(meta.occupied_thresh * 100.0))
        grey[...] = _PIXEL_UNKNOWN
        grey[known & (cells >= occupied_int)] = _PIXEL_OCCUPIED
        grey[known & (cells <= free_int)] = _PIXEL_FREE
    elif mode == "scale":
        # map_saver writes the grey level (100 - v) / 100 of full white.
        scaled = 255 - np.rint(cells.astype(np.float64) * 255.0 / 100.0)
        grey[...] = np.where(known, scaled, _PIXEL_UNKNOWN).astype(np.uint8)
        alpha[~known] = 0
    else:  # raw
        grey[...] = np.where(known, cells, _PIXEL_RAW_UNKNOWN).astype(np.uint8)
    return grey, alpha


def _reload_losses(
    cells: np.ndarray, grey: np.ndarray, alpha: np.ndarray | None, mode: str, meta: MapMeta
) -> list[str]:
    """Describe cell classes that the written pixels would not load back as.

    map_saver writes unknown as grey 205, i.e. p = 50/255 ≈ 0.196, so with Nav2's
    default free_thresh = 0.25 every unknown cell of a trinary map loads back as FREE
    (a known Nav2 pitfall). In a scale PGM there is no pixel value for unknown at all.
    Decoding the few distinct written pixels with the loader's own rules catches these.
    """
    decode_meta = replace(meta, mode=mode, negate=False)
    classes = [("unknown", cells == UNKNOWN, UNKNOWN)]
    if mode == "trinary":
        classes += [
            ("occupied", grey == _PIXEL_OCCUPIED, OCCUPIED),
            ("free", grey == _PIXEL_FREE, FREE),
        ]
    losses = []
    for name, mask, expected in classes:
        if not mask.any():
            continue
        pixels = grey[mask] if alpha is None else np.stack([grey[mask], alpha[mask]], axis=-1)
        uniq = np.unique(pixels.reshape(pixels.shape[0], -1), axis=0).astype(np.float64)
        colour = uniq[:, :1].reshape(1, -1, 1)
        uniq_alpha = None if alpha is None else uniq[:, 1].reshape(1, -1)
        got = _pixels_to_cells(colour, uniq_alpha, 255.0, decode_meta).ravel()
        if np.any(got != expected):
            back = ", ".join(str(v) for v in sorted(set(got.tolist())))
            losses.append(f"{int(mask.sum())} {name} cell(s) would load back as {back}")
    return losses


def _encode_pgm(grey: np.ndarray) -> bytes:
    rows, cols = grey.shape
    return b"P5\n%d %d\n255\n" % (cols, rows) + np.ascontiguousarray(grey, dtype=np.uint8).tobytes()


def _encode_png(grey: np.ndarray, alpha: np.ndarray | None) -> bytes:
    buf = io.BytesIO()
    if alpha is None:
        Image.fromarray(grey).save(buf, format="PNG")
    else:
        Image.fromarray(np.stack([grey, alpha], axis=-1)).save(buf, format="PNG")
    return buf.getvalue()


def _yaml_text(image_name: str, mode: str, meta: MapMeta) -> str:
    doc = {
        "image": image_name,
        "mode": mode,
        "resolution": float(meta.resolution_m),
        "origin": [float(v) for v in meta.origin],
        # Pixels are always written white = free, so the file never needs negate.
        "negate": 0,
        "occupied_thresh": float(meta.occupied_thresh),
        "free_thresh": float(meta.free_thresh),
    }
    # safe_dump writes floats at full precision in a form YAML 1.1 reads back as floats
    # (e.g. "1.0e-05", which a plain repr "1e-05" would not be), and quotes odd names.
    return yaml.safe_dump(doc, sort_keys=False, default_flow_style=None)


def _atomic_write(dest: Path, data: bytes) -> None:
    """Write ``data`` to ``dest`` so that readers see either the old or the new file."""
    storage.atomic_write_bytes(dest, data)


def save_map_yaml(
    grid: np.ndarray,
    meta: MapMeta,
    yaml_path: str | os.PathLike[str],
    mode: str = "trinary",
    *,
    image_format: str = "pgm",
) -> Path:
    """Save a grid as a map_server map, with ``nav2_map_saver`` semantics.

    Args:
        grid: Shape ``(height, width)`` in OccupancyGrid order (row 0 at the origin,
            written as the bottom image row). Either integer occupancy (−1 unknown,
            0..100; other values are written as unknown, as map_saver does) or float
            probabilities in [0, 1] with NaN unknown (see
            :func:`probabilities_to_occupancy`).
        meta: Resolution, origin and thresholds to write. ``meta.mode`` and
            ``meta.negate`` are ignored: the file gets ``mode`` and ``negate: 0``.
        yaml_path: Where to write the YAML. The image goes next to it with the same
            stem (``map.yaml`` → ``map.pgm``); the YAML refers to it by file name.
        mode: Pixel encoding:

            * ``"trinary"``: 254 if ``v <= rint(100 · free_thresh)``, else 0 (black) if
              ``v >= rint(100 · occupied_thresh)``, else 205; unknown → 205.
            * ``"scale"``: ``255 − rint(255 · v / 100)``; unknown → 205 in a PGM. A PGM
              has no alpha channel, so unknown cells do NOT load back as unknown in
              scale mode (205 is p ≈ 0.196); use ``image_format="png"``, which marks
              them transparent as Nav2 does, if unknowns must survive.
            * ``"raw"``: the value itself; unknown → 255.
        image_format: ``"pgm"`` (binary P5, the default) or ``"png"``.

    Returns:
        The path of the image written.

    Warns:
        MapLossWarning: the file, read back with the thresholds written, would not give
            back the cell classes written: unknown cells in a scale PGM, or, in trinary,
            unknown cells when ``free_thresh > 50/255 ≈ 0.196`` (grey 205 then loads as
            free; Nav2's default 0.25 does this, ROS 1's 0.196 does not).

    Both files are written atomically (temp file in the same folder, fsync, rename,
    fsync of the folder), image first so that the YAML never names a missing image.
    """
    if mode not in MODES:
        raise ValueError(f"mode must be one of {', '.join(MODES)}, got {mode!r}")
    if image_format not in _IMAGE_FORMATS:
        raise ValueError(
            f"image_format must be one of {', '.join(_IMAGE_FORMATS)}, got {image_format!r}"
        )
    cells = _as_occupancy(grid)
    grey, alpha = _cells_to_pixels(cells, mode, meta)
    written_alpha = alpha if (mode == "scale" and image_format == "png") else None
    yaml_dest = Path(yaml_path)
    image_dest = yaml_dest.with_suffix("." + image_format)
    if image_dest == yaml_dest:
        raise ValueError(f"{yaml_dest}: the YAML path must not end in .{image_format}")
    losses = _reload_losses(cells, grey, written_alpha, mode, meta)
    if losses:
        warnings.warn(
            f"{yaml_dest}: {'; '.join(losses)} (mode {mode}, free_thresh {meta.free_thresh}, "
            f"occupied_thresh {meta.occupied_thresh}, {image_format})",
            MapLossWarning,
            stacklevel=2,
        )
    # OccupancyGrid row 0 is the bottom of the image.
    if image_format == "pgm":
        payload = _encode_pgm(grey[::-1])
    else:
        payload = _encode_png(grey[::-1], None if written_alpha is None else written_alpha[::-1])
    _atomic_write(image_dest, payload)
    _atomic_write(yaml_dest, _yaml_text(image_dest.name, mode, meta).encode("utf-8"))
    return image_dest


#: Colour of never-observed cells in probability images: a pale blue, so that unknown
#: is not mistaken for "half occupied" grey.
UNKNOWN_RGB = (200, 220, 255)


def save_probability_png(p: np.ndarray, path: str | os.PathLike[str]) -> Path:
    """Render occupancy probabilities as a PNG, atomically, for people to look at.

    Args:
        p: float array (height, width) in OccupancyGrid order (row 0 at the origin,
            drawn at the bottom), values in [0, 1], NaN for unknown.

    Free is white, occupied black, probabilities in between grey, unknown pale blue.
    """
    arr = np.asarray(p, dtype=np.float64)
    if arr.ndim != 2:
        raise ValueError(f"probabilities must be 2-D, got shape {arr.shape}")
    grey = np.rint(255.0 * (1.0 - np.clip(np.nan_to_num(arr, nan=0.0), 0.0, 1.0))).astype(np.uint8)
    rgb = np.repeat(grey[:, :, None], 3, axis=2)
    rgb[~np.isfinite(arr)] = UNKNOWN_RGB
    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(rgb[::-1]), mode="RGB").save(buf, format="PNG")
    dest = Path(path)
    _atomic_write(dest, buf.getvalue())
    return dest
