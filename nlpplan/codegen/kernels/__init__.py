"""Point kernels: C generated from the problem's per-point SX Functions, evaluating many
points per instruction (structure of arrays, vectorized lane loops), with the point count a
runtime argument.

- ``emit.lane_body``: one SX Function as a C lane body.
- ``source.kernel_source(shape)``: the bodies and the drivers that sum over the points.
- ``library.KernelLibrary``: compiled once per shape (the compile cache), called by ctypes.
- ``problem.PointKernels(shape, compiler).problem(n_points)``: a ``KernelProblem``
  implementing the ``Problem`` protocol, for every solver.
"""
