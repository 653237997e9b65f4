"""Command line: ``nlpplan run CONFIG [--out DIR] [--set key=value ...] [--workers N]
[--dask ADDRESS] [--rerun FILE.rrd]``, ``nlpplan replay CONFIG [--out DIR] [--set ...]
[--rerun FILE.rrd]``, ``nlpplan codegen CONFIG --out DIR [--set key=value ...]`` and
``nlpplan bench [--quick] [--out DIR] [--colmap DIR]`` and ``nlpplan visibility MODEL_DIR
--holdout NAME ... | all [--out DIR] [--set ...]`` (``app.visibility``).

Thin: parse, load the config, call ``experiment``. One catch policy (``main``, the
README's exit codes): every ``nlpplan.errors.NlpplanError`` (``ConfigError``,
``SceneError``, ``SolverError``, ``OutputError``, ...) and every ``OSError`` ends with one
line ``nlpplan: error: ...`` on stderr, exit code 2, and no output folder; a
``ResultError`` (every sweep point failed, a non-finite result) with one line and exit code
3 after the folder is written; SIGINT with 130, SIGTERM with 143 (``interrupts``), no
output folder written and a previous one intact.

Standard output closed early (``nlpplan replay ... | head``): the lines that no longer
fit are dropped and the command finishes its work (the output folder is written, the exit
status is the run's). Warnings are one line each, ``nlpplan: warning: ...`` on stderr.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import warnings

from nlpplan._version import __version__
from nlpplan.app import interrupts
from nlpplan.app.config.keys import yaml_error
from nlpplan.errors import ConfigError, NlpplanError, ResultError, Terminated

EXIT_ERROR = 2
EXIT_FAILED_RESULT = 3
EXIT_INTERRUPTED = interrupts.EXIT_CODES[signal.SIGINT]  # 130 = 128 + SIGINT
EXIT_TERMINATED = interrupts.EXIT_CODES[signal.SIGTERM]  # 143 = 128 + SIGTERM
# What becomes one line on stderr and EXIT_ERROR. The package's own input checks raise
# ``nlpplan.errors`` classes; ``ValueError`` stays as a net for third-party conversions of
# bad input (numpy, pycolmap) that no fuzz test has shown yet.
USER_ERRORS = (NlpplanError, OSError, ValueError)


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="nlpplan", description="Optimal view path planning.")
    ap.add_argument("--version", action="version", version=f"nlpplan {__version__}")
    sub = ap.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="plan a config's scene and write a result folder")
    run.add_argument("config", help="YAML config file")
    run.add_argument("--out", help="output folder (default: output.dir or runs/<name>)")
    run.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                     help="override a config key, e.g. --set cost.alpha=2e-7 (repeatable)")
    run.add_argument("--workers", type=int, default=1, metavar="N",
                     help="run a sweep's grid points on N local processes (default 1)")
    run.add_argument("--dask", metavar="ADDRESS",
                     help="run a sweep on an existing Dask scheduler, e.g. tcp://host:8786 "
                          "(needs the extra nlpplan[dask])")
    run.add_argument("--rerun", metavar="FILE.rrd",
                     help="also write a rerun recording of the run (extra nlpplan[viz])")
    _output_flags(run)
    rep = sub.add_parser("replay", help="feed a COLMAP model's images (real poses and "
                         "keypoints) to an online session, planning after each image")
    rep.add_argument("config", help="YAML config file with scene.kind: colmap")
    rep.add_argument("--out", help="output folder (default: output.dir or runs/<name>-replay)")
    rep.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                     help="override a config key, e.g. --set receding.horizon=fixed")
    rep.add_argument("--rerun", metavar="FILE.rrd",
                     help="also write a rerun recording of the session (extra nlpplan[viz])")
    rep.add_argument("--bag", metavar="DIR", help="replay a ROS 2 bag of camera poses and "
                     "keypoints (/nlpplan/camera_pose, /nlpplan/keypoints; extra nlpplan[ros]) "
                     "instead of the config's COLMAP model")
    _output_flags(rep)
    gen = sub.add_parser("codegen", help="export a config's planner as self-contained C "
                         "(make && ./example plans its scene)")
    gen.add_argument("config", help="YAML config file")
    gen.add_argument("--out", required=True, help="output folder (a previous export is "
                     "replaced; see --force)")
    gen.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                     help="override a config key, e.g. --set path.waypoints=6 (repeatable)")
    _output_flags(gen)
    bench = sub.add_parser("bench", help="time every solver side by side; write bench.json, "
                           "bench.md and scaling.png")
    bench.add_argument("--quick", action="store_true",
                       help="the acceptance grid only (N 250-4000, M 6-24, 3 repetitions; a "
                            "few minutes on 2 cores); default: the full run (adds N = 16000)")
    bench.add_argument("--out", help="output folder (default: a new runs/bench-<UTC time>; "
                       "--out benchmarks updates the committed records)")
    bench.add_argument("--colmap", metavar="DIR",
                       help="COLMAP text model for the real-scene rows (default: data/lund_door "
                            "when it exists; 'none' skips them)")
    _output_flags(bench)
    from nlpplan.app import visibility

    visibility.add_parser(sub)
    return ap


def _output_flags(cmd: argparse.ArgumentParser) -> None:
    cmd.add_argument("--force", action="store_true",
                     help="write into an existing folder that nlpplan did not write (its "
                          "contents are replaced; a file is never replaced)")
    shown = cmd.add_mutually_exclusive_group()
    shown.add_argument("--progress", dest="progress", action="store_true", default=None,
                       help="progress on stderr even when it is not a terminal")
    shown.add_argument("--quiet", dest="progress", action="store_false",
                       help="no progress on stderr (default: progress when it is a terminal)")


def main(argv: list[str] | None = None) -> int:
    try:
        with interrupts.handled(), warnings.catch_warnings():
            warnings.showwarning = _show_warning
            args = _parser().parse_args(argv)  # under the handlers: it imports modules
            try:
                _COMMANDS[args.command](args)
            except Exception:
                # an interrupt a library turned into another exception (CasADi: SystemError,
                # TypeError, RuntimeError) is still an interrupt
                interrupts.reraise_pending()
                raise
        return 0
    except ResultError as err:
        print(f"nlpplan: failed: {_one_line(err)}", file=sys.stderr)
        return EXIT_FAILED_RESULT
    except USER_ERRORS as err:
        print(f"nlpplan: error: {_one_line(err)}", file=sys.stderr)
        return EXIT_ERROR
    except KeyboardInterrupt:
        print("nlpplan: interrupted (SIGINT); no output written", file=sys.stderr)
        return EXIT_INTERRUPTED
    except Terminated:
        print("nlpplan: terminated (SIGTERM); no output written", file=sys.stderr)
        return EXIT_TERMINATED


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    """A warning as one line ``nlpplan: warning: <first line>`` on stderr."""
    text = (str(message).strip().splitlines() or [category.__name__])[0]
    try:
        print(f"nlpplan: warning: {text}", file=sys.stderr, flush=True)
    except (BrokenPipeError, ValueError):
        pass


def _emit(text: str) -> None:
    """Print one line on stdout; once stdout is a closed pipe (``| head``), drop it and
    every later line quietly (stdout then points to the null device, so that Python's
    final flush does not fail either)."""
    global _stdout_closed
    if _stdout_closed:
        return
    try:
        print(text, flush=True)
    except BrokenPipeError:
        _stdout_closed = True
        try:
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
            os.close(devnull)
        except (OSError, ValueError):
            pass


_stdout_closed = False


def _one_line(err: BaseException) -> str:
    """The first line of an error's message (a library's message may hold a dump), in the
    config's keys (``config.keys``)."""
    if isinstance(err, NlpplanError):
        err = yaml_error(err)
    return (str(err).strip().splitlines() or [type(err).__name__])[0]


