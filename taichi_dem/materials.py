"""Materials and the host-side pair table.

A :class:`Material` holds bulk properties (SI: kg/m³, Pa). Pair parameters (restitution,
friction, rolling friction, Hamaker constant) are set per unordered pair on a
:class:`~taichi_dem.contact.ContactModel`; :func:`effective_moduli` gives the effective
E* and G* used by Hertz–Mindlin for any two materials (paper eq. 6 generalised to unlike
pairs). Walls take part through their own Material; they are rigid in the kinematics
(infinite mass and radius) but their elasticity enters E* and G*.
"""
from __future__ import annotations

import math
from dataclasses import dataclass


def _check_positive(name, field, value):
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise ValueError(f"Material {name!r}: {field} must be a finite number > 0, got {value!r}")


@dataclass(frozen=True, eq=False)
class Material:
    """Bulk material: density (kg/m³), shear modulus G (Pa), Poisson ratio ν in (-1, 0.5).

    Identity is by object (two Materials with equal numbers are still two materials);
    the name is for messages and output.
    """

    name: str
    density: float
    shear_modulus: float
    poisson: float

    def __post_init__(self):
        _check_positive(self.name, "density", self.density)
        _check_positive(self.name, "shear_modulus", self.shear_modulus)
        nu = self.poisson
        if not (isinstance(nu, (int, float)) and math.isfinite(nu) and -1.0 < nu < 0.5):
            raise ValueError(f"Material {self.name!r}: poisson must be in (-1, 0.5), got {nu!r}")

    @property
    def youngs_modulus(self) -> float:
        """E = 2 G (1 + ν)."""
        return 2.0 * self.shear_modulus * (1.0 + self.poisson)

    def __repr__(self):
        return (f"Material({self.name!r}, density={self.density:g}, "
                f"shear_modulus={self.shear_modulus:g}, poisson={self.poisson:g})")


def effective_moduli(a: Material, b: Material) -> tuple[float, float]:
    """Effective Young's and shear moduli of a Hertz–Mindlin contact.

    1/E* = (1-ν1²)/E1 + (1-ν2²)/E2  (eq. 6 for like pairs: E* = E/(2(1-ν²)));
    1/G* = (2-ν1)/G1 + (2-ν2)/G2     (Mindlin, as in EDEM/LIGGGHTS).
    """
    e_star = 1.0 / ((1 - a.poisson**2) / a.youngs_modulus + (1 - b.poisson**2) / b.youngs_modulus)
    g_star = 1.0 / ((2 - a.poisson) / a.shear_modulus + (2 - b.poisson) / b.shear_modulus)
    return e_star, g_star


def rayleigh_time(m: Material, radius: float) -> float:
    """Rayleigh wave time of a sphere: π r sqrt(ρ/G) / (0.1631 ν + 0.8766)."""
    return math.pi * radius * math.sqrt(m.density / m.shear_modulus) / (0.1631 * m.poisson + 0.8766)
