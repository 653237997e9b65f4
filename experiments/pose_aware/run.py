"""Known-pose vs pose-aware plans, both flown with the full bundle adjustment.

For each scene (configs/pointcloud.yaml, doorway.yaml, localization.yaml) two planners are
built from the config, ``cost.poses: known`` and ``estimated`` (pose priors 0.02 rad / 0.2
scene units, the config's where given); both use SQP with the Gauss-Newton Hessian in the
virtual machine (the same solver for both: on the pose-aware problem IPOPT-GN needed 200+
iterations and IPOPT-exact 47, each exact Hessian then 6K gradient evaluations (now
3K + 1: problem/marginal.py), about 10x SQP's time, for costs within 2 %; recorded with the
code of 2026-12-15).
Each plan is flown by the receding horizon with ``NoisyPoseImages`` (pixel noise and a noisy
pose measurement per image) and ``FullBundleAdjustment`` (GTSAM: points and path poses);
the same seeds give both planners the same noise. Also reported: the first plan's marginal
and known-pose U (hard visibility) against the straight path's.

Improved plans (recorded 2026-12-22): both planners run ``solver.multistart:
MULTISTART`` (sampled detour paths besides the warm start, each guarded, ranked by the
planner's hard C: the marginal one for estimated poses), and the estimated-pose planner
starts every plan from the known-pose plan of the same start (``StagedFromKnown``: the
library stages only a plan without a start, ``planner.staged``, and the receding loop
always gives one, the straight path or the previous plan; the start is kept as a guard
reference, so the plan is never worse than either).

Run from the repository root: ``python experiments/pose_aware/run.py [trials]`` (default
50); writes experiments/pose_aware/results.json and prints the tables of README.md (the
paired differences also against results_before.json, the plans before multistart and
staging, same seeds); ``run.py 50 --from-checkpoints DIR`` assembles the results of
``run_scene`` runs split over processes; ``run.py --table`` prints the recorded tables.
"""

import json
import sys
import time
from pathlib import Path

import numpy as np
import yaml

from nlpplan.app.config.loader import config_from_dict
from nlpplan.app.options import planner_options, receding_options
from nlpplan.app.scene import build_scene
from nlpplan.loop.gtsam_ba import FullBundleAdjustment
from nlpplan.loop.receding import RecedingHorizon
from nlpplan.loop.report import TrialStats
from nlpplan.loop.sources import NoisyPoseImages
from nlpplan.planner import Planner
from nlpplan.planner.guard import Reference
from nlpplan.planner.staged import convert_variables, simpler_data

SCENES = ("pointcloud", "doorway", "localization")
SIGMAS = [0.02, 0.2]
KEYS = ("reconstruction_error", "relative_error", "position_error", "rotation_error")
MULTISTART = 2  # sampled starts per plan, besides the warm start
BEFORE = Path("experiments/pose_aware/results_before.json")


class StagedFromKnown(Planner):
    """The pose-aware planner whose plans from a given start ``w0`` start from the
    known-pose plan from ``w0`` (``simpler()``, multistart too), with ``w0`` kept as a
    guard reference; without ``w0`` the library's staging does the same."""

    def plan(self, data, w0=None, warm=None, n_free=None, bound=None, references=()):
        sub = self.simpler()
        if w0 is None or warm is not None or sub is None:
            return super().plan(data, w0, warm, n_free, bound, references)
        known = sub.plan(simpler_data(data, sub.options), w0, n_free=n_free, bound=bound)
        problem = self.problem_and_solver(n_free)[0]
        start = convert_variables(problem, known.rotations, known.w, data)
        refs = (Reference("warm start", np.asarray(w0, float)), *references)
        sol = super().plan(data, start, n_free=n_free, bound=bound, references=refs)
        sol.iterations += known.iterations
        sol.solve_time_s += known.solve_time_s
        return sol


