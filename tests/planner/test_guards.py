"""Reliability guards: YAML size limits, backend option checks, exact segment clearances."""

from __future__ import annotations

import glob
import textwrap
import threading
import time
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from nlpplan.app.yaml_guard import DEFAULT_MAX_NODES, check_yaml
from nlpplan.errors import ConfigError, SolverError
from nlpplan.model import segments as sg
from nlpplan.solvers import backend_options as bo
from reference import dense_clearance

REPO = Path(__file__).resolve().parents[2]


def run_with_timeout(fn, seconds: float):
    """``fn()``'s result or exception; fails the test if it has not returned in ``seconds``
    (a generous guard against hanging, not a benchmark)."""
    box: dict = {}

    def target():
        try:
            box["value"] = fn()
        except BaseException as err:  # noqa: BLE001 - handed to the test
            box["error"] = err

    th = threading.Thread(target=target, daemon=True)
    th.start()
    th.join(seconds)
    assert not th.is_alive(), f"did not return within {seconds} s"
    return box


# --------------------------------------------------------------------------------------------
# YAML guard


def laughs(levels: int = 9, width: int = 9) -> str:
    names = "abcdefghijklmnop"
    lines = [f"a: &a [{', '.join(['lol'] * width)}]"]
    for prev, name in zip(names[:levels - 1], names[1:levels], strict=True):
        lines.append(f"{name}: &{name} [{', '.join(['*' + prev] * width)}]")
    return "\n".join(lines) + "\n"


def test_alias_bomb_is_refused_fast():
    text = laughs()
    assert len(text.encode()) < 500  # ~450 bytes expanding to 9^9 = 387 million nodes
    t0 = time.perf_counter()
    box = run_with_timeout(lambda: check_yaml(text), 5.0)
    assert time.perf_counter() - t0 < 1.0
    err = box.get("error")
    assert isinstance(err, ConfigError)
    msg = str(err)
    assert "\n" not in msg and f"limit of {DEFAULT_MAX_NODES} nodes" in msg


def test_wide_bomb_and_small_budget():
    # one level of many aliases of a big anchor: counted by size, not by alias
    big = "base: &b [" + ", ".join(str(i) for i in range(500)) + "]\n"
    text = big + "uses: [" + ", ".join(["*b"] * 100) + "]\n"
    with pytest.raises(ConfigError, match="limit of 20000 nodes"):
        check_yaml(text)
    assert check_yaml(big) == 1 + 1 + 1 + 500  # mapping, key, sequence, items
    with pytest.raises(ConfigError, match="limit of 10 nodes"):
        check_yaml("a: [1, 2, 3, 4, 5, 6, 7, 8, 9, 10]\n", max_nodes=10)


@pytest.mark.parametrize("text", [
    "a: " + "[" * 40 + "]" * 40 + "\n",
    "".join("  " * i + f"k{i}:\n" for i in range(40)) + "  " * 40 + "x\n",
    "[" * 60_000,  # would overflow the composer's recursion; refused on the way down
])
def test_deep_nesting_is_refused(text):
    box = run_with_timeout(lambda: check_yaml(text), 5.0)
    assert isinstance(box.get("error"), ConfigError)
    assert "nesting deeper than the limit of 32 levels" in str(box["error"])


def test_byte_limit_and_recursive_alias():
    with pytest.raises(ConfigError, match=r"^YAML: 70000 bytes exceeds the limit of 65536"):
        check_yaml("#" * 70_000)
    with pytest.raises(ConfigError, match="config file 'x.yaml': .* exceeds the limit of 10"):
        check_yaml("a: 12345678901\n", max_bytes=10, source="config file 'x.yaml'")
    with pytest.raises(ConfigError, match="alias \\*a .*recursive"):
        check_yaml("a: &a [1, *a]\n")


def test_syntax_errors_are_left_to_the_loader():
    assert check_yaml("a: [1, 2\nb: ]]\n") >= 1
    assert check_yaml("a: *missing\n") == 3
    assert check_yaml("") == 0
    assert check_yaml("a: \x00\n") == 0


@pytest.mark.parametrize("path", sorted(glob.glob(str(REPO / "configs" / "*.yaml"))))
def test_repository_configs_pass(path):
    n = check_yaml(Path(path).read_text(encoding="utf-8"))
    assert 10 < n < 1000


