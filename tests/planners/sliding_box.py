"""A test region for the planners: a rectangle sliding along x at constant speed."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class SlidingBox:
    """x in [x0 + vx t, x0 + vx t + width], z in [zmin, zmax], for t in [t0, t1]."""

    x0: float = 0.0  # [m]
    width: float = 3.0  # [m]
    zmin: float = 0.5  # [m]
    zmax: float = 3.5  # [m]
    vx: float = 0.4  # [m/s]
    t0: float = 0.0  # [s]
    t1: float = 10.0  # [s]

    @property
    def bounds(self):
        return (self.x0, self.x0 + self.width + self.vx * self.t1, self.zmin, self.zmax)

    @property
    def time_span(self):
        return (self.t0, self.t1)

    def margin(self, t, x, z):
        lo = self.x0 + self.vx * t
        return min(x - lo, lo + self.width - x, z - self.zmin, self.zmax - z)

    def contains(self, t, x, z):
        return self.margin(t, x, z) > 0.0

    def margins(self, t, xz):
        """:meth:`margin` of the points ``xz`` (M, 2) at the times ``t`` (M,), vectorised (the
        solvability searches ask for grids of points)."""
        import numpy as np

        t, xz = np.asarray(t, dtype=float), np.asarray(xz, dtype=float)
        lo = self.x0 + self.vx * t
        return np.minimum.reduce([xz[:, 0] - lo, lo + self.width - xz[:, 0],
                                  xz[:, 1] - self.zmin, self.zmax - xz[:, 1]])