def config(name: str, poses: str, trials: int):
    raw = yaml.safe_load(Path(f"configs/{name}.yaml").read_text())
    cost = dict(raw.get("cost", {}))
    cost["poses"] = poses
    cost.setdefault("pose_prior_sigma", SIGMAS)
    raw["cost"] = cost
    raw["solver"] = {"name": "sqp", "compiled": False, "max_iter": 100, "tol": 1e-8,
                     "multistart": MULTISTART}
    raw["receding"] = {"enabled": True, "update_interest": True, "trials": trials}
    raw["output"] = {"figures": False}
    return config_from_dict(raw, base_dir="configs")


def first_plan(planner, scene, cfg) -> dict:
    """Marginal and known-pose U of the first plan and of the straight path."""
    from nlpplan.scenes.base import interest_point

    start = scene.history[-1]
    data = planner.data(scene.points, scene.prior, start, cfg.path.goal,
                        interest_point(cfg.path.interest, scene.points))
    evaluator = Planner(planner_options(config_for_eval(cfg)), scene.n_points)
    edata = evaluator.data(scene.points, scene.prior, start, cfg.path.goal, data.interest)
    sol = planner.plan(data)
    problem = planner.problem_and_solver()[0]
    out = {}
    for what, w in (("plan", sol.w), ("straight", problem.straight_waypoints(start,
                                                                             cfg.path.goal))):
        rep = evaluator.evaluate(w, edata)
        out[what] = {"U_marginal": rep["uncertainty"],
                     "U_known": rep["uncertainty_known_poses"], "path_cost": rep["path_cost"]}
    out["solve_time_s"] = sol.solve_time_s
    return out


def config_for_eval(cfg):
    import dataclasses
    return dataclasses.replace(cfg, cost=dataclasses.replace(cfg.cost, poses="estimated"))


def flight(cfg, scene):
    """The planner (``StagedFromKnown`` for estimated poses) and its receding horizon."""
    po = planner_options(cfg)
    planner = (StagedFromKnown if po.poses.estimated else Planner)(po, scene.n_points)
    ro = receding_options(cfg)
    source = NoisyPoseImages(scene.points_true, po.intrinsics, po.sigma, ro.seed,
                             rotation_sigma=po.poses.prior_sigma[0],
                             position_sigma=po.poses.prior_sigma[1])
    estimator = FullBundleAdjustment(po.intrinsics, po.sigma, *po.poses.prior_sigma,
                                     regularization=ro.regularization)
    return planner, RecedingHorizon(ro, planner, scene, source, estimator)


def _stats(per_trial: dict) -> dict:
    st = TrialStats.of(per_trial)
    return {"mean": {k: st.mean.get(k) for k in KEYS}, "ci95": {k: st.ci95.get(k) for k in KEYS},
            "trials": {k: st.trials.get(k) for k in KEYS}}


def run_scene(name: str, trials: int, checkpoint: Path | None = None, first: int = 0) -> dict:
    """Both planners of scene ``name`` flown ``trials`` times, trial by trial (trial ``t``:
    the same history images and noise for both, ``RecedingHorizon.trial_start`` and
    ``fly``; the straight path once, it does not depend on the planner), and their first
    plans. ``checkpoint``: the trials so far written there after every trial; ``first``:
    the first trial flown (trials ``first`` to ``trials - 1``: one scene's trials split
    over processes give the same values)."""
    cfgs = {poses: config(name, poses, trials) for poses in ("known", "estimated")}
    scene = build_scene(cfgs["known"])
    flights = {poses: flight(cfg, scene) for poses, cfg in cfgs.items()}
    runs = {"known": "optimized", "estimated": "optimized", "straight": "straight"}
    per_trial: dict = {r: {} for r in runs}
    seconds = dict.fromkeys(runs, 0.0)
    for t in range(first, trials):
        start = flights["known"][1].trial_start(t)
        for r, mode in runs.items():
            t0 = time.perf_counter()
            rh = flights["known" if r == "straight" else r][1]
            for key, value in rh.fly(start, t, mode).trial_values().items():
                per_trial[r].setdefault(key, []).append(value)
            seconds[r] += time.perf_counter() - t0
        if checkpoint is not None:
            checkpoint.write_text(json.dumps({"trials_done": t + 1 - first, "first": first,
                                              "per_trial": per_trial, "seconds": seconds}))
        print(name, "trial", t, {r: round(v) for r, v in seconds.items()}, flush=True)
    return assemble(name, trials, per_trial, seconds,
                    {poses: f[0] for poses, f in flights.items()}, scene)


