"""The cameras of a session map: projection and view information of each image's camera,
CasADi's or compiled (``MapOptions.compiled``: the point kernels of
``codegen.kernels.pointwise``, one library per camera, built once)."""

from __future__ import annotations

import warnings

import numpy as np

from nlpplan.errors import CacheError, CompileError
from nlpplan.model.camera import Intrinsics, project_points
from nlpplan.model.information import information_from_views


class MapCameras:
    """Evaluators per camera (``compiled``: the compiled ones, else CasADi's)."""

    def __init__(self, compiled: bool):
        self.compiled = bool(compiled)
        self._built: dict = {}  # camera -> (projection, information)

    def evaluators(self, camera: Intrinsics):
        """``(projection, information)`` callables of ``camera`` for ``bundle_adjust`` and
        ``information_from_views`` (compiled), or ``(None, None)`` (CasADi's)."""
        if not self.compiled:
            return None, None
        if camera not in self._built:
            self._built[camera] = _compiled_evaluators(camera)
        return self._built[camera]

    def projections(self, cameras):
        """``bundle_adjust``'s ``projection`` for views taken with ``cameras``: None
        (CasADi's of each view's camera) unless every one is compiled."""
        if not self.compiled:
            return None
        fs = [self.evaluators(c)[0] for c in cameras]
        return None if any(f is None for f in fs) else fs

    def project(self, camera: Intrinsics, R, c, X) -> np.ndarray:
        """Pixels (N, 2) of the points ``X`` in the camera ``(R, c)``."""
        proj, _ = self.evaluators(camera)
        if proj is None:
            return project_points(camera, R, c, X)[0]
        return proj(X.T, R, c)[0].T

    def project_depth(self, camera: Intrinsics, R, c, X) -> tuple[np.ndarray, np.ndarray]:
        """Pixels (N, 2) [px] and depths (N,) [scene units] of the points ``X``."""
        proj, _ = self.evaluators(camera)
        if proj is None:
            return project_points(camera, R, c, X)
        uv, depth, _ = proj(np.asarray(X, dtype=float).T, R, c)
        return uv.T, depth.reshape(-1)

    def information(self, cameras, rotations, centres, X, masks, sigmas) -> np.ndarray:
        """(N, 6) information of the points ``X`` from the views (one camera, rotation,
        centre, observed mask and pixel noise [px] each; ``sigmas`` one number: every
        view's): the sum over the groups of views of one camera and noise."""
        if np.ndim(sigmas) == 0:
            sigmas = [float(sigmas)] * len(cameras)
        L = np.zeros((X.shape[0], 6))
        for cam, sigma in dict.fromkeys(zip(cameras, sigmas, strict=True)):
            sel = [j for j, c in enumerate(cameras) if c == cam and sigmas[j] == sigma]
            L += information_from_views(cam, X, [rotations[j] for j in sel],
                                        [centres[j] for j in sel], sigma,
                                        observed=[masks[j] for j in sel],
                                        information=self.evaluators(cam)[1])
        return L


def _compiled_evaluators(intr: Intrinsics):
    """Compiled projection and view information of ``intr`` with the signatures of
    ``projection_function`` and ``view_information_function`` (transposed arrays), or
    ``(None, None)`` with one warning where no kernel compiles."""
    from nlpplan.codegen import build
    from nlpplan.codegen.kernels.pointwise import information_kernel, projection_kernel

    compiler = build.find_compiler()
    try:
        if compiler is None:
            raise CompileError("no C compiler found (cc, gcc, clang or $CC)")
        pk, ik = projection_kernel(intr, compiler), information_kernel(intr, compiler)
    except (CompileError, CacheError) as err:
        warnings.warn(f"session map: compiled projections unavailable ({err}); running "
                      "CasADi's virtual machine", RuntimeWarning, stacklevel=3)
        return None, None

    def projection(XT, R, p):
        return [a.T for a in pk(np.asarray(XT).T, R, p)]

    def information(XT, R, p, sigma, sharpness):
        return ik(np.asarray(XT).T, R, p, sigma, sharpness)[0].T

    return projection, information
