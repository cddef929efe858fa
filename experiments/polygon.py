"""The polygon experiment of Section 5 (Table 2, Figs. 3–6).

    python experiments/polygon.py --config configs/polygon.yaml --out runs/polygon
"""

from __future__ import annotations


from kmfdq.cli import common as cli
from kmfdq.config import CONTROLLERS


def main(argv: list[str] | None = None) -> dict:
    ap = cli.study_parser(__doc__, "configs/polygon.yaml", "polygon", "run directory", host_devices=False)
    ap.add_argument("--controller", default="kmfdq", choices=CONTROLLERS, help="controller to run (default kmfdq)")
    args = ap.parse_args(argv)

    from kmfdq._runtime import compile_cache
    from kmfdq import config
    from kmfdq.output import plots, rundir
    from kmfdq.studies import polygon

    cfg = config.load(args.config, config.PolygonConfig)
    out = rundir.create(args.out, "polygon", args.overwrite)
    compile_cache.enable()
    r = polygon.run(cfg, args.controller)
    m = polygon.metrics(r)
    plots.polygon_figures(r, out)
    rundir.save(out, cfg, m, polygon.arrays(r))
    print(f"{'target':>6} {'reached':>7} {'steps':>5} {'control':>7} {'pos err mm':>10} {'ori err deg':>11}")
    for t in m["targets"]:
        print(f"{t['target']:>6} {str(t['reached']):>7} {t['steps']:>5} {t['control_steps']:>7} "
              f"{t['pos_err_mm']:>10.3f} {t['ori_err_deg']:>11.4f}")
    print(f"run directory: {out}")
    return m


if __name__ == "__main__":
    cli.run(main)
