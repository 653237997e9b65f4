"""Camera model: intrinsics, look-at orientation and projection.

One implementation serves symbolic (CasADi SX/MX) and numeric evaluation: the functions
below only use CasADi operations, and numeric callers go through the cached CasADi
Functions built from them (``pose_function``, ``projection_function``).

Conventions (``docs/architecture.md``, the camera model): world-to-camera rotation ``R`` has rows
``x_c, y_c, z_c`` with ``z_c`` pointing from the camera to the interest point, image x to
the right and y down; camera coordinates ``Y = R (X - p)``.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from nlpplan.errors import ConfigError, DegeneratePoseError

# Smoothing length [scene units] of the guarded norms and of the positive depth used in the
# projection. Far below any realistic scene scale, it only keeps derivatives finite at
# degenerate configurations (camera on the interest point, point in the camera plane).
GUARD_EPS = 1e-9
# A camera closer to its interest point than this (relative to max(1, |c|)) has no viewing
# direction; a viewing direction whose sine with the up vector is below UP_SIN_MIN has no roll.
COINCIDENT_REL = 1e-9
UP_SIN_MIN = 1e-6


# Camera models of the projection and the distortion coefficients each one uses, in
# order (COLMAP's RADIAL, OPENCV and OPENCV_FISHEYE on normalized coordinates).
CAMERA_MODELS: dict[str, tuple[str, ...]] = {
    "pinhole": (),
    "radial": ("k1", "k2"),
    "opencv": ("k1", "k2", "p1", "p2"),
    "opencv_fisheye": ("k1", "k2", "k3", "k4"),
}
DISTORTION_FIELDS = ("k1", "k2", "p1", "p2", "k3", "k4")


@dataclass(frozen=True)
class Intrinsics:
    """Intrinsics of one camera model: pinhole, radial, OpenCV or OpenCV fisheye.

    Parameters
    ----------
    fx, fy : float
        Focal lengths [px].
    cx, cy : float
        Principal point [px].
    width, height : float
        Image size [px]; a pixel ``(u, v)`` is inside when ``0 <= u <= width`` and
        ``0 <= v <= height``.
    k1, k2, p1, p2, k3, k4 : float
        Distortion coefficients (dimensionless) on normalized coordinates ``m = (x, y)``,
        ``r^2 = x^2 + y^2``; only those of ``model`` may be nonzero (``CAMERA_MODELS``):

        - ``radial``: ``m_d = m (1 + k1 r^2 + k2 r^4)``;
        - ``opencv``: the radial term plus the tangential ``2 p1 x y + p2 (r^2 + 2 x^2)``,
          ``p1 (r^2 + 2 y^2) + 2 p2 x y``;
        - ``opencv_fisheye``: ``m_d = m theta_d / r`` with ``theta = atan(r)``,
          ``theta_d = theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6 + k4 theta^8)``.
    model : str
        One of ``CAMERA_MODELS``; ``radial`` (the default) with zero coefficients is the
        pinhole camera.
    """

    fx: float
    fy: float
    cx: float
    cy: float
    width: float
    height: float
    k1: float = 0.0
    k2: float = 0.0
    p1: float = 0.0
    p2: float = 0.0
    k3: float = 0.0
    k4: float = 0.0
    model: str = "radial"

    def __post_init__(self):
        if self.model not in CAMERA_MODELS:
            raise ConfigError(f"camera model must be one of {tuple(CAMERA_MODELS)}, got "
                              f"{self.model!r}")
        unused = [f for f in DISTORTION_FIELDS
                  if f not in CAMERA_MODELS[self.model] and getattr(self, f) != 0.0]
        if unused:
            used = ", ".join(CAMERA_MODELS[self.model]) or "none"
            raise ConfigError(f"camera model {self.model!r} has the distortion coefficients "
                              f"({used}); got nonzero {', '.join(unused)}")
        for f in DISTORTION_FIELDS:
            if not math.isfinite(getattr(self, f)):
                raise ConfigError(f"camera distortion {f} must be finite, got "
                                  f"{getattr(self, f)!r}")

    @classmethod
    def of(cls, model: str, fx, fy, cx, cy, width, height, distortion=()) -> Intrinsics:
        """Intrinsics of ``model`` with its coefficients ``distortion`` in the order of
        ``CAMERA_MODELS[model]`` (an empty ``distortion`` is all zeros)."""
        if model not in CAMERA_MODELS:
            raise ConfigError(f"camera model must be one of {tuple(CAMERA_MODELS)}, got "
                              f"{model!r}")
        names = CAMERA_MODELS[model]
        distortion = tuple(float(d) for d in distortion) or (0.0,) * len(names)
        if len(distortion) != len(names):
            raise ConfigError(f"camera model {model!r} takes {len(names)} distortion "
                              f"coefficients ({', '.join(names) or 'none'}), got "
                              f"{len(distortion)}")
        return cls(float(fx), float(fy), float(cx), float(cy), float(width), float(height),
                   model=model, **dict(zip(names, distortion, strict=True)))

    @property
    def distortion(self) -> tuple[float, ...]:
        """The model's coefficients in the order of ``CAMERA_MODELS[model]``."""
        return tuple(getattr(self, f) for f in CAMERA_MODELS[self.model])

    @property
    def distorted(self) -> bool:
        return any(v != 0.0 for v in self.distortion)

    def matrix(self) -> np.ndarray:
        """Calibration matrix ``K`` (3x3) [px]."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])


def guarded_norm(v):
    """Euclidean norm ``sqrt(|v|^2 + eps^2)``: equal to ``|v|`` to 1e-18 relative at any
    realistic length, finite derivative at ``v = 0``."""
    return ca.sqrt(ca.sumsqr(v) + GUARD_EPS**2)


def look_at(p, c, up):
    """World-to-camera rotation of a camera at ``p`` looking at ``c``.

    Parameters
    ----------
    p, c : 3-vectors (CasADi or numeric)
        Camera centre and interest point [scene units].
    up : 3-vector
        World up direction; image y points away from it.

    Returns
    -------
    R : 3x3 CasADi matrix with rows ``x_c, y_c, z_c``.

    Notes
    -----
    The norms are guarded so that the symbolic graph stays finite at a degenerate pose;
    numeric callers must reject such poses first (``check_pose``).
    """
    d = c - p
    z = d / guarded_norm(d)
    x = ca.cross(z, up)
    x = x / guarded_norm(x)
    y = ca.cross(z, x)
    return ca.horzcat(x, y, z).T


def check_pose(p, c, up, what: str = "camera") -> None:
    """Raise ``DegeneratePoseError`` when the look-at pose of ``p`` towards ``c`` is undefined.

    Parameters
    ----------
    p, c, up : array_like, shape (3,)
        Camera centre, interest point, up vector.
    what : str
        Name of the camera in the error message.
    """
    p, c, up = (np.asarray(a, dtype=float).reshape(3) for a in (p, c, up))
    d = c - p
    dist = float(np.linalg.norm(d))
    scale = max(1.0, float(np.linalg.norm(c)))
    if dist <= COINCIDENT_REL * scale:
        raise DegeneratePoseError(
            f"{what} at {p.tolist()} coincides with the interest point {c.tolist()}: "
            "the viewing direction is undefined; move the camera or the interest point"
        )
    sin = np.linalg.norm(np.cross(d / dist, up / np.linalg.norm(up)))
    if sin < UP_SIN_MIN:
        raise DegeneratePoseError(
            f"{what} at {p.tolist()} looks along the up vector {up.tolist()}: "
            "the roll of a look-at camera is undefined; choose another up vector"
        )


# Smallest cosine between the optical axis and a ray that is projected exactly. Rays
# further off-axis (or behind the camera) are projected with the depth floored at
# MIN_COS * |Y|: their pixels land at least 1/MIN_COS focal lengths outside any image, so
# every visibility weight is exactly 0 there, and nothing overflows.
MIN_COS = 1e-3


def positive_depth(y3, dist):
    """Depth used for the division: ``max(y3, MIN_COS * dist)``; equal to ``y3`` for every
    point within 89.94 degrees of the optical axis."""
    return ca.fmax(y3, MIN_COS * dist)


def fold_radius2(k1: float, k2: float) -> float:
    """Squared normalized radius where ``r (1 + k1 r^2 + k2 r^4)`` stops increasing (the
    distortion model folds back), or ``inf``."""
    # d/dr [r + k1 r^3 + k2 r^5] = 1 + 3 k1 s + 5 k2 s^2 with s = r^2; roots in the stable
    # form s = 2 / (-b -+ sqrt(b^2 - 4ac)) (no overflow for tiny k2)
    a, b = 5.0 * k2, 3.0 * k1
    disc = b * b - 4.0 * a
    if disc < 0:
        return float("inf")
    root = math.sqrt(disc)
    real = [2.0 / den for den in (-b - root, -b + root) if den > 0]
    return min(real) if real else float("inf")


def fisheye_fold_radius2(k1: float, k2: float, k3: float, k4: float) -> float:
    """Squared normalized radius ``tan(theta_f)^2`` where the fisheye ``theta_d(theta)``
    stops increasing, or ``inf`` (monotone on the whole half space, ``theta < pi / 2``)."""
    # d theta_d / d theta = 1 + 3 k1 s + 5 k2 s^2 + 7 k3 s^3 + 9 k4 s^4, s = theta^2
    roots = np.roots([9.0 * k4, 7.0 * k3, 5.0 * k2, 3.0 * k1, 1.0])  # leading zeros dropped
    s = [r.real for r in np.atleast_1d(roots)
         if abs(r.imag) <= 1e-12 * max(1.0, abs(r)) and r.real > 0]
    theta = math.sqrt(min(s)) if s else math.inf
    return math.tan(theta) ** 2 if theta < math.pi / 2 else float("inf")


def model_fold_radius2(intr: Intrinsics) -> float:
    """Squared normalized radius up to which the distortion of ``intr`` is monotone along
    rays from the principal point (``inf`` if everywhere). For ``opencv`` it is the radial
    part's; the small tangential terms are not counted."""
    if intr.model == "opencv_fisheye":
        return fisheye_fold_radius2(intr.k1, intr.k2, intr.k3, intr.k4)
    return fold_radius2(intr.k1, intr.k2)


