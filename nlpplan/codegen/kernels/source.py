"""The C source of one shape's point kernels: lane bodies generated from the problem's own
per-point SX Functions (``problem.viewpath``), and the drivers that sum them over a
runtime number of points.

Every driver walks the points in blocks of ``NLPK_W`` lanes (a macro, default 8: one
AVX-512 register of doubles, two AVX2 ones, four SSE2/NEON ones). A block's lane inputs
are the points' ``X`` (3), ``L0`` (6) and weight ``rho`` (rows 0-9 of block ``A``) and,
with the learned visibility model, the point's 7 parameters ``vis`` (rows 10-16; ``vis``
is then read point after point as ``ParamLayout``'s slice, else unused: NULL); the last
block is filled with copies of the last point at weight 0, which add exact zeros (every
summed output carries the factor ``rho``). Shared input ``S``: ``[vec(Pf) (3F); vec(Rf)
(9F); sigma; sharpness; c (3)]``, then the learned model's ``far_coef, axis_coef``. The
drivers (``N`` a runtime argument):

- ``nlpk_cost(n, X, L0, vis, rho, S, out)``: ``out[0] = sum_i rho_i c_i``.
- ``nlpk_grad(n, X, L0, vis, rho, S, out)``: ``out = [sum rho c; sum rho dc/dz]`` (1 + 12F,
  ``z = [vec(Pf); vec(Rf)]``).
- ``nlpk_trace(n, X, L0, vis, S, t)``: per point, the measure ``c_i``.
- ``nlpk_hard(n, X, L0, vis, S, c, t)``: per point, the hard-visibility measure and trace.
- ``nlpk_jac(n, X, L0, vis, rho, S, J, n_eff, r, Jr, ldj)``: the points' residuals
  ``r_i = sqrt(rho_i c_i / n_eff)`` and Jacobian rows ``f_i dc_i/dz J`` (``J`` the dense
  pose Jacobian, 12F x NX column-major; rows i of ``Jr``, leading dimension ``ldj``).
- ``nlpk_gn(n, X, L0, vis, rho, S, J, n_eff, H)``: ``sum_i (Jr_i)^T Jr_i`` (NX x NX).
- ``nlpk_normal(n, X, L0, vis, rho, S, J, n_eff, out)``: ``[|r|^2; Jr^T r; Jr^T Jr]`` of
  the points' rows (1 + NX + NX^2): LM's normal equations in one pass.
- ``nlpk_hess(n, X, L0, vis, rho, S, C, Ssum)``: ``sum_i rho_i T_i H_i T_i^T`` (NX x NX) and
  ``sum_i rho_i S_ij`` (3 x 3 per free camera) of ``viewpath._uncertainty_hessian``.

All return 0.
"""

from __future__ import annotations

from dataclasses import dataclass

from nlpplan.codegen.kernels.emit import Body, Port, lane_body
from nlpplan.errors import ConfigError
from nlpplan.model.visibility_model import GLOBAL_PARAMS, N_POINT_PARAMS
from nlpplan.problem.base import ProblemShape
from nlpplan.problem.poses import future_poses as _future_poses
from nlpplan.problem.terms.known_poses import _point_curvature, _point_functions, _view_curvature

# Rows of the point block A (the learned model's point parameters last, where it has them).
ROW_X, ROW_L0, ROW_RHO, ROW_VIS, A_ROWS = 0, 3, 9, 10, 10

