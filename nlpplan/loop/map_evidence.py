"""The evidence of a session's map for the learned visibility model, kept as images arrive,
and its (re)fit (``scenes.visibility_evidence``; ``docs/visibility.md``).

Per image the map records two sets of (image, point id) pairs:

- **observed**: the point ids of the image's keypoints (its tracks' entries);
- **in view**: the map points the hard field-of-view test puts inside the image
  (``visibility_model.hard_field_of_view``, the image's own camera and pose, projected
  compiled when the map is: ``MapOptions.compiled``). When an image
  is added every map point of that moment is tested against it; a point that enters the
  map is tested against every earlier image. So every (image, map point) pair is tested
  once, with the point where the map had it then (a later adjustment moves points by a
  fraction of a pixel: only pairs at the image border can differ).

A pair in view and not observed is a miss (negative evidence). ``MapEvidence.state``
turns the pairs of the current map points into the arrays of
``visibility_evidence.collect_evidence``; the per-point parameters (mean observing
direction, detection rate, scale) are rebuilt from the current evidence at every call, so
a point's model changes as soon as an image observes or misses it. The nine global
weights of the logistic fit are refit every ``refit_every`` images (``MapOptions``) with
``fit_visibility`` over the whole map, and only once the fit has evidence: at least
``min_pairs`` usable pairs (points observed in >= 3 images, the fit's leave-one-out
condition) with both observed and missed ones. Until then the state is the field-of-view
model with a note saying why (the session plans with ``fov``); a failed refit keeps the
previous weights (and says so).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from nlpplan.errors import SceneError
from nlpplan.model.visibility_model import in_image
from nlpplan.scenes.visibility_evidence import (
    VisibilityFit,
    collect_evidence,
    fit_visibility,
    point_params,
)


@dataclass
class VisibilityState:
    """The learned model of the current map points (or why there is none).

    Attributes
    ----------
    model : ``"learned"`` when ``params`` exist, else ``"fov"``.
    params : (N, 7) per-point parameters (``visibility_model.POINT_PARAMS``) in the order
        of ``PointMap.ids``, or None; globals : ``(far_coef, axis_coef)`` or None.
    note : why the model is ``fov``, or which refit the weights come from.
    fitted_at : number of images when the weights were fitted (0: never).
    refit : whether this call refit the weights; n_pairs, n_positive : of that fit.
    n_observed, n_missed : (N,) each point's observing images and its misses.
    seconds : the call's time [s] (evidence and, when ``refit``, the fit).
    """

    model: str
    params: np.ndarray | None
    globals: tuple[float, float] | None
    note: str
    fitted_at: int
    refit: bool
    n_pairs: int
    n_positive: int
    n_observed: np.ndarray
    n_missed: np.ndarray
    seconds: float


@dataclass
class MapEvidence:
    """Observed and in-view pairs of a ``PointMap`` and the last fit (module notes)."""

    refit_every: int = 1
    min_pairs: int = 100
    obs_img: list = field(default_factory=list)  # per image: (T_k,) image index
    obs_pid: list = field(default_factory=list)  # per image: (T_k,) point ids
    view_img: list = field(default_factory=list)  # chunks of in-view pairs
    view_pid: list = field(default_factory=list)
    fit: VisibilityFit | None = None
    fitted_at: int = 0
    note: str = ""

    def record(self, pmap, k: int, observations, entered: np.ndarray) -> None:
        """After image ``k`` updated ``pmap``: its observed ids, the map points in its view,
        and the points that entered (``entered``, ids) in view of the earlier images."""
        ids = np.fromiter(observations, np.int64, len(observations))
        self.obs_img.append(np.full(ids.size, k, np.int64))
        self.obs_pid.append(ids)
        if not pmap.ids.size:
            return
        inside = _in_view(pmap, k, pmap.points)
        self._add_view(k, pmap.ids[inside])
        if entered.size:
            X = pmap.points[np.isin(pmap.ids, entered)]
            new = pmap.ids[np.isin(pmap.ids, entered)]
            for j in range(k):
                inside = _in_view(pmap, j, X)
                self._add_view(j, new[inside])

    def _add_view(self, k: int, pids: np.ndarray) -> None:
        self.view_img.append(np.full(pids.size, k, np.int64))
        self.view_pid.append(np.asarray(pids, np.int64))

    def mark(self) -> tuple[int, int]:
        """The lengths to ``undo`` to (before an image is recorded)."""
        return len(self.obs_img), len(self.view_img)

    def undo(self, mark: tuple[int, int]) -> None:
        """Forget what was recorded after ``mark``."""
        del self.obs_img[mark[0]:], self.obs_pid[mark[0]:]
        del self.view_img[mark[1]:], self.view_pid[mark[1]:]

    def pairs(self, ids: np.ndarray):
        """``(obs_image, obs_point, view_image, view_point)``: the observed and in-view
        pairs of the map points ``ids`` (point indices into ``ids``; image indices)."""
        def index(img_chunks, pid_chunks):
            if not img_chunks or not ids.size:
                return np.zeros(0, np.int64), np.zeros(0, np.int64)
            img, pid = np.concatenate(img_chunks), np.concatenate(pid_chunks)
            order = np.argsort(ids, kind="stable")
            at = np.minimum(np.searchsorted(ids[order], pid), ids.size - 1)
            hit = ids[order][at] == pid
            return img[hit], order[at[hit]]

        return (*index(self.obs_img, self.obs_pid), *index(self.view_img, self.view_pid))

    def state(self, pmap) -> VisibilityState:
        """The model of ``pmap``'s current points (module notes): the weights refit when
        ``refit_every`` images arrived since the last fit (or there is none yet)."""
        t0 = time.perf_counter()
        n_img, N = len(pmap.centres), pmap.n_points
        oi, op, vi, vp = self.pairs(pmap.ids)
        arrays = (pmap.points, np.asarray(pmap.centres, float).reshape(-1, 3),
                  np.asarray(pmap.rotations, float).reshape(-1, 3, 3), list(pmap.cameras),
                  oi, op)
        fit, params, counts = None, None, (np.zeros(N), np.zeros(N))
        if N:
            try:
                collected = collect_evidence(*arrays, in_view=(vi, vp))
            except SceneError as err:  # a point at a camera centre: no evidence to use
                self.note = f"no visibility evidence at image {n_img}: {err}"
            else:
                ev = collected[0]
                if self.fit is None or n_img - self.fitted_at >= self.refit_every:
                    fit = self._refit(arrays, (vi, vp), n_img, collected)
                counts = (ev.n_observed, ev.n_missed)
                if fit is not None:
                    params, far, axis = fit.params, fit.far_coef, fit.axis_coef
                elif self.fit is not None:
                    params, far, axis = point_params(ev, self.fit.weights, n_img)
        else:
            self.note = "the map has no point"
        last = self.fit
        return VisibilityState(
            model="fov" if params is None else "learned", params=params,
            globals=None if params is None else (far, axis), note=self.note,
            fitted_at=self.fitted_at, refit=fit is not None,
            n_pairs=0 if last is None else last.n_pairs,
            n_positive=0 if last is None else last.n_positive,
            n_observed=counts[0], n_missed=counts[1], seconds=time.perf_counter() - t0)

    def _refit(self, arrays, in_view, n_img: int, collected) -> VisibilityFit | None:
        """``fit_visibility`` of the map's arrays (their ``collect_evidence``: ``collected``),
        started from the last fit's weights (the same optimum: ``logistic_fit``), kept when
        it has ``min_pairs`` pairs; None (the previous weights stay, ``note`` says why)
        otherwise."""
        start = None if self.fit is None else self.fit.weights
        try:
            fit = fit_visibility(*arrays, in_view=in_view, start=start, collected=collected)
        except SceneError as err:
            fit, why = None, str(err)
        else:
            why = (f"{fit.n_pairs} usable (point, image) pairs, fewer than the "
                   f"{self.min_pairs} the fit needs (session.visibility_min_pairs)")
            if fit.n_pairs < self.min_pairs:
                fit = None
        if fit is None:
            keep = (f"; the weights of the fit at image {self.fitted_at} stay"
                    if self.fit is not None else "; planning with the field-of-view test")
            self.note = f"no visibility refit at image {n_img}: {why}{keep}"
            return None
        self.fit, self.fitted_at = fit, n_img
        self.note = (f"visibility weights fitted at image {n_img} ({fit.n_pairs} pairs, "
                     f"{fit.n_positive} observed)")
        return fit


def _in_view(pmap, k: int, X) -> np.ndarray:
    """(N,) bool: the hard field-of-view test of the points ``X`` in image ``k``
    (``visibility_model.in_image``, projected with the map's cameras: compiled when the
    map is)."""
    camera = pmap.cameras[k]
    return in_image(camera, *pmap._cams.project_depth(camera, pmap.rotations[k],
                                                      pmap.centres[k], X)) > 0
