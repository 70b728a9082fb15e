"""The compiled adaptive Rosenbrock integrator (armocp.rosenbrock) and its use as simulate's default.

References: analytic solutions (the Prothero-Robinson problem, a harmonic oscillator, the
blow-up of x' = x^2), CVODES at rtol 1e-10 on the same graph (for the arm), numpy's dense
eigenvalues (to show the full-drive case is stiff).  The arm's library is compiled once per
machine (cached).
"""

import json
import math

import casadi as ca
import numpy as np
import pytest

from armocp import export, rosenbrock
from armocp.arm import VirtualArm
from armocp.errors import SolverError
from armocp.problems import builtin, run_simulation
from armocp.simulation import simulate

DEG = math.pi / 180
# the accuracy against CVODES at rtol 1e-10, at the default tolerances (rtol = atol = 1e-6)
Q_TOL = 1e-4          # rad
AFFERENT_TOL = 0.5    # pulses/s


@pytest.fixture(scope="module")
def va6():
    return VirtualArm("va6")


@pytest.fixture(scope="module")
def small():
    """Compiled integrators of small ODEs with known solutions (x, u symbols; u = parameters)."""
    x, u = ca.SX.sym("x", 2), ca.SX.sym("u", 1)
    # Prothero-Robinson with x[1] as time: y' = -lam (y - sin t) + cos t, solution y = sin t
    pr = rosenbrock.Stepper("armocp_test_pr", x, u, ca.vertcat(-u[0] * (x[0] - ca.sin(x[1])) + ca.cos(x[1]), 1))
    # harmonic oscillator y'' = -w^2 y, with the energy-like output y^2 + (y'/w)^2
    osc = rosenbrock.Stepper("armocp_test_osc", x, u, ca.vertcat(x[1], -u[0] ** 2 * x[0]),
                             outputs=x[0] ** 2 + (x[1] / u[0]) ** 2)
    xb = ca.SX.sym("x", 1)
    blowup = rosenbrock.Stepper("armocp_test_blowup", xb, u, xb ** 2)
    return {"pr": pr, "osc": osc, "blowup": blowup}


# ----------------------------------------------------------------------------- small problems
@pytest.mark.parametrize("method", list(rosenbrock.METHODS))
def test_each_method_follows_the_smooth_solution_of_a_stiff_problem(small, method):
    """Prothero-Robinson with lam = 1e5 (stiff) and 1 (not): every method stays on y = sin t
    at every output, within a few times the tolerance (L-stable methods damp the stiff mode;
    with hmax 0.05 s the interpolated outputs of RODAS4 are as accurate as its steps)."""
    t = np.linspace(0.0, 2.0, 81)
    for lam in (1.0, 1e5):
        res = small["pr"].integrate([0.0, 0.0], [lam], t, rtol=1e-7, atol=1e-7, method=method, hmax=0.05)
        assert res.ok and res.n_done == t.size
        err = np.abs(res.x[:, 0] - np.sin(t)).max()
        assert err < 5e-6, (method, lam, err)
        assert res.stats["n_steps"] > 0 and res.stats["n_lu"] >= res.stats["n_steps"]


def test_tighter_tolerance_gives_a_smaller_error(small):
    """The error control works: on the oscillator (w = 5 rad/s, 2 s), the error at the
    output times falls with the tolerance (at least 10x per 100x) and stays near it."""
    t = np.linspace(0.0, 2.0, 201)
    w = 5.0
    exact = np.cos(w * t)
    errs = []
    for tol in (1e-4, 1e-6, 1e-8):
        res = small["osc"].integrate([1.0, 0.0], [w], t, rtol=tol, atol=tol)
        assert res.ok
        errs.append(np.abs(res.x[:, 0] - exact).max())
    assert errs[0] > 10 * errs[1] > 100 * errs[2]
    assert errs[2] < 1e-6


