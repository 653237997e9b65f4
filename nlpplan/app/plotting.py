"""Figures. ``plot_*(ax, ...)`` functions are pure: they draw on the given axes and return it.

``write_run_figures`` composes them for an ``nlpplan run`` output folder.
"""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from nlpplan.model.information import matrix_from_sym3, trace_inv_sym3_array  # noqa: E402
from nlpplan.model.obstacles import HalfSpace, Obstacle, build_obstacles  # noqa: E402

# Ellipsoid sizes [sigma]: of the prior (visible at the scene's scale) and of the expected
# information after a plan (much smaller, so drawn larger), as in the paper's Figure 1.
PRIOR_SIGMA = 5.0
EXPECTED_SIGMA = 50.0
DPI = 110  # of plan.png, convergence.png and paths.png
RECEDING_DPI = 100  # receding.png has up to 3 x n panels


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


def plot_frustums(ax, path, rotations, intrinsics, depth: float, **kw):
    """Each camera's viewing pyramid: apex at the camera, the image corners at ``depth``
    [scene units] along its world-to-camera rotation ``rotations`` (M, 3, 3)."""
    intr = intrinsics
    corners = np.array([[0.0, 0.0], [intr.width, 0.0], [intr.width, intr.height],
                        [0.0, intr.height]])
    rays = np.column_stack([(corners[:, 0] - intr.cx) / intr.fx,
                            (corners[:, 1] - intr.cy) / intr.fy, np.ones(4)]) * depth
    color = kw.get("color", "tab:red")
    for p, R in zip(np.asarray(path), np.asarray(rotations), strict=True):
        C = p + rays @ R  # camera to world: X = p + R^T Y
        for c in C:
            ax.plot(*np.column_stack([p, c]), color=color, linewidth=0.5)
        ring = np.vstack([C, C[:1]])
        ax.plot(ring[:, 0], ring[:, 1], ring[:, 2], color=color, linewidth=0.7)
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


def _draw_sphere(ax, ob, **kw):
    u, v = np.meshgrid(np.linspace(0, 2 * np.pi, 24), np.linspace(0, np.pi, 13))
    c, r = np.array(ob.center), ob.radius
    for rad, alpha in ((r, kw.get("alpha", 0.35)), (r + ob.margin, 0.08)):
        ax.plot_surface(c[0] + rad * np.cos(u) * np.sin(v), c[1] + rad * np.sin(u) * np.sin(v),
                        c[2] + rad * np.cos(v), color=kw.get("color", "tab:orange"),
                        alpha=alpha, linewidth=0, shade=True)
    return ax


def _draw_box(ax, ob, **kw):
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    lo, hi = np.array(ob.lower), np.array(ob.upper)
    corners = np.array([[hi[i] if (k >> i) & 1 else lo[i] for i in range(3)]
                        for k in range(8)])
    faces = []
    for axis in range(3):
        for side in (0, 1):
            ids = [k for k in range(8) if ((k >> axis) & 1) == side]
            a, b = [i for i in range(3) if i != axis]
            # order the 4 corners of the face around it
            ids.sort(key=lambda k, a=a, b=b: math.atan2(corners[k][b] - (lo[b] + hi[b]) / 2,
                                                        corners[k][a] - (lo[a] + hi[a]) / 2))
            faces.append(corners[ids])
    ax.add_collection3d(Poly3DCollection(faces, facecolor=kw.get("color", "tab:orange"),
                                         alpha=kw.get("alpha", 0.3), edgecolor="0.3",
                                         linewidth=0.5))
    return ax


