"""Figures. ``plot_*(ax, ...)`` functions are pure: they draw on the given axes and return it.

``write_run_figures`` (``plan.png``, ``convergence.png``), ``write_receding_figure``
(``receding.png``) and ``write_sweep_figures`` (``paths.png``) compose them for an output
folder. Every scene figure is drawn with the scene's up vector up (``ViewFrame``: east,
north, up in metres with ``output.frame``), in 3D beside the view from above, with the
straight path, start and goal markers, units on the axes and a legend for every glyph.
"""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from nlpplan.model.information import matrix_from_sym3, trace_inv_sym3_array  # noqa: E402
from nlpplan.model.obstacles import (  # noqa: E402
    MAP_KIND,
    HalfSpace,
    Obstacle,
    build_obstacles,
)

DPI = 110  # of plan.png, convergence.png and paths.png
RECEDING_DPI = 100  # receding.png has up to 3 x n panels


def _identity(X):
    return np.asarray(X, float)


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


def plot_frustums(ax, path, rotations, intrinsics, depth: float, T=_identity, **kw):
    """Each camera's viewing pyramid: apex at the camera, the image corners at ``depth``
    [scene units] along its world-to-camera rotation ``rotations`` (M, 3, 3); drawn
    through the similarity ``T`` (``ViewFrame``)."""
    intr = intrinsics
    corners = np.array([[0.0, 0.0], [intr.width, 0.0], [intr.width, intr.height],
                        [0.0, intr.height]])
    rays = np.column_stack([(corners[:, 0] - intr.cx) / intr.fx,
                            (corners[:, 1] - intr.cy) / intr.fy, np.ones(4)]) * depth
    color = kw.get("color", "tab:red")
    for p, R in zip(np.asarray(path), np.asarray(rotations), strict=True):
        C = T(p + rays @ R)  # camera to world: X = p + R^T Y
        p = T(p)
        for c in C:
            ax.plot(*np.column_stack([p, c]), color=color, linewidth=0.5)
        ring = np.vstack([C, C[:1]])
        ax.plot(ring[:, 0], ring[:, 1], ring[:, 2], color=color, linewidth=0.7)
    return ax


def plot_ellipsoids(ax, points, info6, scale: float, max_count: int = 40, T=_identity,
                    **kw):
    """Uncertainty ellipsoids (``scale`` sigma) of up to ``max_count`` evenly chosen points,
    from their information (N, 6), drawn through the similarity ``T``."""
    idx = np.linspace(0, len(points) - 1, min(max_count, len(points))).astype(int)
    covs = np.linalg.inv(matrix_from_sym3(np.asarray(info6)[idx]))
    for i, cov in zip(idx, covs, strict=False):
        S = T(np.stack(ellipsoid_mesh(points[i], cov, scale), axis=-1))
        ax.plot_wireframe(S[..., 0], S[..., 1], S[..., 2], linewidth=0.3,
                          color=kw.get("color", "tab:blue"), alpha=kw.get("alpha", 0.5))
    return ax


def _draw_sphere(ax, ob, T=_identity, **kw):
    u, v = np.meshgrid(np.linspace(0, 2 * np.pi, 24), np.linspace(0, np.pi, 13))
    c, r = np.array(ob.center), ob.radius
    for rad, alpha in ((r, kw.get("alpha", 0.35)), (r + ob.margin, 0.08)):
        S = T(np.stack([c[0] + rad * np.cos(u) * np.sin(v), c[1] + rad * np.sin(u) * np.sin(v),
                        c[2] + rad * np.cos(v)], axis=-1))
        ax.plot_surface(S[..., 0], S[..., 1], S[..., 2], color=kw.get("color", "tab:orange"),
                        alpha=alpha, linewidth=0, shade=True)
    return ax


def _draw_box(ax, ob, T=_identity, **kw):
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
            faces.append(T(corners[ids]))
    ax.add_collection3d(Poly3DCollection(faces, facecolor=kw.get("color", "tab:orange"),
                                         alpha=kw.get("alpha", 0.3), edgecolor="0.3",
                                         linewidth=0.5))
    return ax