PRELUDE = r"""
#include <math.h>
#include <stdint.h>
#include <string.h>
#ifndef NLPK_W
#define NLPK_W 8
#endif
#define NLPK_SIMD _Pragma("omp simd")
#if defined(__GNUC__)
#define NLPK_INLINE static inline __attribute__((always_inline))
#else
#define NLPK_INLINE static inline
#endif

/* tanh without branches (the lane loops vectorize): Cephes' rational form below 0.625,
   1 - 2 / (exp(2|x|) + 1) above it, one division for both; exp(y) = 2^k exp(r),
   |r| <= ln(2)/2, by its Taylor polynomial of degree 13 (truncation below 1e-17), 2^k
   built in the exponent bits (k <= 58: |x| is clamped at 20, where tanh is 1 in double).
   Always inlined: a call in a lane loop would keep it from vectorizing. */
NLPK_INLINE double nlpk_tanh(double x)
{
    const double a = fabs(x);
    const double z = x * x;
    const double ps = (-9.64399179425052238628e-1 * z - 9.92877231001918586564e1) * z
                      - 1.61468768441708447952e3;
    const double qs = ((z + 1.12811678491632931402e2) * z + 2.23548839060100448583e3) * z
                      + 4.84406305325125486048e3;
    const double y = 2.0 * (a < 20.0 ? a : 20.0);
    const double t = y * 1.4426950408889634074 + 6755399441055744.0;
    const double k = t - 6755399441055744.0;
    const double r = (y - k * 6.93145751953125e-1) - k * 1.42860682030941723212e-6;
    double e = 1.0 / 6227020800.0;
    e = e * r + 1.0 / 479001600.0;
    e = e * r + 1.0 / 39916800.0;
    e = e * r + 1.0 / 3628800.0;
    e = e * r + 1.0 / 362880.0;
    e = e * r + 1.0 / 40320.0;
    e = e * r + 1.0 / 5040.0;
    e = e * r + 1.0 / 720.0;
    e = e * r + 1.0 / 120.0;
    e = e * r + 1.0 / 24.0;
    e = e * r + 1.0 / 6.0;
    e = e * r + 0.5;
    e = e * r + 1.0;
    e = e * r + 1.0;
    uint64_t bits;
    memcpy(&bits, &t, sizeof bits);
    bits = (bits << 52) + ((uint64_t)1023 << 52);
    double s;
    memcpy(&s, &bits, sizeof s);
    e *= s;
    const int small = a < 0.625;
    const double d = (small ? x * z * ps : 2.0) / (small ? qs : e + 1.0);
    const double big = 1.0 - d;
    return small ? x + d : (x < 0 ? -big : big);
}

/* log without branches or calls (the lane loops vectorize; the learned visibility model's
   log distance): x = 2^k m, m in [sqrt(2)/2, sqrt(2)) (the bits of x shifted by those of
   sqrt(2)/2, musl's reduction), log m = 2 atanh(s) with s = (m - 1) / (m + 1), |s| <=
   0.1716, by its odd series to s^23 (truncation below 1e-18 relative), k ln 2 in two
   parts; subnormals scaled by 2^54 first; 0, negatives, inf and NaN as libm's (selects).
   k is built in double from the exponent bits (no integer conversion). Always inlined. */
NLPK_INLINE double nlpk_log(double x)
{
    const int sub = x < 2.2250738585072014e-308;
    const double y = sub ? x * 18014398509481984.0 : x;
    uint64_t bits;
    memcpy(&bits, &y, sizeof bits);
    const uint64_t ix = bits + (0x3ff0000000000000ULL - 0x3fe6a09e667f3bcdULL);
    const uint64_t mb = (ix & 0x000fffffffffffffULL) + 0x3fe6a09e667f3bcdULL;
    const uint64_t kb = (ix >> 52) | 0x4330000000000000ULL;
    double m, kd;
    memcpy(&m, &mb, sizeof m);
    memcpy(&kd, &kb, sizeof kd);
    const double k = kd - 4503599627370496.0 - 1023.0 - (sub ? 54.0 : 0.0);
    const double f = m - 1.0;
    const double t = f / (2.0 + f);
    const double z = t * t;
    double q = 1.0 / 23;
    q = q * z + 1.0 / 21;
    q = q * z + 1.0 / 19;
    q = q * z + 1.0 / 17;
    q = q * z + 1.0 / 15;
    q = q * z + 1.0 / 13;
    q = q * z + 1.0 / 11;
    q = q * z + 1.0 / 9;
    q = q * z + 1.0 / 7;
    q = q * z + 1.0 / 5;
    q = q * z + 1.0 / 3;
    const double r = k * 6.93147180369123816490e-01
                     + (k * 1.90821492927058770002e-10 + (f - t * (f - 2.0 * z * q)));
    return x > 0 ? (x < INFINITY ? r : x) : (x == 0 ? -INFINITY : NAN);
}


static double nlpk_lanesum(const double* v)
{
    double s = 0.0;
    for (int l = 0; l < NLPK_W; ++l) s += v[l];
    return s;
}
"""


