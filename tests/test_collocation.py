"""Direct collocation (armocp.collocation): the transcription against the integrator, the hold
problem from the static guess, clear failures and clear refusals.

Reference values come from CVODES runs of the same arm (an independent integrator, tight
tolerances) and from the problem's own definition (boundary conditions, bounds)."""

import numpy as np
import pytest

from armocp import collocation as co
from armocp import ocp
from armocp.arm import VirtualArm
from armocp.errors import ParameterError, SolverError
from armocp.simulation import simulate


@pytest.fixture(scope="module")
def arm():
    return VirtualArm("va6", smooth=co.SHARPNESS)


@pytest.fixture(scope="module")
def posture_B(arm):
    return ocp.solve_posture(arm, np.radians([50.0, 70.0]), stiffness=2.0)


def _defects_of_simulation(arm, x0, alpha, T, N):
    """Largest collocation defect (degree 3) of a CVODES trajectory sampled at the mesh and
    collocation points."""
    c = co.Collocation(arm, N, T, degree=3)
    tm, tz = c.times()
    grid = np.unique(np.concatenate([tm, tz]))
    sim = simulate(arm, T, u=arm.inputs(alpha, 0.3, 0.3), x0=x0, t_grid=grid, rtol=1e-11, atol=1e-12)
    at = lambda ts: np.array([sim.x[int(np.argmin(abs(grid - t)))][c.idx] for t in ts]).T  # noqa: E731
    Xm = at(tm)
    w = c.pack(Xm, at(tz), np.tile(alpha[:, None], (1, N)))
    p = np.concatenate([c.reduce(x0), Xm[:arm.nq, -1], Xm[arm.nq:2 * arm.nq, -1], np.zeros(c.nm)])
    g = np.abs(np.asarray(c._g(w, p)).ravel())
    n_coll = c.group_sizes[0]
    return g[:n_coll].max(), g[n_coll:].max()


def test_transcription_agrees_with_the_integrator(arm, posture_B):
    """A trajectory of the arm integrated by CVODES satisfies the collocation equations ever
    better as the mesh is refined: the transcription (basis matrices, row scaling, mapping of
    f over the points) is that of the model.  Started 2 deg off B with the muscles settled,
    then driven 0.1 above the static pattern for 0.2 s."""
    x0 = arm.steady_state(posture_B.q + np.radians([2.0, -2.0]), posture_B.alpha, 0.3, 0.3)
    alpha = np.clip(posture_B.alpha + 0.1, 0, 1)
    d20, bc = _defects_of_simulation(arm, x0, alpha, 0.2, 20)
    d40, _ = _defects_of_simulation(arm, x0, alpha, 0.2, 40)
    assert bc < 1e-12          # boundary conditions sampled from the same trajectory: exact
    # halving h must shrink the defects at least 4x (second order); the smooth rise/fall
    # switch of the activation filters keeps Radau IIA from its full order
    assert d40 < d20 / 4, (d20, d40)


@pytest.fixture(scope="module")
def hold25(posture_B):
    return co.hold_problem(posture_B, T=0.5, N=25, guess="constant", coarse=None)


def _check_plan(c, s, x0_q, q_final):
    """Boundary conditions, bounds and re-simulation of a solved plan (SI units)."""
    arm = c.arm
    # IPOPT's two successful ends ("acceptable": its tolerances 1e-6 met for 15 iterations),
    # with every constraint within Collocation.solve's own success bound (1e-6, scaled)
    assert s.success and s.status in ("Solve_Succeeded", "Solved_To_Acceptable_Level")
    assert s.max_defect <= 1e-6
    np.testing.assert_allclose(s.x[0, :arm.nq], x0_q, atol=1e-12)
    np.testing.assert_allclose(s.x[-1, :arm.nq], q_final, atol=1e-8)
    np.testing.assert_allclose(s.x[-1, arm.nq:2 * arm.nq], 0.0, atol=1e-8)
    assert np.all(s.alpha >= -1e-8) and np.all(s.alpha <= 1 + 1e-8)
    lo, hi = c.state_bounds()
    assert np.all(s.x >= lo - 1e-8) and np.all(s.x <= hi + 1e-8)
    sim = s.resimulate()
    assert sim.status == "ok"
    return s.hand_error(sim)


