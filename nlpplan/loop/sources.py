"""Where the receding horizon's images come from, and the images taken so far.

``ImageSource`` is what the loop asks for images; ``SimulatedImages`` (true points, hard
visibility, Gaussian pixel noise) is the implementation the experiments use. A real camera
is another implementation: it moves to (or is given) the pose and returns what it measured,
ignoring the trial and step numbers, with ``truth = None``.

Seeds of the simulator. Trial ``t`` and image ``k`` (``k = 0``: the history images, ``k >= 1``:
the k-th image taken on the path) draw their noise from
``numpy.random.default_rng([seed, t, k])``, so the optimized and the straight run of a trial
see exactly the same noise per step, and the numbers depend on nothing but the seed.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from nlpplan.errors import SceneError
from nlpplan.estimation import simulate_image
from nlpplan.model.camera import Intrinsics

SEEDS_NOTE = ("image k of trial t: numpy.random.default_rng([seed, t, k]), k = 0 the history "
              "images (trials t >= 1)")
RIG_SEEDS_NOTE = SEEDS_NOTE + "; rig camera c >= 1 of image k: default_rng([seed, t, k, 1 + c])"


@dataclass
class Views:
    """Every image taken so far: world-to-camera rotations, centres [scene units] (the poses
    flown), pixels [px] (NaN where unseen) and visibility masks; ``pose_priors``: per image
    the measured pose ``(R, centre)`` when the pose is to be estimated (``cost.poses:
    estimated``), None for a known pose (the history); ``cameras``: per image the
    ``model.rig.RigCamera`` that took it (its intrinsics and noise), None for the
    estimator's camera (no rig, the history)."""

    rotations: list = field(default_factory=list)
    centres: list = field(default_factory=list)
    observations: list = field(default_factory=list)
    masks: list = field(default_factory=list)
    pose_priors: list = field(default_factory=list)
    cameras: list = field(default_factory=list)

    def add(self, R, p, obs, mask, pose_prior=None, camera=None) -> None:
        self.rotations.append(np.asarray(R, float))
        self.centres.append(np.asarray(p, float))
        self.observations.append(obs)
        self.masks.append(mask)
        self.pose_priors.append(pose_prior)
        self.cameras.append(camera)

    def copy(self) -> Views:
        return Views(list(self.rotations), list(self.centres), list(self.observations),
                     list(self.masks), list(self.pose_priors), list(self.cameras))

    def head(self, n: int) -> Views:
        """The first ``n`` images."""
        return Views(self.rotations[:n], self.centres[:n], self.observations[:n],
                     self.masks[:n], self.pose_priors[:n], self.cameras[:n])

    def __len__(self) -> int:
        return len(self.centres)


@runtime_checkable
class ImageSource(Protocol):
    """Images of the scene from given poses.

    Attributes
    ----------
    truth : (N, 3) true points when known (a simulator), else None (a real camera): the
        reconstruction error is reported only with truth.
    seeds : how the noise is drawn, reported as ``receding.seeds`` ("" if not random).
    """

    truth: np.ndarray | None
    seeds: str

    def capture(self, R: np.ndarray, centre: np.ndarray, trial: int,
                step: int) -> tuple[np.ndarray, np.ndarray]:
        """The image of step ``step >= 1`` of trial ``trial`` from world-to-camera rotation
        ``R`` at ``centre``: (N, 2) pixels [px] (NaN where unseen) and (N,) bool mask."""
        ...

    def capture_history(self, rotations, centres, trial: int) -> list[tuple[np.ndarray,
                                                                              np.ndarray]]:
        """The history cameras' images of trial ``trial`` (pixels, mask) per camera."""
        ...

    def pose_measurement(self, R: np.ndarray, centre: np.ndarray, trial: int,
                         step: int) -> tuple[np.ndarray, np.ndarray] | None:
        """The measured pose ``(R, centre)`` of the image of step ``step`` taken at ``R``,
        ``centre`` when its pose is to be estimated (``cost.poses: estimated``), or None:
        the pose is known (the one flown)."""
        ...