def test_a_cached_model_library_is_loaded_with_the_sizes_of_its_functions(tmp_path, monkeypatch):
    """A Stepper whose library is cached (keyed by the model's expressions) loads it without
    compiling, reads the sizes of J and of its factors from it -- those of the Jacobian and LU
    derived symbolically -- and integrates as the freshly built one does; another model gets a
    library of its own."""
    monkeypatch.setenv("ARMOCP_CACHE", str(tmp_path / "cache"))
    x, u = ca.SX.sym("x", 3), ca.SX.sym("u", 1)
    f = ca.vertcat(x[1], -u[0] ** 2 * x[0] - 0.1 * x[1], -10 * (x[2] - x[0] ** 2))
    t = np.linspace(0.0, 1.0, 11)
    built = rosenbrock.Stepper("armocp_test_keyed", x, u, f)
    first = built.integrate([1.0, 0.0, 0.0], [4.0], t, rtol=1e-8, atol=1e-8)
    real_compile = export._compile
    monkeypatch.setattr(export, "_compile", lambda *a, **k: pytest.fail("compiled again despite the cache"))
    cached = rosenbrock.Stepper("armocp_test_keyed", x, u, f)
    assert cached.library == built.library
    # J = [[0, 1, 0], [-u^2, -0.1, 0], [20 x0, 0, -10]]: five entries
    assert cached.nnz_jac == cached.functions["fj"].sparsity_out(1).nnz() == 5
    assert cached.nnz_lu == cached.functions["lu"].numel_out(0)
    again = cached.integrate([1.0, 0.0, 0.0], [4.0], t, rtol=1e-8, atol=1e-8)
    assert again.ok and np.array_equal(again.x, first.x)
    monkeypatch.setattr(export, "_compile", real_compile)
    other = rosenbrock.Stepper("armocp_test_keyed", x, u, f * 2)
    assert other.library != built.library


def test_compiled_outputs_equal_the_expression(small):
    rng = np.random.default_rng(3)
    X, U = rng.normal(size=(7, 2)), rng.uniform(1, 3, size=(7, 1))
    Y = small["osc"].outputs(X, U)
    assert Y.shape == (7, 1)
    assert np.allclose(Y[:, 0], X[:, 0] ** 2 + (X[:, 1] / U[:, 0]) ** 2, rtol=1e-14)


def test_a_blow_up_stops_with_the_samples_before_it(small):
    """x' = x^2, x(0) = 1: x = 1 / (1 - t) blows up at t = 1.  The driver fails there and
    returns the samples it reached, which are accurate."""
    t = np.linspace(0.0, 2.0, 20)  # no output at 1 s
    res = small["blowup"].integrate([1.0], [0.0], t, rtol=1e-8, atol=1e-8)
    assert not res.ok and res.reason in ("step size underflow", "non-finite state or derivative", "too many steps")
    assert 0.95 <= res.t_reached <= 1.0 + 1e-6  # the blow-up time, to the integration error
    done = t[: res.n_done]
    assert done[-1] < 1.0 and res.n_done == 10  # up to 0.947 s
    assert np.allclose(res.x[:, 0], 1.0 / (1.0 - done), rtol=1e-5)


# ----------------------------------------------------------------------------- the arm
def _reference(arm, t_end, u, x0, dt=0.005):
    return simulate(arm, t_end, u, x0, dt=dt, rtol=1e-10, atol=1e-12, method="cvodes", compiled=True)


def _assert_close_to(arm, res, ref):
    assert res.settings["method"] == "rosenbrock" and ref.settings["method"] == "cvodes"
    assert np.array_equal(res.t, ref.t)
    for j in arm.joints:
        err = np.abs(res[f"{j}.q"] - ref[f"{j}.q"]).max()
        assert err < Q_TOL, f"{j}.q differs from CVODES (rtol 1e-10) by {err:.3g} rad"
    for m in arm.muscles:
        for s in ("Ia", "II", "Ib"):
            err = np.abs(res[f"{m}.{s}"] - ref[f"{m}.{s}"]).max()
            assert err < AFFERENT_TOL, f"{m}.{s} differs from CVODES (rtol 1e-10) by {err:.3g} pulses/s"


def test_fig7_default_run_matches_tight_cvodes(tmp_path):
    arm, res, _ = run_simulation(builtin("fig7"))
    ref = _reference(arm, 2.0, res.u[0], res.x[0])
    _assert_close_to(arm, res, ref)
    # the result files say which integrator ran and how
    meta = json.loads(res.save(tmp_path)[1].read_text())
    assert meta["settings"]["method"] == "rosenbrock" and "RODAS4" in meta["settings"]["integrator"]
    for k in ("n_steps", "n_rejected", "n_fevals", "n_jevals", "n_lu", "n_solves"):
        assert meta["stats"][k] > 0 or k == "n_rejected", k
    assert meta["stats"]["n_fevals"] >= meta["stats"]["n_steps"]


def test_passive_release_with_a_push_matches_tight_cvodes(va6):
    x0 = va6.steady_state(np.array([40 * DEG, 60 * DEG]))
    x0[va6.index("shoulder.qdot")], x0[va6.index("elbow.qdot")] = 1.0, -1.5
    u = va6.inputs(0.0, 0.0, 0.0)
    _assert_close_to(va6, simulate(va6, 2.0, u, x0), _reference(va6, 2.0, u, x0))


