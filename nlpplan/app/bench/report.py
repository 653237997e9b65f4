"""The benchmark's report: the first round's acceptance checks (``acceptance``), ``bench.md``
(``markdown``) and ``scaling.png`` (``plot``).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from nlpplan.app.bench.grid import ROW_KEYS
from nlpplan.app.bench.timing import fmt_s

# The first round's acceptance targets: speed-up over paper-lm cold, cold over warm time, largest
# exponent of cold time over N, and the relative cost slack against paper-lm's.
TARGET_SPEEDUP_VS_PAPER = 20
TARGET_WARM_SPEEDUP = 3
TARGET_N_EXPONENT = 1.2
COST_RTOL = 1e-9
# The first round's reference points at N = 1000, M = 12 [s]: cost+Jacobian evaluation compiled,
# a cold and a warm solve.
REF_EVAL_S = 0.8e-3
REF_COLD_S = 80e-3
REF_WARM_S = 14e-3

def _find(rows, method, N=None, M=None):
    for r in rows:
        if r["method"] == method and (N is None or r["N"] == N) and (M is None or r["M"] == M):
            return r
    return None


def exponent(rows, method: str, key: str = "N", fixed: dict | None = None) -> float | None:
    """Least-squares slope of log(cold_s) over log(key) of ``method``'s rows (at ``fixed``)."""
    pts = [(r[key], r["cold_s"]) for r in rows
           if r["method"] == method and r.get("cold_s") and r.get("group") == "solver"
           and all(r[k] == v for k, v in (fixed or {}).items())]
    if len({p[0] for p in pts}) < 2:
        return None
    x, y = np.log([p[0] for p in pts]), np.log([p[1] for p in pts])
    return float(np.polyfit(x, y, 1)[0])


def acceptance(rows, n_at: int, m_at: int) -> dict:
    """The first round's checks at N = ``n_at``, M = ``m_at`` (``None`` where not measurable).

    - ``speedup_vs_paper``: paper-lm's cold time over the best nlpplan solver's (the
      fastest converged one cold), target >= 20, at a cost no worse (relative 1e-9);
    - ``warm_speedup``: the best solver's cold over its warm time, target >= 3;
    - ``n_exponent``: slope of log(cold time) over log(N) of the best solver at M =
      ``m_at``, target <= 1.2 (every method's in ``exponents``).
    """
    at = [r for r in rows if r.get("group") == "solver" and r["M"] == m_at]
    Ns = sorted({r["N"] for r in at})
    if not Ns:
        return {}
    N = min(Ns, key=lambda n: abs(n - n_at))
    here = [r for r in at if r["N"] == N and r.get("kind") == "solver" and r.get("cold_s")
            and r["status"] in ("success", "acceptable")]
    paper = _find(rows, "paper-lm", N, m_at)
    out = {"N": N, "M": m_at}
    if not here:
        return out
    best = min(here, key=lambda r: r["cold_s"])
    out["best"] = best["method"]
    out["best_cold_s"], out["best_warm_s"] = best["cold_s"], best["warm_s"]
    if paper and paper.get("cold_s"):
        rel = (best["cost"] - paper["cost"]) / abs(paper["cost"])
        out.update(paper_cold_s=paper["cold_s"], speedup_vs_paper=paper["cold_s"] / best["cold_s"],
                   cost_vs_paper_rel=rel, cost_no_worse=bool(rel <= COST_RTOL))
        out["speedup_ok"] = bool(out["speedup_vs_paper"] >= TARGET_SPEEDUP_VS_PAPER
                                 and out["cost_no_worse"])
    if best.get("warm_s"):
        out["warm_speedup"] = best["cold_s"] / best["warm_s"]
        out["warm_ok"] = bool(out["warm_speedup"] >= TARGET_WARM_SPEEDUP)
    out["n_exponent"] = exponent(rows, best["method"], "N", {"M": m_at})
    if out["n_exponent"] is not None:
        out["n_exponent_ok"] = bool(out["n_exponent"] <= TARGET_N_EXPONENT)
    out["exponents"] = {name: {"N": exponent(rows, name, "N", {"M": m_at}),
                               "M": exponent(rows, name, "M", {"N": N})}
                        for name in dict.fromkeys(r["method"] for r in at)}
    # The first round's reference points (N = 1000, M = 12).
    refs = {}
    ev = _find(rows, "eval-cost+jac/compiled", N, m_at)
    if ev:
        refs[f"cost+jac compiled vs {REF_EVAL_S * 1e3:g} ms"] = ev["cold_s"] / REF_EVAL_S
    for name, key, ref in (("ipopt-gn/compiled", "cold_s", REF_COLD_S),
                           ("sqp-gn/compiled", "warm_s", REF_WARM_S),
                           (best["method"], "cold_s", REF_COLD_S),
                           (best["method"], "warm_s", REF_WARM_S)):
        r = _find(rows, name, N, m_at)
        if r and r.get(key):
            refs[f"{name} {key.split('_')[0]} vs {ref * 1e3:.0f} ms"] = r[key] / ref
    out["reference_ratios"] = refs  # < 1: faster than the reference point
    return out


