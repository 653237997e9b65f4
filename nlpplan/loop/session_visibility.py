"""Which visibility model a session's plan uses, and the learned model's data and target
information (``session.Session.plan``; the map's evidence: ``map_evidence``).

``PlannerOptions.visibility.model: learned`` plans with the map's fitted model
(``PointMap.visibility``) once the map has one; the plan is made with the field-of-view
test, and its ``visibility_note`` says why, while the fit has too little evidence (known
and estimated poses alike; a ``cost.subset`` keeps its points' parameters). ``fov`` is
the field-of-view test
exactly: the plan is ``Planner.plan``'s on the map's data, as before the learned model.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from nlpplan.loop.map_evidence import VisibilityState
from nlpplan.model.information import look_at_information
from nlpplan.model.rig import rig_information
from nlpplan.model.visibility_model import learned_information
from nlpplan.planner import PlannerOptions


def plan_model(options: PlannerOptions, map_) -> tuple[str, str, VisibilityState | None]:
    """``(model, note, state)`` of the next plan: ``state`` the map's learned model
    (None when ``fov`` is asked for), ``model`` what the plan uses (module notes)."""
    if options.visibility.model == "fov":
        return "fov", "", None
    state = map_.visibility()
    return state.model, state.note, state


def fov_options(options: PlannerOptions) -> PlannerOptions:
    """``options`` with the field-of-view model (the fallback planner's)."""
    return dataclasses.replace(options, visibility=dataclasses.replace(options.visibility,
                                                                       model="fov"))


def visibility_data(state: VisibilityState | None) -> dict:
    """``Planner.data``'s keywords of the state's per-point parameters and globals (none
    without a state)."""
    if state is None:
        return {}
    return {"visibility_params": state.params, "visibility_globals": state.globals}


def target_information(o: PlannerOptions, X, path, rotations, interest,
                       state: VisibilityState | None = None) -> np.ndarray:
    """Hard-visibility information (N, 6) of the target's image(s) (``path[1:]``): every
    camera of the rig at the body's ``rotations``, or the planning camera at ``rotations``
    (learned; look-at ``interest`` for ``fov``, as always); with ``state`` each view
    weighted by its detection probability (the expected information)."""
    if state is None:
        if o.rig:
            return rig_information(o.rig, X, rotations[1:], path[1:], o.sigma)
        return look_at_information(o.intrinsics, X, path[1:], interest, o.up, o.sigma)
    return learned_information(o.intrinsics, X, rotations[1:], path[1:], o.sigma,
                               state.params, *state.globals, o.rig)
