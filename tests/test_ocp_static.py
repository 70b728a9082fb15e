"""The static problem composed of the dynamic problem's goals (armocp.ocp.static): it
reproduces the posture recipe, its goals report what armocp.stiffness, the skeleton and the
settled spindle give at the same equilibrium, its equilibrium is one of the arm's ODE, and an
afferent band with gamma as a control holds at the settled spindle rate."""

import numpy as np
import pytest

from armocp import ocp, spindle
from armocp.arm import VirtualArm
from armocp.errors import ParameterError
from armocp.ocp import goals as G
from armocp.ocp.static import StaticProblem
from armocp.stiffness import endpoint_stiffness, joint_stiffness, static_model

Q_B = np.radians([50.0, 70.0])


@pytest.fixture(scope="module")
def arm():
    return VirtualArm("va6", smooth=20.0)


@pytest.fixture(scope="module")
def posture_B(arm):
    return ocp.solve_posture(arm, Q_B, stiffness=2.0)


def test_static_composition_reproduces_the_posture_recipe(arm, posture_B):
    """Least sum alpha^2 at B with lambda_min(K_q) >= 2 N m/rad, composed of Effort,
    JointTarget and JointStiffness.  Started at solve_posture's optimum with IPOPT's warm
    start it stays there: the two formulations share that optimum.  (The problem is not
    convex: from alpha = 0.3 this formulation reaches another pattern, the mono-articular
    elbow extensor instead of the bi-articular one, checked here to hold B with the
    stiffness floor by armocp.stiffness.)"""
    goals = [G.Effort(), G.JointTarget(Q_B), G.JointStiffness(bounds=(2.0, None))]
    cold = StaticProblem(arm, goals).solve(Q_B)
    Kq = joint_stiffness(arm, cold.q, cold.alpha, cold.lce_norm)
    sm = static_model(arm)
    assert np.linalg.eigvalsh(Kq)[0] >= 2.0 - 1e-6
    assert np.abs(np.asarray(sm.torque(cold.q, cold.alpha, cold.lce_norm))).max() < 1e-6
    assert np.abs(np.asarray(sm.residual(cold.q, cold.alpha, cold.lce_norm))).max() < 1e-6
    np.testing.assert_allclose(cold.q, Q_B, atol=1e-9)
    assert cold.objective == pytest.approx(np.sum(cold.alpha ** 2), rel=1e-12)
    prob = StaticProblem(arm, goals, ipopt={"warm_start_init_point": "yes", "mu_init": 1e-9, "bound_push": 1e-12,
                                            "bound_frac": 1e-12})
    s = prob.solve(w0=np.concatenate([posture_B.alpha, posture_B.lce_norm, posture_B.q]))
    assert s.success
    # a drive at its bound 0 sits within the interior point's complementarity of it (a few 1e-6)
    np.testing.assert_allclose(s.alpha, posture_B.alpha, atol=1e-5)
    np.testing.assert_allclose(s.lce_norm, posture_B.lce_norm, atol=1e-6)
    assert s.objective == pytest.approx(posture_B.objective, rel=1e-7)
    assert s.goals["joint stiffness"] == pytest.approx(2.0, abs=1e-6)
    # the equilibrium is one of the arm's ODE: every state derivative zero there
    xdot = np.asarray(prob.ode.f(s.x, s.u)).ravel() / prob.ode.defect_scale
    assert np.abs(xdot).max() < 1e-6


