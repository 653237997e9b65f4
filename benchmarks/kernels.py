"""Point kernels against CasADi's generated code, per function, at N = 1000, M = 12.

The scene is ``nlpplan bench``'s simulated one (``app.bench.grid.scene_config``). Both sides
evaluate the same problem at the same perturbed straight path: CasADi's generated C
(``CompiledProblem``, the compile cache, through ``BufferedFunction``) and the point kernels
(``codegen.kernels``, through ``KernelEvaluator``), interleaved: every repetition times a
batch of calls of each side in turn; min and median over the repetitions of the time per
call. The values are checked to agree (max relative difference printed).

Times: CPU time of the calling thread (``time.thread_time``: on a shared machine the waits
for a core are not counted; wall minima printed beside).

Flops per pair (point x future camera): the kernels' floating-point operations per point
(their lane bodies, ``tanh`` counted as the 58 operations ``nlpk_tanh`` executes, plus
the drivers' sums and products; per-camera work shared by all points not counted) over
F = M - 1. CasADi's: the arithmetic instructions of the same SX Functions per point
(``tanh`` a libm call counted 1, the pose work included: it repeats it for every point).
GFLOP/s: the kernels' flops / their time. Peak: an FMA loop compiled with the kernels'
flags, and with 512-bit vectors preferred (the better of the two; ``peak_gflops``), one
core.

Run from the repository root: ``PYTHONPATH=. python benchmarks/kernels.py [N] [M]``;
recorded in benchmarks/kernels.md.
"""

from __future__ import annotations

import sys
import warnings

warnings.simplefilter("ignore", FutureWarning)

from nlpplan.app.bench.kernels import kernel_rows, markdown_table  # noqa: E402


def main(argv) -> None:
    N = int(argv[1]) if len(argv) > 1 else 1000
    M = int(argv[2]) if len(argv) > 2 else 12
    rows, info = kernel_rows(N, M, reps=int(argv[3]) if len(argv) > 3 else 15, log=print)
    print()
    print(markdown_table(rows, info))


if __name__ == "__main__":
    main(sys.argv)
