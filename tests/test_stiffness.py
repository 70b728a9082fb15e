"""Muscle, joint and end-point stiffness by AD (armocp.stiffness).

References: central finite differences of *numerically solved* equilibria -- each muscle's
steady state from ``Muscle.steady_state`` (a bracketing root solve on the force balance),
torques from those forces and the moment arms, hand forces from a numerical inverse
kinematics -- never the AD expressions under test.
"""

import math
import os

import numpy as np
import pytest

from armocp.arm import VirtualArm, limit_torque
from armocp.errors import ParameterError
from armocp import stiffness as st

DEG = math.pi / 180
PATH_FILE = os.environ.get("ARMOCP_PATH_FILE")  # None: the package's musculotendon paths
CASES = [  # (q in deg, alpha): a loaded co-contraction and a light, unbalanced pattern
    ((50.0, 70.0), [0.2, 0.3, 0.4, 0.25, 0.35, 0.3]),
    ((30.0, 95.0), [0.6, 0.5, 0.7, 0.55, 0.3, 0.65]),
]


@pytest.fixture(scope="module", params=[True, None], ids=["smooth", "exact"])
def arm(request):
    return VirtualArm("va6", smooth=request.param, path_file=PATH_FILE)


def equilibrium_forces(arm, q, alpha):
    lmt = arm.lmt(q)
    return np.array([arm.muscle[m].steady_state(alpha[i], lmt[i])["force"] for i, m in enumerate(arm.muscles)])


def equilibrium_torque(arm, q, alpha):
    """tau(q) = R(q)^T F_ss(q) + end stops, F_ss by a root solve at each q (N m)."""
    tau = arm.moment_arms(q).T @ equilibrium_forces(arm, q, alpha)
    return tau + np.asarray(limit_torque(q, arm.skeleton.lower, arm.skeleton.upper)).ravel()


def fd(fun, x, h):
    """Central differences of a vector function (columns = d/dx_j)."""
    return np.column_stack([(fun(x + h * e) - fun(x - h * e)) / (2 * h) for e in np.eye(len(x))])


def fd5(fun, x, h):
    """Five-point central differences (error O(h^4)), for nested differences."""
    return np.column_stack([(-fun(x + 2 * h * e) + 8 * fun(x + h * e) - 8 * fun(x - h * e) + fun(x - 2 * h * e))
                            / (12 * h) for e in np.eye(len(x))])


@pytest.mark.parametrize("qdeg,alpha", CASES)
def test_joint_stiffness_equals_finite_differences_of_equilibrium_torques(arm, qdeg, alpha):
    q = np.radians(qdeg)
    alpha = np.array(alpha)
    K = st.joint_stiffness(arm, q, alpha)
    Kfd = -fd(lambda qq: equilibrium_torque(arm, qq, alpha), q, 1e-5)
    assert np.max(np.abs(K - Kfd)) <= 1e-5 * np.max(np.abs(Kfd))
    assert np.allclose(K, K.T, rtol=0, atol=1e-12 * np.max(np.abs(K)))


@pytest.mark.parametrize("qdeg,alpha", CASES)
def test_muscle_stiffness_equals_finite_differences_of_settled_force(arm, qdeg, alpha):
    q = np.radians(qdeg)
    k = st.muscle_stiffness(arm, q, alpha)
    lmt = arm.lmt(q)
    h = 1e-7  # m
    for i, m in enumerate(arm.muscles):
        mus = arm.muscle[m]
        kfd = (mus.steady_state(alpha[i], lmt[i] + h)["force"] - mus.steady_state(alpha[i], lmt[i] - h)["force"]) / (2 * h)
        assert abs(k[i] - kfd) <= 1e-5 * abs(kfd), m


