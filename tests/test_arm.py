"""The integrated virtual arm and its forward simulation (issue: the Fig. 7 experiment).

References: numeric Pinocchio and finite differences of Lmt for the torque wiring; the
paper's claims (Fig. 6 operating range, Fig. 7 settling) for behaviour; physics (a passive
arm cannot gain energy) for the assembly.
"""

import json
import math

import numpy as np
import pinocchio as pin
import pytest
from scipy.integrate import quad
from scipy.optimize import brentq

from armocp import gto
from armocp.arm import CONFIGS, VirtualArm
from armocp.errors import ModelFileError, ParameterError, SolverError, UnknownNameError
from armocp.problems import builtin, run_simulation
from armocp.simulation import simulate

DEG = math.pi / 180
# physiological ranges used below (documented in the README): spindle afferents fire at
# most a few hundred pulses/s (Ia up to ~335 pps in the fastest Mileusnic 2006 Fig. 3
# ramp); Ib at most the GTO relation at F = F0.
MAX_SPINDLE_RATE = 500.0


@pytest.fixture(scope="module")
def va6():
    return VirtualArm("va6")


def test_names_and_layout(va6):
    assert va6.muscles == ["DP", "PC", "BS", "Tlt", "Bsh", "Tlh"]
    assert len(set(va6.x_names)) == va6.nx
    for j in ("shoulder", "elbow"):
        for s in ("q", "qdot", "qddot"):
            assert f"{j}.{s}" in va6.y_names
    for m in va6.muscles:
        for s in ("u", "activation", "F", "Lmt", "Lce", "Vce", "Ia", "II", "Ib"):
            assert f"{m}.{s}" in va6.y_names
        for k in ("alpha", "gamma_stat", "gamma_dyn"):
            assert f"{k}.{m}" in va6.u_names
    assert {"hand.x", "hand.y", "hand.z"} <= set(va6.y_names)


def test_steady_state_is_settled_and_torques_are_wired_right(va6):
    """At a steady state the muscle and spindle derivatives vanish, and the joint
    acceleration is numeric Pinocchio's ABA of tau = R^T F with R from finite differences."""
    q = np.array([50 * DEG, 70 * DEG])
    alpha = [0.2, 0.3, 0.4, 0.25, 0.35, 0.3]
    x = va6.steady_state(q, alpha, 0.3, 0.3)
    u = va6.inputs(alpha, 0.3, 0.3)
    xdot = np.asarray(va6.f(x, u)).ravel()
    assert np.max(np.abs(xdot[2 * va6.nq:])) < 1e-7
    y = va6.outputs(x, u)
    F = np.array([y[f"{m}.F"] for m in va6.muscles])
    h = 1e-6
    R = np.column_stack([-(va6.lmt(q + h * e) - va6.lmt(q - h * e)) / (2 * h) for e in np.eye(2)])
    from armocp.arm import limit_torque

    sk = va6.skeleton
    tau = R.T @ F + np.asarray(limit_torque(q, sk.lower, sk.upper)).ravel()
    qdd_ref = pin.aba(sk.model, sk.model.createData(), q, np.zeros(2), tau)
    assert xdot[2:4] == pytest.approx(qdd_ref, rel=1e-6, abs=1e-6)


def _physiological(arm, res):
    for m in arm.muscles:
        mus = arm.muscle[m]
        F = res[f"{m}.F"]
        assert np.all(F <= mus.F0) and np.all(F >= 0), m
        for s in ("Ia", "II"):
            assert np.all((res[f"{m}.{s}"] >= 0) & (res[f"{m}.{s}"] <= MAX_SPINDLE_RATE)), (m, s)
        assert np.all((res[f"{m}.Ib"] >= 0) & (res[f"{m}.Ib"] <= gto.ib(1.0) + 1e-9)), m