def assemble(name: str, trials: int, per_trial: dict, seconds: dict, planners=None,
             scene=None) -> dict:
    """Scene ``name``'s results of the trials flown (``per_trial``: each run's values by
    trial) and the first plans (of ``planners``, else of new ones)."""
    out = {}
    for poses in ("known", "estimated"):
        cfg = config(name, poses, trials)
        scene = scene or build_scene(cfg)
        planner = planners[poses] if planners else flight(cfg, scene)[0]
        flown = {"optimized": _stats(per_trial[poses]), "straight": _stats(per_trial["straight"])}
        out[poses] = {"flown": flown, "first_plan": first_plan(planner, scene, cfg),
                      "seconds": seconds[poses],
                      "trials_done": len(per_trial[poses]["relative_error"])}
    return out


def merge_checkpoints(paths) -> tuple[dict, dict, list]:
    """The per-trial values, seconds and trial indices of ``run_scene`` checkpoints of one
    scene (``first`` their first trial), in trial order, each trial once."""
    by_trial, seconds = {}, {}
    for path in paths:
        ck = json.loads(Path(path).read_text())
        first = ck.get("first", 0)
        for r, values in ck["per_trial"].items():
            for key, v in values.items():
                for i, x in enumerate(v):
                    by_trial.setdefault(first + i, {}).setdefault(r, {})[key] = x
        for r, sec in ck["seconds"].items():
            seconds[r] = seconds.get(r, 0.0) + sec
    index = sorted(t for t, runs in by_trial.items()
                   if all(len(runs.get(r, {})) for r in ("known", "estimated", "straight")))
    per_trial = {r: {k: [by_trial[t][r][k] for t in index] for k in by_trial[index[0]][r]}
                 for r in ("known", "estimated", "straight")}
    return per_trial, seconds, index


def from_checkpoints(trials: int, folder: Path) -> None:
    """``report`` of the trials that runs of ``run_scene`` (one process per scene, or per
    part of a scene's trials) wrote to their checkpoints
    ``folder/pa_<scene>_<trials>*.partial.json`` so far."""
    results = {"trials": trials, "pose_prior_sigma": SIGMAS, "multistart": MULTISTART,
               "estimated_start": "known-pose plan"}
    for name in SCENES:
        paths = sorted(folder.glob(f"pa_{name}_{trials}*.partial.json"))
        per_trial, seconds, index = merge_checkpoints(paths)
        results[name] = assemble(name, trials, per_trial, seconds)
        results[name]["trial_index"] = index
    report(results)


def main(trials: int) -> None:
    results = {"trials": trials, "pose_prior_sigma": SIGMAS, "multistart": MULTISTART,
               "estimated_start": "known-pose plan"}
    for name in SCENES:
        results[name] = run_scene(name, trials)
    report(results)


def report(results, write: bool = True) -> None:
    """Write results.json (``write``) and print the tables (see the module notes)."""
    trials = results["trials"]
    if write:
        Path("experiments/pose_aware/results.json").write_text(json.dumps(results, indent=1))
    table(results)
    before = json.loads(BEFORE.read_text()) if BEFORE.exists() else None
    print()
    paired(results, results, "known")
    if before is not None and before["trials"] >= trials:
        print()
        paired(results, before, "known")
        print()
        paired(results, before, "estimated")
        print()
        paired(results, before, "known", mine="known")