def test_config_with_shared_anchors_passes_and_loads(tmp_path):
    from nlpplan.app.config import load_config

    text = textwrap.dedent("""\
        name: anchors
        camera: {fx: &focal 500, fy: *focal, cx: 320, cy: 240, width: 640, height: 480,
                 up: &up [0, 0, 1]}
        scene: {kind: cloud, n_points: 50, center: [0, 8, 0], extent: [4, 2, 2]}
        path: {history: [[12, 0, 0], [10, 0, 0]], goal: [-10, 0, 0], waypoints: 4}
        obstacles:
          - &pillar {kind: box, lower: [-6, 2.5, -2], upper: [-5, 3.5, 2], margin: 0.3}
          - {<<: *pillar, lower: [5, 2.5, -2], upper: [6, 3.5, 2]}
          - {kind: halfspace, point: [0, 0, -1.5], normal: *up}
        sweep: {camera.fx: [*focal, 600]}
        """)
    n = check_yaml(text)
    assert n < 200
    path = tmp_path / "c.yaml"
    path.write_text(text, encoding="utf-8")
    cfg = load_config(path)
    assert cfg.camera.fy == 500 and len(cfg.obstacles) == 3


# --------------------------------------------------------------------------------------------
# backend options


def test_ipopt_option_list_is_read_fast_and_typed():
    bo.ipopt_option_specs.cache_clear()
    t0 = time.perf_counter()
    specs = bo.ipopt_option_specs()
    assert time.perf_counter() - t0 < 2.0
    assert specs is not None and len(specs) > 200
    assert specs["max_iter"].kind == "integer" and specs["max_iter"].lower == 0
    assert specs["tol"].kind == "real" and specs["tol"].lower_strict
    assert specs["mu_strategy"].values == ("monotone", "adaptive")
    assert specs["eta_phi"].upper == 0.5 and specs["eta_phi"].upper_strict
    assert bo.ipopt_option_specs() is specs  # cached


def test_parse_synthetic_documentation():
    doc = textwrap.dedent("""\
        \\anchor OPT_big
        <strong>big</strong>: x
        <blockquote>
         The valid range for this real option is -10<sup>+19</sup> &le; big < 10<sup>+20</sup>
         and its default value is 1.
        </blockquote>
        \\anchor OPT_file
        <strong>file</strong> (<em>advanced</em>): y
        <blockquote>
         The default value for this string option is "".

        Possible values:
         - *: Any acceptable standard file name
        </blockquote>
        \\anchor OPT_garbled
        <strong>garbled</strong>: nothing to read
        """)
    specs = bo.parse_ipopt_documentation(doc)
    assert set(specs) == {"big", "file"}
    assert specs["big"].lower == -1e19 and not specs["big"].lower_strict
    assert specs["big"].upper == 1e20 and specs["big"].upper_strict
    assert specs["file"].values == ()


@pytest.mark.parametrize("options, pattern", [
    ({"ipopt.foo": 1}, r"SolverOptions\.options\.ipopt\.foo: unknown IPOPT option; list them with "
                       r"'python -m nlpplan\.solvers\.backend_options ipopt'"),
    ({"ipopt.maxiter": 3}, r"did you mean max_iter"),
    ({"foo": 1}, r"SolverOptions\.options\.foo: unknown CasADi ipopt option.*ipopt-casadi"),
    ({"ipopt": {"max_iter": 3}}, r"SolverOptions\.options\.ipopt: write IPOPT options as "
                                 r"dotted keys \('SolverOptions\.options\.ipopt\.max_iter: "
                                 r"\.\.\.'\)"),
    ({"ipopt.max_iter": "a"}, r"ipopt\.max_iter: expected an integer with 0 <= max_iter, "
                              r"got 'a'"),
    ({"ipopt.tol": [1]}, r"ipopt\.tol: expected a number with 0 < tol, got \[1\]"),
    ({"ipopt.max_iter": 2147483648}, r"2147483648 is beyond IPOPT's integers \(a C int"),
    ({"ipopt.max_iter": -1}, r"-1 is out of range: expected an integer with 0 <= max_iter"),
    ({"ipopt.max_iter": 3.5}, r"expected an integer"),
    ({"ipopt.max_iter": True}, r"expected an integer"),
    ({"ipopt.mu_strategy": "bogus"}, r"expected one of 'monotone', 'adaptive', got 'bogus'"),
    ({"ipopt.eta_phi": 0.5}, r"out of range: expected a number with 0 < eta_phi < 0\.5"),
    ({"ipopt.sb": 3}, r"ipopt\.sb: IPOPT refuses 3"),
    ({"print_time": "no"}, r"print_time: expected a boolean"),
])
def test_ipopt_options_refused(options, pattern):
    with pytest.raises(SolverError, match=pattern) as info:
        bo.validate_solver_options("ipopt", options)
    assert "\n" not in str(info.value)


