"""C lane bodies from CasADi SX Functions: one point per SIMD lane, structure of arrays.

``lane_body`` walks the algorithm of an SX Function (its instructions, in CasADi's own order)
and writes a C function that evaluates it for ``NLPK_W`` points at once: every input is
either a *lane* input (one value per point, read from a block ``[row][NLPK_W]``) or a
*shared* one (the same for every point: camera poses, sigma, sharpness). The algorithm is
renamed to single assignments so that

- values that depend on shared inputs and constants only are computed once per block, before
  the lane loop (the look-at pose of a camera and its derivatives, ``1 / sigma^2``);
- a denominator used more than once (or a shared one) is inverted once and the divisions
  become products (``x / z``, ``y / z``, ``x / z^2``, ... share ``1 / z``);
- ``tanh`` is ``nlpk_tanh`` and ``log`` ``nlpk_log`` (kernel source), branch-free so the
  loop vectorizes;
- common subexpressions are merged first (``casadi.cse``).

The lane loop carries ``#pragma omp simd``; it needs no instruction set and compiles
everywhere, the compiler choosing the vector width at build time.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca

from nlpplan.errors import ConfigError

_BINARY = {ca.OP_ADD: "({0} + {1})", ca.OP_SUB: "({0} - {1})", ca.OP_MUL: "({0} * {1})",
           ca.OP_DIV: "({0} / {1})", ca.OP_FMAX: "({0} > {1} ? {0} : {1})",
           ca.OP_FMIN: "({0} < {1} ? {0} : {1})", ca.OP_LT: "(double)({0} < {1})",
           ca.OP_LE: "(double)({0} <= {1})", ca.OP_EQ: "(double)({0} == {1})",
           ca.OP_NE: "(double)({0} != {1})", ca.OP_AND: "(double)({0} != 0 && {1} != 0)",
           ca.OP_OR: "(double)({0} != 0 || {1} != 0)",
           ca.OP_IF_ELSE_ZERO: "({0} != 0 ? {1} : 0.0)", ca.OP_POW: "pow({0}, {1})",
           ca.OP_CONSTPOW: "pow({0}, {1})", ca.OP_ATAN2: "atan2({0}, {1})",
           ca.OP_COPYSIGN: "copysign({0}, {1})"}
_UNARY = {ca.OP_NEG: "(-{0})", ca.OP_SQ: "({0} * {0})", ca.OP_TWICE: "(2.0 * {0})",
          ca.OP_INV: "(1.0 / {0})", ca.OP_SQRT: "sqrt({0})", ca.OP_FABS: "fabs({0})",
          ca.OP_TANH: "nlpk_tanh({0})", ca.OP_EXP: "exp({0})", ca.OP_LOG: "nlpk_log({0})",
          ca.OP_NOT: "(double)({0} == 0)", ca.OP_SIN: "sin({0})", ca.OP_COS: "cos({0})",
          ca.OP_TAN: "tan({0})", ca.OP_ATAN: "atan({0})", ca.OP_ASIN: "asin({0})",
          ca.OP_ACOS: "acos({0})", ca.OP_FLOOR: "floor({0})", ca.OP_CEIL: "ceil({0})",
          ca.OP_SIGN: "(({0} > 0) - ({0} < 0))", ca.OP_ASSIGN: "{0}"}
# Floating-point operations each op costs (for the flop counts of the benchmark records):
# arithmetic, comparisons and selections 1, tanh and log what nlpk_tanh and nlpk_log
# execute.
TANH_FLOPS = 58
LOG_FLOPS = 40
_FLOPS = {ca.OP_TANH: TANH_FLOPS, ca.OP_LOG: LOG_FLOPS, ca.OP_ASSIGN: 0}
# Ops that only vectorize through a vector math library: a body using them still compiles
# and is exact, its loop runs one lane at a time.
SCALAR_OPS = {ca.OP_POW, ca.OP_CONSTPOW, ca.OP_ATAN2, ca.OP_EXP, ca.OP_SIN,
              ca.OP_COS, ca.OP_TAN, ca.OP_ATAN, ca.OP_ASIN, ca.OP_ACOS}


@dataclass(frozen=True)
class Port:
    """Where one input of the SX Function comes from, or one output goes: ``block`` the
    pointer's name in the C body (``"S"`` for shared inputs), ``row`` the first row
    (lane blocks: rows of ``NLPK_W`` doubles; shared: the first entry)."""

    block: str
    row: int

    @property
    def shared(self) -> bool:
        return self.block == "S"


@dataclass
class Body:
    """A generated lane body: its C text, the flops per lane (varying values) and per block
    (shared ones), divisions per lane, and whether every op vectorizes."""

    name: str
    code: str
    flops_lane: int
    flops_shared: int
    divisions_lane: int
    vector: bool


def _literal(value: float) -> str:
    if value != value or value in (float("inf"), float("-inf")):
        return {"inf": "(1.0/0.0)", "-inf": "(-1.0/0.0)"}.get(str(value), "(0.0/0.0)")
    return repr(float(value))


def lane_body(f: ca.Function, name: str, inputs: list[Port], outputs: list[Port],
              blocks: list[str]) -> Body:
    """C function ``static void name(blocks..., const double* S)`` evaluating the SX
    Function ``f`` on ``NLPK_W`` lanes (see the module notes).

    Parameters
    ----------
    f : SX Function (dense inputs and outputs).
    name : name of the C function.
    inputs, outputs : one ``Port`` per input / output of ``f`` (in order); a dense
        input of ``n`` entries occupies rows ``row .. row + n - 1``.
    blocks : names of the lane-block pointers, in the C function's argument order (the
        output blocks among them; ``S`` comes last).
    """
    if not f.is_a("SXFunction"):
        raise ConfigError(f"kernel body {name}: {f.name()} is not an SX Function")
    for i in range(f.n_in()):
        if not f.sparsity_in(i).is_dense():
            raise ConfigError(f"kernel body {name}: input {i} of {f.name()} is sparse")
    sx_in = f.sx_in()
    # common subexpressions of the outputs merged (a fifth of the view curvature's ops:
    # its Jacobian and Hessian repeat each other's terms); the same values, bitwise
    f = ca.Function(f.name(), sx_in, ca.cse([ca.densify(o) for o in f.call(sx_in)]))
    vals: list[tuple[str, bool, int, list[int]]] = []  # (expr, shared, op, args)
    work: dict[int, int] = {}
    stores: list[tuple[Port, int, int]] = []
    for k in range(f.n_instructions()):
        op = f.instruction_id(k)
        ins, outs = f.instruction_input(k), f.instruction_output(k)
        if op == ca.OP_CONST:
            vals.append((_literal(f.instruction_constant(k)), True, op, []))
            work[outs[0]] = len(vals) - 1
        elif op == ca.OP_INPUT:
            port = inputs[ins[0]]
            expr = (f"S[{port.row + ins[1]}]" if port.shared
                    else f"{port.block}[{port.row + ins[1]}*NLPK_W + l]")
            vals.append((expr, port.shared, op, []))
            work[outs[0]] = len(vals) - 1
        elif op == ca.OP_OUTPUT:
            stores.append((outputs[outs[0]], outs[1], work[ins[0]]))
        elif op in _BINARY or op in _UNARY:
            args = [work[i] for i in ins[: 2 if op in _BINARY else 1]]
            vals.append(("", all(vals[a][1] for a in args), op, args))
            work[outs[0]] = len(vals) - 1
        else:
            raise ConfigError(f"kernel body {name}: CasADi operation {op} of {f.name()} has "
                              "no kernel translation")
    return _write(name, vals, stores, blocks)


def _reciprocals(vals) -> dict[int, int]:
    """Denominators worth inverting once: used by two divisions or more, or shared under a
    varying numerator (the product then runs in the loop, the division before it)."""
    uses: dict[int, int] = {}
    for _expr, shared, op, args in vals:
        if op == ca.OP_DIV and not shared:
            uses[args[1]] = uses.get(args[1], 0) + (2 if vals[args[1]][1] else 1)
    return {d: n for d, n in uses.items() if n >= 2}


def _write(name, vals, stores, blocks) -> Body:
    recip = _reciprocals(vals)
    names = []
    pre, loop = [], []
    flops_lane = flops_shared = divs = 0
    vector = True
    for v, (expr, shared, op, args) in enumerate(vals):
        nm = f"{'s' if shared else 'v'}{v}"
        if op in (ca.OP_CONST, ca.OP_INPUT):
            names.append(expr if op == ca.OP_CONST else nm)
            if op == ca.OP_INPUT:
                (pre if shared else loop).append(f"const double {nm} = {expr};")
            if v in recip:
                (pre if shared else loop).append(f"const double r{v} = 1.0 / {names[v]};")
                flops_shared += shared
                flops_lane += not shared
                divs += not shared
            continue
        a = [names[i] for i in args]
        if op == ca.OP_DIV and args[1] in recip:
            text = f"({a[0]} * r{args[1]})"
            n_flops = 1
        else:
            text = (_BINARY if op in _BINARY else _UNARY)[op].format(*a)
            n_flops = _FLOPS.get(op, 1)
            divs += op in (ca.OP_DIV, ca.OP_INV) and not shared
        vector &= op not in SCALAR_OPS or shared
        names.append(nm)
        (pre if shared else loop).append(f"const double {nm} = {text};")
        if shared:
            flops_shared += n_flops
        else:
            flops_lane += n_flops
        if v in recip:  # the reciprocal right after its denominator
            line = f"const double r{v} = 1.0 / {nm};"
            (pre if shared else loop).append(line)
            if shared:
                flops_shared += 1
            else:
                flops_lane += 1
                divs += 1
    for port, nz, v in stores:
        loop.append(f"{port.block}[{port.row + nz}*NLPK_W + l] = {names[v]};")
    args = ", ".join([f"double* restrict {b}" if b.startswith("O") else
                      f"const double* restrict {b}" for b in blocks] + ["const double* S"])
    body = "\n    ".join(pre)
    inner = "\n        ".join(loop)
    code = (f"static void {name}({args})\n{{\n    {body}\n    NLPK_SIMD\n"
            f"    for (int l = 0; l < NLPK_W; ++l) {{\n        {inner}\n    }}\n}}\n")
    return Body(name, code, flops_lane, flops_shared, divs, vector)
