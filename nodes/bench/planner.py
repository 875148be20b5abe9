"""``fremen-nav bench planner [--map MAP_YAML] [--json FILE]``: the planner's figures.

Without ``--map``: the shared maps ``tb3_sandbox`` and ``depot`` (from ``$FREMEN_SHARED_DATA/maps``
or ``../shared/data/maps`` next to the repository) and the simulated office rasterised at
its start time. The measurements are :func:`nodes.bench.planner_cases.run_planner_bench`, run by
``python -m nodes.bench.planner_cases`` in a child process: OMPL's bindings report reference leaks
at interpreter exit, and the child's stderr lines about them are dropped, so users see
only the table.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

from nodes.harness import Figure, report

REPO = Path(__file__).resolve().parents[2]
LEAK_PREFIXES = ("nanobind:", " - leaked")


def shared_maps_dir() -> Path:
    env = os.environ.get("FREMEN_SHARED_DATA")
    base = Path(env) if env else REPO.parent / "shared" / "data"
    return base / "maps"


def office_map_yaml(out_dir: Path, resolution_m: float = 0.05) -> Path:
    """The simulated office at its start time as a map_server map in ``out_dir``."""
    from fremen import mapio
    from nodes.runtime.worldfile import load_world

    world = load_world()
    origin, shape = world.grid_geometry(resolution_m, 1.0)
    cells = world.rasterise(world.start_time_s, resolution_m, origin, shape)
    # free_thresh 0.196 keeps the unknown grey (205) unknown on reload.
    meta = mapio.MapMeta(resolution_m=resolution_m, origin=(origin[0], origin[1], 0.0),
                         free_thresh=0.196)
    path = out_dir / "office.yaml"
    mapio.save_map_yaml(cells, meta, path)
    return path


def _filtered(stderr: str) -> str:
    return "\n".join(
        line for line in stderr.splitlines()
        if line.strip() and not line.startswith(LEAK_PREFIXES)
    )


def run_bench(map_yamls: list[Path], pairs: int, seed: int = 0) -> list[Figure]:
    argv = [sys.executable, "-m", "nodes.bench.planner_cases", *map(str, map_yamls), "--pairs",
            str(pairs), "--seed", str(seed)]
    proc = subprocess.run(argv, cwd=REPO, capture_output=True, text=True, check=False)
    err = _filtered(proc.stderr)
    if proc.returncode != 0:
        raise RuntimeError(f"planner benchmark failed ({proc.returncode}): {err}")
    if err:
        sys.stderr.write(err + "\n")
    rows = json.loads(proc.stdout)
    return [Figure(r["name"], float(r["value"]), r["unit"], _target(r["target"])) for r in rows]


def _target(text: str | None) -> str:
    """nodes.bench.planner_cases's targets in :class:`Figure` form ("100" means at least 100)."""
    if not text:
        return "-"
    return text if text.split()[0] in ("<=", ">=") else f">= {text}"


def main(map_yaml: str | None, json_path: str | None, quick: bool = False) -> int:
    with tempfile.TemporaryDirectory() as tmp:
        if map_yaml:
            maps = [Path(map_yaml)]
        else:
            shared = shared_maps_dir()
            maps = [shared / "tb3_sandbox.yaml", shared / "depot.yaml"]
            missing = [str(m) for m in maps if not m.exists()]
            if missing:
                raise OSError(f"shared maps not found: {', '.join(missing)} "
                              "(set FREMEN_SHARED_DATA)")
            maps.append(office_map_yaml(Path(tmp)))
        figures = run_bench(maps, pairs=5 if quick else 20)
    report(f"fremen-nav bench planner{' (quick)' if quick else ''}", "planner", figures, json_path)
    return 0
