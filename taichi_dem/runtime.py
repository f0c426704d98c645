"""Taichi start-up for the engine: :func:`init` is ``ti.init`` with f64 as the default float and the
engine's compile options.

On the CPU, Taichi's control-flow-graph optimisation pass is off (``cfg_optimization=False``): the engine's
kernels then compile in about half the time and run the same bits at the same speed
(``python -m benchmarks compile``, benchmarks/RESULTS.md).
``ti.init`` called directly works as well; it only compiles slower.

Taichi's Python front end writes, for every AST node of every kernel it builds, the node's source line with a
caret underline (textwrap), and a ``ti.func`` is rebuilt at every call site: about 40 % of the engine's
front-end time (``python -m benchmarks compile``). :func:`memoize_source_info` makes Taichi keep those strings
by position: the same text, built once. ``taichi_dem.simulation`` applies it on import.

:func:`init_once` is for a process that runs case after case (a study's or a benchmark's pool worker): it keeps
the Taichi program, and with it every engine compiled so far, while the process stays under
:data:`KEEP_BELOW_BYTES` of resident memory (Taichi frees fields only at ``ti.init``).
"""
from __future__ import annotations

import os

#: extra ``ti.init`` options on the CPU backend
CPU_OPTIONS = dict(cfg_optimization=False)
#: :func:`init_once` starts a new Taichi program once the process holds this much resident memory (bytes)
KEEP_BELOW_BYTES = 2**30  # a tiny spreading case holds ~0.3 GiB, a faithful one ~1.5 GiB (compiling is then minor)
_ONCE = {}  # what init_once last started: its arguments and the program


def init(arch: str = "cpu", **kw):
    """``ti.init`` on ``arch`` ("cpu" or "gpu") with ``default_fp=ti.f64`` and, on the CPU, :data:`CPU_OPTIONS`;
    ``kw`` go to ``ti.init`` and win. Returns the ``taichi`` module."""
    import taichi as ti

    if arch not in ("cpu", "gpu"):
        raise ValueError(f"arch must be 'cpu' or 'gpu', got {arch!r}")
    memoize_source_info()
    opts = dict(default_fp=ti.f64, **(CPU_OPTIONS if arch == "cpu" else {}))
    opts.update(kw)
    ti.init(arch=ti.gpu if arch == "gpu" else ti.cpu, **opts)
    return ti


def current_program():
    """The running Taichi program (a new one after every ``ti.init``)."""
    import taichi as ti

    return ti.lang.impl.get_runtime().prog


def resident_bytes() -> int | None:
    """This process's resident memory (bytes), or None where the system does not say (Linux: /proc)."""
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, IndexError, AttributeError):
        return None


def init_once(arch: str = "cpu", keep_below: int = KEEP_BELOW_BYTES, **kw):
    """:func:`init` unless the running Taichi program is the one the last call started with the same
    arguments, on the CPU, and the process holds less than ``keep_below`` bytes of resident memory; then the
    program and its compiled engines are kept. Returns the ``taichi`` module."""
    import taichi as ti

    key = (arch, tuple(sorted((k, repr(v)) for k, v in kw.items())))
    rss = resident_bytes()
    if (arch == "cpu" and _ONCE.get("key") == key and _ONCE.get("program") is current_program()
            and rss is not None and rss < keep_below):
        return ti
    init(arch, **kw)
    _ONCE.update(key=key, program=current_program())
    return ti


def memoize_source_info() -> bool:
    """Wrap Taichi's ``ASTTransformerContext.get_pos_info`` (the "File ..., line ..." text with the source line and
    its caret underline that Taichi attaches to each AST node) in a cache keyed by everything the text depends on:
    the function's file, line offset, name and indent, the node's kind, span and first body line, and its source
    line. The strings are the same; each is built once. Idempotent; False where this Taichi lacks the method."""
    try:
        from taichi.lang.ast import ast_transformer_utils as utils
    except ImportError:
        return False
    ctx_cls = getattr(utils, "ASTTransformerContext", None)
    original = getattr(ctx_cls, "get_pos_info", None)
    if original is None:
        return False
    if getattr(original, "memoized", False):
        return True
    cache = {}

    def get_pos_info(self, node):
        body = getattr(node, "body", None)
        try:
            key = (self.file, self.lineno_offset, self.func.func.__name__, self.indent, type(node).__name__,
                   node.lineno, node.end_lineno, node.col_offset, node.end_col_offset,
                   body[0].lineno if isinstance(body, list) and body else None, self.src[node.lineno - 1])
        except (AttributeError, IndexError, TypeError):
            return original(self, node)
        text = cache.get(key)
        if text is None:
            text = cache[key] = original(self, node)
        return text

    get_pos_info.memoized = True
    get_pos_info.original = original
    ctx_cls.get_pos_info = get_pos_info
    return True