def test_fig7_oscillates_then_settles_within_physiological_ranges(tmp_path):
    arm, res, problem = run_simulation(builtin("fig7"))
    assert res.t[-1] == pytest.approx(2.0)
    late = res.t >= 1.5
    for j in arm.joints:
        qd = res[f"{j}.qdot"]
        assert np.max(np.abs(qd[late])) < 1 * DEG, j  # settled: below 1 deg/s from 1.5 s
    # an initial oscillation: a joint velocity reverses (beyond 1 deg/s) before settling
    reversals = 0
    for j in arm.joints:
        qd = res[f"{j}.qdot"][res.t < 1.5]
        big = qd[np.abs(qd) > 1 * DEG]
        reversals += int(np.sum(np.diff(np.sign(big)) != 0))
    assert reversals >= 1
    _physiological(arm, res)
    for m in arm.muscles:
        lce = res[f"{m}.Lce"] / arm.muscle[m].L0
        assert 0.45 <= lce.min() and lce.max() <= 1.0, (m, lce.min(), lce.max())
    files = res.save(tmp_path)
    header = files[0].read_text().splitlines()[0].split(",")
    meta = json.loads(files[1].read_text())
    assert header[0] == "t" and "elbow.q" in header and meta["units"]["BS.F"] == "N"
    assert meta["status"] == "ok" and np.load(files[2])["x"].shape == (len(res.t), arm.nx)


def _tendon_length_at(mus, force_norm):
    """Normalised tendon length LT (Lse0) carrying force_norm (F0): the root of F_SE(LT) = F."""
    return brentq(lambda LT: float(mus.fse(LT)) - force_norm, 0.5, 1.5, xtol=1e-12)


def test_fig6_operating_range_over_the_range_of_motion():
    """Fig. 6: passive steady-state Lce/Lce0 of every va15 muscle over the range of motion.

    The paper's band is [0.45, 1.0].  With Table 3's parameters it cannot hold everywhere,
    for two reasons that the test checks instead of the band where the band fails:
    - top: VM's Lmax (the fascicle length at Lmt = Lmt_max) is 1.0 to 1.08 L0 for
      Table 3's L0, Lse0 and Lmt_max, so a muscle stretched to Lmt_max sits above 1.0; a path
      longer than Lmt_max adds at most the excess length to the fascicle;
    - bottom: where the musculotendon excursion over the range of motion exceeds what the
      band can take up, (1 - 0.45) L0 of fascicle plus the tendon's passive length range,
      no tuning of the band's top would keep the bottom above 0.45.
    """
    arm = VirtualArm("va15")
    sk = arm.skeleton
    grid = [np.linspace(lo, hi, 7) for lo, hi in zip(sk.lower, sk.upper)]
    Q = np.array(np.meshgrid(*grid)).reshape(3, -1).T
    L = np.array([arm.lmt(q) for q in Q])
    rows, failures = [], []
    for i, m in enumerate(arm.muscles):
        mus = arm.muscle[m]
        lce = np.array([mus.steady_state(0.0, lmt)["Lce_norm"] for lmt in L[:, i]])
        lo, hi = lce.min(), lce.max()
        excursion = L[:, i].max() - L[:, i].min()
        # tendon's passive length range: from 1e-6 F0 up to the force of PE1 at Lmax
        F_top = float(mus.fpe1(mus.Lmax, 0.0))
        tendon_range = mus.Lse0 * (_tendon_length_at(mus, F_top) - _tendon_length_at(mus, 1e-6))
        capacity = (1.0 - 0.45) * mus.L0 + tendon_range
        top_bound = max(1.0, mus.Lmax) + max(0.0, L[:, i].max() - mus.Lmt_max) / mus.L0 + 1e-3
        rows.append(f"  {m:4s} {lo:.3f} .. {hi:.3f}   Lmax {mus.Lmax:.3f}   excursion {excursion / mus.L0:.2f} L0"
                    f" (band takes {capacity / mus.L0:.2f} L0)")
        if hi > top_bound:
            failures.append(f"{m}: top {hi:.3f} above {top_bound:.3f}")
        if lo < 0.45 and excursion <= capacity:
            failures.append(f"{m}: bottom {lo:.3f} below 0.45 although the excursion fits the band")
    table = "\n".join(rows)
    print("\npassive Lce/Lce0 over the range of motion (7 x 7 x 7 postures):\n" + table)
    assert not failures, "\n".join(failures) + "\n" + table