def test_ipopt_options_pass_and_normalize():
    opts = {"ipopt.max_iter": 3.0, "ipopt.mu_strategy": "Adaptive", "ipopt.tol": 1,
            "ipopt.warm_start_init_point": True, "ipopt.sb": True, "expand": False,
            "print_time": False, "ipopt.linear_solver": "mumps"}
    out = bo.validate_solver_options("ipopt", opts)
    assert out == {**opts, "ipopt.max_iter": 3, "ipopt.tol": 1.0,
                   "ipopt.warm_start_init_point": "yes", "ipopt.sb": "yes"}
    assert type(out["ipopt.max_iter"]) is int
    inner = bo.validate_ipopt_options({"max_iter": 3, "mu_strategy": "adaptive"})
    assert inner == {"max_iter": 3, "mu_strategy": "adaptive"}
    with pytest.raises(SolverError, match=r"ipopt\.ipopt: IPOPT options are not nested"):
        bo.validate_ipopt_options({"ipopt": {"max_iter": 3}})
    # what passes builds and runs
    x = ca.SX.sym("x")
    ipopt = {k[6:]: v for k, v in out.items() if k.startswith("ipopt.")}
    S = ca.nlpsol("s", "ipopt", {"x": x, "f": (x - 1) ** 2},
                  {"print_time": False, "ipopt": {**ipopt, "print_level": 0}})
    assert abs(float(S(x0=0)["x"]) - 1) < 1e-6 or S.stats()["iter_count"] == 3


def test_option_list_failure_accepts_names(monkeypatch):
    bo.ipopt_option_specs.cache_clear()
    monkeypatch.setattr(bo, "_ipopt_documentation", lambda: "not a documentation")
    try:
        assert bo.ipopt_option_specs() is None
        assert bo.validate_ipopt_options({"foo": 1, "max_iter": "a"}) == {"foo": 1,
                                                                         "max_iter": "a"}
    finally:
        bo.ipopt_option_specs.cache_clear()


def test_option_list_from_a_subprocess(monkeypatch):
    """A CasADi build printing to the C stdout: the list comes from a child's stdout."""
    import contextlib

    bo.ipopt_option_specs.cache_clear()
    monkeypatch.setattr(contextlib, "redirect_stdout", lambda buf: contextlib.nullcontext())
    try:
        t0 = time.perf_counter()
        specs = bo.ipopt_option_specs()
        assert time.perf_counter() - t0 < 5.0
        assert specs is not None and specs["max_iter"].kind == "integer"
    finally:
        bo.ipopt_option_specs.cache_clear()


@pytest.mark.parametrize("options, pattern", [
    ({"foo": 1}, r"SolverOptions\.options\.foo: unknown CasADi sqpmethod option; .*list them with "
                 r"'python -m nlpplan\.solvers\.backend_options sqpmethod'"),
    ({"max_iter_l": 1}, r"did you mean max_iter_ls"),
    ({"max_iter": "a"}, r"max_iter: expected an integer \(OT_INT\), got 'a'"),
    ({"tol_du": [1]}, r"tol_du: expected a number \(OT_DOUBLE\), got \[1\]"),
    ({"max_iter": 3.5}, r"expected an integer"),
    ({"max_iter": 2**63}, r"expected an integer"),
    ({"hessian_approximation": "bogus"}, r"expected one of 'limited-memory', 'exact'"),
    ({"qpsol_options.fooo": 1}, r"qpsol_options\.fooo: unknown qrqp option"),
    ({"qpsol_options": {"max_iter": "x"}}, r"qpsol_options\.max_iter: expected an integer"),
    ({"ipopt": {"max_iter": 3}}, r"SolverOptions\.options\.ipopt: an IPOPT option, but the solver "
                                 r"is sqp"),
    ({"ipopt.max_iter": 3}, r"an IPOPT option, but the solver is sqp"),
])
def test_sqpmethod_options_refused(options, pattern):
    with pytest.raises(SolverError, match=pattern) as info:
        bo.validate_solver_options("sqp", options)
    assert "\n" not in str(info.value)


