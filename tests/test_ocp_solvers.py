"""The NLP solver of a dynamic problem: FATROP beside IPOPT (armocp.ocp.solvers).

FATROP and IPOPT solve the same transcribed problem (the same Radau collocation; FATROP's
mesh states are variables tied by continuity rows, which changes the NLP's form, not its
solution): they must reach the same optimum, and the plan must follow the ODE integrated
by CVODES under its controls.  Coarse meshes and a small ODE keep these cheap; one arm hold
checks the arm's problem at 4 intervals.
"""

import casadi as ca
import numpy as np
import pytest

from armocp.errors import ParameterError
from armocp.ocp import ODE, DynamicProblem, goals as G

pytestmark = pytest.mark.skipif(not ca.has_nlpsol("fatrop"), reason="this CasADi has no FATROP plugin")

#: both solvers to a tolerance at which objectives agree to 1e-6 relative
TIGHT = {"tol": 1e-10, "constr_viol_tol": 1e-10}
LINK = 0.3      # m: hand distance per rad of the joint


def one_joint_arm():
    """A joint driven by two antagonist first-order activations (tau = 40 ms) with viscous
    damping: states q (rad), v (rad/s), a_flex, a_ext; drives in [0, 1]; the "hand" is at
    LINK * q along an arc; the output "drive power" is v (u_flex - u_ext)."""
    x, u = ca.SX.sym("x", 4), ca.SX.sym("u", 2)
    torque = 2.0 * (x[2] - x[3]) - 0.5 * x[1]
    f = ca.Function("f", [x, u], [ca.vertcat(x[1], torque / 0.05, (u[0] - x[2]) / 0.04, (u[1] - x[3]) / 0.04)])
    y = ca.Function("y", [x, u], [ca.vertcat(LINK * x[0], 0.0 * x[0], x[1] * (u[0] - u[1]))])
    return ODE(f, ["q", "v", "a_flex", "a_ext"], ["u_flex", "u_ext"], u_bounds={"u_flex": (0, 1), "u_ext": (0, 1)},
               x_bounds={"a_flex": (0, 1), "a_ext": (0, 1)}, outputs=y, y_names=["hand.x", "hand.z", "drive power"],
               positions=["q"], speeds=["v"], name="one joint")


def _solve_both(goals, T, N, guess_u):
    ode = one_joint_arm()
    sols = {}
    for solver in ("ipopt", "fatrop"):
        prob = DynamicProblem(ode, T, N, list(goals), solver=solver, ipopt=TIGHT, compiled=False)
        sols[solver] = prob.solve(w0=prob.guess_constant([0.0, 0.0, guess_u, guess_u], [guess_u, guess_u]))
    return sols


def _resimulation_error_m(sol):
    x = sol.resimulate()
    return LINK * np.abs(x[:, 0] - sol["q"]).max()


@pytest.mark.parametrize("task", ["hold", "reach"])
def test_fatrop_and_ipopt_reach_the_same_optimum(task):
    """Hold (pushed 0.1 rad off with co-contraction 0.2, back at rest in 0.5 s, least
    deviation from the co-contraction) and least-effort reach (0 -> 0.8 rad in 0.5 s) on 10
    intervals: the same objective to 1e-6 relative, the same plan, and both plans re-simulate
    within 1 mm of the hand."""
    if task == "hold":
        goals = [G.InitialState([0.1, 0.0, 0.2, 0.2]), G.FinalState([0.0, 0.0], ["q", "v"]),
                 G.Deviation([0.2, 0.2], ["u_flex", "u_ext"])]
    else:
        goals = [G.InitialState([0.0, 0.0, 0.0, 0.0]), G.FinalState([0.8, 0.0], ["q", "v"]), G.Effort(["u_flex", "u_ext"])]
    sols = _solve_both(goals, 0.5, 10, 0.2)
    ip, fa = sols["ipopt"], sols["fatrop"]
    assert ip.success and fa.success
    assert abs(fa.objective - ip.objective) <= 1e-6 * abs(ip.objective), (fa.objective, ip.objective)
    np.testing.assert_allclose(fa.u, ip.u, atol=1e-4)
    for s in (ip, fa):
        assert _resimulation_error_m(s) < 1e-3