def image_radius(intr: Intrinsics) -> float:
    """Largest normalized (distorted) radius of an image corner: the image lies inside the
    disc of this radius around the principal point."""
    du = max(abs(intr.cx), abs(intr.width - intr.cx)) / intr.fx
    dv = max(abs(intr.cy), abs(intr.height - intr.cy)) / intr.fy
    return math.hypot(du, dv)


def distort(intr: Intrinsics, x, y):
    """Distorted normalized coordinates of ``(x, y)`` for ``intr.model`` (see
    ``Intrinsics``), symbolic."""
    r2 = x * x + y * y
    if intr.model == "opencv_fisheye":
        r = ca.sqrt(r2 + GUARD_EPS**2)  # atan(r) / r -> 1 smoothly at the principal point
        t = ca.atan(r)
        t2 = t * t
        f = t * (1 + t2 * (intr.k1 + t2 * (intr.k2 + t2 * (intr.k3 + t2 * intr.k4)))) / r
        return x * f, y * f
    s = 1 + intr.k1 * r2 + intr.k2 * r2 * r2
    xd, yd = x * s, y * s
    if intr.model == "opencv":
        xd = xd + 2 * intr.p1 * x * y + intr.p2 * (r2 + 2 * x * x)
        yd = yd + intr.p1 * (r2 + 2 * y * y) + 2 * intr.p2 * x * y
    return xd, yd