def test_full_drive_co_contraction_is_stiff_and_stays_accurate(va6):
    q0 = np.array([60 * DEG, 80 * DEG])
    x0, u = va6.steady_state(q0, 1.0, 1.0, 1.0), va6.inputs(1.0, 1.0, 1.0)
    jac = ca.Function("J", [va6.dae["x"], va6.dae["p"]], [ca.jacobian(va6.dae["ode"], va6.dae["x"])])
    fastest = np.linalg.eigvals(np.asarray(ca.densify(jac(x0, u)))).real.min()
    assert fastest < -1e5, f"the case is meant to be stiff; fastest mode {fastest:.3g} /s"
    res = simulate(va6, 1.0, u, x0)
    assert np.all(np.isfinite(res.x))
    _assert_close_to(va6, res, _reference(va6, 1.0, u, x0))


def test_fast_reach_like_input_sequence_matches_tight_cvodes(va6):
    """Burst, brake, hold: flexors on, then extensors, then a light co-contraction; every
    input change restarts the method on the output grid."""
    flex = dict(zip(va6.muscles, [0.8, 0.05, 0.8, 0.05, 0.7, 0.05]))
    ext = dict(zip(va6.muscles, [0.05, 0.8, 0.05, 0.8, 0.05, 0.7]))
    hold = dict(zip(va6.muscles, [0.2] * 6))
    pieces = [(0.0, va6.inputs(flex, 0.3, 0.3)), (0.12, va6.inputs(ext, 0.3, 0.3)), (0.25, va6.inputs(hold, 0.3, 0.3))]
    x0 = va6.steady_state(np.array([50 * DEG, 70 * DEG]), 0.2, 0.3, 0.3)
    res = simulate(va6, 0.8, pieces, x0)
    ref = _reference(va6, 0.8, pieces, x0)
    assert np.abs(ref["elbow.q"] - x0[1]).max() > 0.2, "the sequence is meant to move the arm fast"
    _assert_close_to(va6, res, ref)
    # at the same tolerances, the default path is closer to the exact solution than CVODES
    cvodes = simulate(va6, 0.8, pieces, x0, method="cvodes", compiled=True)
    assert cvodes.settings["rtol"] == res.settings["rtol"]
    joints = [f"{j}.q" for j in va6.joints]
    afferents = [f"{m}.{s}" for m in va6.muscles for s in ("Ia", "II", "Ib")]
    for what, signals in (("joint angles (rad)", joints), ("afferents (pulses/s)", afferents)):
        ours, theirs = (max(np.abs(r[s] - ref[s]).max() for s in signals) for r in (res, cvodes))
        assert ours < theirs, f"{what}: the default path is {ours:.3g} off, CVODES {theirs:.3g}"


def test_model_library_flags_follow_the_cpu():
    v3 = set(rosenbrock.X86_64_V3)
    assert rosenbrock.model_opt(v3 | {"sse2"}, "x86_64").endswith("-march=x86-64-v3 -ffp-contract=fast")
    assert rosenbrock.model_opt(v3 - {"fma"}, "x86_64") == rosenbrock.MODEL_OPT  # e.g. Sandy Bridge
    assert rosenbrock.model_opt(set(), "arm64").endswith("-ffp-contract=fast")  # FMA in the base ISA
    assert rosenbrock.model_opt(set(), "ppc64le") == rosenbrock.MODEL_OPT


def test_stepper_is_built_once_and_failure_keeps_samples(va6, monkeypatch):
    st = rosenbrock.stepper(va6)
    assert rosenbrock.stepper(va6) is st
    monkeypatch.setattr(export, "_compile", lambda *a, **k: pytest.fail("compiled again"))
    monkeypatch.setattr(rosenbrock, "Stepper", lambda *a, **k: pytest.fail("stepper rebuilt"))
    x0 = va6.steady_state(np.array([60 * DEG, 80 * DEG]), 0.3, 0.3, 0.3)
    with pytest.raises(SolverError, match="rosenbrock failed between t =.*too many steps") as info:
        simulate(va6, 1.0, va6.inputs(0.3, 0.3, 0.3), x0, max_steps=2, chunk=0.1)
    res = info.value.result
    assert res.status == "failed" and res.t[0] == 0.0 and np.array_equal(res.x[0], x0)