def _energy(arm, res):
    """Mechanical energy (J) of a passive (alpha = 0) arm along a simulation:
    skeleton kinetic energy + fascicle-mass kinetic energy + elastic energies of the
    tendons (SE), the parallel elements (PE1, elastic part) and the joint end stops, each
    potential by quadrature of its force from a fixed reference length."""
    sk = arm.skeleton
    m_, d_ = sk.model, sk.model.createData()
    from armocp.arm import limit_torque

    E = np.zeros(len(res.t))
    for k in range(len(res.t)):
        q = np.array([res[f"{j}.q"][k] for j in arm.joints])
        v = np.array([res[f"{j}.qdot"][k] for j in arm.joints])
        E[k] += pin.computeKineticEnergy(m_, d_, q, v)
        for j, name in enumerate(arm.joints):  # end stops: U = -int tau dq
            lo, hi = sk.lower[j], sk.upper[j]
            f = lambda s, j=j: -float(np.asarray(limit_torque(np.full(sk.nq, s), sk.lower, sk.upper)).ravel()[j])
            E[k] += quad(f, 0.5 * (lo + hi), q[j])[0]
        for m in arm.muscles:
            mus = arm.muscle[m]
            L, V = res[f"{m}.Lce"][k] / mus.L0, res[f"{m}.Vce"][k] / mus.L0
            LT = (res[f"{m}.Lmt"][k] - mus.L0 * L) / mus.Lse0
            E[k] += 0.5 * mus.m_eff * (mus.L0 * V) ** 2
            E[k] += mus.F0 * mus.Lse0 * quad(lambda s: float(mus.fse(s)), 0.5, LT)[0]
            E[k] += mus.F0 * mus.L0 * quad(lambda s: float(mus.fpe1(s, 0.0)), 0.5, L)[0]
    return E


def test_passive_arm_never_gains_energy(va6):
    q0 = np.array([40 * DEG, 60 * DEG])
    x0 = va6.steady_state(q0)  # passive state at q0 ...
    x0[va6.index("shoulder.qdot")] = 1.0  # ... released with a push (rad/s)
    x0[va6.index("elbow.qdot")] = -1.5
    res = simulate(va6, 5.0, va6.inputs(0.0, 0.0, 0.0), x0, dt=0.01, rtol=1e-9, atol=1e-11)
    E = _energy(va6, res)
    print(f"\nenergy: start {E[0]:.5f} J, end {E[-1]:.5f} J, largest rise between samples {np.max(np.diff(E)):.2e} J")
    assert E[-1] < E[0]
    assert np.max(np.diff(E)) <= 1e-6 * E[0]


def test_tolerance_convergence(va6):
    arm, ref, _ = run_simulation(builtin("fig7"))
    x0 = ref.x[0]
    tight = simulate(va6, 2.0, ref.u[0], x0, rtol=1e-10, atol=1e-12)
    loose = simulate(va6, 2.0, ref.u[0], x0)  # the defaults: rtol 1e-6, atol 1e-6
    for j in va6.joints:
        assert np.max(np.abs(loose[f"{j}.q"] - tight[f"{j}.q"])) < 1e-3


def test_massless_arm_on_idas_agrees_with_the_muscle_mass_arm():
    """The massless-fascicle DAE (IDAS) and the muscle-mass ODE (CVODES) on the Fig. 7 run:
    VM's fascicle mass is small, so the two must move the arm alike."""
    arm, ref, problem = run_simulation(builtin("fig7"))
    ml = VirtualArm("va6", massless=True)
    q0 = [problem["q0"][j] for j in ml.joints]
    x0 = ml.steady_state(q0, **problem["initial_inputs"])
    res = simulate(ml, 2.0, ml.inputs(**problem["inputs"]), x0)
    assert res.settings["method"] == "idas"
    for j in ml.joints:
        assert np.max(np.abs(res[f"{j}.q"] - ref[f"{j}.q"])) < 0.05 * DEG, j
    for m in ml.muscles:
        assert np.max(np.abs(res[f"{m}.F"] - ref[f"{m}.F"])) < 0.01 * ml.muscle[m].F0, m