def _progress(args):
    from nlpplan.app.progress import Reporter

    return Reporter(args.progress)


def _run(args) -> None:
    from nlpplan.app.config import load_config
    from nlpplan.app.experiment import check_result, default_out_dir, run

    cfg = load_config(args.config, args.set)
    out = args.out if args.out is not None else default_out_dir(cfg)  # "" is refused
    if args.workers < 1:
        raise ConfigError(f"--workers must be >= 1, got {args.workers}")
    if args.rerun and cfg.sweep:
        raise ConfigError("--rerun records a single run; this config has a sweep")
    if cfg.sweep:
        from nlpplan.app.sweep import grid_size

        grid_size(cfg.sweep)  # a grid too large is refused before anything is written
    result = run(cfg, out, workers=args.workers, dask=args.dask, progress=_progress(args),
                 force=args.force, rerun=args.rerun)
    _print_summary(result, out)
    check_result(result)


def _replay(args) -> None:
    from pathlib import Path

    from nlpplan.app.config import load_config
    from nlpplan.app.replay import replay

    cfg = load_config(args.config, args.set)
    out = args.out if args.out is not None else (
        Path(cfg.output.dir) if cfg.output.dir else Path("runs") / f"{cfg.name}-replay")

    def log(step):
        built = f", built in {step['compile_s']:.2f} s" if step["compiled"] else ""
        _emit(f"  {step['image']}: N = {step['n_points']}, bucket {step['bucket']}, "
              f"K = {step['n_free']}, {step['status']}, solve {step['solve_time_s']:.3f} s"
              f"{built}")

    # one line per image, unless --quiet (a progress line like any other)
    result = replay(cfg, out, args.rerun, None if args.progress is False else log,
                    force=args.force, bag=args.bag)
    f = result["replay"]["final"]
    if args.bag is not None:
        _emit(f"{cfg.name}: {f['n_points']} map points from {f['n_images']} images of "
              f"{args.bag}; written to {out}")
        return
    _emit(f"{cfg.name}: {f['n_points']} map points; median point error "
          f"{f['median_point_error']:.4g} ({f['median_point_error_relative']:.3g} of the median "
          f"camera distance); reprojection RMS session {f['reprojection_rms_session']:.4g} px, "
          f"COLMAP {f['reprojection_rms_colmap']:.4g} px; written to {out}")


