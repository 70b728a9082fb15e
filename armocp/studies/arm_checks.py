"""Checks the studies share: a plan re-simulated by CVODES, the static stiffness at a
simulated state, the end-point stiffness by finite differences of the arm's own dynamics
(independent of the symbolic static model the goals use), and a stiffness capacity along a
direction.
"""

from __future__ import annotations

import time

import numpy as np

from ..stiffness import endpoint_stiffness, joint_stiffness

__all__ = ["resimulate_cvodes", "state_stiffness", "fd_endpoint_stiffness", "directional_capacity", "hand_of",
           "stage_record"]

GAMMA = 0.3  # fusimotor drive of the re-simulations (gamma_stat = gamma_dyn), the model's default


def hand_of(arm, q) -> np.ndarray:
    """The hand (x, z) in the thorax frame (m) at joint angles q (rad)."""
    x = arm.steady_state(q, 0.0)
    y = arm.outputs(x, arm.inputs(0.0, GAMMA, GAMMA))
    return np.array([float(y["hand.x"]), float(y["hand.z"])])


def resimulate_cvodes(problem, sol, rtol: float = 1e-8, atol: float = 1e-10):
    """The whole arm (spindles and GTOs included) simulated by CVODES -- not the default
    integrator that made the plan's guesses -- from the plan's initial state under its
    piecewise-constant drives, sampled on the mesh; returns the SimResult."""
    return problem.simulate_drives(sol.x[0], list(zip(sol.t[:-1], sol.u)), sol.t, GAMMA, rtol, atol, "cvodes")


def state_stiffness(arm, x, alpha) -> dict:
    """Static stiffness (:mod:`armocp.stiffness`, by AD) at a full arm state's joint angles and
    fascicle lengths under the drives alpha: ``Kq`` (N m/rad) and ``Kx`` (N/m)."""
    q = np.asarray([x[arm.index(f"{j}.q")] for j in arm.joints])
    lce = np.asarray([x[arm.index(f"{m}.Lce")] for m in arm.muscles])
    a = np.clip(np.asarray(alpha, float), 0, 1)
    return {"Kq": joint_stiffness(arm, q, a, lce), "Kx": endpoint_stiffness(arm, q, a, lce)["Kx"]}


def _net_torque(arm, q, alpha, model, data):
    """The net joint torque (N m) at rest at q with every muscle settled under alpha: the
    inertia (numeric Pinocchio) times the accelerations of the arm's ODE."""
    import pinocchio as pin

    x = arm.steady_state(q, alpha, GAMMA, GAMMA)
    y = arm.outputs(x, arm.inputs(alpha, GAMMA, GAMMA))
    qdd = np.array([float(y[f"{j}.qddot"]) for j in arm.joints])
    M = pin.crba(model, data, np.asarray(q, float))
    M = np.triu(M) + np.triu(M, 1).T
    return M @ qdd


def fd_endpoint_stiffness(arm, q, alpha, h: float = 1e-4) -> dict:
    """End-point stiffness (N/m) by central finite differences of the arm's dynamics: K_q =
    -d tau/dq of the net torque at settled states (:func:`_net_torque`), the hand Jacobian J by
    differences of the hand position, K_x = J^-T K_q J^-1 (the equilibrium's hand force being
    zero).  Shares nothing with the symbolic static model but the muscles' and skeleton's
    definitions."""
    model = arm.skeleton.model
    data = model.createData()
    q = np.asarray(q, float)
    alpha = np.clip(np.asarray(alpha, float), 0, 1)
    Kq = np.zeros((2, 2))
    J = np.zeros((2, 2))
    for j in range(2):
        e = np.zeros(2)
        e[j] = h
        Kq[:, j] = -(_net_torque(arm, q + e, alpha, model, data) - _net_torque(arm, q - e, alpha, model, data)) / (2 * h)
        J[:, j] = (hand_of(arm, q + e) - hand_of(arm, q - e)) / (2 * h)
    Ji = np.linalg.inv(J)
    return {"Kq": Kq, "J": J, "Kx": Ji.T @ Kq @ Ji, "tau": _net_torque(arm, q, alpha, model, data)}


def directional_capacity(arm, q, direction, *, k_min: float):
    """The largest end-point stiffness d^T K_x d (N/m) along the unit ``direction`` that a
    static pattern alpha in [0, 1] holding the arm at q (rad) reaches with lambda_min(K_q) >=
    ``k_min``: the static problem with d^T K_x d as its reward (plus 1e-3 sum alpha^2, which
    makes the pattern unique; as :func:`~armocp.ocp.stiffness_capacity` does for K_q).
    Returns (capacity, its pattern (StaticSolution), record of the solve)."""
    from ..ocp import StaticProblem, goals as G

    target = {f"{j}.q": float(v) for j, v in zip(arm.joints, q)}
    t0 = time.process_time()
    along = G.EndpointStiffness(direction=tuple(direction), name="stiffness along the direction")
    sol = StaticProblem(arm, [G.JointTarget(target), G.Effort(weight=1e-3), G.JointStiffness(bounds=(k_min, None)),
                              G.Maximise(along, name="capacity")]).solve(q)
    return -float(sol.goals["capacity"]), sol, {"iterations": sol.iterations, "cpu_s": time.process_time() - t0}


def stage_record(sol) -> list:
    """The solves of a (staged) plan: mesh, status, iterations, IPOPT time (s)."""
    return [{"N": st["N"], "status": st["status"], "iterations": st["iterations"], "time_s": st["time_s"],
             **({"retried": True} if st.get("retried") else {})} for st in sol.stages]