def test_stiffness_parts_muscle_geometric_limits(arm):
    """K_q = R^T diag(k) R + sum F_i d2Lmt_i/dq2 - dtau_lim/dq; the geometric (moment-arm
    derivative) term checked against finite differences of the moment arms."""
    q = np.radians([40.0, 85.0])
    alpha = np.array([0.4, 0.5, 0.6, 0.5, 0.4, 0.5])
    d = st.joint_stiffness(arm, q, alpha, parts=True)
    assert np.allclose(d["muscle"] + d["geometric"] + d["limits"], d["Kq"], rtol=0, atol=1e-10)
    R = arm.moment_arms(q)
    assert np.allclose(d["muscle"], R.T @ np.diag(d["k"]) @ R, rtol=1e-12, atol=1e-12)
    F = equilibrium_forces(arm, q, alpha)
    h = 1e-6
    # d2Lmt/dq2 = -dR/dq: row i of R differentiated along q
    dR = [fd(lambda qq, i=i: arm.moment_arms(qq)[i], q, h) for i in range(len(F))]
    geo = -sum(F[i] * dR[i] for i in range(len(F)))
    assert np.max(np.abs(d["geometric"] - geo)) <= 1e-5 * np.max(np.abs(geo))
    # well inside the joint ranges the end stops contribute nothing measurable
    assert np.max(np.abs(d["limits"])) < 1e-6


def hand_plane(arm, q):
    return np.asarray(arm.skeleton.frame_position("hand")(q)).ravel()[list(st.PLANE)]


@pytest.mark.parametrize("qdeg,alpha", [((50.0, 70.0), [0.2, 0.6, 0.7, 0.2, 0.6, 0.2]),
                                        ((30.0, 95.0), [0.6, 0.3, 0.3, 0.65, 0.3, 0.7])])
def test_endpoint_stiffness_equals_finite_differences_of_hand_force(arm, qdeg, alpha):
    """K_x = -dF/dx with F = J^-T tau the hand force at the settled state, through a
    numerical inverse kinematics; the patterns are not in equilibrium, so F != 0 and the
    force-dependent term matters."""
    q = np.radians(qdeg)
    alpha = np.array(alpha)
    out = st.endpoint_stiffness(arm, q, alpha)
    x0 = hand_plane(arm, q)

    def hand_force(x):
        qq = q.copy()
        for _ in range(30):  # Newton on the numeric forward kinematics
            J = fd5(lambda v: hand_plane(arm, v), qq, 1e-3)
            qq = qq - np.linalg.solve(J, hand_plane(arm, qq) - x)
        assert np.linalg.norm(hand_plane(arm, qq) - x) < 1e-13
        return np.linalg.solve(J.T, equilibrium_torque(arm, qq, alpha))

    F = hand_force(x0)
    assert np.linalg.norm(F) > 1.0  # N: the force-dependent term is exercised
    assert np.allclose(out["F_hand"], F, rtol=1e-6, atol=1e-9)
    Kfd = -fd5(hand_force, x0, 1e-4)
    assert np.max(np.abs(out["Kx"] - Kfd)) <= 1e-5 * np.max(np.abs(Kfd))
    # the force-dependent term: leaving it out changes K_x (by more than the tolerance)
    Jinv = np.linalg.inv(out["J"])
    Kx_no_force = Jinv.T @ st.joint_stiffness(arm, q, alpha) @ Jinv
    assert np.max(np.abs(Kx_no_force - Kfd)) > 1e-3 * np.max(np.abs(Kfd))


def test_ellipse_of_a_known_matrix():
    th = 30 * DEG
    Rot = np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])
    K = Rot @ np.diag([300.0, 100.0]) @ Rot.T
    e = st.stiffness_ellipse(K)
    assert e.major == pytest.approx(300.0) and e.minor == pytest.approx(100.0)
    assert e.angle == pytest.approx(th)
    assert e.area == pytest.approx(math.pi * 3e4)
    assert e.anisotropy == pytest.approx(3.0) and e.asymmetry < 1e-15
    pts = e.points(400)
    r = np.linalg.norm(pts, axis=1)
    assert r.max() == pytest.approx(300.0, rel=1e-4) and r.min() == pytest.approx(100.0, rel=1e-4)
    # every point is K d for a unit displacement d
    d = np.linalg.solve(K, pts.T)
    assert np.allclose(np.linalg.norm(d, axis=0), 1.0)


def test_errors_name_the_bad_value():
    with pytest.raises(ParameterError, match="2 x 2"):
        st.stiffness_ellipse(np.eye(3))
    arm15 = VirtualArm("va15", smooth=True, path_file=PATH_FILE)
    with pytest.raises(ParameterError, match="two-joint"):
        st.endpoint_stiffness(arm15, [0.5, 1.0, 0.0], 0.3)
