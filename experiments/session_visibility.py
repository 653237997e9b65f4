"""The Session's learned visibility on a replayed shipped map: the cost of its evidence and
refit per image beside the map update, and the replay's plans made with ``fov`` and with
``learned``, each evaluated under both models.

    PYTHONPATH=$PWD python experiments/session_visibility.py [--maps crane_mast lund_door]
        [--plans crane_mast] [--set KEY=VALUE ...]

Per map (``configs/lund_door.yaml``'s settings with ``scene.path`` the map, the fixed
horizon, as ``experiments/session_replay.md``) the images are fed in name order to a
Session (``nlpplan replay``'s loop: ``session_from_config``, ``model_frames``):

- costs: per image the map update (``add_image``; inside it the evidence's field-of-view
  tests, ``MapEvidence.record``), the model's state with a refit of the global weights
  (``PointMap.visibility`` with ``visibility_every: 1``) and without one (the per-point
  parameters alone: the same call again);
- plans: after each image a plan with ``visibility.model: fov`` and one with ``learned``
  (two sessions, the same map); each plan's U under the field-of-view test and under the
  map's learned model of that image (the numpy references ``information_from_views``
  (hard) and ``visibility_model.expected_information``, at the plan's cameras).
Prints markdown tables (times are wall times on a shared machine).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from nlpplan.app.config import load_config
from nlpplan.app.options import session_from_config
from nlpplan.loop import map_evidence
from nlpplan.loop.sessions import model_frames
from nlpplan.model.information import information_from_views, trace_inv_sym3_array
from nlpplan.model.visibility_model import expected_information
from nlpplan.scenes.colmap_pycolmap import read_any_model

ROOT = Path(__file__).resolve().parents[1]


def _config(name: str, model: str, extra):
    sets = [f"scene.path=../data/{name}", f"name={name}", "receding.horizon=fixed",
            "output.figures=false", f"visibility.model={model}", *extra]
    return load_config(ROOT / "configs/lund_door.yaml", sets)


def costs(name: str, extra) -> list[dict]:
    """Per image: N, map update [s], evidence record [s], state with refit [s], without."""
    cfg = _config(name, "learned", extra)
    rec = read_any_model(ROOT / "data" / name)
    s = session_from_config(cfg)
    spent = []
    original = map_evidence.MapEvidence.record

    def timed(self, *a, **kw):
        t0 = time.perf_counter()
        original(self, *a, **kw)
        spent.append(time.perf_counter() - t0)

    map_evidence.MapEvidence.record = timed
    rows = []
    try:
        for frame in model_frames(rec):
            t0 = time.perf_counter()
            s.add_image(frame[0], *frame[1:4], camera=frame[4])
            update = time.perf_counter() - t0
            if not s.n_points:
                continue
            refit = s.map.visibility()
            again = s.map.visibility()
            rows.append({"image": frame[0], "N": s.n_points, "update_s": update,
                         "record_s": spent[-1], "refit_s": refit.seconds,
                         "points_only_s": again.seconds, "model": refit.model,
                         "pairs": refit.n_pairs, "refit": refit.refit})
    finally:
        map_evidence.MapEvidence.record = original
    return rows


def _u_both(session, plan, state):
    """U of ``plan``'s cameras under fov and learned (numpy references)."""
    o, X, L0 = session.planner_options, session.map.points, session.map.prior
    Rs, cs = plan.rotations[1:], plan.path[1:]
    fov = L0 + information_from_views(o.intrinsics, X, Rs, cs, o.sigma, "hard")
    u_fov = float(np.mean(trace_inv_sym3_array(fov)))
    if state is None or state.params is None:
        return u_fov, None
    lrn = L0 + expected_information(o.intrinsics, X, Rs, cs, o.sigma, state.params,
                                    *state.globals)
    return u_fov, float(np.mean(trace_inv_sym3_array(lrn)))


def _straight(session, plan):
    """The straight path of ``plan`` (its start to its target, K equal steps), its cameras
    looking at the plan's interest point (the first keeps the plan's rotation)."""
    from types import SimpleNamespace

    from nlpplan.model.camera import look_at_rotations

    path = np.linspace(plan.path[0], plan.target, plan.n_free + 2)
    Rs = np.concatenate([plan.rotations[:1], look_at_rotations(
        path[1:], plan.interest, session.planner_options.up)])
    return SimpleNamespace(path=path, rotations=Rs)


