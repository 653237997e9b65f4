"""Command line: ``nlpplan run CONFIG [--out DIR] [--set key=value ...]``.

Thin: parse, load the config, call ``experiment``. Bad input ends with one line on stderr
naming the problem, exit code 2, and no output folder.
"""

from __future__ import annotations

import argparse
import sys

from . import __version__


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="nlpplan", description="Optimal view path planning.")
    ap.add_argument("--version", action="version", version=f"nlpplan {__version__}")
    sub = ap.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="plan a config's scene and write a result folder")
    run.add_argument("config", help="YAML config file")
    run.add_argument("--out", help="output folder (default: output.dir or runs/<name>)")
    run.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                     help="override a config key, e.g. --set cost.alpha=2e-7 (repeatable)")
    return ap


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    from .config import load_config
    from .experiment import default_out_dir, run

    try:
        if args.command == "run":
            cfg = load_config(args.config, args.set)
            out = args.out or default_out_dir(cfg)
            result = run(cfg, out)
            _print_summary(result, out)
        return 0
    except (ValueError, OSError) as err:  # ConfigError is a ValueError
        print(f"nlpplan: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("nlpplan: interrupted; no output written", file=sys.stderr)
        return 130


def _print_summary(result: dict, out) -> None:
    if "sweep" in result:
        print(f"{len(result['sweep'])} runs written to {out}")
        return
    o, s = result["optimized"], result["straight"]
    print(f"{result['name']}: {o['status']} in {o['iterations']} iterations, "
          f"{o['solve_time_s']:.3f} s")
    print(f"  optimized U/U0 = {o['relative_uncertainty']:.4g}, D = {o['path_cost']:.4g}, "
          f"C = {o['cost']:.4g}")
    print(f"  straight  U/U0 = {s['relative_uncertainty']:.4g}, D = {s['path_cost']:.4g}, "
          f"C = {s['cost']:.4g}")
    print(f"  written to {out}")


if __name__ == "__main__":
    sys.exit(main())