def distort_guarded(intr: Intrinsics, x, y):
    """``distort`` where the model is monotone (``r^2 <= model_fold_radius2``); beyond the
    fold radius the point is treated as outside the image: it keeps the distortion of the
    fold circle along its ray, scaled by ``r / r_fold``, and is pushed at least to
    ``image_radius`` (so a fold inside the image cannot fold points back into it).
    Continuous at the fold whenever the fold circle lies outside the image (the usual
    case)."""
    fold = model_fold_radius2(intr)
    if not np.isfinite(fold):
        return distort(intr, x, y)
    r2 = x * x + y * y
    t = ca.sqrt(ca.fmax(r2, fold) / fold)  # 1 inside the fold circle, r / r_fold beyond
    xd, yd = distort(intr, x / t, y / t)
    rho = ca.sqrt(xd * xd + yd * yd + GUARD_EPS**2)
    g = t * ca.if_else(r2 > fold, ca.fmax(1.0, image_radius(intr) / rho), 1.0)
    return xd * g, yd * g


def project(intr: Intrinsics, R, p, X):
    """Project a world point into a camera.

    Parameters
    ----------
    intr : Intrinsics
    R : 3x3 world-to-camera rotation.
    p : 3-vector, camera centre [scene units].
    X : 3-vector, world point [scene units].

    Returns
    -------
    uv : 2-vector, pixel coordinates [px] (distorted, ``distort_guarded``).
    depth : scalar, ``z_c . (X - p)`` [scene units]; the point is in front when positive.
    cos : scalar, cosine of the angle between the optical axis and the ray to ``X``.
    """
    Y = ca.mtimes(R, X - p)
    dist = guarded_norm(Y)
    z = positive_depth(Y[2], dist)
    m1 = Y[0] / z
    m2 = Y[1] / z
    if intr.distorted:
        m1, m2 = distort_guarded(intr, m1, m2)
    uv = ca.vertcat(intr.fx * m1 + intr.cx, intr.fy * m2 + intr.cy)
    return uv, Y[2], Y[2] / dist


