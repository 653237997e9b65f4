"""``nlpplan visibility``: visibility.json's summary recomputed from its own arrays, the
held-out images' observations and the kept points checked against the model's tracks read
by pycolmap, the probabilities in [0, 1] and 0 outside the field of view, bad input."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pycolmap
import pytest

from nlpplan.app.cli import main

DATA = Path(__file__).resolve().parents[2] / "data"
CRANE = DATA / "crane_mast"


def recompute(p, y):
    p, y = np.asarray(p, float), np.asarray(y, float)
    tp = np.sum((p >= 0.5) & (y == 1))
    return {"precision": tp / np.sum(p >= 0.5), "recall": tp / y.sum(),
            "brier": np.mean((p - y) ** 2), "predicted_over_observed": p.sum() / y.sum()}


def tracks_by_name(path):
    """Image name -> set of POINT3D_IDs it observes, through pycolmap."""
    rec = pycolmap.Reconstruction(str(path))
    seen = {}
    for pid, pt in rec.points3D.items():
        for el in pt.track.elements:
            seen.setdefault(rec.images[el.image_id].name, set()).add(pid)
    return seen


@pytest.mark.parametrize("holdout", [["all"], ["crane_mast_3.jpg", "crane_mast_6.jpg"]])
def test_summary_recomputed_from_visibility_json(tmp_path, holdout, capsys):
    out = tmp_path / "v"
    assert main(["visibility", str(CRANE), "--holdout", *holdout, "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    doc = json.loads((out / "visibility.json").read_text())
    assert set(doc) == {"model", "images", "summary"}
    names = [im["name"] for im in doc["images"]]
    assert names == (sorted(tracks_by_name(CRANE)) if holdout == ["all"] else holdout)
    seen = tracks_by_name(CRANE)
    for im in doc["images"]:
        ids = np.array(im["point_ids"])
        p, fov, y = (np.array(im[k], float) for k in ("probability", "fov", "observed"))
        assert ids.size == p.size == fov.size == y.size > 0
        assert np.all((p >= 0) & (p <= 1)) and np.all(p[fov == 0] == 0)
        # observed is the image's real observations
        np.testing.assert_array_equal(y, [i in seen[im["name"]] for i in ids])
        # every kept point is observed by >= 2 images that are not held out
        held = set(names) if holdout != ["all"] else {im["name"]}
        others = {i: sum(i in s for n, s in seen.items() if n not in held) for i in ids}
        assert min(others.values()) >= 2
    y = np.concatenate([im["observed"] for im in doc["images"]])
    for model, key in (("learned", "probability"), ("fov", "fov")):
        p = np.concatenate([im[key] for im in doc["images"]])
        ref = recompute(p, y)
        for k, v in ref.items():
            assert doc["summary"][model][k] == pytest.approx(v, rel=1e-12)
            assert f"{doc['summary'][model][k]:.3f}" in printed


def test_bad_input_writes_nothing(tmp_path, capsys):
    out = tmp_path / "v"
    assert main(["visibility", str(CRANE), "--holdout", "nope.jpg", "--out", str(out)]) == 2
    assert "no image named 'nope.jpg'" in capsys.readouterr().err
    assert main(["visibility", str(CRANE), "--holdout", "all", "--out", str(out),
                 "--set", "cost.alpha=1"]) == 2
    assert "scene filters" in capsys.readouterr().err
    assert main(["visibility", str(CRANE), "--holdout", "all", "--out", str(out),
                 "--set", "scene.min_triangulation_angle=-2"]) == 2
    assert not out.exists()