def test_without_a_compiler_it_falls_back_to_cvodes_with_one_warning(tmp_path, monkeypatch):
    monkeypatch.setenv("ARMOCP_CACHE", str(tmp_path / "empty-cache"))
    monkeypatch.setenv("CC", "armocp-no-such-compiler")
    arm = VirtualArm("va6")  # a new arm: nothing built in this process
    x0 = arm.steady_state(np.array([60 * DEG, 80 * DEG]), 0.3, 0.3, 0.3)
    with pytest.warns(RuntimeWarning, match=r"Rosenbrock integrator is not available.*armocp-no-such-compiler") as rec:
        res = simulate(arm, 0.05, arm.inputs(0.3, 0.3, 0.3), x0, dt=0.01)
    assert len([w for w in rec if "Rosenbrock" in str(w.message)]) == 1
    assert res.settings["method"] == "cvodes" and res.status == "ok"
    # CVODES stays available by name
    assert simulate(arm, 0.02, arm.inputs(0.3, 0.3, 0.3), x0, method="cvodes").settings["method"] == "cvodes"


def test_generated_factorisation_solves_like_lapack_at_any_step_size(va6, rng):
    """The pivot-free sparse LU of I - c J (c = h gamma) against LAPACK's pivoted dense solve,
    at random non-equilibrium states, for c from 0.1 ms to 1 s (steps far beyond those taken)."""
    fns = rosenbrock.stepper(va6).functions
    lo, hi = va6.skeleton.lower, va6.skeleton.upper
    for _ in range(3):
        x = va6.steady_state(lo + (hi - lo) * rng.uniform(0.15, 0.85, 2), rng.uniform(0, 1, 6), 0.5, 0.5)
        x[2:4] = rng.uniform(-2, 2, 2)
        u = va6.inputs(*rng.uniform(0, 1, (3, 6)))
        f, J = fns["fj"](x, u)
        assert np.allclose(np.asarray(f).ravel(), np.asarray(va6.f(x, u)).ravel(), rtol=1e-12, atol=1e-12)
        for c in (1e-4, 1e-3, 1e-2, 1e-1, 1.0):
            b = rng.normal(size=va6.nx)
            ref = np.linalg.solve(np.eye(va6.nx) - c * np.asarray(ca.densify(J)), b)
            got = np.asarray(fns["solve"](fns["lu"](J, c), b)).ravel()
            assert np.abs(got - ref).max() <= 1e-10 * np.abs(ref).max(), c


# ----------------------------------------------------------------------------- the power rewrite
def test_power_rewrite_keeps_values_and_derivatives_and_leaves_no_pow():
    """Real powers of positive bases become exp(b log a); of a non-negative base with c > 1, a
    floored log (finite derivative at 0); small integer powers products; a base of unknown
    sign stays a power.  Values and Jacobians against CasADi's own pow, at random points and
    at the base 0."""
    from armocp.power_rewrite import rewrite_powers

    x = ca.SX.sym("x", 3)
    pos = ca.fmax(x[0], 0.05)  # as the muscles' floored lengths
    expr = ca.vertcat(pos ** 2.3, pos ** x[1] ** 2, ca.fabs(x[2]) ** 1.62, (x[1] ** 2 + 1e-8) ** -0.35,
                      x[2] ** 3, x[2] ** -2, x[2] ** 0.7, ca.exp(x[0]) ** x[2])
    new = rewrite_powers([x], [expr])[0]
    f_old = ca.Function("old", [x], [expr, ca.jacobian(expr, x)])
    f_new = ca.Function("new", [x], [new, ca.jacobian(new, x)])
    values = ca.Function("values", [x], [new])
    ops = [values.instruction_id(k) for k in range(values.n_instructions())]
    # only x[2] ** 0.7 (a base of unknown sign) keeps a power
    assert sum(op in (ca.OP_POW, ca.OP_CONSTPOW) for op in ops) == 1 and ca.OP_LOG in ops
    rng = np.random.default_rng(7)
    for point in [rng.uniform(0.1, 2.0, 3) * rng.choice([-1, 1], 3) for _ in range(20)] + [np.array([0.5, 0.3, 0.0])]:
        v_old, j_old = (np.asarray(ca.densify(a)) for a in f_old(point))
        v_new, j_new = (np.asarray(ca.densify(a)) for a in f_new(point))
        finite = np.isfinite(v_old)
        assert np.array_equal(finite, np.isfinite(v_new))
        assert np.allclose(v_new[finite], v_old[finite], rtol=1e-14, atol=0)
        jf = np.isfinite(j_old)
        assert np.all(np.isfinite(j_new[jf])) and np.allclose(j_new[jf], j_old[jf], rtol=1e-13, atol=1e-300)
    # a NaN base stays NaN (the driver's non-finite test must see it)
    assert np.isnan(np.asarray(f_new(np.array([0.5, 0.3, np.nan]))[0]).ravel()[2])
