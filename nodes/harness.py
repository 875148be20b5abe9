"""Benchmark and experiment figures: one name, value, unit and target each.

Shared by every ``fremen-nav bench`` and ``fremen-nav experiment`` command so that they
print the same table and write the same JSON (one object per figure). Imports nothing
heavy, so a pure experiment can use it without pulling in Zenoh.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from fremen.storage import atomic_write_bytes


@dataclass(frozen=True)
class Figure:
    """One reported figure; ``target`` is ``"<= x"``, ``">= x"`` or ``"-"`` (none)."""

    name: str
    value: float
    unit: str
    target: str

    def met(self) -> bool | None:
        t = self.target.strip()
        if not t or t == "-":
            return None
        op, num = t.split()[0], float(t.split()[1])
        return self.value <= num if op == "<=" else self.value >= num


def format_table(title: str, figures: Sequence[Figure]) -> str:
    width = max([44, *(len(f.name) + 2 for f in figures)])
    lines = [title, f"{'figure':<{width}}{'value':>12}  {'unit':<8}{'target':>10}  ok"]
    for f in figures:
        ok = f.met()
        mark = "" if ok is None else ("yes" if ok else "NO")
        val = f"{f.value:.0f}" if float(f.value).is_integer() and abs(f.value) >= 10 else f"{f.value:.4g}"
        lines.append(f"{f.name:<{width}}{val:>12}  {f.unit:<8}{f.target:>10}  {mark}")
    return "\n".join(lines)


def write_json(path: str | Path, kind: str, figures: Sequence[Figure],
               meta: dict[str, Any] | None = None) -> None:
    """``{"name": kind, ...meta, "figures": [{name, value, unit, target, met}, ...]}``."""
    doc: dict[str, Any] = {"name": kind, **(meta or {}),
                           "figures": [asdict(f) | {"met": f.met()} for f in figures]}
    atomic_write_bytes(path, json.dumps(doc, indent=2).encode())


def report(title: str, kind: str, figures: Sequence[Figure], json_path: str | None,
           meta: dict[str, Any] | None = None) -> int:
    """Print the table and, if asked, write the JSON; the exit status of a command."""
    print(format_table(title, figures))
    if json_path:
        write_json(json_path, kind, figures, meta)
        print(f"wrote {json_path}")
    return 0
