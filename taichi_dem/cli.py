"""``taichi-dem`` command line: thin wrappers around the library.

Each subcommand lives beside the code it drives and exposes ``register(subparsers)``,
which adds its parser and sets ``func``; this module only assembles them. Units on the
command line follow the paper (mm/s, µm, mm) where a subcommand says so in ``--help``.
Invalid arguments exit with status 2 and one line naming the flag and its valid range.
SIGTERM (what a batch scheduler or ``kill`` sends) is taken as Ctrl-C: a spreading run writes its
checkpoint, a study keeps its finished cases, and the command exits with status 143 (130 for Ctrl-C).
"""
from __future__ import annotations

import argparse
import signal
import sys
from importlib import import_module

from taichi_dem.errors import UsageError

__all__ = ["UsageError", "build_parser", "main"]

# module path -> each must define register(subparsers)
_COMMANDS = [
    "taichi_dem.demo",            # settle: the settling demo
    "taichi_dem.scenes.spread_cli",  # spread: layers spread by the roller (the main job)
    "taichi_dem.scenes.calibrate",   # calibrate: the cohesion scale against the experiment
    "taichi_dem.study.cli",       # fit, optimize, study
    "benchmarks.cli",             # bench (only when run from a source checkout)
]


def _source_checkout_on_path():
    """``benchmarks/`` is not installed with the package: from a source checkout, find it."""
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    if (root / "benchmarks" / "cli.py").exists() and str(root) not in sys.path:
        sys.path.append(str(root))


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised where Python next runs (after the Taichi kernel in flight): every
    ``except KeyboardInterrupt`` that saves work saves it for a kill too."""


def _raise_terminated(signum, frame):
    raise Terminated(f"signal {signum}")


def build_parser() -> argparse.ArgumentParser:
    _source_checkout_on_path()
    parser = argparse.ArgumentParser(
        prog="taichi-dem",
        description="DEM simulation of roller powder spreading for SLS, and the response-surface "
        "/ NSGA-II study built on it. SI units inside the library; flags use the paper's units "
        "(mm/s, µm, mm) where a subcommand says so.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in _COMMANDS:
        try:
            mod = import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name and (name.startswith(exc.name) or exc.name.startswith("benchmarks")):
                continue  # optional part not present (e.g. benchmarks outside a checkout)
            raise
        mod.register(sub)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 0
    previous = signal.signal(signal.SIGTERM, _raise_terminated)
    try:
        return int(args.func(args) or 0)
    except UsageError as exc:
        print(f"taichi-dem {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except Terminated:
        print("terminated", file=sys.stderr)
        return 128 + signal.SIGTERM
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    finally:
        signal.signal(signal.SIGTERM, previous)


if __name__ == "__main__":
    sys.exit(main())