def test_the_solver_choice_is_honoured_and_reported(tmp_path):
    """The NLP is handed to the solver asked for (FATROP's statistics carry its stage sizes:
    10 stages of (no state, 2 drives + 2 x 4 collocation states) then (4 states, 8), and
    a last stage of the 4 final states), and the solution, its stages and its JSON name it."""
    import json

    goals = [G.InitialState([0.0, 0.0, 0.0, 0.0]), G.FinalState([0.8, 0.0], ["q", "v"]), G.Effort(["u_flex", "u_ext"])]
    prob = DynamicProblem(one_joint_arm(), 0.5, 10, goals, solver="fatrop", compiled=False)
    sol = prob.solve(w0=prob.guess_constant([0.0, 0.0, 0.2, 0.2], [0.2, 0.2]))
    st = prob.solver.stats()
    assert "fatrop" in st and st["N"] == 10
    assert list(st["nx"]) == [0] + [4] * 10 and list(st["nu"]) == [2 + 2 * 4] * 10 + [0]
    assert sol.summary()["solver"] == "fatrop" and sol.stages[-1]["solver"] == "fatrop"
    assert sol.status == "Solve_Succeeded"
    sol.save(tmp_path, "plan")
    assert json.loads((tmp_path / "plan.json").read_text())["solver"] == "fatrop"
    ip = DynamicProblem(one_joint_arm(), 0.5, 10, goals, compiled=False)
    assert ip.solve(w0=ip.guess_constant([0.0, 0.0, 0.2, 0.2], [0.2, 0.2])).summary()["solver"] == "ipopt"
    assert "fatrop" not in ip.solver.stats()


def test_a_bad_solver_name_is_refused():
    with pytest.raises(ParameterError, match=r"solver 'snopt'; expected one of \['ipopt', 'fatrop'\]"):
        DynamicProblem(one_joint_arm(), 0.5, 10, [G.Effort(["u_flex", "u_ext"])], solver="snopt")


def test_a_goal_across_two_stages_is_refused_by_fatrop():
    """An output at the final time that reads the controls takes the last interval's (another
    stage than the final state's): FATROP cannot take that row, and the error says which goal."""
    goals = [G.InitialState([0.0, 0.0, 0.0, 0.0]), G.Effort(["u_flex", "u_ext"]),
             G.HandAt([0.24, 0.0]), G.OutputBand("drive power", (-0.1, 0.1), at="final", name="drive at the end")]
    prob = DynamicProblem(one_joint_arm(), 0.5, 10, goals, solver="fatrop", compiled=False)
    with pytest.raises(ParameterError, match="drive at the end.*solver='ipopt'"):
        prob.build()


@pytest.mark.slow
def test_fatrop_solves_the_arms_hold_to_ipopts_optimum():
    """The arm's hold (the recipe's problem, 0.5 s, at (50, 70) deg) on 4 intervals, solved
    directly by both."""
    from armocp import collocation, ocp
    from armocp.arm import VirtualArm

    arm = VirtualArm("va6", smooth=collocation.SHARPNESS)
    posture_B = ocp.solve_posture(arm, np.radians([50.0, 70.0]), stiffness=2.0)
    sols = {s: collocation.hold_problem(posture_B, T=0.5, N=4, coarse=None, solver=s, ipopt=TIGHT)[1]
            for s in ("ipopt", "fatrop")}
    ip, fa = sols["ipopt"], sols["fatrop"]
    assert abs(fa.objective - ip.objective) <= 1e-6 * abs(ip.objective), (fa.objective, ip.objective)
    for s in (ip, fa):
        assert s.hand_error().max() < 1e-3


def test_loading_ipopt_leaves_the_environment_as_it_was():
    """load_ipopt sets OpenBLAS's idle-thread timeout only for the plugin's loading (a fresh
    process: the library reads it when it loads) and keeps a value the user set."""
    import os
    import subprocess
    import sys

    code = ("import os, casadi as ca\n"
            "from armocp.ocp import solvers\n"
            "solvers.load_ipopt()\n"
            "maps = open('/proc/self/maps').read()\n"
            "print(os.environ.get('OPENBLAS_THREAD_TIMEOUT'), 'openblas' in maps, ca.has_nlpsol('ipopt'))\n")
    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_THREAD_TIMEOUT"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
    assert out.stdout.split() == ["None", "True", "True"]
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env=dict(env, OPENBLAS_THREAD_TIMEOUT="12"), check=True)
    assert out.stdout.split() == ["12", "True", "True"]
