"""The learned visibility model on real reconstructions: leave-one-image-out and a
next-best-view test among real images (experiments/visibility_model.md).

Per map (COLMAP text or binary folder, filtered with COLMAP's kind of point filters as a
planning scene is):

1. Leave-one-out: every image (or every ``--step``-th) held out alone; the model is fitted
   without it (points left with < 2 observing images dropped) and predicts, at the image's
   real pose, which points it observes (``scenes.visibility_holdout``). Pooled precision,
   recall (p >= 0.5), Brier and predicted / observed for the field-of-view test and the
   learned model.
2. Next-best view: images in sequence order (natural sort of the names); the map is the
   first half (points with >= 2 observing images there, the model fitted there, the prior
   the information of those observations at 1 px); every later image is a candidate at its
   real pose. True gain: the drop of ``U = sum_i trace(L_i^-1)`` when the candidate's real
   observations (of map points) are added; predicted gain: the same with every point in
   its field of view (fov) or with the expected information ``p_ij w_ij J^T J`` (learned).
   Spearman of predicted vs true gain, the true gain of the top predicted candidate over
   the best true gain, and predicted / true gain (sum over candidates; median per
   candidate). A diagnostic row: the exact expected gain of independent detections,
   ``sum_i p_i (trace(L_i^-1) - trace((L_i + J_i^T J_i)^-1))``.

Run from the repository root:
    python experiments/visibility_model.py [NAME=DIR ...] [--step N]
(default: the shipped data/lund_door and data/crane_mast).
"""

from __future__ import annotations

import re
import sys
import time
from pathlib import Path

import numpy as np
from scipy.stats import spearmanr

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # this checkout's nlpplan, not an installed one

from nlpplan.errors import SceneError  # noqa: E402
from nlpplan.model.information import (  # noqa: E402
    add_regularization,
    information_from_views,
    trace_inv_sym3_array,
)
from nlpplan.model.visibility_model import hard_field_of_view, point_probabilities  # noqa: E402
from nlpplan.scenes.colmap_filters import colmap_filters  # noqa: E402
from nlpplan.scenes.colmap_pycolmap import read_any_model  # noqa: E402
from nlpplan.scenes.visibility_evidence import fit_visibility, reconstruction_arrays  # noqa: E402
from nlpplan.scenes.visibility_holdout import (  # noqa: E402
    all_in_view,
    predict_held_out,
    summaries,
)

SIGMA = 1.0
# Regularization of the first-half prior [1 / unit^2, relative to the median diagonal]: keeps
# a nearly singular two-view point from dominating U.
REG_REL = 1e-6


def natural_order(names) -> np.ndarray:
    """Indices sorting names by their digit runs as numbers (``2.png`` before ``10.png``)."""
    def key(s):
        return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", s)]
    return np.array(sorted(range(len(names)), key=lambda k: key(names[k])))


def leave_one_out(rec, step: int) -> dict:
    V = all_in_view(rec)
    images = [predict_held_out(rec, [k], V)[0][0] for k in range(0, rec.n_images, step)]
    return summaries(images) | {"n_held_out": len(images)}


def view_info(rec, k, X) -> np.ndarray:
    """(N, 6) ``J^T J / sigma^2`` of image ``k`` at every point of ``X`` (no weight)."""
    return information_from_views(rec.image_camera(int(k)).intrinsics(), X, [rec.rotations[k]],
                                  [rec.centres[k]], SIGMA, visibility="all")