def _draw_halfspace(ax, ob, **kw):
    # a square of the plane around the foot of the axes' centre, as wide as the axes
    lims = np.array([ax.get_xlim(), ax.get_ylim(), ax.get_zlim()])
    centre, half = lims.mean(axis=1), 0.5 * float((lims[:, 1] - lims[:, 0]).max())
    n, p = np.array(ob.normal), np.array(ob.point)
    foot = centre - ((centre - p) @ n) * n
    a = np.cross(n, [1.0, 0, 0] if abs(n[0]) < 0.9 else [0, 1.0, 0])
    a /= np.linalg.norm(a)
    b = np.cross(n, a)
    s, t = np.meshgrid([-half, half], [-half, half])
    P = foot + s[..., None] * a + t[..., None] * b
    ax.plot_surface(P[..., 0], P[..., 1], P[..., 2], color=kw.get("color", "tab:brown"),
                    alpha=kw.get("alpha", 0.2), linewidth=0)
    return ax


_DRAW = {"sphere": _draw_sphere, "box": _draw_box, "halfspace": _draw_halfspace}


def draw_obstacle(ax, obstacle, **kw):
    """Draw one ``nlpplan.model.obstacles`` object on 3D axes ``ax`` (``color``, ``alpha``);
    returns ``ax``."""
    return _DRAW[obstacle.kind](ax, obstacle, **kw)


def plot_obstacles(ax, obstacles):
    """Draw obstacles (``nlpplan.model.obstacles`` objects, or the config's ``obstacles``
    mappings) without changing the axes' limits: call it after setting them (a half-space
    is drawn across the current limits)."""
    obstacles = tuple(obstacles)
    if not all(isinstance(ob, Obstacle) for ob in obstacles):
        obstacles = build_obstacles(obstacles)
    lims = ax.get_xlim(), ax.get_ylim(), ax.get_zlim()
    for ob in obstacles:
        draw_obstacle(ax, ob)
    ax.set_xlim(*lims[0])
    ax.set_ylim(*lims[1])
    ax.set_zlim(*lims[2])
    return ax


def obstacle_extent(obstacles) -> list:
    """Bounding points of the bounded obstacles (spheres, boxes) of the config's
    ``obstacles`` mappings, for ``set_equal_3d``."""
    return [ob.bounding_points() for ob in build_obstacles(obstacles)
            if not isinstance(ob, HalfSpace)]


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
    ax.set_box_aspect((1.0, 1.0, 1.0))  # equal limits alone still draw a stretched box
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    ax.set_zlabel("z")
    return ax


def plot_view_plan(ax, points, info6, plan, cameras, interest, scale: float,
                   max_count: int = 40):
    """One panel of the paper's Figure 1: the structure with its ``scale``-sigma ellipsoids
    (from the information ``info6``, N x 6), the cameras already taken (black), the plan
    from the current camera to the goal with its free waypoints as red dots, and the
    interest point as a red cross."""
    points, plan, cameras = (np.asarray(a, float) for a in (points, plan, cameras))
    plot_points(ax, points)
    plot_ellipsoids(ax, points, info6, scale=scale, max_count=max_count)
    ax.plot(*cameras.T, color="k", marker="o", ms=3, lw=1)
    ax.plot(*plan.T, color="tab:red", lw=1)
    ax.scatter(*plan[1:-1].T, color="tab:red", s=14, zorder=3)
    ax.scatter(*plan[-1], color="k", s=14, marker="s")
    ax.scatter(*np.asarray(interest, float), marker="x", color="tab:red", s=40)
    return ax


def plot_alpha_paths(ax, points, paths, labels, styles=None):
    """The paper's Figure 2: camera paths (each M x 3) over the point cloud, on a 3D axes
    or, on a 2D one, seen from above (x, y)."""
    P = np.asarray(points, float)
    three_d = hasattr(ax, "zaxis")
    dims = (0, 1, 2) if three_d else (0, 1)
    ax.scatter(*(P[:, d] for d in dims), s=3, c="0.5")
    styles = styles or [{} for _ in paths]
    for path, label, style in zip(paths, labels, styles, strict=True):
        Q = np.asarray(path, float)
        ax.plot(*(Q[:, d] for d in dims), marker="o", ms=3, label=label, **style)
    if not three_d:
        ax.set_aspect("equal")
        ax.set_xlabel("x")
        ax.set_ylabel("y")
    return ax


