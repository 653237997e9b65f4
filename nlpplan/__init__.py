"""nlpplan: optimal view path planning for visual SLAM (continuous NLP in CasADi).

The public API is importable from here; names resolve lazily so that ``import nlpplan``
stays cheap and the package's layers keep their one-way imports.
"""

from __future__ import annotations

import importlib

from nlpplan._version import __version__

# public name -> module that defines it
_API = {
    "Planner": "nlpplan.planner",
    "PlannerOptions": "nlpplan.planner",
    "planner_options": "nlpplan.app.options",
    "receding_options": "nlpplan.app.options",
    "RecedingOptions": "nlpplan.loop.receding",
    "RecedingHorizon": "nlpplan.loop.receding",
    "run_receding": "nlpplan.loop.receding",
    "Session": "nlpplan.loop.session",
    "SessionOptions": "nlpplan.loop.session",
    "Plan": "nlpplan.loop.session",
    "MapOptions": "nlpplan.loop.session_map",
    "session_options": "nlpplan.app.options",
    "session_from_config": "nlpplan.app.options",
    "ImageSource": "nlpplan.loop.sources",
    "SimulatedImages": "nlpplan.loop.sources",
    "simulated_scene": "nlpplan.scenes.simulated",
    "file_scene": "nlpplan.scenes.files",
    "colmap_scene": "nlpplan.scenes.colmap",
    "read_model": "nlpplan.scenes.colmap_reader",
    "SolverOptions": "nlpplan.solvers",
    "load_config": "nlpplan.app.config",
    "config_from_dict": "nlpplan.app.config",
    "run": "nlpplan.app.experiment",
    "build_scene": "nlpplan.app.scene",
    "Scene": "nlpplan.scenes.scene",
    "SolveResult": "nlpplan.solvers",
    "SolveStatus": "nlpplan.solvers",
    "make_solver": "nlpplan.solvers",
    "ViewPathProblem": "nlpplan.problem",
    "ProblemData": "nlpplan.problem",
    "ProblemShape": "nlpplan.problem",
    "Intrinsics": "nlpplan.model.camera",
    "NlpplanError": "nlpplan.errors",
    "ConfigError": "nlpplan.errors",
}

# public namespace -> module: ``nlpplan.sessions.from_colmap(...)``
_MODULES = {"sessions": "nlpplan.loop.sessions"}

__all__ = ["__version__", *_API, *_MODULES]


def __getattr__(name: str):
    if name in _API:
        value = getattr(importlib.import_module(_API[name]), name)
    elif name in _MODULES:
        value = importlib.import_module(_MODULES[name])
    else:
        raise AttributeError(f"module 'nlpplan' has no attribute {name!r}")
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *__all__})