@dataclass
class KernelSource:
    """The C text of a shape's kernels and what the benchmark records count: flops per
    point (lane work of each driver's bodies; shared work per block counted apart),
    divisions per point, and whether every body vectorizes."""

    code: str
    bodies: dict[str, Body]
    n_future: int
    n_free: int
    n_variables: int

    def flops_per_point(self, driver: str) -> int:
        """Floating-point operations per point of ``driver`` (its bodies' lane work plus the
        driver's own sums and products)."""
        b, F, K, nx = self.bodies, self.n_future, self.n_free, self.n_variables
        if driver == "cost":
            return b["body_trace"].flops_lane + 2
        if driver == "grad":
            return b["body_grad"].flops_lane + 1 + 12 * F
        if driver == "jac":
            return b["body_grad"].flops_lane + 2 * 36 * K + 8
        if driver == "gn":
            return self.flops_per_point("jac") + nx * (nx + 1)
        if driver == "hess":
            views = K * (b["body_view"].flops_lane + 18)
            return b["body_curv"].flops_lane + views + 12 * (nx * (nx + 1) // 2) + 9 * K
        raise KeyError(driver)

    def divisions_per_point(self, driver: str) -> int:
        b, K = self.bodies, self.n_free
        if driver == "hess":
            return b["body_curv"].divisions_lane + K * b["body_view"].divisions_lane
        name = "body_trace" if driver == "cost" else "body_grad"
        return b[name].divisions_lane + (2 if driver in ("jac", "gn") else 0)


def check_supported(shape: ProblemShape) -> None:
    """``ConfigError`` unless the kernels cover ``shape``: look-at cameras without the
    turning term (the orientation variables and the turning cost have no kernels), either
    visibility model."""
    if shape.orientation != "look-at" or shape.turning:
        raise ConfigError("point kernels cover ProblemShape.orientation look-at without the "
                          f"turning cost; got orientation {shape.orientation!r}, turning "
                          f"{shape.turning}: use SolverOptions.compiled (the CasADi code)",
                          key=("ProblemShape.orientation", "SolverOptions.compiled"))


def _detect_ports(learned: bool, first_global: int) -> list[Port]:
    """The learned model's inputs (the per-point functions' last): the point's parameters in
    the lane block, the two globals from entry ``first_global`` of the shared vector."""
    if not learned:
        return []
    return [Port("A", ROW_VIS), Port("S", first_global), Port("S", first_global + 1)]


def _point_ports(F: int, with_rho: bool, learned: bool):
    ports = [Port("A", ROW_X), Port("A", ROW_L0), Port("S", 0), Port("S", 3 * F),
             Port("S", 12 * F), Port("S", 12 * F + 1)]
    return ports + ([Port("A", ROW_RHO)] if with_rho else []) \
        + _detect_ports(learned, 12 * F + 5)


def _bodies(shape: ProblemShape) -> dict[str, Body]:
    F, lr = shape.n_future, shape.learned
    trace, grad = _point_functions(shape)
    hard, _ = _point_functions(shape, hard=True)
    out = {
        "body_trace": lane_body(trace, "body_trace", _point_ports(F, False, lr),
                                [Port("O", 0)], ["A", "O"]),
        "body_grad": lane_body(grad, "body_grad", _point_ports(F, True, lr),
                               [Port("O", 0), Port("O", 1)], ["A", "O"]),
        "body_hard": lane_body(hard, "body_hard", _point_ports(F, False, lr),
                               [Port("O", 0), Port("O", 1)], ["A", "O"]),
        "body_curv": lane_body(_point_curvature(shape), "body_curv", _point_ports(F, False, lr),
                               [Port("O", 0), Port("O", 6)], ["A", "O"]),
        # (X, P, c, sigma, sharpness, G, H[, vis, far_coef, axis_coef]): shared [P; c;
        # sigma; sharpness[; far_coef; axis_coef]] per camera
        "body_view": lane_body(_view_curvature(shape), "body_view",
                               [Port("A", ROW_X), Port("S", 0), Port("S", 3), Port("S", 6),
                                Port("S", 7), Port("B", 0), Port("B", 6)]
                               + _detect_ports(lr, 8),
                               [Port("O", 0), Port("O", 18), Port("O", 36)], ["A", "B", "O"]),
    }
    return out


def _chain(shape: ProblemShape) -> str:
    """``Ab[c] = f * sum_r J[c, r] dc/dz_r`` over the structural nonzeros of the pose
    Jacobian (the dense ``J`` indexed by them), for one block."""
    sp = _future_poses(shape).sparsity_out(2)
    rows_of = sp.get_col()  # column index of each nonzero
    rows = sp.row()
    nrow = sp.size1()
    terms: dict[int, list[str]] = {c: [] for c in range(sp.size2())}
    for r, c in zip(rows, rows_of, strict=True):
        terms[c].append(f"J[{c * nrow + r}] * O[{1 + r}*NLPK_W + l]")
    lines = [f"Ab[{c}*NLPK_W + l] = f * ({' + '.join(t) if t else '0.0'});"
             for c, t in terms.items()]
    inner = "\n        ".join(lines)
    return ("static void nlpk_chain(const double* restrict O, const double* restrict J,\n"
            "                       const double* restrict fac, double* restrict Ab)\n{\n"
            f"    NLPK_SIMD\n    for (int l = 0; l < NLPK_W; ++l) {{\n"
            f"        const double f = fac[l];\n        {inner}\n    }}\n}}\n")


# The drivers (module notes), after the shape's NLPK_F, NLPK_K, NLPK_NX, NLPK_NZ.
DRIVERS = r"""
/* A block of points: rows X (3), L0 (6), rho (1), then the learned model's point
   parameters vis (NLPK_NV: 7, or none); lanes past n copy the last point with weight 0. */
static void nlpk_load(int n, int base, const double* X, const double* L0, const double* vis,
                      const double* rho, double* A)
{
    for (int l = 0; l < NLPK_W; ++l) {
        const int i = base + l < n ? base + l : n - 1;
        for (int k = 0; k < 3; ++k) A[k * NLPK_W + l] = X[3 * i + k];
        for (int k = 0; k < 6; ++k) A[(3 + k) * NLPK_W + l] = L0[6 * i + k];
        A[9 * NLPK_W + l] = base + l < n ? (rho ? rho[i] : 1.0) : 0.0;
        for (int k = 0; k < NLPK_NV; ++k) A[(10 + k) * NLPK_W + l] = vis[(long)NLPK_NV * i + k];
    }
}
int nlpk_cost(int n, const double* X, const double* L0, const double* vis,
              const double* rho, const double* S, double* out)
{
    double A[NLPK_AROWS * NLPK_W], O[NLPK_W], acc[NLPK_W] = {0};
    for (int base = 0; base < n; base += NLPK_W) {
        nlpk_load(n, base, X, L0, vis, rho, A);
        body_trace(A, O, S);
        for (int l = 0; l < NLPK_W; ++l) acc[l] += A[9 * NLPK_W + l] * O[l];
    }
    out[0] = nlpk_lanesum(acc);
    return 0;
}

int nlpk_grad(int n, const double* X, const double* L0, const double* vis,
              const double* rho, const double* S, double* out)
{
    double A[NLPK_AROWS * NLPK_W], O[(1 + NLPK_NZ) * NLPK_W], acc[(1 + NLPK_NZ) * NLPK_W];
    memset(acc, 0, sizeof acc);
    for (int base = 0; base < n; base += NLPK_W) {
        nlpk_load(n, base, X, L0, vis, rho, A);
        body_grad(A, O, S);
        for (int k = 0; k < (1 + NLPK_NZ) * NLPK_W; ++k) acc[k] += O[k];
    }
    for (int k = 0; k < 1 + NLPK_NZ; ++k) out[k] = nlpk_lanesum(acc + k * NLPK_W);
    return 0;
}

int nlpk_trace(int n, const double* X, const double* L0, const double* vis, const double* S,
               double* t)
{
    double A[NLPK_AROWS * NLPK_W], O[NLPK_W];
    for (int base = 0; base < n; base += NLPK_W) {
        nlpk_load(n, base, X, L0, vis, 0, A);
        body_trace(A, O, S);
        for (int l = 0; l < NLPK_W && base + l < n; ++l) t[base + l] = O[l];
    }
    return 0;
}

int nlpk_hard(int n, const double* X, const double* L0, const double* vis, const double* S,
              double* c, double* t)
{
    double A[NLPK_AROWS * NLPK_W], O[2 * NLPK_W];
    for (int base = 0; base < n; base += NLPK_W) {
        nlpk_load(n, base, X, L0, vis, 0, A);
        body_hard(A, O, S);
        for (int l = 0; l < NLPK_W && base + l < n; ++l) {
            c[base + l] = O[l];
            t[base + l] = O[NLPK_W + l];
        }
    }
    return 0;
}

/* The Jacobian rows of one block: Ab = f_i dc_i/dz J with f_i = rho_i / (2 sqrt(n_eff rho_i
   c_i)) (0 for rho_i = 0), and the residuals r_i = sqrt(rho_i c_i / n_eff). */
static void nlpk_rows(int n, int base, const double* X, const double* L0,
                      const double* vis, const double* rho, const double* S,
                      const double* J, double n_eff, double* A, double* O, double* r, double* Ab)
{
    double fac[NLPK_W];
    nlpk_load(n, base, X, L0, vis, 0, A);
    body_grad(A, O, S);
    for (int l = 0; l < NLPK_W; ++l) {
        const int i = base + l < n ? base + l : n - 1;
        const double w = base + l < n ? rho[i] : 0.0;
        const double rt = w * O[l];
        r[l] = sqrt(rt / n_eff);
        fac[l] = w > 0 ? 0.5 * w / sqrt(n_eff * rt) : 0.0;
    }
    nlpk_chain(O, J, fac, Ab);
}

int nlpk_jac(int n, const double* X, const double* L0, const double* vis,
             const double* rho, const double* S, const double* J, double n_eff, double* r,
             double* Jr, int ldj)
{
    double A[NLPK_AROWS * NLPK_W], O[(1 + NLPK_NZ) * NLPK_W], rb[NLPK_W], Ab[NLPK_NX * NLPK_W];
    for (int base = 0; base < n; base += NLPK_W) {
        nlpk_rows(n, base, X, L0, vis, rho, S, J, n_eff, A, O, rb, Ab);
        for (int l = 0; l < NLPK_W && base + l < n; ++l) {
            r[base + l] = rb[l];
            for (int c = 0; c < NLPK_NX; ++c) Jr[(long)c * ldj + base + l] = Ab[c * NLPK_W + l];
        }
    }
    return 0;
}

static void nlpk_unpack_sym(const double* acc, double* H)
{
    int k = 0;
    for (int p = 0; p < NLPK_NX; ++p)
        for (int q = p; q < NLPK_NX; ++q, ++k) {
            const double v = nlpk_lanesum(acc + k * NLPK_W);
            H[p * NLPK_NX + q] = v;
            H[q * NLPK_NX + p] = v;
        }
}

int nlpk_gn(int n, const double* X, const double* L0, const double* vis, const double* rho,
            const double* S, const double* J, double n_eff, double* H)
{
    double A[NLPK_AROWS * NLPK_W], O[(1 + NLPK_NZ) * NLPK_W], rb[NLPK_W], Ab[NLPK_NX * NLPK_W];
    double acc[NLPK_NT * NLPK_W];
    memset(acc, 0, sizeof acc);
    for (int base = 0; base < n; base += NLPK_W) {
        nlpk_rows(n, base, X, L0, vis, rho, S, J, n_eff, A, O, rb, Ab);
        int k = 0;
        for (int p = 0; p < NLPK_NX; ++p)
            for (int q = p; q < NLPK_NX; ++q, ++k) {
                NLPK_SIMD
                for (int l = 0; l < NLPK_W; ++l)
                    acc[k * NLPK_W + l] += Ab[p * NLPK_W + l] * Ab[q * NLPK_W + l];
            }
    }
    nlpk_unpack_sym(acc, H);
    return 0;
}

int nlpk_normal(int n, const double* X, const double* L0, const double* vis,
                const double* rho, const double* S, const double* J, double n_eff,
                double* out)
{
    double A[NLPK_AROWS * NLPK_W], O[(1 + NLPK_NZ) * NLPK_W], rb[NLPK_W], Ab[NLPK_NX * NLPK_W];
    double acc[NLPK_NT * NLPK_W], accg[NLPK_NX * NLPK_W], accc[NLPK_W];
    memset(acc, 0, sizeof acc);
    memset(accg, 0, sizeof accg);
    memset(accc, 0, sizeof accc);
    for (int base = 0; base < n; base += NLPK_W) {
        nlpk_rows(n, base, X, L0, vis, rho, S, J, n_eff, A, O, rb, Ab);
        for (int l = 0; l < NLPK_W; ++l) accc[l] += rb[l] * rb[l];
        for (int p = 0; p < NLPK_NX; ++p) {
            NLPK_SIMD
            for (int l = 0; l < NLPK_W; ++l) accg[p * NLPK_W + l] += Ab[p * NLPK_W + l] * rb[l];
        }
        int k = 0;
        for (int p = 0; p < NLPK_NX; ++p)
            for (int q = p; q < NLPK_NX; ++q, ++k) {
                NLPK_SIMD
                for (int l = 0; l < NLPK_W; ++l)
                    acc[k * NLPK_W + l] += Ab[p * NLPK_W + l] * Ab[q * NLPK_W + l];
            }
    }
    out[0] = nlpk_lanesum(accc);
    for (int p = 0; p < NLPK_NX; ++p) out[1 + p] = nlpk_lanesum(accg + p * NLPK_W);
    nlpk_unpack_sym(acc, out + 1 + NLPK_NX);
    return 0;
}

/* Row q of rho (H a)^T in the view outputs V of a block. */
#define NLPK_TH(q) (V + ((q) / 3) * 45 * NLPK_W + (18 + (q) % 3) * NLPK_W)

int nlpk_hess(int n, const double* X, const double* L0, const double* vis,
              const double* rho, const double* S, double* C, double* Ssum)
{
    double A[NLPK_AROWS * NLPK_W], GH[42 * NLPK_W], Sj[8 + NLPK_NG];
    double V[NLPK_K * 45 * NLPK_W], acc[NLPK_NT * NLPK_W], accS[NLPK_K * 9 * NLPK_W];
    memset(acc, 0, sizeof acc);
    memset(accS, 0, sizeof accS);
    for (int k = 0; k < 3; ++k) Sj[3 + k] = S[12 * NLPK_F + 2 + k];
    Sj[6] = S[12 * NLPK_F];
    Sj[7] = S[12 * NLPK_F + 1];
    for (int k = 0; k < NLPK_NG; ++k) Sj[8 + k] = S[12 * NLPK_F + 5 + k];
    for (int base = 0; base < n; base += NLPK_W) {
        nlpk_load(n, base, X, L0, vis, rho, A);
        const double* w = A + 9 * NLPK_W;
        body_curv(A, GH, S);
        for (int j = 0; j < NLPK_K; ++j) {
            double* Vj = V + j * 45 * NLPK_W;
            for (int k = 0; k < 3; ++k) Sj[k] = S[3 * j + k];
            body_view(A, GH, Vj, Sj);
            for (int k = 18; k < 45; ++k) {  /* rho (H a)^T and rho S */
                NLPK_SIMD
                for (int l = 0; l < NLPK_W; ++l) Vj[k * NLPK_W + l] *= w[l];
            }
            for (int k = 0; k < 9; ++k) {
                NLPK_SIMD
                for (int l = 0; l < NLPK_W; ++l)
                    accS[(j * 9 + k) * NLPK_W + l] += Vj[(36 + k) * NLPK_W + l];
            }
        }
        /* T row p = (camera p / 3, entry p % 3) of a^T (3 x 6, column-major: (a, m) at
           m * 3 + a); Th the same rows of rho (H a)^T */
        int k = 0;
        for (int p = 0; p < NLPK_NX; ++p) {
            const double* T = V + (p / 3) * 45 * NLPK_W + (p % 3) * NLPK_W;
            int q = p;
            /* four entries at a time: four independent FMA chains (one chain of six waits
               on the FMA latency) */
            for (; q + 4 <= NLPK_NX; q += 4, k += 4) {
                const double *U0 = NLPK_TH(q), *U1 = NLPK_TH(q + 1), *U2 = NLPK_TH(q + 2),
                             *U3 = NLPK_TH(q + 3);
                NLPK_SIMD
                for (int l = 0; l < NLPK_W; ++l) {
                    double s0 = 0.0, s1 = 0.0, s2 = 0.0, s3 = 0.0;
                    for (int m = 0; m < 6; ++m) {
                        const double t = T[3 * m * NLPK_W + l];
                        s0 += t * U0[3 * m * NLPK_W + l];
                        s1 += t * U1[3 * m * NLPK_W + l];
                        s2 += t * U2[3 * m * NLPK_W + l];
                        s3 += t * U3[3 * m * NLPK_W + l];
                    }
                    acc[k * NLPK_W + l] += s0;
                    acc[(k + 1) * NLPK_W + l] += s1;
                    acc[(k + 2) * NLPK_W + l] += s2;
                    acc[(k + 3) * NLPK_W + l] += s3;
                }
            }
            for (; q < NLPK_NX; ++q, ++k) {
                const double* U = NLPK_TH(q);
                NLPK_SIMD
                for (int l = 0; l < NLPK_W; ++l) {
                    double s = 0.0;
                    for (int m = 0; m < 6; ++m)
                        s += T[3 * m * NLPK_W + l] * U[3 * m * NLPK_W + l];
                    acc[k * NLPK_W + l] += s;
                }
            }
        }
    }
    nlpk_unpack_sym(acc, C);
    for (int k = 0; k < NLPK_K * 9; ++k) Ssum[k] = nlpk_lanesum(accS + k * NLPK_W);
    return 0;
}
"""


def _drivers(F: int, K: int, nx: int, learned: bool) -> str:
    nv = N_POINT_PARAMS if learned else 0
    return (f"#define NLPK_F {F}\n#define NLPK_K {K}\n#define NLPK_NX {nx}\n"
            f"#define NLPK_NZ {12 * F}\n#define NLPK_NT (NLPK_NX * (NLPK_NX + 1) / 2)\n"
            f"#define NLPK_NV {nv}\n#define NLPK_NG {len(GLOBAL_PARAMS) if learned else 0}\n"
            f"#define NLPK_AROWS {A_ROWS + nv}\n" + DRIVERS)


def kernel_source(shape: ProblemShape) -> KernelSource:
    """The kernels of ``shape`` (any point count: ``shape.n_points`` is not used)."""
    check_supported(shape)
    K, F, nx = shape.n_free, shape.n_future, shape.n_variables
    bodies = _bodies(shape)
    parts = [PRELUDE] + [b.code for b in bodies.values()] + [_chain(shape),
                                                             _drivers(F, K, nx, shape.learned)]
    return KernelSource("\n".join(parts), bodies, F, K, nx)

