"""C code generation: compiled problems (``solver.compiled``) and the embedded export.

- ``compile_problem(problem, compiled)``: the problem's CasADi Functions generated to C,
  compiled once per shape and cached (``build``), loaded back as ``casadi.external``.
- ``export.export_planner(problem, data, options, out_dir, ...)``: a self-contained C
  planner of one problem and its data (``nlpplan codegen`` builds them from a config in
  ``nlpplan.app.export``).
"""

from nlpplan.codegen.build import BUILD_LOG, CompileError, cache_root, find_compiler
from nlpplan.codegen.compiled import CompiledProblem, compile_problem

__all__ = ["BUILD_LOG", "CompileError", "CompiledProblem", "cache_root", "compile_problem",
           "find_compiler"]
