"""Speed proxy of the learned visibility model before its problem integration: the smooth
A-optimal uncertainty ``U = sum_i trace((L0_i + sum_k w_ik [p_ik] J_ik^T J_ik / s^2)^-1)``
of K look-at cameras and its gradient, N points, as one CasADi SX Function, with the
field-of-view weight alone and with ``p`` times it. Ratios of the median of repeated
evaluations, side by side in one run (absolute times inflated by the shared machine).

Run from the repository root: python benchmarks/visibility_speed.py [N] [K]
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import casadi as ca
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from nlpplan.model.camera import Intrinsics, look_at, project  # noqa: E402
from nlpplan.model.information import (  # noqa: E402
    SYM3,
    sharpness_from_edge,
    trace_inv_sym3,
    visibility_weight,
)
from nlpplan.model.visibility_model import detection_probability  # noqa: E402


def build(n: int, k: int, learned: bool, rng) -> tuple[ca.Function, np.ndarray]:
    intr = Intrinsics(500.0, 500.0, 320.0, 240.0, 640.0, 480.0)
    s = sharpness_from_edge(intr, 0.05)
    X = rng.normal(size=(n, 3)) * [2, 0.5, 1] + [0, 4, 0]
    prm = np.column_stack([np.tile([0, -1.0, 0], (n, 1)), np.full(n, 1.0), np.full(n, 2.0),
                           np.full(n, 1.4), np.full(n, 1.0)])
    W = ca.SX.sym("W", 3, k)
    up, c = ca.DM([0, 0, 1]), ca.DM([0, 4, 0])
    U = 0
    for i in range(n):
        L = [1.0, 0, 0, 1.0, 0, 1.0]
        for j in range(k):
            R = look_at(W[:, j], c, up)
            uv, depth, cos = project(intr, R, W[:, j], ca.DM(X[i]))
            Xs = ca.SX.sym("x", 3)
            uvs, _, _ = project(intr, R, W[:, j], Xs)
            J = ca.substitute(ca.jacobian(uvs, Xs), Xs, ca.DM(X[i]))
            w = visibility_weight(intr, uv, depth, cos, s, 0.5)
            if learned:
                w = w * detection_probability(ca.DM(X[i]), W[:, j], R, ca.DM(prm[i]), 0.3, 0.5)
            A = ca.mtimes(J.T, J) * w
            L = [L[m] + A[a, b] for m, (a, b) in enumerate(SYM3)]
        U = U + trace_inv_sym3(*L)
    x = ca.vec(W)
    f = ca.Function("f", [x], [U, ca.gradient(U, x)])
    x0 = np.column_stack([np.linspace(-2, 2, k), np.zeros(k), np.zeros(k)]).T.ravel(order="F")
    return f, x0


def main(argv) -> None:
    n = int(argv[0]) if argv else 1000
    k = int(argv[1]) if len(argv) > 1 else 10
    funcs = {name: build(n, k, name == "learned", np.random.default_rng(0))
             for name in ("fov", "learned")}
    times = {name: [] for name in funcs}
    for _ in range(30):  # interleaved, so that a change of the machine's load hits both
        for name, (f, x0) in funcs.items():
            a = time.perf_counter()
            f(x0)
            times[name].append(time.perf_counter() - a)
    print(f"N = {n}, K = {k}: U and its gradient (SX Function, virtual machine), 30 "
          "interleaved evaluations each")
    print("| model | median [ms] | min [ms] |")
    print("|---|---|---|")
    for name, t in times.items():
        print(f"| {name} | {np.median(t) * 1e3:.2f} | {np.min(t) * 1e3:.2f} |")
    ratio = {f: getattr(np, f)(times["learned"]) / getattr(np, f)(times["fov"])
             for f in ("median", "min")}
    print(f"\nlearned / fov: median {ratio['median']:.2f}, min {ratio['min']:.2f}")


if __name__ == "__main__":
    main(sys.argv[1:])
