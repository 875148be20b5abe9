"""``fremen-nav report``: every experiment, one Markdown report.

Runs the localisation (Fig. 6), navigation (Table I), anomaly (Fig. 7), door and CARMEN
experiments in this process (the localisation and navigation experiments share their
training), each through its own ``main`` exactly as its command runs it, and writes
``OUT/report.md``: per experiment the command that regenerates it, its printed table (each
beside the paper's figures), its figures with their targets and whether they were met,
and its plot; the JSON and PNG files sit beside the report.
"""

from __future__ import annotations

import contextlib
import io
import json
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from fremen.storage import atomic_write_bytes

__all__ = ["main"]

DEFAULT_DOOR = "/work/shared/data/greg_door"
DEFAULT_CARMEN = "/work/shared/data/carmen/aces-corrected.log.gz"


@dataclass(frozen=True)
class Section:
    name: str
    title: str
    command: str
    run: Callable[[str, str], int]


def _sections(quick: bool, seed: int, data: str, log: str) -> list[Section]:
    from nodes.experiments import anomaly, carmen, door, localisation, navigation

    q = " --quick" if quick else ""
    s = f" --seed {seed}"
    return [
        Section("localisation", "Localisation vs laser range (Fig. 6)",
                f"fremen-nav experiment localisation{q}{s}",
                lambda j, p: localisation.main(j, p, quick=quick, seed=seed)),
        Section("navigation", "Navigation on the static and the predicted map (Table I)",
                f"fremen-nav experiment navigation{q}{s}",
                lambda j, p: navigation.main(j, p, quick=quick, seed=seed)),
        Section("anomaly", "The anomaly gate over consecutive patrols (Fig. 7)",
                f"fremen-nav experiment anomaly{q}{s}",
                lambda j, p: anomaly.main(j, p, quick=quick, seed=seed)),
        Section("door", "Door-state prediction (Fig. 2)",
                f"fremen-nav experiment door --data {data}{q}{s}",
                lambda j, p: door.main(data, j, p, quick=quick, seed=seed)),
        Section("carmen", "CARMEN log: localisation and bootstrap mapping",
                f"fremen-nav experiment carmen {log}{q}{s}",
                lambda j, p: carmen.main(log, j, p, quick=quick, seed=seed)),
    ]


def _figures_md(json_path: Path) -> str:
    doc = json.loads(json_path.read_text())
    lines = ["figure | value | unit | target | met", "---|---|---|---|---"]
    for f in doc.get("figures", []):
        v = f["value"]
        val = f"{v:.4g}" if isinstance(v, float) else str(v)
        met = {True: "yes", False: "**no**", None: ""}[f.get("met")]
        lines.append(f"{f['name']} | {val} | {f['unit']} | {f['target']} | {met}")
    return "\n".join(lines)


def main(out: str, quick: bool = False, seed: int = 0, data: str | None = None,
         log: str | None = None) -> int:
    out_dir = Path(out)
    out_dir.mkdir(parents=True, exist_ok=True)
    mode = "quick (`--quick`)" if quick else "full"
    parts = [f"# fremen-nav: the paper's experiments ({mode} run)", "",
             f"Seed {seed}. Regenerate with `fremen-nav report{' --quick' if quick else ''} "
             f"--seed {seed}`; each section gives its own command. Figures marked "
             "**no** missed their target.", ""]
    status = 0
    for sec in _sections(quick, seed, data or DEFAULT_DOOR, log or DEFAULT_CARMEN):
        j, p = out_dir / f"{sec.name}.json", out_dir / f"{sec.name}.png"
        buf = io.StringIO()
        t0 = time.perf_counter()
        try:
            with contextlib.redirect_stdout(buf):
                rc = sec.run(str(j), str(p))
        except Exception as e:  # a failed experiment is reported, the others still run
            rc = 1
            buf.write(f"\nfailed: {type(e).__name__}: {e}\n")
        took = time.perf_counter() - t0
        print(f"report: {sec.name} done in {took:.0f} s (exit {rc})", flush=True)
        status = status or rc
        parts += [f"## {sec.title}", "", f"Command: `{sec.command}` ({took:.0f} s).", ""]
        if j.exists() and rc == 0:
            doc = json.loads(j.read_text())
            if "table_md" in doc:
                parts += [doc["table_md"], ""]
            parts += [_figures_md(j), ""]
        parts += ["<details><summary>printed output</summary>", "", "```text",
                  buf.getvalue().rstrip(), "```", "", "</details>", ""]
        if p.exists():
            parts += [f"![{sec.name}]({p.name})", ""]
    path = out_dir / "report.md"
    atomic_write_bytes(path, "\n".join(parts).encode())
    print(f"wrote {path}")
    return status
