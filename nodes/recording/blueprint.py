"""The viewer layout saved with every recording, so ``rerun FILE.rrd`` opens into it.

Left, the map seen from above: the predicted map, the patrol map, the robot's pose with
its covariance, the ground truth, the particles, the scan and the plan (entities under
``/world``, see :mod:`nodes.recording.views`). Right, time series of speed, localisation
error and covariance, and the map scores; below, the text log of every node, nav status,
patrol and map events. The time panel starts on the session timeline.
"""

from __future__ import annotations

import rerun.blueprint as rrb


def blueprint(timeline: str, centre_xy: tuple[float, float] = (10.0, 10.0),
              height_m: float = 30.0) -> rrb.Blueprint:
    """The layout; ``centre_xy`` and ``height_m`` place the top-down eye (map frame, m)."""
    cx, cy = centre_xy
    top_down = rrb.EyeControls3D(position=[cx, cy, height_m], look_target=[cx, cy, 0.0],
                                 eye_up=[0.0, 1.0, 0.0])
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(name="map (top-down)", origin="/world", contents=["$origin/**"],
                              eye_controls=top_down, line_grid=False),
            rrb.Vertical(
                rrb.TimeSeriesView(name="speed (m/s, rad/s)", origin="/speed"),
                rrb.TimeSeriesView(name="localisation", origin="/localisation"),
                rrb.TimeSeriesView(name="map score", origin="/map"),
                rrb.TextLogView(name="log", origin="/log"),
                row_shares=[1, 1, 1, 2],
            ),
            column_shares=[3, 2],
        ),
        rrb.TimePanel(timeline=timeline),
        collapse_panels=False,
    )
