"""``nlpplan visibility MODEL_DIR --holdout NAME [NAME ...] | all [--out DIR] [--set ...]``:
check the learned visibility model on a reconstruction's own images before flying.

The model (text or binary COLMAP) is read and filtered like a planning scene (COLMAP's kind
of point filters and the optional ``scene.*`` filters, each a ``--set scene.KEY=VALUE``),
the visibility model is fitted without the held-out images (their observations removed;
points left with fewer than 2 observing images dropped) and predicts, for each held-out
image at its real pose, the probability that it observes each remaining point
(``scenes.visibility_holdout``). ``DIR/visibility.json`` (written atomically,
``output.atomic_dir``) holds::

    {"model": {...}, "images": [{"name", "point_ids", "probability", "fov", "observed"}],
     "summary": {"fov": {...}, "learned": {...}}}

``probability`` is the learned model times the hard field-of-view test, ``fov`` the hard
test alone (the ``fov`` model's probability), ``observed`` the image's real observations;
each summary holds ``precision`` and ``recall`` (at p >= 0.5), ``brier`` and
``predicted_over_observed``, pooled over the held-out images.
"""

from __future__ import annotations

import json
from pathlib import Path

from nlpplan.app.config import parse_override
from nlpplan.app.config.schema import SceneConfig
from nlpplan.app.output import atomic_dir, json_safe
from nlpplan.errors import ConfigError
from nlpplan.scenes.colmap import filter_points
from nlpplan.scenes.colmap_filters import colmap_filters
from nlpplan.scenes.colmap_pycolmap import read_any_model
from nlpplan.scenes.visibility_holdout import THRESHOLD, holdout_predictions, summaries

# The --set keys: the scene filters of a COLMAP planning scene.
FILTER_KEYS = ("max_reprojection_error", "positive_depth", "min_triangulation_angle",
               "min_track", "max_error", "box_percentile")
SUMMARY_COLUMNS = ("precision", "recall", "brier", "predicted_over_observed")


def scene_settings(model_dir, overrides) -> SceneConfig:
    """The ``scene`` section of the filters (``--set scene.KEY=VALUE``), validated by the
    config's own checks; ``ConfigError`` for any other key."""
    values = {}
    for text in overrides:
        key, value = parse_override(text)
        name = key.removeprefix("scene.")
        if not key.startswith("scene.") or name not in FILTER_KEYS:
            raise ConfigError(f"--set {key}: nlpplan visibility takes the scene filters "
                              f"scene.{', scene.'.join(FILTER_KEYS)}")
        values[name] = value
    return SceneConfig(kind="colmap", path=str(model_dir), **values)


def visibility_report(model_dir, holdout, overrides=()) -> dict:
    """The content of ``visibility.json`` (module docstring) for ``holdout``: a list of
    image names or ``"all"``."""
    sc = scene_settings(model_dir, overrides)
    rec = read_any_model(sc.path)
    rec, notes = colmap_filters(rec, sc.max_reprojection_error, sc.positive_depth,
                                sc.min_triangulation_angle)
    rec, more = filter_points(rec, sc.min_track, sc.max_error, sc.box_percentile)
    images = holdout_predictions(rec, holdout)
    return {
        "model": {"kind": "learned", "path": sc.path, "holdout": holdout,
                  "threshold": THRESHOLD, "n_images": rec.n_images, "n_points": rec.n_points,
                  "notes": rec.notes + notes + more},
        "images": [{"name": h.name, "point_ids": h.point_ids, "probability": h.probability,
                    "fov": h.fov, "observed": h.observed.astype(int)} for h in images],
        "summary": summaries(images)}


def summary_table(summary: dict) -> str:
    """The summary as a markdown table (one row per model)."""
    lines = ["| model | " + " | ".join(SUMMARY_COLUMNS) + " |",
             "|---" * (len(SUMMARY_COLUMNS) + 1) + "|"]
    for name, row in summary.items():
        cells = ["-" if row[c] is None else f"{row[c]:.3f}" for c in SUMMARY_COLUMNS]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def run_visibility(model_dir, holdout, out, overrides=(), force: bool = False) -> dict:
    """Write ``out/visibility.json`` atomically and return its content."""
    report = json_safe(visibility_report(model_dir, holdout, overrides))
    with atomic_dir(Path(out), force, kind="visibility") as tmp:
        (tmp / "visibility.json").write_text(json.dumps(report) + "\n", encoding="utf-8")
    return report


def add_parser(sub) -> None:
    """The ``visibility`` subcommand of ``nlpplan`` (``app.cli``)."""
    cmd = sub.add_parser("visibility", help="fit the learned visibility model without some "
                         "of a COLMAP model's images and check it on them")
    cmd.add_argument("model", metavar="MODEL_DIR", help="COLMAP model folder (text or binary)")
    cmd.add_argument("--holdout", nargs="+", required=True, metavar="NAME",
                     help="image names to hold out together, or 'all' (each image alone)")
    cmd.add_argument("--out", help="output folder (default runs/visibility-<model folder>)")
    cmd.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                     help="a scene filter, e.g. --set scene.min_triangulation_angle=2")
    cmd.add_argument("--force", action="store_true",
                     help="write into an existing folder that nlpplan did not write")


def command(args) -> None:
    """Run ``nlpplan visibility`` and print the summary table."""
    holdout = "all" if args.holdout == ["all"] else list(args.holdout)
    out = args.out if args.out is not None else (
        Path("runs") / f"visibility-{Path(args.model).resolve().name}")
    report = run_visibility(args.model, holdout, out, args.set, args.force)
    n = len(report["images"])
    print(f"{Path(args.model).name}: {n} held-out image{'s' * (n != 1)}, "
          f"{report['model']['n_points']} points; written to {out}")
    print(summary_table(report["summary"]), end="")
