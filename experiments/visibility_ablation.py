"""Ablation of the learned visibility model's terms (docs/visibility.md): leave-one-out
Brier score and predicted / observed with each group of features left out of the fit.

Run from the repository root: python experiments/visibility_ablation.py NAME=DIR ...
[--step N] (default: the shipped maps).
"""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # this checkout's nlpplan, not an installed one

from nlpplan.scenes.colmap_filters import colmap_filters  # noqa: E402
from nlpplan.scenes.colmap_pycolmap import read_any_model  # noqa: E402
from nlpplan.scenes.visibility_holdout import (  # noqa: E402
    all_in_view,
    predict_held_out,
    summaries,
)

VARIANTS = {
    "full": (),
    "no angle": ("angle", "angle_x_concentration"),
    "angle without concentration": ("angle_x_concentration",),
    "no scale": ("log_dist", "log_dist_sq", "log_dist_sq_x_precision"),
    "no detection rate": ("rate_logit",),
    "no track length": ("log_fraction",),
    "no optical axis": ("off_axis",),
    "intercept only": ("rate_logit", "log_fraction", "angle", "angle_x_concentration", "log_dist",
                       "log_dist_sq", "log_dist_sq_x_precision", "off_axis"),
}


def main(argv) -> None:
    step = 1
    if "--step" in argv:
        i = argv.index("--step")
        step = int(argv[i + 1])
        argv = argv[:i] + argv[i + 2:]
    maps = dict(a.split("=", 1) for a in argv) or {
        "lund_door": ROOT / "data" / "lund_door", "crane_mast": ROOT / "data" / "crane_mast"}
    print("| map | variant | Brier (fov) | Brier (learned) | learned / fov | "
          "predicted / observed |")
    print("|---|---|---|---|---|---|")
    for name, path in maps.items():
        rec, _ = colmap_filters(read_any_model(path))
        V = all_in_view(rec)
        for label, drop in VARIANTS.items():
            imgs = [predict_held_out(rec, [k], V, drop)[0][0]
                    for k in range(0, rec.n_images, step)]
            s = summaries(imgs)
            f, learned = s["fov"]["brier"], s["learned"]["brier"]
            print(f"| {name} | {label} | {f:.3f} | {learned:.3f} | {learned / f:.3f} | "
                  f"{s['learned']['predicted_over_observed']:.3f} |", flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])