def test_hold_converges_from_the_static_guess(arm, posture_B, hold25):
    """(a) Hold B for 0.5 s after a 2 deg perturbation: IPOPT converges from the static
    solution held constant, the plan meets its boundary conditions and bounds, and the
    re-simulated arm (CVODES, spindles included) follows the plan within 1 mm."""
    c, s = hold25
    err = _check_plan(c, s, posture_B.q + np.array([0.035, -0.035]), posture_B.q)
    # the 2 deg perturbation is 12-15 mm at the hand; the plan and its re-simulation start
    # at the same point and stay together
    assert err[0] < 1e-9
    assert err.max() < 1e-3, err.max()


def test_hold_from_the_simulated_guess_reaches_the_same_optimum(arm, posture_B, hold25):
    """The defaults -- the guess simulated (the arm released under the static pattern), the
    problem solved on 10 intervals first and refined to 25 from the coarse plan re-simulated
    -- lead to the optimum found directly from the constant guess: same objective, same
    drives; so does the refinement from the interpolated coarse plan and its multipliers."""
    _, s0 = hold25
    c, s = co.hold_problem(posture_B, T=0.5, N=25)
    assert s.success and [st["N"] for st in s.stages] == [10, 25]
    _, coarse = co.hold_problem(posture_B, T=0.5, N=10)
    _, s2 = co.refine(coarse, 25, guess="interpolated")
    for sol in (s, s2):
        assert sol.objective == pytest.approx(s0.objective, rel=1e-6)
        np.testing.assert_allclose(sol.alpha, s0.alpha, atol=1e-5)


def test_least_effort_reach_follows_the_dynamics_within_1mm(arm, posture_B):
    """(b) Reach A -> B in 0.8 s with least effort: solved on 10 intervals from the simulated
    guess, refined to 50 and then 100; the plan meets its boundary conditions and bounds, and CVODES,
    re-simulating the planned drives, stays within 1 mm of the planned hand path.
    Physiology of the plan: the muscles whose torque points along the movement (agonists)
    fire before those that brake it (antagonists), the agonist-antagonist sequence of fast
    single-joint and reaching movements (Hallett, Shahani & Young 1975, J Neurol Neurosurg
    Psychiatry 38:1154)."""
    A = ocp.solve_posture(arm, np.radians([75.0, 100.0]), stiffness=4.0)
    c50, s50 = co.reach_problem(A, posture_B, T=0.8, N=50)
    assert s50.success
    c, s = co.refine(s50, 100)
    assert [st["N"] for st in s.stages] == [10, 50, 100]
    err = _check_plan(c, s, A.q, posture_B.q)
    assert err.max() < 1e-3, err.max()
    assert s.objective <= s50.objective * 1.05   # the same plan, resolved more finely
    along = np.asarray(arm.moment_arms(A.q)) @ (posture_B.q - A.q)    # > 0: agonist (m rad)
    t = (np.arange(c.N) + 0.5) * c.h
    centre = {m: np.sum(t * s.alpha[:, i] ** 2) / np.sum(s.alpha[:, i] ** 2)
              for i, m in enumerate(arm.muscles) if s.alpha[:, i].max() > 0.1}
    ago = [centre[m] for i, m in enumerate(arm.muscles) if m in centre and along[i] > 0]
    ant = [centre[m] for i, m in enumerate(arm.muscles) if m in centre and along[i] < 0]
    assert ago and ant and max(ago) < min(ant), (centre, along)


def test_mesh_refinement_guess_keeps_the_coarse_plan(arm, hold25):
    """guess_from on a mesh twice as fine: at the coarse mesh points the states are the
    coarse solution's, and each coarse interval's drive is held by its two halves."""
    _, s = hold25
    fine = co.Collocation(arm, 50, 0.5, objective="deviation")
    X, _, U = fine.unpack(fine.guess_from(s), s.x[0])
    np.testing.assert_allclose(X[:, ::2].T, s.x, rtol=0, atol=1e-12)
    np.testing.assert_allclose(U[:, 0::2].T, s.alpha, atol=1e-12)
    np.testing.assert_allclose(U[:, 1::2].T, s.alpha, atol=1e-12)