def _draw_halfspace(ax, ob, T=_identity, **kw):
    # a square of the plane around the foot of the axes' centre, as wide as the axes
    lims = np.array([ax.get_xlim(), ax.get_ylim(), ax.get_zlim()])
    centre, half = lims.mean(axis=1), 0.5 * float((lims[:, 1] - lims[:, 0]).max())
    p = T(np.array(ob.point))
    n = T(np.array(ob.point) + np.array(ob.normal)) - p  # T is a similarity
    n = n / np.linalg.norm(n)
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


def draw_obstacle(ax, obstacle, T=_identity, **kw):
    """Draw one ``nlpplan.model.obstacles`` object on 3D axes ``ax`` (``color``, ``alpha``),
    its points mapped by the similarity ``T`` (``ViewFrame``); returns ``ax``."""
    return _DRAW[obstacle.kind](ax, obstacle, T, **kw)


def _geometric(obstacles) -> tuple:
    """The obstacle objects to draw of ``nlpplan.model.obstacles`` objects or the config's
    ``obstacles`` mappings: all but the map (``kind: map``, drawn as the scene's points)."""
    obstacles = tuple(ob for ob in obstacles or ()
                      if (ob.kind if isinstance(ob, Obstacle) else ob.get("kind")) != MAP_KIND)
    if not all(isinstance(ob, Obstacle) for ob in obstacles):
        obstacles = build_obstacles(obstacles)
    return obstacles


def plot_obstacles(ax, obstacles, T=_identity):
    """Draw obstacles (``nlpplan.model.obstacles`` objects, or the config's ``obstacles``
    mappings) without changing the axes' limits: call it after setting them (a half-space
    is drawn across the current limits). The map obstacle is the scene's points, drawn as
    such: nothing more here."""
    obstacles = _geometric(obstacles)
    lims = ax.get_xlim(), ax.get_ylim(), ax.get_zlim()
    for ob in obstacles:
        draw_obstacle(ax, ob, T)
    ax.set_xlim(*lims[0])
    ax.set_ylim(*lims[1])
    ax.set_zlim(*lims[2])
    return ax