def _bench(args) -> None:
    from pathlib import Path

    from nlpplan.app.bench import default_colmap, run_bench

    colmap = (None if args.colmap == "none" else
              Path(args.colmap) if args.colmap else default_colmap())
    if colmap is not None and not (colmap / "points3D.txt").is_file():
        raise ConfigError(f"--colmap: no COLMAP text model (points3D.txt) in {colmap}")
    reporter = _progress(args)
    result = run_bench(quick=args.quick, out_dir=args.out, colmap=colmap, force=args.force,
                       log=reporter.note if reporter.enabled else (lambda msg: None))
    _print_bench(result, result.get("out_dir", args.out))


def _codegen(args) -> None:
    from nlpplan.app.config import load_config
    from nlpplan.app.export import export_config

    info = export_config(load_config(args.config, args.set), args.out, force=args.force)
    asked = info["config"]["solver"]
    note = "" if info["solver_as_configured"] else (
        f" (the config asks for {asked['name']} with the "
        f"{asked['hessian'] or 'default'} Hessian; the export runs sqp with the "
        "gauss-newton Hessian)")
    _emit(f"{info['name']}: planner for N = {info['n_points']}, K = {info['n_free']} "
          f"exported to {args.out}{note}; build and run: cd {args.out} && make && "
          "./example")


def _print_bench(result: dict, out) -> None:
    acc = result["summary"].get("acceptance", {})
    _emit(f"{len(result['rows'])} rows in {result['setup']['total_s']:.0f} s written to {out} "
          "(bench.json, bench.md, scaling.png)")
    if acc.get("best"):
        _emit(f"  best at N = {acc['N']}, M = {acc['M']}: {acc['best']} cold "
              f"{acc['best_cold_s'] * 1e3:.1f} ms, warm {acc['best_warm_s'] * 1e3:.1f} ms")
    for key, label in (("speedup_vs_paper", "vs paper-lm cold"), ("warm_speedup", "cold/warm"),
                       ("n_exponent", "N exponent")):
        if acc.get(key) is not None:
            ok = acc.get({"speedup_vs_paper": "speedup_ok", "warm_speedup": "warm_ok",
                          "n_exponent": "n_exponent_ok"}[key])
            _emit(f"  {label}: {acc[key]:.2f} ({'pass' if ok else 'FAIL'})")


def _print_summary(result: dict, out) -> None:
    if "sweep" in result:
        failed = f" ({result['failed']} failed)" if result.get("failed") else ""
        _emit(f"{len(result['sweep'])} runs{failed} in {result['sweep_time_s']:.1f} s "
              f"written to {out}")
        if "table" in result:
            from nlpplan.app.sweep import table_markdown

            _emit(table_markdown(result["table"]).rstrip("\n"))
        return
    o, s = result["optimized"], result["straight"]
    _emit(f"{result['name']}: {o['status']} in {o['iterations']} iterations, "
          f"{o['solve_time_s']:.3f} s")
    if o.get("improved") is False:  # the hard-visibility guarantee of Planner.plan
        _emit(f"  the plan did not improve on the initial path: {o.get('reason', '')}")
    if o.get("breaks"):  # the guard found no path that keeps every hard constraint
        _emit(f"  the plan breaks a hard constraint: {'; '.join(o['breaks'].values())}"
              + (" (the straight path breaks it too)"
                 if set(o["breaks"]) <= set(s.get("breaks") or {}) else ""))
    _emit(f"  optimized U/U0 = {o['relative_uncertainty']:.4g}, D = {o['path_cost']:.4g}, "
          f"C = {o['cost']:.4g}")
    _emit(f"  straight  U/U0 = {s['relative_uncertainty']:.4g}, D = {s['path_cost']:.4g}, "
          f"C = {s['cost']:.4g}")
    if o.get("criterion", "a-opt") != "a-opt":  # C holds the criterion V, not U
        _emit(f"  {o['criterion']}: V/V0 optimized {o['relative_criterion']:.4g}, straight "
              f"{s['relative_criterion']:.4g}")
    rec = result.get("receding")
    if rec:
        trials = f"mean of {rec['trials']} trials" if rec["trials"] > 1 else "1 trial"
        for mode in ("optimized", "straight"):
            m = rec[mode]["mean"]
            _emit(f"  receding {mode:<9} relative error {m['relative_error']:.3g}, "
                  f"reconstruction error {m['reconstruction_error']:.3g} ({trials})")
    _emit(f"  written to {out}")


def _visibility(args) -> None:
    from nlpplan.app.visibility import command

    command(args)


_COMMANDS = {"run": _run, "replay": _replay, "bench": _bench, "codegen": _codegen,
             "visibility": _visibility}


if __name__ == "__main__":
    sys.exit(main())
