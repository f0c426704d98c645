"""The simulation box: axis-aligned, each direction periodic or closed. SI units (m)."""
from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class Box:
    """Axis-aligned box ``lo``..``hi`` (m). A periodic direction wraps particles; a closed one
    is a hard limit: a particle that leaves it stops the run (add a wall to keep particles in)."""

    lo: tuple
    hi: tuple
    periodic: tuple = (False, False, False)

    def __post_init__(self):
        lo = tuple(float(v) for v in self.lo)
        hi = tuple(float(v) for v in self.hi)
        per = tuple(bool(p) for p in self.periodic)
        if len(lo) != 3 or len(hi) != 3 or len(per) != 3:
            raise ValueError("Box: lo, hi and periodic must each have 3 entries (x, y, z)")
        for a in range(3):
            if not (math.isfinite(lo[a]) and math.isfinite(hi[a])) or hi[a] <= lo[a]:
                raise ValueError(f"Box: hi[{a}] must be finite and > lo[{a}], got lo={lo}, hi={hi}")
        object.__setattr__(self, "lo", lo)
        object.__setattr__(self, "hi", hi)
        object.__setattr__(self, "periodic", per)

    @property
    def size(self) -> tuple:
        return tuple(h - l for l, h in zip(self.lo, self.hi))