def _expected(cfg, frame: dict) -> np.ndarray:
    """Expected information of a receding frame: its prior plus the plan's future views."""
    from nlpplan.app.runs import information_after

    return information_after(cfg, frame["points"], frame["prior"], frame["plan"],
                             frame["interest"])


def write_receding_figure(cfg, scene, frames: list[dict], out_dir: Path) -> list[str]:
    """``receding.png`` like the paper's Figure 1: (a) the initial estimate with its
    5-sigma prior ellipsoids and the first plan, then every re-plan of trial 0 with the
    50-sigma ellipsoids expected after all of its observations; returns the file name."""
    plans = [f for f in frames if len(f["plan"]) > 2] or frames[:1]
    panels = [(frames[0], frames[0]["prior"], PRIOR_SIGMA)]
    panels += [(f, _expected(cfg, f), EXPECTED_SIGMA) for f in plans]
    cols = min(3, len(panels))
    rows = -(-len(panels) // cols)
    fig = plt.figure(figsize=(4.2 * cols, 4.0 * rows))
    everything = [scene.history, frames[0]["points"]] + [f["plan"] for f in frames]
    for k, (frame, info, scale) in enumerate(panels):
        ax = fig.add_subplot(rows, cols, k + 1, projection="3d")
        plot_view_plan(ax, frame["points"], info, frame["plan"], frame["cameras"],
                       frame["interest"], scale)
        set_equal_3d(ax, everything)
        ax.view_init(elev=40, azim=-80)
        what = "prior" if k == 0 else "expected"
        ax.set_title(f"({chr(97 + k)}) {len(frame['cameras'])} images, {what}, "
                     f"{scale:g} sigma", fontsize=8)
    fig.suptitle(f"{cfg.name}: receding horizon, alpha {cfg.cost.alpha:g}, q {cfg.cost.q:g}",
                 fontsize=9)
    fig.tight_layout()
    fig.savefig(Path(out_dir) / "receding.png", dpi=RECEDING_DPI)
    plt.close(fig)
    return ["receding.png"]


def write_sweep_figures(cfg, result: dict, out_dir: Path) -> list[str]:
    """``paths.png`` like the paper's Figure 2: the paths flown (trial 0) of every run of a
    receding-horizon sweep and the straight path, over the true points of the first grid
    point's scene, in 3D and from above; returns the file name (none if no run finished)."""
    from nlpplan.app.scene import build_scene
    from nlpplan.app.sweep import grid_configs

    done = [r for r in result["sweep"] if "receding" in r["result"]]
    if not done:
        return []
    first = grid_configs(cfg)[0][1]
    scene = build_scene(first)
    points = scene.points_true if scene.points_true is not None else scene.points
    names = [", ".join(f"{k.split('.')[-1]} {v:g}" if isinstance(v, float) else f"{k} {v}"
                       for k, v in r["overrides"].items()) for r in done]
    paths = [r["result"]["receding"]["optimized"]["path"] for r in done]
    paths.append(done[0]["result"]["receding"]["straight"]["path"])
    names.append("straight")
    dashes = ["--", ":", "-", "-."]
    styles = [{"linestyle": dashes[i % len(dashes)]} for i in range(len(done))]
    styles.append({"color": "0.6", "linestyle": "-", "lw": 0.8})
    fig = plt.figure(figsize=(11, 4.8))
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    plot_alpha_paths(ax, points, paths, names, styles)
    set_equal_3d(ax, [points, *paths])
    ax2 = fig.add_subplot(1, 2, 2)
    plot_alpha_paths(ax2, points, paths, names, styles)
    ax2.legend(fontsize=8)
    fig.suptitle(f"{cfg.name}: paths flown (trial 0)", fontsize=9)
    fig.tight_layout()
    fig.savefig(Path(out_dir) / "paths.png", dpi=DPI)
    plt.close(fig)
    return ["paths.png"]


def uncertainty_ratio(prior6, posterior6) -> np.ndarray:
    """Per point, ``trace(posterior covariance) / trace(prior covariance)`` (N,) from the
    information (N, 6) before and after: 1 where a plan adds nothing, towards 0 where it
    helps most."""
    return trace_inv_sym3_array(np.asarray(posterior6)) / trace_inv_sym3_array(
        np.asarray(prior6))


def plan_title(name: str, result: dict) -> str:
    """Title of ``plan.png``: hard-visibility C (and U/U0) of the plan and of the straight
    path, and whether the plan improved on its initial path."""
    o, s = result["optimized"], result["straight"]
    title = (f"{name}: C {o['cost']:.4e} plan vs {s['cost']:.4e} straight "
             f"(U/U0 {o['relative_uncertainty']:.3g} vs {s['relative_uncertainty']:.3g})")
    if o.get("improved") is False:
        title += "\nthe plan did not improve on the initial path: the initial path is shown"
    return title


def write_run_figures(cfg, scene, result: dict, out_dir: Path) -> list[str]:
    """``plan.png`` (3D paths at equal axis scale; the points coloured by the plan's
    relative uncertainty reduction, ``uncertainty_ratio`` under hard visibility; expected
    50-sigma ellipsoids; C of plan and straight path in the title) and
    ``convergence.png``; returns the file names."""
    from nlpplan.app.runs import expected_information
    from nlpplan.scenes.scene import interest_point

    out_dir = Path(out_dir)
    interest = interest_point(cfg.path.interest, scene.points)
    opt = np.asarray(result["optimized"]["path"])
    straight = np.asarray(result["straight"]["path"])
    rotations = result["optimized"].get("rotations")
    info = expected_information(cfg, scene, opt, interest, rotations)
    ratio = uncertainty_ratio(scene.prior, info)
    fig = plt.figure(figsize=(7.5, 6))
    ax = fig.add_subplot(projection="3d")
    # log colours: the ratios of one map span decades (a weak prior gains most)
    good = ratio[np.isfinite(ratio) & (ratio > 0)]
    lo, hi = (float(good.min()), float(good.max())) if good.size else (0.5, 1.0)
    norm = matplotlib.colors.LogNorm(vmin=min(lo, hi / 1.01), vmax=hi)
    dots = ax.scatter(*scene.points.T, s=5, c=np.clip(ratio, lo, hi), cmap="viridis",
                      norm=norm)
    fig.colorbar(dots, ax=ax, shrink=0.6, pad=0.1,
                 label="trace(posterior cov) / trace(prior cov), hard visibility")
    plot_ellipsoids(ax, scene.points, info, scale=EXPECTED_SIGMA, alpha=0.3)
    plot_path(ax, scene.history, "history", color="k")
    plot_path(ax, straight, "straight", color="0.6", linestyle="--")
    plot_path(ax, opt, "optimized" if result["optimized"].get("improved", True)
              else "optimized (= initial path)", color="tab:red")
    if rotations is not None:  # where the planned cameras look
        depth = 0.15 * float(np.ptp(np.vstack([scene.points, opt]), axis=0).max())
        if "rig_views" in result["optimized"]:  # each camera of the rig
            from nlpplan.app.rig_export import plot_rig_frustums

            plot_rig_frustums(ax, cfg, result["optimized"]["rig_views"], depth, plot_frustums)
        else:
            plot_frustums(ax, opt, rotations, cfg.camera.intrinsics(), depth, color="tab:red")
    ax.scatter(*interest, marker="x", color="tab:red", s=40)
    set_equal_3d(ax, [scene.points, opt, straight, scene.history,
                      *obstacle_extent(cfg.obstacles)])
    plot_obstacles(ax, cfg.obstacles)
    ax.set_title(plan_title(cfg.name, result), fontsize=8)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out_dir / "plan.png", dpi=DPI)
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(5, 3.5))
    plot_convergence(ax, result["optimized"].get("history", []), cfg.solver.name)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out_dir / "convergence.png", dpi=DPI)
    plt.close(fig)
    return ["plan.png", "convergence.png"]