@runtime_checkable
class RigImageSource(ImageSource, Protocol):
    """An ``ImageSource`` that also takes the image of one camera of a rig (the receding
    loop with a rig: one image per camera and step)."""

    def capture_camera(self, camera, R: np.ndarray, centre: np.ndarray, trial: int,
                       step: int, index: int) -> tuple[np.ndarray, np.ndarray]:
        """The image of rig camera ``camera`` (``model.rig.RigCamera``), number ``index``
        of the rig, from its world-to-camera ``R`` at its ``centre``: (N, 2) pixels [px]
        (NaN where unseen) and (N,) bool mask."""
        ...


@dataclass(frozen=True)
class SimulatedImages:
    """Simulated images of the true points (``estimation.simulate_image``: hard visibility,
    pixel noise ``sigma`` [px]), image ``k`` of trial ``t`` drawn from ``image_rng(seed, t,
    k)``."""

    truth: np.ndarray
    intrinsics: Intrinsics
    sigma: float
    seed: int = 0
    seeds: str = SEEDS_NOTE

    def capture(self, R, centre, trial: int, step: int):
        return simulate_image(self.intrinsics, R, centre, self.truth, self.sigma,
                              image_rng(self.seed, trial, step))

    def capture_history(self, rotations, centres, trial: int):
        rng = image_rng(self.seed, trial, 0)
        return [simulate_image(self.intrinsics, R, p, self.truth, self.sigma, rng)
                for R, p in zip(rotations, centres, strict=True)]

    def pose_measurement(self, R, centre, trial: int, step: int):
        """None: the images' poses are the ones flown (known)."""
        return None

    def capture_camera(self, camera, R, centre, trial: int, step: int, index: int):
        """The image of rig camera ``camera`` (``model.rig.RigCamera``: its intrinsics and
        noise), number ``index`` in the rig, at its pose ``(R, centre)`` on step ``step``:
        camera 0 draws from ``image_rng(seed, trial, step)`` (``capture``'s), camera
        ``k >= 1`` from ``numpy.random.default_rng([seed, trial, step, 1 + k])``."""
        rng = (image_rng(self.seed, trial, step) if index == 0 else
               np.random.default_rng([int(self.seed), int(trial), int(step), 1 + int(index)]))
        return simulate_image(camera.intrinsics, R, centre, self.truth, camera.sigma, rng)


@dataclass(frozen=True)
class NoisyPoseImages(SimulatedImages):
    """``SimulatedImages`` whose path images come with a noisy measurement of their pose
    (``pose_measurement``): ``R exp([omega]x)``, ``centre + dc`` with ``omega ~ N(0,
    rotation_sigma^2 I)`` [rad], ``dc ~ N(0, position_sigma^2 I)`` [scene units], drawn from
    ``numpy.random.default_rng([seed, trial, step, 1])`` (apart from the pixels' noise)."""

    rotation_sigma: float = 0.02
    position_sigma: float = 0.2

    def pose_measurement(self, R, centre, trial: int, step: int):
        rng = np.random.default_rng([int(self.seed), int(trial), int(step), 1])
        omega = rng.normal(0.0, self.rotation_sigma, 3)
        dc = rng.normal(0.0, self.position_sigma, 3)
        return (np.asarray(R, float) @ _exp_so3(omega),
                np.asarray(centre, float).reshape(3) + dc)


def _exp_so3(omega: np.ndarray) -> np.ndarray:
    """Rotation matrix ``exp([omega]x)`` (Rodrigues)."""
    theta = float(np.linalg.norm(omega))
    k = np.array([[0.0, -omega[2], omega[1]], [omega[2], 0.0, -omega[0]],
                  [-omega[1], omega[0], 0.0]])
    if theta < 1e-12:
        return np.eye(3) + k
    return (np.eye(3) + np.sin(theta) / theta * k
            + (1 - np.cos(theta)) / theta**2 * k @ k)


def image_rng(seed: int, trial: int, image: int) -> np.random.Generator:
    """The noise source of image ``image`` (0: the history) of trial ``trial``."""
    return np.random.default_rng([int(seed), int(trial), int(image)])


def simulated_source(truth, intrinsics: Intrinsics, sigma: float, seed: int) -> SimulatedImages:
    """The simulator of a scene's ``points_true``; ``SceneError`` if the scene has none."""
    if truth is None:
        raise SceneError("the simulated receding horizon simulates images of the true "
                         "points, and this scene has no points_true (give points_true in the "
                         "scene file, or use a simulated scene)")
    return SimulatedImages(np.asarray(truth, dtype=float), intrinsics, float(sigma), int(seed))
