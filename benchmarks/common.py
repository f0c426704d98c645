"""Shared helpers of the benchmark suite: Taichi start-up, machine description, tables, CSV, RESULTS.md.

Benchmarks never assert: a case that fails is reported (a row with its error) and the others go on.
Every benchmark writes its CSV (and PNG figures) under ``--out`` (default ``benchmarks/out/``, gitignored)
and, with ``--record``, replaces its own block of ``benchmarks/RESULTS.md`` (delimited by
``<!-- bench:NAME:begin -->`` / ``<!-- bench:NAME:end -->`` comments, a ``###`` heading inside; appended
when missing).
"""
from __future__ import annotations

import csv
import datetime as _dt
import math
import os
import platform
import re
import shlex
import subprocess
import sys
import time
from pathlib import Path

from taichi_dem.materials import TABLE1_POWDER_POWDER, TABLE1_POWDER_WALL


class ArgumentError(ValueError):
    """A benchmark argument outside its allowed values: ``python -m benchmarks`` prints it as one line and
    exits 2 (every other exception keeps its traceback)."""


ROOT = Path(__file__).resolve().parents[1]
OUT_DIR = ROOT / "benchmarks" / "out"
RESULTS = ROOT / "benchmarks" / "RESULTS.md"

_TI = {"arch": None}


# --------------------------------------------------------------------------------------------- taichi
def init_taichi(arch: str = "cpu", quiet: bool = True, keep: bool = False):
    """(Re)initialise Taichi on ``arch`` ("cpu" or "gpu") with f64 default; frees every field allocated so far.

    Each benchmark case calls this first: Taichi cannot free the fields of a finished Simulation, so without a
    reset the memory of all cases would add up (a 1M-particle bed holds several GB). ``keep``: a case whose
    timings do not include compiling keeps the program, and the engines compiled in it, while the process is
    small (:func:`taichi_dem.runtime.init_once`)."""
    os.environ.setdefault("MPLBACKEND", "Agg")
    import taichi as ti

    from taichi_dem.runtime import init, init_once

    kw = dict(log_level=ti.ERROR if quiet else ti.WARN)
    if arch == "gpu":
        kw["device_memory_fraction"] = 0.85
    (init_once if keep else init)(arch, **kw)
    _TI["arch"] = str(ti.lang.impl.current_cfg().arch).split(".")[-1]
    return ti


def active_arch() -> str:
    return _TI["arch"] or "not started"


def sync():
    import taichi as ti

    ti.sync()


# --------------------------------------------------------------------------------------------- machine
def cpu_model() -> str:
    """The CPU's model name, with its family/model numbers and cache sizes where Linux says them:
    two machines may share a name (the project's 2-core machine has read "AMD EPYC" with an L3 of
    32 MB and, later, of 8 MB), and their timings do not compare."""
    name, fields = None, {}
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            key, _, value = line.partition(":")
            key = key.strip().lower()
            if key == "model name" and name is None:
                name = value.strip()
            elif key in ("cpu family", "model") and key not in fields:
                fields[key] = value.strip()
            elif not line.strip() and name is not None:
                break  # first processor's block only
    except OSError:
        pass
    name = name or platform.processor() or platform.machine()
    extra = [f"family {fields['cpu family']} model {fields['model']}"] if len(fields) == 2 else []
    caches = []
    for index in sorted(Path("/sys/devices/system/cpu/cpu0/cache").glob("index*")):
        try:
            level = (index / "level").read_text().strip()
            kind = (index / "type").read_text().strip()
            size = (index / "size").read_text().strip()
        except OSError:
            continue
        if kind != "Instruction" and level in ("2", "3"):
            caches.append(f"L{level} {size}")
    extra += caches
    return f"{name} ({', '.join(extra)})" if extra else name


def gpu_name() -> str | None:
    try:
        out = subprocess.run(["nvidia-smi", "--query-gpu=name,memory.total", "--format=csv,noheader"],
                             capture_output=True, text=True, timeout=20)
        return out.stdout.strip().splitlines()[0] if out.returncode == 0 and out.stdout.strip() else None
    except (OSError, subprocess.SubprocessError, IndexError):
        return None


def mem_available_bytes() -> float:
    """Host memory available now (MemAvailable), bytes; inf when unknown."""
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return float(line.split()[1]) * 1024.0
    except OSError:
        pass
    return math.inf


def gpu_mem_free_bytes() -> float:
    try:
        out = subprocess.run(["nvidia-smi", "--query-gpu=memory.free", "--format=csv,noheader,nounits"],
                             capture_output=True, text=True, timeout=20)
        return float(out.stdout.split()[0]) * 2**20
    except (OSError, subprocess.SubprocessError, ValueError, IndexError):
        return math.inf


def machine_info(arch: str | None = None) -> dict:
    import taichi as ti

    info = {
        "cpu": cpu_model(),
        "cores": os.cpu_count(),
        "taichi": ".".join(str(v) for v in ti.__version__),
        "arch": active_arch() if arch is None else arch,
        "python": platform.python_version(),
        "date": _dt.datetime.now().strftime("%Y-%m-%d %H:%M"),
        "load": " ".join(f"{x:.2f}" for x in os.getloadavg()) if hasattr(os, "getloadavg") else "?",
    }
    if info["arch"] in ("cuda", "gpu", "vulkan"):
        info["gpu"] = gpu_name() or "unknown GPU"
    return info


