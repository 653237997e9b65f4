"""The core's argument names -> the config's keys: one table for every error message.

The core (``model``, ``problem``, ``solvers``, ``codegen``, ``planner``, ``loop``) raises
errors that name its own arguments (``ProblemShape.n_free must be >= 1``) and lists them in
the error's ``key``; the app, which knows the config, says which YAML key that is
(``path.waypoints must be >= 1``). ``yaml_error`` rewrites one error, ``yaml_keys`` wraps a
block that builds core objects from a config.
"""

from __future__ import annotations

import re
from contextlib import contextmanager

from nlpplan.errors import NlpplanError

# core name (as in the message and the error's ``key``) -> the config key.
YAML_KEYS = {
    # problem.base.ProblemShape (and check_orientation / check_goal_rotation)
    "ProblemShape.n_free": "path.waypoints",
    "ProblemShape.residual_form": "cost.residual",
    "ProblemShape.edge_inset": "visibility.inset",
    "ProblemShape.max_turn": "camera.max_turn",
    "ProblemShape.orientation": "camera.orientation",
    "ProblemShape.pitch": "camera.pitch",
    "ProblemShape.pitch_limits": "camera.pitch_limits",
    "ProblemShape.goal_orientation": "path.goal_orientation",
    "ProblemData.goal_rotation": "path.goal_rotation",
    "rotation_sigma": "cost.pose_prior_sigma[0]",  # MarginalProblemData
    "position_sigma": "cost.pose_prior_sigma[1]",
    # model
    "criterion": "cost.criterion",
    "criterion_p": "cost.criterion_p",
    "sigma": "camera.sigma",
    "regularization": "scene.regularization",
    # planner.options
    "CostOptions.criterion": "cost.criterion",
    "CostOptions.residual": "cost.residual",
    "VisibilityOptions.sharpness": "visibility.sharpness",
    "VisibilityOptions.gap_tol": "visibility.gap_tol",
    "VisibilityOptions.inset": "visibility.inset",
    "PoseOptions.mode": "cost.poses",
    "PoseOptions.prior_sigma": "cost.pose_prior_sigma",
    "OrientationOptions.max_turn": "camera.max_turn",
    "PlannerOptions.bound": "bound",
    # solvers.SolverOptions
    "SolverOptions.name": "solver.name",
    "SolverOptions.max_iter": "solver.max_iter",
    "SolverOptions.hessian": "solver.hessian",
    "SolverOptions.options": "solver.options",
    "SolverOptions.compiled": "solver.compiled",
    # loop
    "PointMap.pose_prior_sigma": "cost.pose_prior_sigma",
    "SessionOptions.bucket_base": "session.bucket_base",
    "SessionOptions.bucket_growth": "session.bucket_growth",
}


def yaml_message(message: str, keys) -> str:
    """``message`` with each core name of ``keys`` (and its dotted tail, as in
    ``SolverOptions.options.tau``) replaced by its config key; names the table does not
    hold stay. A name is a whole token: ``criterion_p``, ``criterion's`` and ``sigma^2``
    are not ``criterion`` or ``sigma`` (a core message uses a plain name only for the
    argument)."""
    for name in sorted(keys, key=len, reverse=True):
        if name in YAML_KEYS:
            message = re.sub(r"(?<![\w.])" + re.escape(name) + r"(?![\w'^])",
                             lambda _m, n=name: YAML_KEYS[n], message)
    return message


def yaml_error(err: NlpplanError) -> NlpplanError:
    """``err`` in the config's terms: an error of the same class whose message names the
    config keys of ``err.keys`` (``key`` set to them); ``err`` itself when it names no core
    argument the table holds."""
    keys = [k for k in err.keys if k in YAML_KEYS]
    if not keys or len(err.args) != 1 or not isinstance(err.args[0], str):
        return err
    out = type(err)(yaml_message(err.args[0], keys),
                    key=tuple(YAML_KEYS.get(k, k) for k in err.keys))
    return out


@contextmanager
def yaml_keys():
    """Re-raise an ``NlpplanError`` of the block with its message in the config's keys
    (``yaml_error``), from the original."""
    try:
        yield
    except NlpplanError as err:
        out = yaml_error(err)
        if out is err:
            raise
        raise out from err