def _num(x, fmt="{:.3g}") -> str:
    if x is None:
        return "-"
    if isinstance(x, float) and not math.isfinite(x):
        return str(x)
    return fmt.format(x)


def markdown(result: dict) -> str:
    """``bench.md``: the tables, the acceptance checks, the setup and the machine."""
    rows = result["rows"]
    lines = [f"# nlpplan bench ({'quick' if result['setup']['quick'] else 'full'})", ""]
    acc = result["summary"].get("acceptance", {})
    if acc.get("best"):
        lines += [f"Acceptance at N = {acc['N']}, M = {acc['M']} (best nlpplan solver cold: "
                  f"**{acc['best']}**):", ""]
        if "speedup_vs_paper" in acc:
            lines.append(f"- cold vs paper-lm: {_num(acc['best_cold_s'] * 1e3, '{:.1f}')} ms "
                         f"vs {_num(acc['paper_cold_s'] * 1e3, '{:.0f}')} ms = "
                         f"**{acc['speedup_vs_paper']:.1f}x** (target >= 20x), cost "
                         f"{acc['cost_vs_paper_rel']:+.1e} relative to paper-lm's: "
                         f"{'PASS' if acc['speedup_ok'] else 'FAIL'}")
        if "warm_speedup" in acc:
            lines.append(f"- warm re-solve: {_num(acc['best_warm_s'] * 1e3, '{:.1f}')} ms, "
                         f"**{acc['warm_speedup']:.1f}x** faster than cold (target >= 3x): "
                         f"{'PASS' if acc['warm_ok'] else 'FAIL'}")
        if acc.get("n_exponent") is not None:
            lines.append(f"- time over N: exponent **{acc['n_exponent']:.2f}** (target <= 1.2):"
                         f" {'PASS' if acc['n_exponent_ok'] else 'FAIL'}")
        refs = acc.get("reference_ratios", {})
        if refs:
            lines.append("- against the first round's reference points (ratio < 1: faster): "
                         + "; ".join(f"{k}: {v:.2f}" for k, v in refs.items()))
        lines.append("")
    head = "| " + " | ".join(ROW_KEYS) + " |"
    sep = "|" + "|".join(["---"] + ["--:"] * (len(ROW_KEYS) - 1)) + "|"

    def table(sel, title):
        if not sel:
            return []
        out = [f"## {title}", "", head, sep]
        for r in sel:
            flag = " (capped)" if r.get("capped") else ""
            st = "" if r.get("status") in (None, "success", "acceptable") else f" [{r['status']}]"
            out.append("| " + " | ".join([
                f"{r['method']}{flag}{st}", str(r["N"]), str(r["M"]),
                fmt_s(r["cold_s"]), fmt_s(r["warm_s"]),
                _num(r["iterations"], "{}"), _num(r["cost"], "{:.9e}"),
                _num(r["build_s"], "{:.2f} s"), _num(r["peak_rss_mb"], "{:.0f}")]) + " |")
        return out + [""]

    solver_rows = [r for r in rows if r.get("group") == "solver"]
    eval_rows = [r for r in rows if r.get("group") == "eval"]
    col_rows = [r for r in rows if r.get("group") == "colmap"]
    lines += table(solver_rows, "Solvers (cold: from the straight path; warm: after one more "
                                "image)")
    lines += table(eval_rows, "One evaluation (cold_s: median time per call; iterations: "
                              "calls timed; cost: C at the straight path)")
    col = result.get("colmap")
    if col_rows:
        lines += table(col_rows, f"Real scene: {Path(col['folder']).name}, "
                                 f"{col['points']} points, visibility model "
                                 f"{col.get('visibility', 'not recorded')}, backend "
                                 f"{col.get('backend', 'not recorded')} (cost: minimized on the N "
                                 "planned)")
        lines += ["Over all points (hard visibility) of each plan, and relative to the "
                  "full-size lm-exact plan:", "",
                  "| method | planned N | U all | C = U + alpha D all | U vs full | C vs full |",
                  "|---|--:|--:|--:|--:|--:|"]
        lines += [f"| {r['method']} | {r['N']} | {r['u_all']:.6e} | {r['c_all']:.6e} | "
                  f"{_num(r['u_all_vs_full'], '{:.4f}')} | {_num(r['c_all_vs_full'], '{:.4f}')} |"
                  for r in col_rows]
        lines.append("")
    ex = acc.get("exponents", {})
    if ex:
        lines += ["## Exponents of cold time (log-log slope)", "", "| method | over N | over M |",
                  "|---|--:|--:|"]
        lines += [f"| {k} | {_num(v['N'], '{:.2f}')} | {_num(v['M'], '{:.2f}')} |"
                  for k, v in ex.items()]
        lines.append("")
    setup, mach = result["setup"], result["machine"]
    lines += ["## Setup", ""] + [f"- {k}: {v}" for k, v in setup.items() if k != "warm_change"]
    lines += ["- warm change (mean point shift [m], relative change of the prior "
              "information): " + "; ".join(f"{k}: {v['mean_point_shift']:.3f}, "
                                           f"{v['relative_prior_change']:.3f}"
                                           for k, v in setup.get("warm_change", {}).items()), ""]
    lines += ["## Machine", ""] + [f"- {k}: {v}" for k, v in mach.items()] + [""]
    return "\n".join(lines)