@functools.lru_cache(maxsize=64)
def pose_function(up: tuple[float, float, float]) -> ca.Function:
    """``R = pose(p, c)`` as a CasADi Function; ``R`` returned flattened column-major (9)."""
    p = ca.SX.sym("p", 3)
    c = ca.SX.sym("c", 3)
    R = look_at(p, c, ca.DM(up))
    return ca.Function("pose", [p, c], [ca.reshape(R, 9, 1)], ["p", "c"], ["R"])


@functools.lru_cache(maxsize=64)
def projection_function(intr: Intrinsics) -> ca.Function:
    """``(uv, depth, duv_dX) = proj(X, R, p)`` for one point; call with 3xN ``X`` to map."""
    X = ca.SX.sym("X", 3)
    R = ca.SX.sym("R", 3, 3)
    p = ca.SX.sym("p", 3)
    uv, depth, _ = project(intr, R, p, X)
    J = ca.jacobian(uv, X)
    return ca.Function(
        "proj", [X, R, p], [uv, depth, ca.reshape(J, 6, 1)], ["X", "R", "p"], ["uv", "depth", "J"]
    )


def rotation_numeric(p, c, up) -> np.ndarray:
    """Look-at rotation (3x3 ndarray) of a validated camera pose; see ``look_at``."""
    check_pose(p, c, up)
    R = pose_function(tuple(float(u) for u in np.asarray(up, dtype=float).reshape(3)))(p, c)
    return np.asarray(R).reshape(3, 3, order="F")


def look_at_rotations(centres, interest, up, what: str = "camera",
                      check: bool = True) -> np.ndarray:
    """Look-at rotations (H, 3, 3) of cameras at ``centres`` (H, 3) towards ``interest``.

    With ``check`` (default) every pose is validated first (``check_pose``, the error naming
    ``what[k]``); without it the guarded symbolic pose is evaluated as it is (what the
    smooth problem sees).
    """
    up_t = tuple(float(u) for u in np.asarray(up, dtype=float).reshape(3))
    pose = pose_function(up_t)
    rotations = []
    for k, p in enumerate(np.asarray(centres, dtype=float).reshape(-1, 3)):
        if check:
            check_pose(p, interest, up, f"{what}[{k}]")
        rotations.append(np.asarray(pose(p, interest)).reshape(3, 3, order="F"))
    return np.asarray(rotations, dtype=float).reshape(-1, 3, 3)


def project_points(intr: Intrinsics, R, p, X) -> tuple[np.ndarray, np.ndarray]:
    """Project points numerically.

    Parameters
    ----------
    intr : Intrinsics
    R : (3, 3) array, world-to-camera rotation.
    p : (3,) array, camera centre [scene units].
    X : (N, 3) array, world points [scene units].

    Returns
    -------
    uv : (N, 2) pixels [px]; depth : (N,) [scene units].
    """
    X = np.asarray(X, dtype=float).reshape(-1, 3)
    uv, depth, _ = projection_function(intr)(X.T, np.asarray(R, dtype=float), np.asarray(p))
    return np.asarray(uv).T, np.asarray(depth).ravel()


