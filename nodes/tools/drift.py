"""``fremen-nav drift``: does the localiser follow the odometry where nothing fixes the pose?

Along a corridor whose side walls constrain heading and the lateral position but not the
position along it (§III-A's MCL with a likelihood field), a particle filter can only
carry the position forward by odometry, and the estimate then takes on the odometry's
error. This reads a recorded session (``.rrd``: ``{ns}/ground_truth``, ``{ns}/pose``
and ``{ns}/odom``) and measures that, over legs of straight driving:

* A leg is the shortest stretch of at least ``leg_m`` metres of the ground truth's path
  (measured at the localiser's pose stamps) whose end lies at least ``straightness`` ×
  its path length from its start, with no gap between poses longer than ``max_gap_s``
  (a warp). Legs do not overlap.
* Per leg, the displacement error (m) of the estimate, |Δ pose| − |Δ truth|, and of the
  odometry, |Δ odom| − |Δ truth|. Displacements are frame-free, so the odometry's frame
  need not be aligned with the map.
* Over the legs: the standard deviation of each error and their correlation. An
  estimate that the laser keeps right has a small error, uncorrelated with the
  odometry's; one that follows the odometry has the odometry's, correlated near 1.

Also the position error of every pose against the ground truth at its stamp (p95 and
max, m; :func:`~fremen.localisation.evaluation.pose_errors`), over the whole session
(``fremen-nav demo`` counts the patrols only). Messages that do not decode, or are not
finite, are counted and left out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from fremen.localisation.evaluation import pose_errors
from nodes.harness import Figure, report
from nodes.recording.archive import Archive, read_archive
from nodes.runtime import keys, messages

__all__ = ["Leg", "Tracks", "drift_figures", "legs", "main", "tracks_of"]

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class Tracks:
    """(N, 3) arrays of (stamp s, x m, y m), sorted by stamp: the ground truth and the
    localiser's poses in the map frame, the odometry in its own frame; ``bad``: messages
    left out (undecodable or not finite)."""

    truth: FloatArray
    pose: FloatArray
    odom: FloatArray
    bad: int = 0


@dataclass(frozen=True)
class Leg:
    """One straight leg: its stamps (s), the truth's path length (m) and the estimate's
    and the odometry's displacement errors (m)."""

    t0_s: float
    t1_s: float
    length_m: float
    est_error_m: float
    odom_error_m: float


def _sorted(rows: list[tuple[float, float, float]]) -> FloatArray:
    a = np.asarray(rows, dtype=np.float64).reshape(-1, 3)
    return a[np.argsort(a[:, 0], kind="stable")]


def tracks_of(archive: Archive) -> Tracks:
    """The ground truth, poses and odometry of a recorded session."""
    ns = archive.namespace
    wanted = {keys.GROUND_TRUTH.key(ns): keys.GROUND_TRUTH, keys.POSE.key(ns): keys.POSE,
              keys.ODOM.key(ns): keys.ODOM}
    rows: dict[str, list[tuple[float, float, float]]] = {k: [] for k in wanted}
    bad = 0
    for m in archive.messages:
        topic = wanted.get(m.key)
        if topic is None:
            continue
        try:
            msg = messages.decode(m.payload, topic.msgtype)
            p = msg.pose.position if topic is keys.GROUND_TRUTH else msg.pose.pose.position
            row = (messages.stamp_to_s(msg.header.stamp), float(p.x), float(p.y))
        except (messages.MessageError, ValueError, TypeError, AttributeError):
            bad += 1
            continue
        if not all(math.isfinite(v) for v in row):
            bad += 1
            continue
        rows[m.key].append(row)
    return Tracks(_sorted(rows[keys.GROUND_TRUTH.key(ns)]), _sorted(rows[keys.POSE.key(ns)]),
                  _sorted(rows[keys.ODOM.key(ns)]), bad)


def _at(track: FloatArray, t: FloatArray) -> FloatArray:
    return np.stack([np.interp(t, track[:, 0], track[:, 1]),
                     np.interp(t, track[:, 0], track[:, 2])], axis=1)