def test_sqpmethod_options_pass():
    opts = {"beta": 0.5, "c1": 1, "max_iter_ls": 10.0, "print_iteration": False,
            "qpsol_options.print_iter": False, "qpsol_options": {"max_iter": 50},
            "hessian_approximation": "limited-memory"}
    out = bo.validate_sqpmethod_options(opts)
    assert out == {**opts, "c1": 1.0, "max_iter_ls": 10}
    assert list(out) == list(opts)
    # casadi_int is 64-bit: an iteration count beyond the C int is valid for sqpmethod
    assert bo.validate_sqpmethod_options({"max_iter": 2147483648}) == {"max_iter": 2147483648}
    assert bo.validate_solver_options("lm", {"anything": 1}) == {"anything": 1}


def casadi_error(plugin, opts) -> RuntimeError:
    x = ca.SX.sym("x")
    base = {"print_time": False, **({"qpsol": "qrqp"} if plugin == "sqpmethod" else {})}
    with pytest.raises(RuntimeError) as info:
        ca.nlpsol("s", plugin, {"x": x, "f": x**2}, {**base, **opts})
    return info.value


def test_backend_error_message_names_the_option():
    err = casadi_error("ipopt", {"ipopt": {"max_iter": 2147483648}})
    assert "Invalid options" in str(err)  # CasADi does not name it ...
    msg = bo.backend_error_message(err, {"ipopt": {"max_iter": 2147483648}})
    # ... this does
    assert msg.startswith("SolverOptions.options.ipopt.max_iter: 2147483648 is beyond")
    assert bo.backend_error_message(err).startswith("IPOPT refused an option value")
    err = casadi_error("ipopt", {"ipopt": {"fooo": 1}})
    assert bo.backend_error_message(err).startswith(
        "SolverOptions.options.ipopt.fooo: unknown IPOPT")
    err = casadi_error("ipopt", {"ipopt": {"max_iter": "a"}})
    assert bo.backend_error_message(err) == "type mismatch: an IPOPT option expects an integer"
    assert "got 'a'" in bo.backend_error_message(err, {"ipopt.max_iter": "a"})
    err = casadi_error("sqpmethod", {"max_iter_l": 1})
    msg = bo.backend_error_message(err)
    assert msg.startswith("SolverOptions.options.max_iter_l: unknown CasADi sqpmethod option; "
                          "did you mean max_iter_ls") and "\n" not in msg
    err = casadi_error("sqpmethod", {"max_iter": "a"})
    assert bo.backend_error_message(err) == ("SolverOptions.options.max_iter: expected OT_INT, "
                                             "got OT_STRING")
    assert bo.backend_error_message(RuntimeError(".../x.cpp:12: something\nbroke")) == "broke"


def test_listing_command(capsys):
    assert bo._main(["ipopt"]) == 0
    assert "max_iter: an integer with 0 <= max_iter" in capsys.readouterr().out
    assert bo._main(["sqpmethod"]) == 0
    out = capsys.readouterr().out
    assert "max_iter_ls: OT_INT" in out and "print_time: OT_BOOL" in out
    assert bo._main(["qrqp"]) == 0
    assert "print_iter: OT_BOOL" in capsys.readouterr().out


# --------------------------------------------------------------------------------------------
# segments

N_DENSE = 100_000
T_DENSE = np.linspace(0.0, 1.0, N_DENSE)


def dense_min(a, b, sd) -> float:
    return float(sd(a + T_DENSE[:, None] * (b - a)).min())


def check_exact(exact: float, a, b, sd):
    """The exact minimum is below the dense one by at most half a sample step (1-Lipschitz)."""
    dense = dense_min(a, b, sd)
    step = np.linalg.norm(b - a) / (N_DENSE - 1)
    assert exact <= dense + 1e-12
    assert dense - exact <= 0.5 * step + 1e-12


def random_segments(rng, n):
    out = []
    for _ in range(n):
        a = rng.normal(size=3) * 1.5
        scale = rng.choice([0.0, 1e-3, 0.5, 2.0, 5.0])
        out.append((a, a + rng.normal(size=3) * scale))
    return out


