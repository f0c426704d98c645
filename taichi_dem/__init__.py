"""taichi_dem: discrete element simulation of powder spreading for SLS, on Taichi.

The public names are re-exported lazily (PEP 562) so that ``taichi_dem.study`` and
``taichi_dem.metrics`` can be imported without importing Taichi.
"""
from importlib import import_module

__version__ = "0.1.0"

_LAZY = {
    "Material": "taichi_dem.materials",
    "ContactModel": "taichi_dem.contact",
    "Simulation": "taichi_dem.simulation",
    "Sleep": "taichi_dem.simulation",
    "SlabEwald": "taichi_dem.longrange",
    "Box": "taichi_dem.domain",
    "Plane": "taichi_dem.walls",
    "Roller": "taichi_dem.walls",
    "SimulationError": "taichi_dem.errors",
    "metrics": "taichi_dem.metrics",
    "insertion": "taichi_dem.insertion",
    "io": "taichi_dem.io",
    "init": "taichi_dem.runtime",
}

__all__ = sorted(_LAZY)


def __getattr__(name):
    try:
        module = _LAZY[name]
    except KeyError:
        raise AttributeError(f"module 'taichi_dem' has no attribute {name!r}") from None
    mod = import_module(module)
    value = mod if module.endswith("." + name) else getattr(mod, name)
    globals()[name] = value
    return value