def legs(tracks: Tracks, leg_m: float = 10.0, straightness: float = 0.95,
         max_gap_s: float = 1.0) -> list[Leg]:
    """The straight legs of ``tracks`` (module notes), in time order."""
    if not (leg_m > 0 and 0 < straightness <= 1 and max_gap_s > 0):
        raise ValueError("leg_m and max_gap_s must be positive, straightness in (0, 1]")
    tr, od = tracks.truth, tracks.odom
    if min(tr.shape[0], od.shape[0], tracks.pose.shape[0]) < 2:
        return []
    lo, hi = max(tr[0, 0], od[0, 0]), min(tr[-1, 0], od[-1, 0])
    p = tracks.pose[(tracks.pose[:, 0] >= lo) & (tracks.pose[:, 0] <= hi)]
    if p.shape[0] < 2:
        return []
    t = p[:, 0]
    truth, odom, est = _at(tr, t), _at(od, t), p[:, 1:3]
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(truth, axis=0).T))])
    # Each pose labelled with the number of gaps before it: a leg may not span one.
    gap_after = np.concatenate([np.diff(t) > max_gap_s, [False]])
    gaps_before = np.concatenate([[0], np.cumsum(gap_after)[:-1]])
    out: list[Leg] = []
    i, n = 0, t.size
    while i < n - 1:
        j = int(np.searchsorted(s, s[i] + leg_m))
        if j >= n:
            break
        straight = np.hypot(*(truth[j] - truth[i])) >= straightness * (s[j] - s[i])
        if not straight or gaps_before[j] != gaps_before[i]:
            i += 1
            continue
        d_truth = float(np.hypot(*(truth[j] - truth[i])))
        out.append(Leg(float(t[i]), float(t[j]), float(s[j] - s[i]),
                       float(np.hypot(*(est[j] - est[i]))) - d_truth,
                       float(np.hypot(*(odom[j] - odom[i]))) - d_truth))
        i = j
    return out


def drift_figures(tracks: Tracks, found: list[Leg]) -> list[Figure]:
    err = pose_errors(tracks.pose[:, 0], tracks.pose[:, 1:3], tracks.truth[:, 0],
                      tracks.truth[:, 1:3], max_gap_s=1.0)
    e = np.array([leg.est_error_m for leg in found])
    o = np.array([leg.odom_error_m for leg in found])
    corr = float(np.corrcoef(e, o)[0, 1]) if e.size >= 3 and e.std() > 0 and o.std() > 0 else math.nan
    return [
        Figure("poses compared with the ground truth", float(err.size), "", "-"),
        Figure("localisation error p95", float(np.percentile(err, 95)) if err.size else math.nan,
               "m", "-"),
        Figure("localisation error max", float(err.max()) if err.size else math.nan, "m", "-"),
        Figure("straight legs", float(len(found)), "", "-"),
        Figure("estimate's displacement error over a leg, sd",
               float(e.std()) if e.size else math.nan, "m", "-"),
        Figure("odometry's displacement error over a leg, sd",
               float(o.std()) if o.size else math.nan, "m", "-"),
        Figure("estimate's error against the odometry's, correlation", corr, "", "-"),
        Figure("messages left out (undecodable or not finite)", float(tracks.bad), "msgs", "-"),
    ]


def main(path: str, leg_m: float, json_path: str | None, allow_truncated: bool = False) -> int:
    tracks = tracks_of(read_archive(path, keys=None, allow_truncated=allow_truncated))
    if tracks.pose.shape[0] == 0 or tracks.truth.shape[0] == 0:
        raise ValueError(f"{path}: the recording needs poses and a ground truth")
    found = legs(tracks, leg_m)
    meta = {"recording": str(path), "leg_m": leg_m,
            "legs": [vars(leg) for leg in found]}
    return report(f"localisation against odometry over straight legs of {leg_m:g} m ({path})",
                  "drift", drift_figures(tracks, found), json_path, meta)