def test_sphere_segment_exact():
    rng = np.random.default_rng(1)
    c, r = np.array([0.2, -0.1, 0.3]), 0.8

    def sd(X):
        return np.linalg.norm(X - c, axis=1) - r

    cases = random_segments(rng, 40)
    # tangent, end point inside, through the centre, zero-length inside and outside
    cases += [(c + [r, -2, 0], c + [r, 2, 0]), (c, c + [3, 0, 0]), (c - 2, c + 2),
              (c + 0.1, c + 0.1), (c + 5.0, c + 5.0)]
    A, B = np.array([a for a, _ in cases]), np.array([b for _, b in cases])
    exact = sg.sphere_segment_clearance(A, B, c, r)
    for (a, b), e in zip(cases, exact, strict=True):
        check_exact(e, a, b, sd)
    assert abs(exact[-5]) < 1e-15  # tangent
    assert exact[-4] == pytest.approx(-r) and exact[-3] == pytest.approx(-r)


def test_halfspace_segment_exact():
    rng = np.random.default_rng(2)
    p, n = np.array([0.0, 0.0, -0.5]), np.array([0.3, -0.2, 1.0])
    nu = n / np.linalg.norm(n)
    cases = random_segments(rng, 40) + [(p, p + [1, 0, 0]), (p - nu, p - nu)]
    for a, b in cases:
        e = sg.halfspace_segment_clearance(a, b, p, n)[0]
        check_exact(e, a, b, lambda X: (X - p) @ nu)
        assert e == pytest.approx(min((a - p) @ nu, (b - p) @ nu), abs=1e-15)


def test_box_segment_exact():
    rng = np.random.default_rng(3)
    for _ in range(5):
        lo = rng.normal(size=3)
        hi = lo + rng.uniform(0.2, 2.0, size=3)
        mid = 0.5 * (lo + hi)
        cases = random_segments(rng, 6)
        cases += [
            (mid, mid),                                   # zero-length, inside
            (hi + 1.0, hi + 1.0),                         # zero-length, outside
            (mid, mid + [5, 0, 0]),                       # starts inside
            (lo - 1, hi + 1),                             # through the diagonal
            (np.array([hi[0], lo[1] - 1, mid[2]]),                           # on a face
             np.array([hi[0], hi[1] + 1, mid[2]])),
            (np.array([hi[0] + 0.3, lo[1] - 1, hi[2] + 0.4]),                # past an edge
             np.array([hi[0] + 0.3, hi[1] + 1, hi[2] + 0.4])),
            (mid - [0.5 * (hi[0] - lo[0]) * 0.9, 0, 0], mid + [0.5 * (hi[0] - lo[0]) * 0.9, 0, 0]),
        ]
        A, B = np.array([a for a, _ in cases]), np.array([b for _, b in cases])
        exact, t = sg.box_segment_clearance(A, B, lo, hi, return_t=True)
        assert np.all((t >= 0) & (t <= 1))
        for (a, b), e in zip(cases, exact, strict=True):
            check_exact(e, a, b, lambda X, lo=lo, hi=hi: sg.box_signed_distance(X, lo, hi))
        half = 0.5 * (hi - lo)
        assert exact[-7] == pytest.approx(-half.min())
        assert exact[-3] == pytest.approx(0.0, abs=1e-15)
        assert exact[-2] == pytest.approx(np.hypot(0.3, 0.4))


def test_obstacle_dispatch_and_path_clearance():
    from nlpplan.model.obstacles import Box, HalfSpace, Sphere

    obstacles = (Sphere(center=(0, -0.3, 0), radius=1.0, margin=0.3),
                 Box(lower=(-6, 2.5, -2), upper=(-5, 3.5, 2), margin=0.3),
                 HalfSpace(point=(0, 0, -1.5), normal=(0, 0, 2), margin=0.3))
    path = np.array([[12, 0, 0], [6, 1.2, 0.5], [0, 1.35, 0.2], [-6, 2.2, 0], [-10, 0, -1.4]])
    exact = sg.path_segment_clearance(path, obstacles)
    sampled = dense_clearance(path, obstacles, samples=2000)
    for e, s, ob in zip(exact, sampled, obstacles, strict=True):
        assert set(e) == {"kind", "clearance", "margin", "keeps_margin", "segment"}
        assert e["kind"] == ob.kind
        assert e["clearance"] <= s + 1e-12
        assert s - e["clearance"] < 5e-3
    assert sg.path_segment_clearance(path[:1], obstacles)[0]["clearance"] == pytest.approx(
        obstacles[0].distance(path[:1])[0])