def _diff(new, old):
    """Paired difference new - old in % of old's mean, its 95 % t interval, wins."""
    from scipy import stats

    a, b = np.asarray(new, float), np.asarray(old, float)
    d = (a - b) / np.mean(b) * 100.0
    h = stats.t.ppf(0.975, len(d) - 1) * np.std(d, ddof=1) / np.sqrt(len(d))
    m = float(np.mean(d))
    return f"{m:+.2f} % [{m - h:+.2f}, {m + h:+.2f}] ({int(np.sum(a < b))}/{len(d)})"


def paired(results, base, plan: str, mine: str = "estimated") -> None:
    """Paired differences, ``mine`` plans of ``results`` minus ``plan`` plans of ``base``
    (same seeds), per trial, in % of ``base``'s mean; trials where lower."""
    which = "this run" if base is results else "before"
    print(f"| scene | {mine} - {plan} ({which}) | recon. error | relative error "
          "| position error | rotation error |")
    print("|---|---|---|---|---|---|")
    for name in SCENES:
        new = results[name][mine]["flown"]["optimized"]["trials"]
        old = base[name][plan]["flown"]["optimized"]["trials"]
        # trial t has the same noise in every run: the pairs are by trial index
        index = results[name].get("trial_index") or range(len(new["relative_error"]))
        pairs = [_diff(new[k], old[k] if base is results else [old[k][t] for t in index])
                 for k in KEYS]
        print(f"| {name} | | " + " | ".join(pairs) + " |")


def _fmt(mean, ci, scale=1.0, digits=4):
    if mean is None:
        return "-"
    s = f"{mean * scale:.{digits}g}"
    return s + (f" [{ci[0] * scale:.{digits}g}, {ci[1] * scale:.{digits}g}]" if ci else "")


def table(results) -> None:
    print("| scene | plan | recon. error [units] | relative error | position error [units] "
          "| rotation error [mrad] | first plan U marginal / known (straight) |")
    print("|---|---|---|---|---|---|---|")
    for name in SCENES:
        for poses in ("known", "estimated"):
            r = results[name][poses]
            m, c = r["flown"]["optimized"]["mean"], r["flown"]["optimized"]["ci95"]
            fp = r["first_plan"]
            rec = _fmt(m["reconstruction_error"], c["reconstruction_error"])
            print(f"| {name} | {poses} | {rec}"
                  f" | {_fmt(m['relative_error'], c['relative_error'])}"
                  f" | {_fmt(m['position_error'], c['position_error'])}"
                  f" | {_fmt(m['rotation_error'], c['rotation_error'], 1e3)}"
                  f" | {fp['plan']['U_marginal']:.4g} / {fp['plan']['U_known']:.4g} "
                  f"({fp['straight']['U_marginal']:.4g} / {fp['straight']['U_known']:.4g}) |")
        s = results[name]["known"]["flown"]["straight"]
        m, c = s["mean"], s["ci95"]
        rec = _fmt(m["reconstruction_error"], c["reconstruction_error"])
        print(f"| {name} | straight | {rec}"
              f" | {_fmt(m['relative_error'], c['relative_error'])}"
              f" | {_fmt(m['position_error'], c['position_error'])}"
              f" | {_fmt(m['rotation_error'], c['rotation_error'], 1e3)} | |")


if __name__ == "__main__":
    if "--table" in sys.argv:  # the tables of the recorded results.json
        report(json.loads(Path("experiments/pose_aware/results.json").read_text()), False)
    elif "--from-checkpoints" in sys.argv:
        from_checkpoints(int(sys.argv[1]), Path(sys.argv[sys.argv.index("--from-checkpoints")
                                                        + 1]))
    else:
        main(int(sys.argv[1]) if len(sys.argv) > 1 else 50)