def next_best_view(rec) -> dict | None:
    order = natural_order(rec.image_names)
    first, later = order[: rec.n_images // 2], order[rec.n_images // 2:]
    img, pt = rec.views()
    in_first = np.isin(img, first)
    keep = np.bincount(pt[in_first], minlength=rec.n_points) >= 2
    sub = rec.subset(keep)
    img, pt = sub.views()
    X = sub.points
    L = np.zeros((sub.n_points, 6))
    for k in first:
        m = np.zeros(sub.n_points, bool)
        m[pt[img == k]] = True
        L += np.where(m[:, None], view_info(sub, k, X), 0.0)
    L = add_regularization(L, REG_REL * float(np.median(L[:, [0, 3, 5]])))
    U0 = trace_inv_sym3_array(L).sum()
    fit = fit_visibility(*reconstruction_arrays(sub, first))
    rows = []
    for k in later:
        J = view_info(sub, k, X)
        obs = np.zeros(sub.n_points)
        obs[pt[img == k]] = 1.0
        R, c = sub.rotations[k], sub.centres[k]
        fov = hard_field_of_view(sub.image_camera(int(k)).intrinsics(), R, c, X)
        p = fov * point_probabilities(X, c, R, fit.params, fit.far_coef, fit.axis_coef)
        gain = [U0 - trace_inv_sym3_array(L + w[:, None] * J).sum() for w in (obs, fov, p)]
        # U is a sum over points, so with independent detections the expected gain is
        # sum_i p_i gain_i(one observation): a diagnostic beside the expected information
        whole = trace_inv_sym3_array(L) - trace_inv_sym3_array(L + J)
        rows.append(gain + [float(p @ whole)])
    G = np.array(rows)
    true = G[:, 0]
    out = {"candidates": len(later), "map_points": sub.n_points}
    for name, pred in (("fov", G[:, 1]), ("learned", G[:, 2]),
                       ("learned, expected gain", G[:, 3])):
        ok = true > 0
        out[name] = {"spearman": float(spearmanr(pred, true).statistic),
                     "top_over_best": float(true[np.argmax(pred)] / true.max()),
                     "pred_over_true_sum": float(pred.sum() / true.sum()),
                     "pred_over_true_median": float(np.median(pred[ok] / true[ok]))}
    return out


def fmt(v) -> str:
    return "-" if v is None else f"{v:.3f}"


def main(argv) -> None:
    step = 1
    if "--step" in argv:
        i = argv.index("--step")
        step = int(argv[i + 1])
        argv = argv[:i] + argv[i + 2:]
    maps = dict(a.split("=", 1) for a in argv) or {
        "lund_door": ROOT / "data" / "lund_door", "crane_mast": ROOT / "data" / "crane_mast"}
    loo, nbv = [], []
    for name, path in maps.items():
        t = time.time()
        rec, notes = colmap_filters(read_any_model(path))
        s = leave_one_out(rec, step)
        try:
            nbv_result = next_best_view(rec)
        except SceneError as err:  # too few images in the first half to fit on
            print(f"{name}: no next-best-view test: {err}", file=sys.stderr)
            nbv_result = None
        dt = time.time() - t
        loo.append((name, rec, s, dt))
        if nbv_result is not None:
            nbv.append((name, nbv_result))
        print(f"{name}: {rec.n_images} images, {rec.n_points} points ({notes[0]}); "
              f"{dt:.0f} s", file=sys.stderr)
    print("| map | images | points | held out | model | precision | recall | Brier | "
          "predicted / observed |")
    print("|---|---|---|---|---|---|---|---|---|")
    for name, rec, s, _ in loo:
        for model in ("fov", "learned"):
            r = s[model]
            print(f"| {name} | {rec.n_images} | {rec.n_points} | {s['n_held_out']} | {model} | "
                  f"{fmt(r['precision'])} | {fmt(r['recall'])} | {fmt(r['brier'])} | "
                  f"{fmt(r['predicted_over_observed'])} |")
    print()
    print("| map | candidates | map points | model | Spearman | top / best true gain | "
          "predicted / true gain (sum) | (median) |")
    print("|---|---|---|---|---|---|---|---|")
    for name, r in nbv:
        for model in ("fov", "learned", "learned, expected gain"):
            m = r[model]
            print(f"| {name} | {r['candidates']} | {r['map_points']} | {model} | "
                  f"{fmt(m['spearman'])} | {fmt(m['top_over_best'])} | "
                  f"{fmt(m['pred_over_true_sum'])} | {fmt(m['pred_over_true_median'])} |")


if __name__ == "__main__":
    main(sys.argv[1:])