def machine_line(info: dict) -> str:
    gpu = f", GPU {info['gpu']}" if info.get("gpu") else ""
    return (f"{info['cpu']}, {info['cores']} cores{gpu}; Taichi {info['taichi']} arch={info['arch']}; "
            f"Python {info['python']}; {info['date']}; load average at start {info['load']}")


# --------------------------------------------------------------------------------------------- output
def out_dir(path) -> Path:
    p = Path(path) if path else OUT_DIR
    p.mkdir(parents=True, exist_ok=True)
    return p


def write_csv(path, rows: list[dict]) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    cols: list[str] = []
    for r in rows:
        cols += [k for k in r if k not in cols]
    with path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=cols)
        w.writeheader()
        for r in rows:
            w.writerow({k: _csv_value(r.get(k)) for k in cols})
    return path


def _csv_value(v):
    if isinstance(v, float):  # numpy floats too: their repr names the type under numpy 2
        return repr(float(v))
    return "" if v is None else v


def fmt(v, spec: str = ".4g") -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        if math.isnan(v):
            return "-"
        return format(v, spec)
    return str(v)


def table(rows: list[dict], columns: list[tuple[str, str, str]]) -> list[list[str]]:
    """``columns``: (key, header, format spec); returns header + rows as strings."""
    out = [[h for _, h, _ in columns]]
    for r in rows:
        out.append([fmt(r.get(k), spec) for k, _, spec in columns])
    return out


def print_table(rows, columns, title: str | None = None, file=None):
    file = file or sys.stdout
    cells = table(rows, columns)
    widths = [max(len(c[i]) for c in cells) for i in range(len(cells[0]))]
    if title:
        print(f"\n{title}", file=file)
    for k, c in enumerate(cells):
        print("  ".join(s.rjust(w) for s, w in zip(c, widths)), file=file)
        if k == 0:
            print("  ".join("-" * w for w in widths), file=file)
    file.flush()


def markdown_table(rows, columns) -> str:
    cells = table(rows, columns)
    lines = ["| " + " | ".join(cells[0]) + " |", "|" + "|".join("---" for _ in cells[0]) + "|"]
    lines += ["| " + " | ".join(c) + " |" for c in cells[1:]]
    return "\n".join(lines)


def update_results(name: str, title: str, body: str, info: dict, command: str, path=None) -> Path:
    """Replace (or append) the ``name`` section of RESULTS.md with ``title``, the machine, the command, ``body``."""
    path = Path(path) if path else RESULTS
    begin, end = f"<!-- bench:{name}:begin -->", f"<!-- bench:{name}:end -->"
    section = (f"{begin}\n### {title}\n\nMachine: {machine_line(info)}.  \nCommand: `{command}`\n\n"
               f"{body.strip()}\n{end}")
    text = path.read_text() if path.exists() else "# Benchmark results\n"
    pat = re.compile(re.escape(begin) + r".*?" + re.escape(end), re.S)
    if pat.search(text):
        text = pat.sub(lambda _m: section, text)
    else:
        text = text.rstrip() + "\n\n" + section + "\n"
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)
    return path


def command_line(name: str, argv) -> str:
    """The command as a shell would take it back (an empty or spaced argument quoted)."""
    return "python -m benchmarks " + " ".join([name, *[shlex.quote(str(a)) for a in (argv or [])]])


def plt():
    os.environ.setdefault("MPLBACKEND", "Agg")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as p

    return p


def save_figure(fig, path, dpi: int = 110) -> Path:
    """Lay out, write and close ``fig``; returns ``path``."""
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    plt().close(fig)
    return Path(path)


def exc_line(exc, limit: int = 200) -> str:
    """``Type: first line of the message`` (cut at ``limit`` characters): how a benchmark row names an error."""
    return f"{type(exc).__name__}: {str(exc).splitlines()[0][:limit] if str(exc) else ''}"


def hms(seconds: float) -> str:
    s = int(round(seconds))
    if s < 90:
        return f"{s} s"
    if s < 5400:
        return f"{s / 60:.0f} min"
    return f"{s / 3600:.1f} h"


class Stopwatch:
    """``with Stopwatch() as t: ...``; ``t.s`` seconds (Taichi synchronised at both ends)."""

    def __init__(self, synced: bool = True):
        self.synced = synced
        self.s = float("nan")

    def __enter__(self):
        if self.synced:
            sync()
        self.t0 = time.perf_counter()
        return self

    def __exit__(self, *exc):
        if self.synced and exc[0] is None:
            sync()
        self.s = time.perf_counter() - self.t0
        return False


# --------------------------------------------------------------------------------------------- materials
def table1(g_scale: float = 1.0):
    """Table 1 powder (PA3200; shear modulus × ``g_scale``) and the steel wall material."""
    from taichi_dem.materials import table1_powder, table1_steel

    return table1_powder(g_scale), table1_steel()


#: Table 1 Hamaker constants (J): powder-powder, powder-wall
HAMAKER_PP, HAMAKER_PW = TABLE1_POWDER_POWDER["hamaker"], TABLE1_POWDER_WALL["hamaker"]