def projection_jacobians(intr: Intrinsics, R, p, X) -> np.ndarray:
    """``d uv / d X`` of each point, shape (N, 2, 3) [px / scene unit]."""
    X = np.asarray(X, dtype=float).reshape(-1, 3)
    _, _, J = projection_function(intr)(X.T, np.asarray(R, dtype=float), np.asarray(p))
    return np.asarray(J).T.reshape(-1, 3, 2).transpose(0, 2, 1)


# ---------------------------------------------------------------- orientation modes
# How the rotation of a free camera is parametrized (``camera.orientation``), and how many
# orientation variables each free camera has:
#   look-at    0: R = look_at(p, c, up) (the paper's choice)
#   yaw        1: theta = (psi,): heading psi [rad] about the world up, pitch the constant
#                 ``pitch`` [rad], zero roll (``heading_rotation``)
#   yaw-pitch  2: theta = (psi, pitch) [rad], zero roll: a two-axis gimbal
#   free       3: theta = v, a rotation vector [rad] relative to the look-at rotation:
#                 R = exp([v]x)^T look_at(p, c, up) (``relative_rotation``); v = 0 is the
#                 look-at camera, v turns the camera body by |v| about v (in the look-at
#                 camera's axes)
ORIENTATIONS = ("look-at", "yaw", "yaw-pitch", "free")
ORIENTATION_DOF = {"look-at": 0, "yaw": 1, "yaw-pitch": 2, "free": 3}
# Below this squared angle [rad^2] exp([v]x) uses its Taylor series (exact to 1e-20).
RODRIGUES_SMALL = 1e-4
# |pitch| must stay below pi/2 by this much [rad]: at +-pi/2 the heading has no meaning.
PITCH_MARGIN = 1e-3


def check_rotation(R, what: str, error=ValueError, atol: float = 1e-6) -> np.ndarray:
    """``R`` as a (3, 3) float array after checking that it is a rotation: finite,
    orthonormal (``|R R^T - I| <= atol``) with determinant +1; else ``error`` naming
    ``what`` and what is accepted (a 3 x 3 world-to-camera rotation)."""
    try:
        A = np.asarray(R, dtype=float)
    except (TypeError, ValueError):
        raise error(f"{what} must be a 3 x 3 world-to-camera rotation (numbers), got "
                    f"{R!r}") from None
    if A.shape != (3, 3) or not np.all(np.isfinite(A)):
        raise error(f"{what} must be a finite (3, 3) world-to-camera rotation, got shape "
                    f"{A.shape}" + ("" if A.shape != (3, 3) else " with non-finite entries"))
    dev = float(np.max(np.abs(A @ A.T - np.eye(3))))
    if dev > atol or np.linalg.det(A) < 0:
        raise error(f"{what} must be a rotation (orthonormal with determinant +1, to {atol:g}),"
                    f" got |R R^T - I| = {dev:.3g} and det {np.linalg.det(A):.6g}")
    return A


def heading_pitch_roll(R, up) -> tuple[float, float, float]:
    """``(psi, pitch, roll)`` [rad] of a world-to-camera rotation (rows ``x_c, y_c, z_c``)
    in the convention of ``heading_rotation``: ``heading_rotation(psi, pitch, up)`` turned
    by ``roll`` about the optical axis (roll 0: ``x_c`` horizontal, image y down)."""
    e1, e2, u = up_basis(up)
    A = np.asarray(R, dtype=float).reshape(3, 3)
    z = A[2]
    pitch = float(np.arcsin(np.clip(z @ u, -1.0, 1.0)))
    psi = float(np.arctan2(z @ e2, z @ e1))
    x0 = np.asarray(heading_rotation(psi, pitch, up))[0]  # the zero-roll x axis
    y0 = np.cross(z, x0)
    roll = float(np.arctan2(A[0] @ y0, A[0] @ x0))
    return psi, pitch, roll


def up_basis(up) -> np.ndarray:
    """Orthonormal world basis ``(e1, e2, u)`` (rows, 3 x 3, right-handed) with ``u`` the
    unit up vector; heading 0 looks along ``e1``, heading pi/2 along ``e2``. ``e1`` is the
    world axis least aligned with ``u`` made orthogonal to it (for ``up = z``: ``e1 = x``,
    ``e2 = y``)."""
    u = np.asarray(up, dtype=float).reshape(3)
    u = u / np.linalg.norm(u)
    a = np.eye(3)[int(np.argmin(np.abs(u)))]
    e1 = a - (a @ u) * u
    e1 = e1 / np.linalg.norm(e1)
    return np.vstack([e1, np.cross(u, e1), u])