def test_resimulated_guess_samples_the_plan_on_the_new_mesh(arm, hold25):
    """guess_resimulated onto a mesh of 40 intervals (whose points are not the 25-interval
    mesh's): each new interval holds the drive of the old interval around its midpoint, and
    at the old mesh times the sampled states are those of the plan re-simulated on its own
    mesh (the same drives, switched at the same times)."""
    _, s = hold25
    fine = co.Collocation(arm, 40, 0.5, objective="deviation")
    X, Z, U = fine.unpack(fine.guess_resimulated(s), s.x[0])
    mid = (np.arange(40) + 0.5) * fine.h
    np.testing.assert_allclose(U.T, s.alpha[(mid // s.colloc.h).astype(int)], atol=1e-12)
    sim = s.resimulate()
    tm, tz = fine.times()
    t_all = np.concatenate([tm, tz])
    x_all = np.concatenate([X, Z], axis=1)
    for t_old, x_old in zip(s.t, sim.x):
        k = np.flatnonzero(np.abs(t_all - t_old) < 1e-12)
        if k.size:            # 0.1, 0.2, ... s are on both meshes
            np.testing.assert_allclose(x_all[:, k[0]], x_old[fine.idx], rtol=1e-5, atol=1e-7)
    assert sum(np.any(np.abs(t_all - t) < 1e-12) for t in s.t) >= 6


def test_stage_meshes():
    """The staged solves' meshes: the coarse mesh, then at most 5x finer per stage."""
    assert co.stage_meshes(10, 50) == [10, 50]
    assert co.stage_meshes(10, 100) == [10, 50, 100]
    assert co.stage_meshes(10, 25) == [10, 25]
    assert co.stage_meshes(10, 10) == [10] and co.stage_meshes(30, 25) == [25] and co.stage_meshes(None, 40) == [40]
    with pytest.raises(ParameterError, match="coarse = 1 intervals"):
        co.stage_meshes(1, 50)


def test_multipliers_carry_over_between_meshes(arm, posture_B, hold25):
    """multipliers_from (refine's "interpolated" warm start): on the same mesh it returns the solution's
    own multipliers; from 25 onto 50 intervals the defect multipliers, rescaled as costates
    (h * quadrature weight), are within 10 % of those IPOPT finds on the 50-interval mesh
    itself, and so are the final-condition multipliers."""
    _, s25 = hold25
    same = co.Collocation(arm, 25, 0.5, objective="deviation")
    lam_x, lam_g = same.multipliers_from(s25)
    np.testing.assert_allclose(lam_x, s25.lam_x, rtol=0, atol=1e-12 * np.abs(s25.lam_x).max())
    np.testing.assert_allclose(lam_g, s25.lam_g, rtol=0, atol=1e-12 * np.abs(s25.lam_g).max())
    c50, s50 = co.hold_problem(posture_B, T=0.5, N=50)
    _, lam_g = c50.multipliers_from(s25)
    n = c50.group_sizes[0]
    own = s50.lam_g
    assert np.linalg.norm(lam_g[:n] - own[:n]) < 0.1 * np.linalg.norm(own[:n])
    np.testing.assert_allclose(lam_g[n:], own[n:], rtol=0.1)
    with pytest.raises(ParameterError, match="same arm, T, degree and scheme"):
        co.Collocation(arm, 25, 0.4, objective="deviation").multipliers_from(s25)


def test_infeasible_reach_is_reported(arm, posture_B):
    """A reach too fast for the muscles (40 deg of elbow in 30 ms) ends with a SolverError
    that names IPOPT's status and the violated constraint group, with the flagged result."""
    start = ocp.solve_posture(arm, np.radians([50.0, 110.0]), stiffness=1.0)
    with pytest.raises(SolverError) as info:
        co.reach_problem(start, posture_B, T=0.03, N=5, ipopt={"max_iter": 60})
    msg = str(info.value)
    assert "IPOPT status" in msg and "largest violated constraint group" in msg
    assert info.value.result is not None and not info.value.result.success


@pytest.mark.parametrize("kw, match", [
    (dict(N=1, T=0.5), r"N = 1 intervals"),
    (dict(N=10, T=-0.5), r"T = -0.5 s"),
    (dict(N=10, T=0.5, scheme="euler"), r"scheme 'euler'"),
    (dict(N=10, T=0.5, objective="energy"), r"objective 'energy'"),
    (dict(N=10, T=0.5, degree=0), r"degree = 0"),
])
def test_bad_problem_definitions_are_refused(arm, kw, match):
    with pytest.raises(ParameterError, match=match):
        co.Collocation(arm, **kw)


def test_bad_solve_inputs_are_refused(arm, posture_B):
    c = co.Collocation(arm, 3, 0.1, objective="deviation")
    x0 = c.reduce(posture_B.state())
    with pytest.raises(ParameterError, match="expected 100 finite values|expected .* finite values"):
        c.solve(x0[:-1], posture_B.q, alpha_ref=posture_B.alpha)
    with pytest.raises(ParameterError, match=r"final elbow angle 200.0 deg is outside the joint range"):
        c.solve(x0, np.radians([50.0, 200.0]), alpha_ref=posture_B.alpha)
    with pytest.raises(ParameterError, match="needs alpha_ref"):
        c.solve(x0, posture_B.q)
    with pytest.raises(ParameterError, match=r"alpha_ref = .*expected 6 values in \[0, 1\]"):
        c.solve(x0, posture_B.q, alpha_ref=np.full(6, 1.5))
    with pytest.raises(ParameterError, match="PostureSolution"):
        co.hold_problem("B")


@pytest.mark.parametrize("scheme", ["radau", "legendre"])
def test_every_constraint_row_depends_on_the_variables(arm, scheme):
    """No constant (0 = 0) rows, which would make the KKT system singular, and the initial
    state is imposed in both transcriptions: as rows (Legendre) or by construction (Radau,
    whose first mesh state is the parameter itself)."""
    c = co.Collocation(arm, 3, 0.1, scheme=scheme)
    jac = c.solver.get_function("nlp_jac_g").sparsity_out(1)
    rows_with_entries = np.unique(np.asarray(jac.get_triplet()[0]))
    assert rows_with_entries.size == c.ng
    names = [n for n, _ in c.groups]
    assert ("initial state" in names) == (scheme == "legendre")
    x0 = np.linspace(0.1, 1.0, c.nx)
    X, _, _ = c.unpack(c.guess_constant(x0 + 1.0, np.zeros(c.nm)), x0)
    if scheme == "radau":
        np.testing.assert_array_equal(X[:, 0], x0)


def _assembled_and_whole_graph_derivatives(prob, w, p, lam_f, lam_g):
    """g and the dense Jacobian and Hessian IPOPT gets from the problem, and CasADi's AD of
    the whole NLP graph at the same point (the reference)."""
    import casadi as ca

    nlp = prob.nlp
    ref = ca.Function("ref", [nlp["x"], nlp["p"]],
                      [ca.jacobian(nlp["g"], nlp["x"]),
                       ca.triu(ca.hessian(lam_f * nlp["f"] + ca.dot(ca.DM(lam_g), nlp["g"]), nlp["x"])[0])])
    J_ref, H_ref = (ca.densify(m).full() for m in ref(w, p))
    g, J = prob.solver.get_function("nlp_jac_g")(w, p)
    H = prob.solver.get_function("nlp_hess_l")(w, p, lam_f, lam_g)
    return g, ca.densify(J).full(), ca.densify(H).full(), J_ref, H_ref


@pytest.mark.parametrize("scheme, objective, compiled", [("radau", "effort", True), ("radau", "effort", False),
                                                          ("legendre", "deviation", True)])
def test_assembled_derivatives_equal_casadi_ad_of_the_nlp(arm, scheme, objective, compiled):
    """The constraint Jacobian and Lagrangian Hessian IPOPT uses are assembled from one
    collocation point's derivatives (sparsity casts, a nonzero permutation for the alpha
    columns, constant mesh algebra), evaluated by CasADi's virtual machine or compiled to C;
    CasADi's own AD of the whole MX graph of the NLP is the independent reference.  At a
    random point inside the bounds, random multipliers."""
    c = co.Collocation(arm, 4, 0.3, scheme=scheme, objective=objective, compiled=compiled)
    assert c.compiled == compiled
    rng = np.random.default_rng(7)
    lo, hi = c.lbw.copy(), c.ubw.copy()
    lo[~np.isfinite(lo)], hi[~np.isfinite(hi)] = -1.0, 1.0
    w = lo + (hi - lo) * rng.uniform(0.3, 0.7, c.nw)
    p = np.concatenate([c.reduce(arm.steady_state(np.radians([50.0, 70.0]), np.full(6, 0.2), 0.3, 0.3)),
                        np.radians([40.0, 80.0]), [0.1, -0.2], rng.uniform(0, 1, c.nm)])
    lam_g, lam_f = rng.normal(size=c.ng), 0.7
    g, J, H, J_ref, H_ref = _assembled_and_whole_graph_derivatives(c, w, p, lam_f, lam_g)
    np.testing.assert_allclose(np.asarray(g).ravel(), np.asarray(c._g(w, p)).ravel(), rtol=0, atol=1e-12)
    for mine, want in ((J, J_ref), (H, H_ref)):
        assert np.abs(want).max() > 1.0            # not a comparison of zeros
        np.testing.assert_allclose(mine, want, rtol=0, atol=1e-12 * np.abs(want).max())


@pytest.mark.parametrize("compiled", [pytest.param(True, marks=pytest.mark.heavy), False])
def test_stiffness_goals_derivatives_equal_casadi_ad_of_the_nlp(arm, posture_B, compiled, monkeypatch):
    """Stiffness goals and output bands repeated over mesh points are point functions: their
    Jacobian and Hessian are taken at one mesh point and mapped (compiled or in the virtual
    machine), the given X_0's entries left out; at one point they stay on the graph's AD;
    CasADi's AD of the whole NLP graph (through the static stiffness calls) is the reference,
    at a random point and random multipliers, with other goal rows beside them."""
    from armocp.ocp import transcription

    # compiled (a minute's compilation once per machine, hence heavy) or the virtual machine
    monkeypatch.setattr(transcription, "POINT_ROWS_COMPILED_FROM", 1 if compiled else 10 ** 6)
    G = ocp.goals
    alpha = np.clip(posture_B.alpha, 0, 1)
    x0 = arm.steady_state(posture_B.q + np.radians([2.0, -2.0]), alpha, 0.3, 0.3)
    goals = [G.Effort(), G.JointTarget({"shoulder.q": posture_B.q[0], "elbow.q": posture_B.q[1]}), G.AtRest(),
             G.JointStiffness(at="every", bounds=(1.0, None)),
             G.EndpointStiffness(direction=(1.0, 0.5), bounds=(10.0, None)),
             G.OutputBand("BS.F", (0.0, 500.0), over=(0.0, 0.3)), G.OutputBand("hand.x", (0.0, 1.0), at=0.2)]
    prob = ocp.ArmProblem(arm, 0.3, 3, goals, start=x0).build()
    assert dict(prob.row_groups)["joint stiffness"].size == 4       # mesh points 0..3
    rng = np.random.default_rng(11)
    lo, hi = prob.lbw.copy(), prob.ubw.copy()
    lo[~np.isfinite(lo)], hi[~np.isfinite(hi)] = -1.0, 1.0
    w0 = prob.layout.pack(np.tile(prob.reduce(x0)[:, None], (1, 4)), np.tile(prob.reduce(x0)[:, None], (1, 6)),
                          np.tile(alpha[:, None], (1, 3)))
    w = np.clip(w0 * rng.uniform(0.97, 1.03, prob.nw), lo, hi)
    lam_g, lam_f = rng.normal(size=prob.ng), 0.7
    _, J, H, J_ref, H_ref = _assembled_and_whole_graph_derivatives(prob, w, np.zeros(prob.nlp["p"].numel()), lam_f, lam_g)
    rows = np.concatenate([dict(prob.row_groups)[n] for n in ("joint stiffness", "end-point stiffness", "BS.F band")])
    assert np.abs(H_ref).max() > 1.0 and np.abs(J_ref[rows]).max() > 0     # not a comparison of zeros
    for mine, want in ((J, J_ref), (H, H_ref)):
        np.testing.assert_allclose(mine, want, rtol=0, atol=1e-10 * np.abs(want).max())


def test_without_a_compiler_the_derivatives_fall_back_to_the_virtual_machine(posture_B, tmp_path, monkeypatch):
    """No C compiler and nothing cached: a clear warning naming the reason, and the same
    problem still solves (on the virtual machine)."""
    monkeypatch.setenv("ARMOCP_CACHE", str(tmp_path / "empty-cache"))
    monkeypatch.setenv("CC", "armocp-no-such-compiler")
    fresh = VirtualArm("va6", smooth=co.SHARPNESS)     # no compiled functions cached in-process
    with pytest.warns(RuntimeWarning, match=r"not compiled.*armocp-no-such-compiler.*virtual machine"):
        c = co.Collocation(fresh, 5, 0.5, objective="deviation")
    assert not c.compiled
    q, alpha = posture_B.q + np.radians([1.0, -1.0]), np.clip(posture_B.alpha, 0, 1)
    x0 = c.reduce(fresh.steady_state(q, alpha, 0.3, 0.3))
    sol = c.solve(x0, posture_B.q, alpha_ref=alpha, w0=c.guess_simulated(x0, alpha))
    assert sol.success and np.abs(sol.x[-1, :2] - posture_B.q).max() < 1e-8