def test_static_goal_values_known_at_B(arm, posture_B):
    """B's pattern held by bounds (q and Lce then follow from the balances): each goal's
    value is the quantity computed independently at B -- sum alpha^2 and sum w alpha^3 by
    hand, the stiffness by armocp.stiffness, the hand by the skeleton's kinematics, Ia by
    the settled spindle (gamma 0.3)."""
    a = np.clip(posture_B.alpha, 0, 1)
    goals = [G.Effort(weight=0.0), G.Effort(weights={"alpha.BS": 3.0}, power=3, weight=0.0, name="cubic"),
             G.JointTarget(Q_B, weight=0.0),
             G.JointStiffness(weight=0.0), G.JointStiffness(direction=(1.0, 1.0), weight=0.0, name="Kq11"),
             G.EndpointStiffness(direction=(0.0, 2.0), weight=0.0),
             G.EndpointStiffness(measure="area", weight=0.0, name="area"),
             G.HandAt((0.4, 0.1), weight=0.0), G.OutputTracking("BS.Ia", 0.0, weight=0.0)]
    prob = StaticProblem(arm, goals, bounds={f"alpha.{m}": (v, v) for m, v in zip(arm.muscles, a)})
    assert "BS.Ia" in prob.ode.y_names
    s = prob.solve(Q_B)
    np.testing.assert_allclose(s.q, posture_B.q, atol=1e-7)
    Kq = joint_stiffness(arm, posture_B.q, a, posture_B.lce_norm)
    ep = endpoint_stiffness(arm, posture_B.q, a, posture_B.lce_norm)
    v = s.goals
    assert v["effort"] == pytest.approx(np.sum(a ** 2), rel=1e-12)
    assert v["cubic"] == pytest.approx(np.sum(a ** 3) + 2 * a[arm.muscles.index("BS")] ** 3, rel=1e-12)
    np.testing.assert_allclose(v["joint target"], 0.0, atol=1e-7)
    assert v["joint stiffness"] == pytest.approx(np.linalg.eigvalsh(Kq)[0], abs=1e-5)
    assert v["Kq11"] == pytest.approx(Kq.sum() / 2, rel=1e-5)
    assert v["end-point stiffness"] == pytest.approx(ep["Kx"][1, 1], rel=1e-5)
    assert v["area"] == pytest.approx(ep["ellipse"].area, rel=1e-5)
    np.testing.assert_allclose(v["hand target"], ep["p"] - [0.4, 0.1], atol=1e-7)
    ia = spindle.settled(s.lce_norm[arm.muscles.index("BS")], 0.3, 0.3)[0]
    assert v["BS.Ia tracking"] == pytest.approx(ia, rel=1e-9)
    assert s["BS.Ia"] == pytest.approx(ia, rel=1e-9)


def test_static_afferent_band_with_gamma_as_control(arm, posture_B):
    """At B with lambda_min >= 2, BS's Ia at least 10 pulses/s above its rate at gamma 0.3,
    least alpha effort plus least deviation of the gammas from 0.3: the band holds at its
    floor (the settled spindle's own Ia at the solution's Lce and gammas) and gamma moved."""
    gam = [f"gamma_{k}.{m}" for k in ("stat", "dyn") for m in arm.muscles]
    floor = posture_B.Ia[arm.muscles.index("BS")] + 10.0
    prob = StaticProblem(arm, [G.Effort(), G.Deviation([0.3] * len(gam), gam, name="fusimotor deviation"),
                               G.JointTarget(Q_B), G.JointStiffness(bounds=(2.0, None)),
                               G.OutputBand("BS.Ia", (floor, None), at="final")], gamma=True)
    s = prob.solve(Q_B)
    i = arm.muscles.index("BS")
    ia = spindle.settled(s.lce_norm[i], s["gamma_stat.BS"], s["gamma_dyn.BS"])[0]
    assert ia == pytest.approx(floor, abs=1e-6)
    assert max(abs(s["gamma_stat.BS"] - 0.3), abs(s["gamma_dyn.BS"] - 0.3)) > 0.02


def test_trajectory_goals_are_refused_on_a_static_problem(arm):
    with pytest.raises(ParameterError, match="needs a trajectory"):
        StaticProblem(arm, [G.Effort(), G.Periodic()])


def test_maximise_a_stiffness_reaches_the_capacity_of_stiffness_capacity(arm):
    """Maximise(JointStiffness()) with the same small effort term, composed from goals, finds
    the capacity that ocp.stiffness_capacity computes with its own problem; the pattern's
    lambda_min(K_q) checked by armocp.stiffness."""
    cap = ocp.stiffness_capacity(arm, Q_B)
    s = StaticProblem(arm, [G.JointTarget(Q_B), G.Effort(weight=1e-3),
                            G.Maximise(G.JointStiffness(), name="most")]).solve(Q_B)
    assert s.success
    assert -s.goals["most"] == pytest.approx(cap.k_floor, rel=1e-4)
    assert np.linalg.eigvalsh(joint_stiffness(arm, s.q, s.alpha, s.lce_norm))[0] == pytest.approx(-s.goals["most"], rel=1e-6)
    with pytest.raises(ParameterError, match="is not a goal"):
        G.Maximise("joint stiffness")
