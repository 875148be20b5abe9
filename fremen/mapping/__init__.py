"""Scan mapping: pure numpy/scipy cores (no middleware, no clock, no global RNG).

* :mod:`fremen.mapping.occupancy`: patrol-mode log-odds mapping in a given grid geometry.
* :mod:`fremen.mapping.scanmatch`: correlative scan-to-map matching and the bootstrap mapper.
* :mod:`fremen.mapping.patrol`: the patrol mapper's event logic (life cycle, stillness,
  map→odom), in patrol or bootstrap mode.
"""

from fremen.mapping.occupancy import OccupancyMapper, OccupancyMapperConfig, trace_scan
from fremen.mapping.patrol import PatrolMap, PatrolMapper, PatrolMapperConfig
from fremen.mapping.scanmatch import (
    AnchorField,
    BootstrapConfig,
    BootstrapMapper,
    MatchResult,
    ScanMatchConfig,
    align_to_map,
    anchor_field,
    match_scan,
    match_scan_to_field,
)

__all__ = [
    "AnchorField",
    "BootstrapConfig",
    "BootstrapMapper",
    "MatchResult",
    "OccupancyMapper",
    "OccupancyMapperConfig",
    "PatrolMap",
    "PatrolMapper",
    "PatrolMapperConfig",
    "ScanMatchConfig",
    "align_to_map",
    "anchor_field",
    "match_scan",
    "match_scan_to_field",
    "trace_scan",
]