def heading_rotation(psi, pitch, up):
    """World-to-camera rotation of zero roll with heading ``psi`` and pitch ``pitch`` [rad].

    The optical axis is ``z_c = cos(pitch) h + sin(pitch) u`` with
    ``h = cos(psi) e1 + sin(psi) e2`` (``up_basis``; positive pitch looks up), ``x_c = h x u``
    (horizontal: zero roll, image x to the right) and ``y_c = z_c x x_c`` (image y down):
    the rotation ``look_at`` gives a camera looking along ``z_c``. Rows ``x_c, y_c, z_c``.
    """
    e1, e2, u = (ca.DM(v) for v in up_basis(up))
    h = ca.cos(psi) * e1 + ca.sin(psi) * e2
    z = ca.cos(pitch) * h + ca.sin(pitch) * u
    x = ca.cross(h, u)
    y = ca.cross(z, x)
    return ca.horzcat(x, y, z).T


def rodrigues(v):
    """``exp([v]x)`` (3 x 3) of a rotation vector ``v`` [rad], smooth at ``v = 0``."""
    t2 = ca.sumsqr(v)
    safe = ca.fmax(t2, RODRIGUES_SMALL)
    t = ca.sqrt(safe)
    a = ca.if_else(t2 < RODRIGUES_SMALL, 1 - t2 / 6 + t2 * t2 / 120 - t2 ** 3 / 5040,
                   ca.sin(t) / t)
    b = ca.if_else(t2 < RODRIGUES_SMALL, 0.5 - t2 / 24 + t2 * t2 / 720 - t2 ** 3 / 40320,
                   (1 - ca.cos(t)) / safe)
    S = ca.skew(v)
    return ca.DM.eye(3) + a * S + b * ca.mtimes(S, S)


def relative_rotation(v, p, c, up):
    """``R = exp([v]x)^T look_at(p, c, up)``: the look-at camera turned by the rotation
    vector ``v`` [rad] about its own axes (``v = 0``: the look-at camera)."""
    return ca.mtimes(rodrigues(v).T, look_at(p, c, up))


def oriented_rotation(mode: str, p, c, theta, up, pitch: float = 0.0):
    """World-to-camera rotation of a camera at ``p`` in orientation ``mode`` (one of
    ``ORIENTATIONS``) with its ``ORIENTATION_DOF[mode]`` variables ``theta`` [rad]; ``c``
    the interest point, ``pitch`` the fixed pitch of ``yaw`` [rad]."""
    if mode == "look-at":
        return look_at(p, c, up)
    if mode == "yaw":
        return heading_rotation(theta[0], pitch, up)
    if mode == "yaw-pitch":
        return heading_rotation(theta[0], theta[1], up)
    if mode == "free":
        return relative_rotation(theta, p, c, up)
    raise ConfigError(f"orientation mode must be one of {ORIENTATIONS}, got {mode!r}")


def look_at_angles(mode: str, p, c, up):
    """The orientation variables (``ORIENTATION_DOF[mode]``, CasADi) of the camera at
    ``p`` that come closest to looking at ``c``: the look-at heading (and pitch) for
    ``yaw`` and ``yaw-pitch`` (exactly the look-at rotation for ``yaw-pitch``; ``yaw`` keeps
    its fixed pitch), zero for ``free`` (exactly the look-at rotation); an empty vector for
    ``look-at``. Symbolic or numeric (DM) alike."""
    if mode in ("look-at", "free"):
        return ca.DM.zeros(ORIENTATION_DOF[mode], 1)
    d = c - p
    e1, e2, u = (ca.DM(v) for v in up_basis(up))
    a, b = ca.dot(d, e1), ca.dot(d, e2)
    psi = ca.atan2(b, a)
    if mode == "yaw":
        return psi
    return ca.vertcat(psi, ca.atan2(ca.dot(d, u), ca.sqrt(a * a + b * b)))
