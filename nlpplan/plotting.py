"""Figures. ``plot_*(ax, ...)`` functions are pure: they draw on the given axes and return it.

``write_run_figures`` composes them for an ``nlpplan run`` output folder.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .information import matrix_from_sym3  # noqa: E402


def ellipsoid_mesh(center, cov, scale: float, n: int = 12):
    """Surface (X, Y, Z) of the ``scale``-sigma ellipsoid of covariance ``cov`` [units]."""
    vals, vecs = np.linalg.eigh(np.asarray(cov, float))
    radii = scale * np.sqrt(np.maximum(vals, 0.0))
    u, v = np.meshgrid(np.linspace(0, 2 * np.pi, n), np.linspace(0, np.pi, n // 2 + 1))
    sphere = np.stack([np.cos(u) * np.sin(v), np.sin(u) * np.sin(v), np.cos(v)], axis=-1)
    pts = (sphere * radii) @ vecs.T + np.asarray(center, float)
    return pts[..., 0], pts[..., 1], pts[..., 2]


def plot_points(ax, points, **kw):
    """Scatter the structure (N, 3)."""
    P = np.asarray(points)
    ax.scatter(P[:, 0], P[:, 1], P[:, 2], s=kw.pop("s", 4), c=kw.pop("c", "0.4"), **kw)
    return ax


def plot_path(ax, path, label: str, **kw):
    """A camera path (M, 3): line through the cameras, dots at the cameras."""
    P = np.asarray(path)
    ax.plot(P[:, 0], P[:, 1], P[:, 2], marker="o", ms=4, label=label, **kw)
    return ax


def plot_ellipsoids(ax, points, info6, scale: float, max_count: int = 40, **kw):
    """Uncertainty ellipsoids (``scale`` sigma) of up to ``max_count`` evenly chosen points,
    from their information (N, 6)."""
    idx = np.linspace(0, len(points) - 1, min(max_count, len(points))).astype(int)
    covs = np.linalg.inv(matrix_from_sym3(np.asarray(info6)[idx]))
    for i, cov in zip(idx, covs, strict=False):
        ax.plot_wireframe(*ellipsoid_mesh(points[i], cov, scale), linewidth=0.3,
                          color=kw.get("color", "tab:blue"), alpha=kw.get("alpha", 0.5))
    return ax


def plot_obstacles(ax, obstacles):
    """Draw obstacle objects that know how to draw themselves (``ob.draw(ax)``)."""
    for ob in obstacles:
        if hasattr(ob, "draw"):
            ob.draw(ax)
    return ax


def plot_convergence(ax, history, label: str):
    """Cost per iteration (log scale)."""
    h = np.asarray(history, dtype=float)
    if h.size:
        ax.semilogy(np.arange(h.size), h, marker=".", label=label)  # C > 0 always
    ax.set_xlabel("iteration")
    ax.set_ylabel("cost C")
    return ax


def set_equal_3d(ax, arrays):
    """Equal scaling on all three axes around the data."""
    P = np.vstack([np.asarray(a).reshape(-1, 3) for a in arrays])
    lo, hi = P.min(0), P.max(0)
    c, r = (lo + hi) / 2, (hi - lo).max() / 2 or 1.0
    ax.set_xlim(c[0] - r, c[0] + r)
    ax.set_ylim(c[1] - r, c[1] + r)
    ax.set_zlim(c[2] - r, c[2] + r)
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    ax.set_zlabel("z")
    return ax


def write_run_figures(cfg, scene, result: dict, out_dir: Path) -> list[str]:
    """``plan.png`` (3D paths, points, expected 50-sigma ellipsoids of the plan) and
    ``convergence.png``; returns the file names."""
    from .experiment import expected_information
    from .scenarios import interest_point

    out_dir = Path(out_dir)
    interest = interest_point(cfg.path.interest, scene.points)
    opt = np.asarray(result["optimized"]["path"])
    straight = np.asarray(result["straight"]["path"])
    info = expected_information(cfg, scene, opt, interest)
    fig = plt.figure(figsize=(7, 6))
    ax = fig.add_subplot(projection="3d")
    plot_points(ax, scene.points)
    plot_ellipsoids(ax, scene.points, info, scale=50.0)
    plot_path(ax, scene.history, "history", color="k")
    plot_path(ax, straight, "straight", color="0.6", linestyle="--")
    plot_path(ax, opt, "optimized", color="tab:red")
    ax.scatter(*interest, marker="x", color="tab:red", s=40)
    set_equal_3d(ax, [scene.points, opt, straight, scene.history])
    ax.set_title(f"{cfg.name}: U/U0 {result['optimized']['relative_uncertainty']:.3g} "
                 f"(straight {result['straight']['relative_uncertainty']:.3g})", fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out_dir / "plan.png", dpi=110)
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(5, 3.5))
    plot_convergence(ax, result["optimized"].get("history", []), cfg.solver.name)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out_dir / "convergence.png", dpi=110)
    plt.close(fig)
    return ["plan.png", "convergence.png"]