def test_casadi_versions_equal_numpy_and_have_exact_gradients():
    rng = np.random.default_rng(4)
    a, b = ca.SX.sym("a", 3), ca.SX.sym("b", 3)
    ab = ca.vertcat(a, b)
    c, r = np.array([0.1, 0.4, -0.2]), 0.6
    p, n = np.array([0.0, 0.0, -1.0]), np.array([0.2, 0.1, 1.0])
    fs = ca.Function("fs", [ab], [sg.sphere_segment_clearance_expr(a, b, c, r)])
    fh = ca.Function("fh", [ab], [sg.halfspace_segment_clearance_expr(a, b, p, n)])
    gs = ca.Function("gs", [ab], [ca.gradient(fs(ab), ab)])
    gh = ca.Function("gh", [ab], [ca.gradient(fh(ab), ab)])

    def num_s(x):
        return sg.sphere_segment_clearance(x[:3], x[3:], c, r)[0]

    def num_h(x):
        return sg.halfspace_segment_clearance(x[:3], x[3:], p, n)[0]

    def central(f, x, h=1e-6):
        return np.array([(f(x + h * e) - f(x - h * e)) / (2 * h) for e in np.eye(6)])

    checked = 0
    for a0, b0 in random_segments(rng, 60):
        x = np.concatenate([a0, b0])
        assert float(fs(x)) == pytest.approx(num_s(x), abs=1e-12)
        assert float(fh(x)) == pytest.approx(num_h(x), abs=1e-12)
        d = b0 - a0
        if d @ d < 1e-4:
            continue
        t = (c - a0) @ d / (d @ d)
        if min(abs(t), abs(t - 1)) > 1e-3 and abs(num_s(x) + r) > 1e-3:  # off the kinks
            np.testing.assert_allclose(np.asarray(gs(x)).ravel(), central(num_s, x), atol=1e-7)
            checked += 1
        if abs((d @ n) / np.linalg.norm(n)) > 1e-3:  # end points not equally far
            np.testing.assert_allclose(np.asarray(gh(x)).ravel(), central(num_h, x), atol=1e-7)
    assert checked > 20
    # a zero-length segment: its end point's distance, finite derivatives
    x = np.concatenate([c + 1.0, c + 1.0])
    assert float(fs(x)) == pytest.approx(np.sqrt(3) - r)
    assert np.all(np.isfinite(np.asarray(gs(x)).ravel()))
    cons = sg.halfspace_segment_constraints(a, b, p, n, 0.3)
    fc = ca.Function("fc", [ab], [cons])
    x = np.concatenate([p + [0, 0, 1], p + [0, 0, 2]])
    assert float(ca.mmax(fc(x))) == pytest.approx(0.3 - float(fh(x)))


def test_box_sample_margin_proves_clearance():
    rng = np.random.default_rng(5)
    lo, hi = np.array([-1.0, -0.5, -0.5]), np.array([1.0, 0.5, 0.5])
    m, n = 0.2, 4
    proved = 0
    for _ in range(400):
        a = rng.uniform(-3, 3, size=3)
        b = a + rng.normal(size=3) * 2
        L = np.linalg.norm(b - a)
        S = a + (np.arange(n + 2) / (n + 1))[:, None] * (b - a)
        if np.all(sg.box_signed_distance(S, lo, hi) >= sg.box_sample_margin(m, L, n)):
            proved += 1
            assert sg.box_segment_clearance(a, b, lo, hi)[0] >= m - 1e-12
    assert proved > 50
    # samples keeping only m do not prove m: an edge cut between two samples
    a, b = np.array([1.3, -2.0, 0.8]), np.array([1.3, 2.0, 0.8])
    S = a + (np.arange(3) / 2)[:, None] * (b - a)
    assert np.all(sg.box_signed_distance(S, lo, hi) >= m)
    assert sg.box_segment_clearance(a, b, lo, hi)[0] == pytest.approx(np.hypot(0.3, 0.3))
    assert sg.box_max_sample_spacing(0.3, 0.2) == pytest.approx(0.2)
    assert sg.box_samples_needed(1.0, 0.3, 0.2) == 4  # 5 pieces of 0.2
    with pytest.raises(ValueError):
        sg.box_samples_needed(1.0, 0.2, 0.2)
    # symbolic: the margin with a guarded segment length, as an NLP constraint would use it
    a_s, b_s = ca.SX.sym("a", 3), ca.SX.sym("b", 3)
    from nlpplan.model.camera import guarded_norm

    f = ca.Function("f", [a_s, b_s], [sg.box_sample_margin(m, guarded_norm(b_s - a_s), n)])
    assert float(f(a, b)) == pytest.approx(m + 4.0 / 10)