def obstacle_extent(obstacles) -> list:
    """Bounding points of the bounded obstacles (spheres, boxes) of the config's
    ``obstacles`` mappings, for ``set_equal_3d``."""
    return [ob.bounding_points() for ob in _geometric(obstacles)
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


class ViewFrame:
    """Plot coordinates of a scene: its up vector is the plot's z.

    With ``output.frame`` the map is drawn east, north, up [m] from home (``model.earth``);
    otherwise in the scene's units along ``camera.up_basis(up)`` (``e1, e2, up``: for up
    = z the axes x, y, z; a COLMAP model's up -y gives x, z, -y). ``T(X)`` maps (..., 3)
    scene points; ``labels`` name the three axes with their unit."""

    def __init__(self, up, frame=None):
        from nlpplan.model.camera import up_basis
        from nlpplan.model.earth import enu_basis

        if frame is not None:
            self.B = enu_basis(frame["up"], frame["north"])
            self.origin, self.scale = np.asarray(frame["origin"], float), float(frame["scale"])
            self.labels = ("east [m]", "north [m]", "up [m]")
            self.unit = "m"
        else:
            self.B = up_basis(up)
            self.origin, self.scale = np.zeros(3), 1.0
            self.labels = tuple(f"{_axis_name(v)}{' (up)' if k == 2 else ''} [scene units]"
                                for k, v in enumerate(self.B))
            self.unit = "scene units"

    def T(self, X):
        return self.scale * (np.asarray(X, float) - self.origin) @ self.B.T


def _axis_name(v) -> str:
    k = int(np.argmax(np.abs(v)))
    if abs(abs(v[k]) - 1.0) < 1e-9:
        return ("-" if v[k] < 0 else "") + "xyz"[k]
    return "[" + ", ".join(f"{x:.2g}" for x in v) + "]"


def ellipsoid_scale(points, info6, extent: float) -> float:
    """The sigma multiple that draws the median point's prior ellipsoid (``info6``, N x 6)
    at 6 % of ``extent`` [scene units], rounded to 1, 2 or 5 times a power of ten: one scale
    for every panel of a figure, so that shrinking ellipsoids show the gain."""
    cov = np.linalg.inv(matrix_from_sym3(np.asarray(info6)))
    size = float(np.median(np.sqrt(np.linalg.eigvalsh(cov)[:, -1])))
    raw = 0.06 * extent / size if size > 0 else 1.0
    e = math.floor(math.log10(raw))
    return min((m * 10.0 ** e for m in (1, 2, 5, 10)), key=lambda v: abs(math.log(v / raw)))


# glyphs shared by every figure: (label, style)
STYLE = {
    "plan": {"color": "tab:red", "lw": 1.6, "marker": "o", "ms": 3.5},
    "straight": {"color": "0.45", "lw": 1.2, "linestyle": "--", "marker": "o", "ms": 2.5},
    "history": {"color": "k", "lw": 1.0, "marker": "o", "ms": 3},
}


def _draw_paths(ax, V: ViewFrame, paths: dict, start, goal, interest=None, three_d=True):
    """Paths (label -> (M, 3) scene points, styled by ``STYLE`` or the given dict), the
    start (green triangle), the goal (black star) and the interest point (red x)."""
    dims = 3 if three_d else 2
    for label, (P, style) in paths.items():
        Q = V.T(P)
        ax.plot(*(Q[:, d] for d in range(dims)), label=label, **style)
    for point, kw in ((start, {"marker": "^", "color": "tab:green", "s": 70, "label": "start"}),
                      (goal, {"marker": "*", "color": "k", "s": 110, "label": "goal"}),
                      (interest, {"marker": "x", "color": "tab:red", "s": 45,
                                  "label": "interest point"})):
        if point is not None:
            q = V.T(point)
            ax.scatter(*(q[d] for d in range(dims)), zorder=5, depthshade=False, **kw) \
                if three_d else ax.scatter(q[0], q[1], zorder=5, **kw)
    return ax


def _equal(ax, V: ViewFrame, arrays, three_d=True, depth: float = 0.2, zoom: float = 1.0):
    """Equal scale on every axis around the data, axis labels with units; in 3D the box as
    deep as the data, at least ``depth`` of its widest side."""
    from matplotlib.ticker import MaxNLocator

    P = V.T(np.vstack([np.asarray(a).reshape(-1, 3) for a in arrays]))
    if three_d:
        lo, hi = P.min(0), P.max(0)
        c = (lo + hi) / 2
        r = np.maximum((hi - lo) / 2 * 1.05, depth * max(float((hi - lo).max()) / 2, 1e-9))
        for setter, k in ((ax.set_xlim, 0), (ax.set_ylim, 1), (ax.set_zlim, 2)):
            setter(c[k] - r[k], c[k] + r[k])
        ax.set_box_aspect(tuple(r / r.max()), zoom=zoom)
        for axis in (ax.xaxis, ax.yaxis, ax.zaxis):
            axis.set_major_locator(MaxNLocator(4))
        ax.set_xlabel(V.labels[0], fontsize=7)
        ax.set_ylabel(V.labels[1], fontsize=7)
        ax.set_zlabel(V.labels[2], fontsize=7, labelpad=-2)
        ax.tick_params(axis="z", pad=0)
    else:
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel(V.labels[0], fontsize=7)
        ax.set_ylabel(V.labels[1], fontsize=7)
    ax.tick_params(labelsize=6)
    return ax


def _gain_norm(gain):
    """A log colour scale symmetric about 1 (the plan's gain over the straight path),
    clipped at the 95th percentile of |log gain| (the colour bar's ends extend)."""
    good = np.asarray(gain, float)
    good = good[np.isfinite(good) & (good > 0)]
    # the 95th percentile of |log gain|: a few extreme points do not wash out the rest
    span = float(np.percentile(np.abs(np.log10(good)), 95)) if good.size else 0.0
    span = max(span, 0.01)
    return matplotlib.colors.LogNorm(vmin=10 ** -span, vmax=10 ** span)


GAIN_LABEL = ("gain per point: trace(cov) after the plan / after the straight path\n"
              "(hard visibility; < 1, blue: the plan maps the point better)")


def _legend_handles(ax, extra=()):
    from matplotlib.lines import Line2D

    handles, labels = ax.get_legend_handles_labels()
    for label, kw in extra:
        handles.append(Line2D([], [], **kw))
        labels.append(label)
    return handles, labels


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


def _receding_panel(ax, V, frame, info, scale, straight, goal):
    P = frame["points"]
    ax.scatter(*V.T(P).T, s=3, c="0.35", depthshade=False)
    plot_ellipsoids(ax, P, info, scale=scale, T=V.T, alpha=0.8)
    _draw_paths(ax, V, {"straight path": (straight, STYLE["straight"]),
                        "images taken": (frame["cameras"], STYLE["history"]),
                        "plan": (frame["plan"], STYLE["plan"])},
                frame["cameras"][-1], goal, frame["interest"])


def write_receding_figure(cfg, scene, frames: list[dict], out_dir: Path) -> list[str]:
    """``receding.png`` like the paper's Figure 1: (a) the initial estimate with its prior
    ellipsoids and the first plan, then every re-plan of trial 0 with the ellipsoids
    expected after all of its observations, all at one sigma scale (``ellipsoid_scale``),
    each with the straight path and the images taken; the last panel the paths from above.
    The expected information and U of a plan are its report's (the frame's
    ``information`` and ``uncertainty``, ``loop.receding``). Returns the file name."""
    V = ViewFrame(cfg.camera.up, cfg.output.frame)
    plans = [f for f in frames if len(f["plan"]) > 2] or frames[:1]
    u0 = float(np.mean(trace_inv_sym3_array(frames[0]["prior"])))  # U of the first estimate
    panels = [(frames[0], frames[0]["prior"], "prior", u0)]
    panels += [(f, f["information"], "expected after the plan", f["uncertainty"])
               for f in plans]
    everything = [scene.history, frames[0]["points"]] + [f["plan"] for f in frames]
    extent = float(np.ptp(np.vstack(everything), axis=0).max())
    scale = ellipsoid_scale(frames[0]["points"], frames[0]["prior"], extent)
    n = len(panels) + 1  # + the view from above
    cols = min(3, n)
    rows = -(-n // cols)
    fig = plt.figure(figsize=(4.8 * cols, 3.9 * rows + 0.6))
    goal = np.asarray(cfg.path.goal, float)
    straight = np.vstack([scene.history[-1], goal])
    for k, (frame, info, what, u) in enumerate(panels):
        ax = fig.add_subplot(rows, cols, k + 1, projection="3d")
        _receding_panel(ax, V, frame, info, scale, straight, goal)
        _equal(ax, V, everything, depth=0.35, zoom=1.05)
        ax.view_init(elev=35, azim=-70)
        ax.set_title(f"({chr(97 + k)}) {len(frame['cameras'])} images, {what}: U/U0 "
                     f"{u / u0:.2g}", fontsize=8)
    ax2 = fig.add_subplot(rows, cols, len(panels) + 1)
    ax2.scatter(*V.T(frames[0]["points"])[:, :2].T, s=3, c="0.35")
    paths = {"straight path": (straight, STYLE["straight"])}
    for k, (frame, *_) in enumerate(panels):
        paths[f"plan ({chr(97 + k)})"] = (frame["plan"], {"lw": 1.0, "marker": "o", "ms": 2})
    _draw_paths(ax2, V, paths, scene.history[-1], goal, three_d=False)
    _equal(ax2, V, everything, three_d=False)
    ax2.legend(fontsize=6, loc="best")
    ax2.set_title(f"({chr(97 + len(panels))}) the plans from above", fontsize=8)
    handles, labels = _legend_handles(fig.axes[0], [
        (f"uncertainty ellipsoids ({scale:g} sigma, every panel)",
         {"color": "tab:blue", "lw": 0.8}), ("map points (estimate)",
                                             {"color": "0.35", "marker": ".", "lw": 0})])
    fig.legend(handles, labels, loc="lower center", ncol=4, fontsize=7, frameon=False)
    fig.suptitle(f"{cfg.name}: receding horizon, trial 0 (alpha {cfg.cost.alpha:g}, q "
                 f"{cfg.cost.q:g}); axes in {V.unit}", fontsize=9)
    fig.tight_layout(rect=(0, 0.05, 1, 0.97), w_pad=2.5)
    fig.savefig(Path(out_dir) / "receding.png", dpi=RECEDING_DPI)
    plt.close(fig)
    return ["receding.png"]


def write_sweep_figures(cfg, result: dict, out_dir: Path) -> list[str]:
    """``paths.png`` like the paper's Figure 2: the paths flown (trial 0) of every run of a
    receding-horizon sweep and the straight path, over the true points of the first grid
    point's scene, in 3D and from above, with start and goal; returns the file name (none
    if no run finished)."""
    from nlpplan.app.scene import build_scene
    from nlpplan.app.sweep import grid_configs

    done = [r for r in result["sweep"] if "receding" in r["result"]]
    if not done:
        return []
    first = grid_configs(cfg)[0][1]
    scene = build_scene(first)
    V = ViewFrame(first.camera.up, first.output.frame)
    points = scene.points_true if scene.points_true is not None else scene.points
    names = [", ".join(f"{k.split('.')[-1]} {v:g}" if isinstance(v, float) else f"{k} {v}"
                       for k, v in r["overrides"].items()) for r in done]
    dashes = ["--", ":", "-", "-."]
    paths = {f"flown: {name}": (np.asarray(r["result"]["receding"]["optimized"]["path"]),
                                {"linestyle": dashes[i % 4], "marker": "o", "ms": 3})
             for i, (name, r) in enumerate(zip(names, done, strict=True))}
    straight = np.asarray(done[0]["result"]["receding"]["straight"]["path"])
    paths["straight path"] = (straight, STYLE["straight"])
    everything = [points, straight, *(p for p, _ in paths.values())]
    fig = plt.figure(figsize=(11, 5.2))
    for k, three_d in enumerate((True, False)):
        ax = fig.add_subplot(1, 2, k + 1, **({"projection": "3d"} if three_d else {}))
        Q = V.T(points)
        ax.scatter(*(Q[:, d] for d in range(3 if three_d else 2)), s=3, c="0.5",
                   label="map points (truth)")
        _draw_paths(ax, V, paths, straight[0], straight[-1], three_d=three_d)
        _equal(ax, V, everything, three_d=three_d)
    ax.legend(fontsize=7, loc="best")
    ax.set_title("from above", fontsize=8)
    fig.suptitle(f"{cfg.name}: paths flown (trial 0); axes in {V.unit}", fontsize=9)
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


def in_view(points, margin: float = 0.25) -> np.ndarray:
    """Mask of the points (N, 3) inside the box of their 1st to 99th percentiles widened by
    ``margin`` of its size on each side: far outliers of a reconstruction are not drawn
    (they would shrink the scene to a dot)."""
    P = np.asarray(points, float)
    if len(P) < 20:
        return np.ones(len(P), bool)
    lo, hi = np.percentile(P, 1, axis=0), np.percentile(P, 99, axis=0)
    pad = margin * (hi - lo)
    return np.all((P >= lo - pad) & (P <= hi + pad), axis=1)


def _plan_panel(ax, cfg, V, scene, result, gain, three_d: bool, interest, detection=None):
    """One panel of ``plan.png`` (points coloured by ``gain``) or, with ``detection`` (N,
    in [0, 1]), of ``detection.png`` (coloured by it)."""
    opt = np.asarray(result["optimized"]["path"])
    straight = np.asarray(result["straight"]["path"])
    shown = in_view(scene.points)
    Q = V.T(scene.points[shown])
    colour = (dict(c=np.clip(gain[shown], 1e-12, None), cmap="RdBu_r",
                   norm=_gain_norm(gain[shown])) if detection is None else
              dict(c=detection[shown], cmap="viridis", vmin=0.0, vmax=1.0))
    dots = ax.scatter(*(Q[:, d] for d in range(3 if three_d else 2)), s=5 if three_d else 4,
                      **colour, edgecolors="0.5", linewidths=0.1,
                      **({"depthshade": False} if three_d else {}))
    label = ("plan" if result["optimized"].get("improved", True)
             else "plan (= the initial path: no improvement)")
    _draw_paths(ax, V, {"images taken": (scene.history, STYLE["history"]),
                        "straight path": (straight, STYLE["straight"]),
                        label: (opt, STYLE["plan"])},
                scene.history[-1], cfg.path.goal, interest, three_d=three_d)
    rotations = result["optimized"].get("rotations")
    if three_d and rotations is not None:  # where the planned cameras look
        depth = 0.12 * float(np.ptp(np.vstack([scene.points[shown], opt]), axis=0).max())
        if "rig_views" in result["optimized"]:  # each camera of the rig
            from nlpplan.app.rig_export import plot_rig_frustums

            plot_rig_frustums(ax, cfg, result["optimized"]["rig_views"], depth, plot_frustums,
                              T=V.T)
        else:
            plot_frustums(ax, opt, rotations, cfg.camera.intrinsics(), depth, T=V.T,
                          color="tab:red")
    arrays = [scene.points[shown], opt, straight, scene.history,
              *obstacle_extent(cfg.obstacles)]
    _equal(ax, V, arrays, three_d=three_d)
    if three_d:
        plot_obstacles(ax, cfg.obstacles, T=V.T)
    else:
        plot_footprints(ax, cfg.obstacles, V.T)
    return dots


def plot_footprints(ax, obstacles, T=_identity):
    """The bounded obstacles (spheres, boxes) seen from above on 2D axes: the outline of
    their points mapped by ``T``, first two plot coordinates."""
    from matplotlib.patches import Polygon

    for ob in _geometric(obstacles):
        if isinstance(ob, HalfSpace):
            continue
        if ob.kind == "sphere":
            u = np.linspace(0, 2 * np.pi, 48)
            c, r = T(np.array(ob.center))[:2], ob.radius * float(np.linalg.norm(
                T(np.array(ob.center) + [1.0, 0, 0]) - T(np.array(ob.center))))
            ring = c + r * np.column_stack([np.cos(u), np.sin(u)])
        else:
            lo, hi = np.array(ob.lower), np.array(ob.upper)
            corners = np.array([[hi[i] if (k >> i) & 1 else lo[i] for i in range(3)]
                                for k in range(8)])
            ring = _hull(T(corners)[:, :2])
        ax.add_patch(Polygon(ring, closed=True, color="tab:orange", alpha=0.35, lw=0))
    return ax


def _hull(P: np.ndarray) -> np.ndarray:
    """Convex hull (monotone chain) of 2D points."""
    pts = sorted(map(tuple, P))

    def half(seq):
        out: list = []
        for p in seq:
            while len(out) >= 2 and np.cross(np.subtract(out[-1], out[-2]),
                                              np.subtract(p, out[-2])) <= 0:
                out.pop()
            out.append(p)
        return out[:-1]

    return np.array(half(pts) + half(pts[::-1]))


def plan_detection(cfg, scene, result: dict) -> np.ndarray:
    """(N,) per point, the largest detection probability over the planned cameras (all but
    the start; every rig camera with a rig): the learned model's ``p`` times the hard
    field-of-view test (``visibility_model.hard_probabilities``)."""
    from nlpplan.model.visibility_model import hard_probabilities

    fit, o = scene.visibility, result["optimized"]
    if "rig_views" in o:
        from nlpplan.app.config.rig import rig_cameras

        rig = rig_cameras(cfg)
        views = [(rig[k].intrinsics, v["rotation"], v["centre"])
                 for cams in o["rig_views"][1:] for k, v in enumerate(cams)]
    else:
        intr = cfg.camera.intrinsics()
        views = [(intr, R, c) for R, c in zip(o["rotations"][1:], o["path"][1:], strict=True)]
    best = np.zeros(scene.n_points)
    for intr, R, c in views:
        best = np.maximum(best, hard_probabilities(intr, scene.points, np.asarray(c, float),
                                                   np.asarray(R, float), fit.params,
                                                   fit.far_coef, fit.axis_coef))
    return best


def write_detection_figure(cfg, scene, result: dict, out_dir: Path) -> list[str]:
    """``detection.png`` (learned visibility model only): ``plan.png``'s two views with the
    points coloured by their detection probability from the planned cameras
    (``plan_detection``). Returns the file names."""
    from nlpplan.scenes.scene import interest_point

    interest = interest_point(cfg.path.interest, scene.points)
    detection = plan_detection(cfg, scene, result)
    V = ViewFrame(cfg.camera.up, cfg.output.frame)
    fig = plt.figure(figsize=(12, 5.8))
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    dots = _plan_panel(ax, cfg, V, scene, result, None, True, interest, detection)
    ax.view_init(elev=30, azim=-60)
    ax2 = fig.add_subplot(1, 2, 2)
    _plan_panel(ax2, cfg, V, scene, result, None, False, interest, detection)
    ax2.set_title("from above", fontsize=8)
    bar = fig.colorbar(dots, cax=fig.add_axes((0.9, 0.2, 0.012, 0.62)))
    bar.set_label("detection probability from the planned cameras\n(max over the cameras of "
                  "p times the field-of-view test)", fontsize=7)
    bar.ax.tick_params(labelsize=6)
    handles, labels = _legend_handles(ax)
    fig.legend([dots, *handles], ["map points (colour: detection probability)", *labels],
               loc="lower center", ncol=4, fontsize=7, frameon=False)
    seen = detection >= 0.5
    fig.suptitle(f"{cfg.name}: learned visibility, {int(seen.sum())} of {scene.n_points} "
                 f"points detected with p >= 0.5 by a planned camera, mean max p "
                 f"{detection.mean():.3f}; axes in {V.unit}", fontsize=8)
    fig.subplots_adjust(left=0.0, right=0.86, bottom=0.14, top=0.9, wspace=0.3)
    fig.savefig(Path(out_dir) / "detection.png", dpi=DPI)
    plt.close(fig)
    return ["detection.png"]


def write_run_figures(cfg, scene, result: dict, out_dir: Path, gain) -> list[str]:
    """``plan.png``: the scene in 3D (its up vector up) and from above, with the images
    taken, the straight path and the plan, start, goal and interest point, the planned
    cameras' frustums, and the points coloured by the plan's gain over the straight path
    (``gain``: per point, trace of the covariance after the plan over that after the
    straight path, hard visibility: ``runs.point_gains`` of the plans' reports); C and
    U/U0 of both in the title. And ``convergence.png``. Returns the file names."""
    from nlpplan.scenes.scene import interest_point

    out_dir = Path(out_dir)
    interest = interest_point(cfg.path.interest, scene.points)
    V = ViewFrame(cfg.camera.up, cfg.output.frame)
    fig = plt.figure(figsize=(12, 5.8))
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    dots = _plan_panel(ax, cfg, V, scene, result, gain, True, interest)
    ax.view_init(elev=30, azim=-60)
    ax2 = fig.add_subplot(1, 2, 2)
    _plan_panel(ax2, cfg, V, scene, result, gain, False, interest)
    ax2.set_title("from above", fontsize=8)
    cax = fig.add_axes((0.9, 0.2, 0.012, 0.62))
    bar = fig.colorbar(dots, cax=cax, extend="both")
    ticks = np.geomspace(dots.norm.vmin, dots.norm.vmax, 7)
    digits = next((d for d in range(2, 7) if len({f"{t:.{d}g}" for t in ticks}) == len(ticks)),
                  7)  # enough digits to tell the ticks apart
    bar.set_ticks(ticks, labels=[f"{t:.{digits}g}" for t in ticks])
    bar.minorticks_off()
    bar.set_label(GAIN_LABEL, fontsize=7)
    bar.ax.tick_params(labelsize=6)
    extra = [("planned cameras' view (frustums)", {"color": "tab:red", "lw": 0.6})] \
        if result["optimized"].get("rotations") is not None else []
    if cfg.obstacles:
        extra.append(("obstacles (safety margin lighter)",
                      {"color": "tab:orange", "lw": 6, "alpha": 0.5}))
    handles, labels = _legend_handles(ax, extra)
    handles.insert(0, dots)
    labels.insert(0, "map points (colour: gain)")
    fig.legend(handles, labels, loc="lower center", ncol=4, fontsize=7, frameon=False)
    hidden = int((~in_view(scene.points)).sum())
    fig.suptitle(plan_title(cfg.name, result) + f"; axes in {V.unit}" + (
        f"; {hidden} far outlier points not drawn" if hidden else ""), fontsize=8)
    fig.subplots_adjust(left=0.0, right=0.86, bottom=0.14, top=0.9, wspace=0.3)
    fig.savefig(out_dir / "plan.png", dpi=DPI)
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(5, 3.5))
    plot_convergence(ax, result["optimized"].get("history", []), cfg.solver.name)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out_dir / "convergence.png", dpi=DPI)
    plt.close(fig)
    if result.get("visibility", {}).get("model") == "learned":
        return ["plan.png", "convergence.png",
                *write_detection_figure(cfg, scene, result, out_dir)]
    return ["plan.png", "convergence.png"]
