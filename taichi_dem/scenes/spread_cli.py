"""``taichi-dem spread``: one roller pass, flags in the paper's units."""
import datetime
import json
import os
import sys

FLAGS = [  # flag, config key, type, help
    ("--vs", "vs_mm_s", float, "roller translational velocity V_s in mm/s (Table 2: 60-320)"),
    ("--ratio", "ratio", float, "V_r/V_s, roller surface speed over translational speed (Table 2: 0.16-2.63)"),
    ("--roller-diameter", "roller_diameter_mm", float, "roller diameter in mm (Table 2: 4-40)"),
    ("--d50", "d50_um", float, "powder D50 in µm (Table 2: 30-100)"),
    ("--layers", "layers", int, "number of layers spread one on another (default 3); the platform goes down by "
     "the layer thickness between passes"),
    ("--layer-thickness", "layer_thickness_um", float, "layer thickness in µm (default 200; not stated in the "
     "paper): the roller's height above the powder below"),
    ("--gap", "gap_um", float, "the older name of --layer-thickness, in µm"),
    ("--length", "length_mm", float, "formation (measurement) zone length in mm (default: 8 density cells of "
     "2.5 d_max)"),
    ("--width", "width_mm", float, "periodic width along the roller axis in mm (default: 10 x D50 or 3 density "
     "cells, whichever is wider)"),
    ("--psd", "psd", str, "size distribution: pa12 (default: lognormal in volume, D10/D50/D90 = 0.70/1/1.45), "
     "normal, lognormal, or a CSV of a measured cumulative volume distribution (diameter in µm)"),
    ("--psd-spread", "psd_spread", float, "width of the normal (std/D50) or lognormal (sigma of ln d) PSD"),
    ("--hamaker-scale", "hamaker_scale", float, "cohesion scale: Table 1's Hamaker constants x this (the "
     "asperity factor; default from taichi-dem calibrate)"),
    ("--supply-margin", "supply_margin", float, "supply = this x what a pass lays (default 2)"),
    ("--heap-height", "heap_height_um", float, "settled supply heap height above the bed in µm (default 6 x "
     "the layer thickness)"),
    ("--seed", "seed", int, "random seed of the powder packing"),
    ("--precision", "precision", str, "f32 or f64 (positions are f64 in both)"),
    ("--arch", "arch", str, "cpu or gpu"),
    ("--sleep-speed", "sleep_speed_mm_s", float, "particles slower than this in mm/s for 2000 steps sleep; "
     "0 = never (default 0.2; what it changes: python -m benchmarks sleep)"),
    ("--shear-modulus-scale", "shear_modulus_scale", float, "powder shear modulus x this (stiffness scaling, "
     "1e-4 to 10; dt grows as its -1/2 power; default 0.01; 1 = Table 1's 61 MPa; error it costs: "
     "python -m benchmarks knobs)"),
    ("--skin-fraction", "skin_fraction", float, "Verlet skin as a fraction of the largest radius (0.01-2; "
     "default 0.2): changes the speed, not the set of contacts"),
    ("--vdw-cutoff", "vdw_cutoff_um", float, "gap in µm beyond which van der Waals is zero (0.001-100; default: "
     "where it falls to 1 %% of the smallest particle's weight, 0.026 µm in the default case)"),
    ("--pair-list", "pair_list", str, "contact pair list: auto (default: slabs on a CPU, full on a GPU), "
     "full (gather), half (atomics) or slabs (each pair once, no atomics; also called colored)"),
]
CHOICES = {"precision": ["f32", "f64"], "arch": ["cpu", "gpu"],
           "pair_list": ["auto", "full", "half", "slabs", "colored"]}


def _main(args):
    from ..errors import UsageError
    from .spread_run import load_config, run_spread
    from .spreading import SpreadConfig

    if args.resume:
        out = args.resume
        cfg_path = os.path.join(out, "config.toml")
        if not os.path.exists(cfg_path):
            raise UsageError(f"--resume: {out} has no config.toml (not a spread output folder)")
        d = load_config(cfg_path)
    else:
        d = {}
        if args.config:
            if not os.path.exists(args.config):
                raise UsageError(f"--config: file {args.config} not found")
            d.update(load_config(args.config))
        for _, key, _, _ in FLAGS:
            v = getattr(args, key)
            if v is not None:
                d[key] = v
        out = args.out or os.path.join("runs", datetime.datetime.now().strftime("spread-%Y%m%d-%H%M%S"))
    try:
        c = SpreadConfig.from_dict(d)
    except (TypeError, ValueError) as exc:
        msg = str(exc)
        for flag, key, _, _ in FLAGS:
            if msg.startswith(key + " "):
                msg = f"{flag} ({key}){msg[len(key):]}"
        raise UsageError(msg) from None
    print(f"taichi-dem spread: output in {out}")
    m = run_spread(c, out, resume=bool(args.resume))
    print(json.dumps({k: v for k, v in m.items() if k != "layers"}, indent=2))
    if m.get("warning"):
        print(f"warning: {m['warning']}", file=sys.stderr)
    return 0


def register(sub):
    p = sub.add_parser(
        "spread", help="spread powder layers with a roller and report the bed quality (the main job)",
        description="Layers of powder spread one on another by a counter-rotating roller, each from a fresh "
        "supply sized to the demand (paper Table 1 materials). Units on this command line follow the paper: "
        "mm/s, mm, µm. With no flags it runs the paper's baseline (V_s = 100 mm/s, V_r/V_s = 0.5, roller "
        "diameter 40 mm, D50 = 50 µm) with the cohesion scale 0.007 (a Bond number of about 10; `taichi-dem "
        "calibrate` fits it against the experiment). Outputs: metrics.json (bulk density "
        "of the built bed, the top layer's eq. 15-18 indices, supply_left_fraction, each layer's indices), "
        "config.toml, ParaView frames (.vtp/.pvd), PNG figures, checkpoint.npz.")
    for flag, key, typ, hlp in FLAGS:
        kw = dict(choices=CHOICES[key]) if key in CHOICES else {}
        p.add_argument(flag, dest=key, type=typ, default=None, help=hlp, **kw)
    p.add_argument("--config", help="TOML file with any SpreadConfig key (section [spread]); flags override it")
    p.add_argument("--out", help="output folder (default: a new folder under runs/)")
    p.add_argument("--resume", metavar="DIR", help="continue an interrupted run from DIR/checkpoint.npz")
    p.set_defaults(func=_main)