def test_va6_equals_va15_with_the_forearm_locked():
    """The 15-muscle arm with the forearm locked at 0 and the nine extra muscles at alpha = 0
    differs from va6 only by the extra muscles' (passive) forces: the shared muscles and
    spindles evolve identically, and the joint accelerations differ by exactly
    M(q)^-1 R_extra(q)^T F_extra."""
    va6 = VirtualArm("va6")
    big = VirtualArm(None, muscles=CONFIGS["va15"]["muscles"], locked={"forearm": 0.0})
    extra = [m for m in big.muscles if m not in va6.muscles]
    q = np.array([70 * DEG, 80 * DEG])
    alpha6 = dict(zip(va6.muscles, [0.3, 0.2, 0.4, 0.3, 0.2, 0.3]))
    x6 = va6.steady_state(q, alpha6, 0.3, 0.3)
    x6[va6.index("shoulder.qdot")], x6[va6.index("elbow.qdot")] = 0.4, -0.7
    xb = big.steady_state(q, alpha6, 0.3, 0.3)
    for i, n in enumerate(va6.x_names):  # same state for everything shared
        xb[big.index(n)] = x6[i]
    u6, ub = va6.inputs(alpha6, 0.3, 0.3), big.inputs(alpha6, 0.3, 0.3)
    f6, fb = np.asarray(va6.f(x6, u6)).ravel(), np.asarray(big.f(xb, ub)).ravel()
    for i, n in enumerate(va6.x_names[4:], start=4):
        assert fb[big.index(n)] == pytest.approx(f6[i], rel=1e-12, abs=1e-12), n
    yb = big.outputs(xb, ub)
    F_extra = np.array([yb[f"{m}.F"] for m in extra])
    R_extra = big.moment_arms(q)[[big.muscles.index(m) for m in extra]]
    M = np.asarray(va6.skeleton.crba(q))
    dqdd = np.linalg.solve(M, R_extra.T @ F_extra)
    assert fb[2:4] - f6[2:4] == pytest.approx(dqdd, rel=1e-9, abs=1e-9)


def test_sweep_alpha_gamma_postures_has_no_failures(va6):
    rng = np.random.default_rng(7)
    sk = va6.skeleton
    postures = rng.uniform(sk.lower + 10 * DEG, sk.upper - 10 * DEG, size=(10, 2))
    failures = []
    for q in postures:
        for a in (0.0, 0.5, 1.0):
            for g in (0.0, 0.5, 1.0):
                x0 = va6.steady_state(q, a, g, g)
                try:
                    res = simulate(va6, 0.3, va6.inputs(a, g, g), x0, dt=0.01)
                except SolverError as exc:
                    failures.append((np.degrees(q).round(1), a, g, str(exc)))
                    continue
                assert np.all(np.isfinite(res.y)), (q, a, g)
    assert not failures, failures


def test_integrator_failure_keeps_the_samples(va6):
    x0 = va6.steady_state(np.array([60 * DEG, 80 * DEG]), 0.3, 0.3, 0.3)
    with pytest.raises(SolverError, match="between t =") as info:
        simulate(va6, 1.0, va6.inputs(0.3, 0.3, 0.3), x0, max_steps=5, chunk=0.1)
    assert info.value.result.t[0] == 0.0 and info.value.result.status == "failed"


def test_bad_input_is_named(va6, tmp_path):
    with pytest.raises(UnknownNameError, match="'XX'"):
        VirtualArm(None, muscles=["BS", "XX"])
    with pytest.raises(ParameterError, match="alpha out of range"):
        va6.inputs(alpha=1.5)
    with pytest.raises(ParameterError, match="NaN"):
        va6.inputs(alpha=[0.1, np.nan, 0, 0, 0, 0])
    with pytest.raises(ParameterError, match="expected 6"):
        va6.inputs(alpha=[0.1, 0.2])
    with pytest.raises(UnknownNameError, match="'BR'"):
        va6.inputs(alpha={"BR": 0.2})
    with pytest.raises(ParameterError, match="expected 153|x0 must be"):
        simulate(va6, 1.0, None, np.zeros(3))
    with pytest.raises(ParameterError, match="t_end"):
        simulate(va6, -1.0)
    bad = tmp_path / "bad.toml"
    bad.write_text("kind = 'simulation'\n[model]\nconfig = 'va6'\n[initial]\nq_deg = { shoulder = 'x' }\n")
    with pytest.raises(ModelFileError, match="shoulder"):
        run_simulation(bad)
    bad.write_text("[model\n")
    with pytest.raises(ModelFileError, match="malformed TOML"):
        run_simulation(bad)


