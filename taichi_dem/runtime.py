"""Taichi start-up for the engine: :func:`init` is ``ti.init`` with f64 as the default float and the
engine's compile options.

On the CPU, Taichi's control-flow-graph optimisation pass is off (``cfg_optimization=False``): the engine's
kernels then compile in about half the time and run the same bits at the same speed
(``python -m benchmarks compile``, benchmarks/RESULTS.md).
``ti.init`` called directly works as well; it only compiles slower.
"""
from __future__ import annotations

#: extra ``ti.init`` options on the CPU backend
CPU_OPTIONS = dict(cfg_optimization=False)


def init(arch: str = "cpu", **kw):
    """``ti.init`` on ``arch`` ("cpu" or "gpu") with ``default_fp=ti.f64`` and, on the CPU, :data:`CPU_OPTIONS`;
    ``kw`` go to ``ti.init`` and win. Returns the ``taichi`` module."""
    import taichi as ti

    if arch not in ("cpu", "gpu"):
        raise ValueError(f"arch must be 'cpu' or 'gpu', got {arch!r}")
    opts = dict(default_fp=ti.f64, **(CPU_OPTIONS if arch == "cpu" else {}))
    opts.update(kw)
    ti.init(arch=ti.gpu if arch == "gpu" else ti.cpu, **opts)
    return ti
