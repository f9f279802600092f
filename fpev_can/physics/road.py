"""Road profile: which surface lies under the wheels at a time or a distance."""

from __future__ import annotations

import bisect

from fpev_can.config import Segment, SurfaceConfig


class RoadProfile:
    """Piecewise-constant surface over time (``from_s``) or distance (``from_m``)."""

    def __init__(self, segments: tuple[Segment, ...], surfaces: dict[str, SurfaceConfig]):
        if not segments:
            raise ValueError("a road profile needs at least one segment")
        self.by_distance = segments[0].from_m is not None or any(
            s.from_m is not None for s in segments
        )
        starts = [(s.from_m if self.by_distance else s.from_s) or 0.0 for s in segments]
        starts[0] = float("-inf")
        self._starts = starts
        self._surfaces = [surfaces[s.surface] for s in segments]
        self.names = [s.surface for s in segments]

    def index_at(self, time_s: float, distance_m: float) -> int:
        key = distance_m if self.by_distance else time_s
        return bisect.bisect_right(self._starts, key) - 1

    def surface_at(self, time_s: float, distance_m: float) -> SurfaceConfig:
        """The surface in force at ``time_s`` (or ``distance_m`` for distance profiles)."""
        return self._surfaces[self.index_at(time_s, distance_m)]

    def name_at(self, time_s: float, distance_m: float) -> str:
        return self.names[self.index_at(time_s, distance_m)]