def test_input_forms_piecewise_and_function_of_time_agree(va6):
    q0 = np.array([50 * DEG, 80 * DEG])
    x0 = va6.steady_state(q0, 0.3, 0.3, 0.3)
    u1, u2 = va6.inputs(0.3, 0.3, 0.3), va6.inputs(0.6, 0.3, 0.3)
    tol = {"rtol": 1e-9, "atol": 1e-11}
    piecewise = simulate(va6, 0.6, [(0.0, u1), (0.3, u2)], x0, dt=0.01, **tol)
    timed = simulate(va6, 0.6, lambda t: u1 if t < 0.3 - 1e-9 else u2, x0, dt=0.01, **tol)
    as_dict = simulate(va6, 0.6, {"alpha": 0.3, "gamma_stat": 0.3, "gamma_dyn": 0.3}, x0, dt=0.01, **tol)
    assert np.array_equal(piecewise.x, timed.x)
    assert piecewise["alpha.BS"][piecewise.t < 0.3] == pytest.approx(0.3)
    assert piecewise["alpha.BS"][piecewise.t >= 0.3] == pytest.approx(0.6)
    # up to and including the step time, the piecewise run is the constant-input run, to the
    # integration tolerance (CVODES stops at the input change, so its steps differ): the
    # new input acts from t = 0.3 s on, not on the interval before it
    early = as_dict.t < 0.3 + 1e-9
    assert np.max(np.abs(as_dict.x[early] - piecewise.x[early])) < 1e-6
    assert not np.allclose(as_dict["elbow.q"][-1], piecewise["elbow.q"][-1])


def test_cli_simulate_writes_data_and_figure_and_fails_clearly(tmp_path, capsys):
    from armocp.cli import main

    assert main(["simulate", "--builtin", "fig7", "--out", str(tmp_path), "--quiet"]) == 0
    for name in ("simulation.csv", "simulation.json", "simulation.npz", "simulation.png"):
        assert (tmp_path / name).stat().st_size > 0, name
    bad = tmp_path / "bad.toml"
    bad.write_text("kind = 'simulation'\n[model]\nconfig = 'va7'\n[initial]\nq_deg = {}\n[inputs]\n[simulation]\nt_end = 1.0\n")
    assert main(["simulate", str(bad), "--out", str(tmp_path / "x")]) == 2
    assert "'va7'" in capsys.readouterr().err


def test_cli_reproduce_writes_every_figure(tmp_path):
    from armocp.cli import main

    assert main(["reproduce", "--out", str(tmp_path), "--quiet"]) == 0
    for rel in ("fig5/moment_arms.png", "fig6/operating_range.png", "fig6/operating_range.csv",
                "fig7/simulation.png", "fig7/simulation.csv", "fig8_9/fig8.png", "fig8_9/fig9.png",
                "fig8_9/ellipses.png"):
        assert (tmp_path / rel).stat().st_size > 0, rel
    rows = (tmp_path / "fig6/operating_range.csv").read_text().splitlines()
    assert rows[0] == "muscle,Lce_min_L0,Lce_max_L0" and len(rows) == 16


def test_piecewise_input_is_held_on_the_interval_that_starts_at_its_time(va6):
    # a single muscle's drive switched on for one 20 ms output interval: the response must
    # begin in that interval (not before it), and match a run whose grid is split at the
    # switching times (an independent use of the integrator: constant input per run)
    q0 = np.array([50 * DEG, 80 * DEG])
    x0 = va6.steady_state(q0, 0.1, 0.3, 0.3)
    lo, hi = va6.inputs(0.1, 0.3, 0.3), va6.inputs(0.1, 0.3, 0.3)
    hi[va6.u_names.index("alpha.BS")] = 0.9
    grid = np.arange(0.0, 0.1001, 0.02)
    pulse = simulate(va6, 0.1, [(0.0, lo), (0.04, hi), (0.06, lo)], x0, t_grid=grid, rtol=1e-8, atol=1e-10)
    a = simulate(va6, 0.04, lo, x0, t_grid=[0.0, 0.04], rtol=1e-8, atol=1e-10)
    b = simulate(va6, 0.02, hi, a.x[-1], t_grid=[0.0, 0.02], rtol=1e-8, atol=1e-10)
    c = simulate(va6, 0.04, lo, b.x[-1], t_grid=[0.0, 0.02, 0.04], rtol=1e-8, atol=1e-10)
    # equal to the global error of two rtol-1e-8 integrations on different step sequences
    # (measured <= 6e-7 relative); a one-interval shift of the input moves states by > 1e-3
    for k, ref in ((2, a), (3, b), (5, c)):
        np.testing.assert_allclose(pulse.x[k], ref.x[-1], rtol=1e-5, atol=1e-8)
    assert np.max(np.abs(pulse.x[3] - pulse.x[2])) > 1e-3   # the pulse did act on [0.04, 0.06)
