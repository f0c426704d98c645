"""Entry point of the benchmark suite: ``python -m benchmarks SUBCOMMAND`` and ``taichi-dem bench SUBCOMMAND``.

Subcommands (one module each): ``throughput`` (settled-bed particle-steps/s, bytes, kernel phases, LIGGGHTS
side by side), ``accuracy`` (run time against error of binary impacts and the spreading case), ``stress``
(stability stress tests, PASS/FAIL), ``sleep`` (spreading indices with and without sleeping, over seeds), ``rest``
(the cost of a sleeping particle against an awake one),
``knobs`` (the spreading indices' error at other dt and precision settings, over seeds), ``cutoffs``
(the force error and cost of the Coulomb and vdW cutoffs), ``compile`` (Taichi's compile options) and
``paper-scale`` (one pass of the spreading case at the paper's particle count).
``register(subparsers)`` adds ``bench`` to the ``taichi-dem`` CLI.
Modules are imported lazily, so building the parser imports no Taichi.
"""
from __future__ import annotations

import argparse
import sys
from importlib import import_module

from benchmarks import common

SUBCOMMANDS = {
    "throughput": ("benchmarks.throughput", "particle-steps/s on the settled dense bed (and LIGGGHTS with --peers)"),
    "accuracy": ("benchmarks.accuracy", "run time against error: binary impacts (and --spread)"),
    "stress": ("benchmarks.stress", "stability stress tests, PASS/FAIL per case"),
    "sleep": ("benchmarks.sleep", "spreading indices with and without sleeping, paired over seeds"),
    "rest": ("benchmarks.rest", "cost of a sleeping particle against an awake one, settled bed"),
    "knobs": ("benchmarks.knobs", "run time against error of the spreading case's speed knobs, paired over seeds"),
    "cutoffs": ("benchmarks.cutoffs", "run time against error of the Coulomb and vdW cutoffs on the settled bed"),
    "compile": ("benchmarks.compile", "compile time, run time and bits under Taichi's compile options"),
    "paper-scale": ("benchmarks.paper_scale", "one pass of the spreading case at the paper's 215,000 particles"),
}


def add_subcommands(sub, argv_of=lambda args: None):
    for name, (mod, help_) in SUBCOMMANDS.items():
        m = import_module(mod)
        p = sub.add_parser(name, help=help_, description=(m.__doc__ or "").split("\n\n")[0],
                           formatter_class=argparse.ArgumentDefaultsHelpFormatter)
        m.add_arguments(p)
        p.set_defaults(func=lambda args, _m=m, _n=name: _m.run(args, getattr(args, "_argv", None) or _argv_after(_n)))


def _argv_after(name):
    """The options after the subcommand name on this process's command line (for the RESULTS.md record)."""
    a = sys.argv[1:]
    return a[a.index(name) + 1:] if name in a else []


def build_parser(prog="python -m benchmarks") -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=prog, description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="bench_command", metavar="SUBCOMMAND")
    add_subcommands(sub)
    return parser


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 0
    args._argv = argv[1:]
    try:
        return int(args.func(args) or 0)
    except common.ArgumentError as exc:  # a bad argument value: one line naming it, exit 2 (as argparse)
        parser.exit(2, f"{parser.prog} {args.bench_command}: error: {exc}\n")


def register(subparsers):
    """Add ``bench`` to the ``taichi-dem`` command line, forwarding to the same code."""
    p = subparsers.add_parser("bench", help="benchmarks: throughput, accuracy, stress, sleep, knobs, cutoffs, compile "
                              "(source checkout only)", description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="bench_command", metavar="SUBCOMMAND")
    add_subcommands(sub)

    def _help(args):
        p.print_help()
        return 0

    p.set_defaults(func=_help)
    # after parsing, the subcommand's own func (set by add_subcommands) has replaced _help