def plot(result: dict, path: Path) -> bool:
    """Scaling plot (cold time over N at M = m_at, over M at N = n_at); False without
    matplotlib."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return False
    rows = [r for r in result["rows"] if r.get("group") == "solver" and r.get("cold_s")]
    acc = result["summary"].get("acceptance", {})
    n_at, m_at = acc.get("N"), result["setup"]["m_at"]
    fig, axes = plt.subplots(1, 2, figsize=(12, 5))
    names = list(dict.fromkeys(r["method"] for r in rows))
    bases = list(dict.fromkeys(n.split("/")[0] for n in names))
    colors = {b: f"C{i % 10}" for i, b in enumerate(bases)}  # compiled and VM alike
    for ax, key, fixed, label in ((axes[0], "N", ("M", m_at), "points N"),
                                  (axes[1], "M", ("N", n_at), "cameras M")):
        for name in names:
            pts = sorted((r[key], r["cold_s"]) for r in rows
                         if r["method"] == name and r[fixed[0]] == fixed[1])
            if len(pts) < 2:
                continue
            style = "-" if "/compiled" in name else ("--" if "/vm" in name else ":")
            lw = 2.5 if name == acc.get("best") else 1.2
            ax.loglog(*zip(*pts, strict=True), style, color=colors[name.split("/")[0]],
                      marker="o", ms=3, lw=lw, label=name)
        if key == "N":
            x = np.array(sorted({r["N"] for r in rows if r["M"] == m_at}), dtype=float)
            if x.size and acc.get("best_cold_s"):
                ax.loglog(x, acc["best_cold_s"] * x / acc["N"], color="0.6", lw=0.8,
                          label="linear through best")
        ticks = sorted({r[key] for r in rows if r[fixed[0]] == fixed[1]})
        if ticks:
            ax.set_xticks(ticks, [str(t) for t in ticks])
            ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        ax.set_xlabel(label)
        ax.set_ylabel("cold solve [s]")
        ax.set_title(f"cold solve time, {fixed[0]} = {fixed[1]}")
        ax.grid(True, which="both", alpha=0.3)
    if axes[1].get_legend_handles_labels()[0]:
        axes[1].legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1.0))
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return True