def _path_cost(path, session) -> float:
    """``D = (M-1)^(q-1) sum |segment|^q`` (offset 0, ``model.cost.path_cost``)."""
    q = session.planner_options.cost.q
    seg = np.linalg.norm(np.diff(np.asarray(path), axis=0), axis=1)
    return float(len(seg) ** (q - 1) * np.sum(seg**q))


def plans(name: str, extra) -> list[dict]:
    """Per image the fov and the learned plan, each U under both models."""
    rec = read_any_model(ROOT / "data" / name)
    sessions = {m: session_from_config(_config(name, m, extra)) for m in ("fov", "learned")}
    rows = []
    for frame in model_frames(rec):
        row = {"image": frame[0]}
        for s in sessions.values():
            s.add_image(frame[0], *frame[1:4], camera=frame[4])
        for m, s in sessions.items():
            if not s.n_points:
                break
            plan = s.plan()
            state = s.map.visibility()  # the map's model now (the fov session's too)
            u_fov, u_lrn = _u_both(s, plan, state)
            straight = _straight(s, plan)
            s_fov, s_lrn = _u_both(s, straight, state)
            aD, aDs = (s.planner_options.cost.alpha * _path_cost(p.path, s)
                       for p in (plan, straight))
            row.update({"N": s.n_points, f"{m}_model": plan.visibility,
                        f"{m}_U_fov": u_fov, f"{m}_U_learned": u_lrn,
                        f"{m}_C_fov": u_fov + aD,
                        f"{m}_C_learned": None if u_lrn is None else u_lrn + aD,
                        f"{m}_straight_C_fov": s_fov + aDs,
                        f"{m}_straight_C_learned": None if s_lrn is None else s_lrn + aDs,
                        f"{m}_start_cost": plan.start_cost, f"{m}_cost": plan.cost,
                        f"{m}_improved": plan.improved, f"{m}_path": plan.path.tolist(),
                        f"{m}_reported": plan.uncertainty, f"{m}_solve_s": plan.solve_time_s,
                        f"{m}_K": plan.n_free, f"{m}_status": plan.status})
        if "N" in row:
            rows.append(row)
    return rows


def _f(v, fmt=".4g"):
    return "-" if v is None else format(v, fmt)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--maps", nargs="*", default=["crane_mast", "lund_door"])
    ap.add_argument("--plans", nargs="*", default=["crane_mast"])
    ap.add_argument("--set", action="append", default=[], dest="extra")
    ap.add_argument("--json", help="also write the plans' rows to this file")
    a = ap.parse_args()
    for name in a.maps:
        rows = costs(name, a.extra)
        print(f"\n### {name}: evidence and refit per image\n")
        print("| image | N | map update [s] | evidence record [s] | state with refit [s] | "
              "per-point only [s] | model | pairs |")
        print("|---|--:|--:|--:|--:|--:|---|--:|")
        for r in rows:
            print(f"| {r['image']} | {r['N']} | {r['update_s']:.3f} | {r['record_s']:.4f} | "
                  f"{r['refit_s']:.4f} | {r['points_only_s']:.4f} | {r['model']} | "
                  f"{r['pairs']} |")
        for key in ("update_s", "record_s", "refit_s", "points_only_s"):
            v = np.array([r[key] for r in rows])
            print(f"\n{key}: min {v.min():.4f} s, median {np.median(v):.4f} s", end="")
        ratio = np.array([r["refit_s"] / r["update_s"] for r in rows])
        print(f"\nrefit / map update: min {ratio.min():.3f}, median {np.median(ratio):.3f}")
    for name in a.plans:
        rows = plans(name, a.extra)
        if a.json:
            Path(a.json).write_text(json.dumps(rows, indent=1))
        print(f"\n### {name}: plans with fov and with learned, U under both models\n")
        print("| image | N | K | fov plan: U fov | U learned | C learned | learned plan: model "
              "| U fov | U learned | C learned | straight: C learned |")
        print("|---|--:|--:|--:|--:|--:|---|--:|--:|--:|--:|")
        for r in rows:
            print(f"| {r['image']} | {r['N']} | {r['fov_K']} | {_f(r['fov_U_fov'])} | "
                  f"{_f(r['fov_U_learned'])} | {_f(r['fov_C_learned'])} | "
                  f"{r['learned_model']} | {_f(r['learned_U_fov'])} | "
                  f"{_f(r['learned_U_learned'])} | {_f(r['learned_C_learned'])} | "
                  f"{_f(r['learned_straight_C_learned'])} |")


if __name__ == "__main__":
    main()
