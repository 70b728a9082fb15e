"""OpenSim Moco side of ``bench_vs_moco.py``, run as a script in its own process.

OpenSim's wheel bundles its own CasADi, which cannot share a process with armocp's; the
benchmark calls ``python moco_worker.py REQUEST.json RESULT.json``.  This file imports only
``opensim``, ``json``, ``os``, ``sys`` and ``time``.

A request: ``{"model": .osim path, "task": "hold" | "reach", "T": s, "N": intervals,
"q0": {coordinate: rad}, "qf": {coordinate: rad}, "activation0": {muscle: value},
"reference": {muscle: drive} (hold only), "tol": IPOPT tolerance}``.  The model's muscles are
replaced by DeGrooteFregly2016Muscle with rigid tendons and the joints of locked
coordinates by welds (Moco takes no locked coordinates) (Moco's CasADi solver needs
differentiable muscles; the exported Millard2012EquilibriumMuscle is not), so the states are
the coordinates' values and speeds and the muscles' activations.  The problem: start at rest at
``q0`` with the activations at ``activation0``, end at rest at ``qf`` at T; the reach minimises
the integral of the summed squared drives (MocoControlGoal), the hold the integral of the
squared deviation of the drives from ``reference`` (MocoControlTrackingGoal).  Solved by
MocoCasADiSolver with IPOPT on Hermite-Simpson collocation with N mesh intervals.

The result: status, success, iterations, objective, Moco's own solver duration (wall), the
process CPU time of ``study.solve()`` and the final coordinate values.
"""

import json
import os
import sys
import time

import opensim as osim


def coordinates(model):
    cs = model.getCoordinateSet()
    return [cs.get(i) for i in range(cs.getSize())]


def solve(req):
    processor = osim.ModelProcessor(req["model"])
    # Moco takes no locked coordinates: their joints become welds (at the locked angle)
    exported = osim.Model(req["model"])
    exported.initSystem()
    locked = osim.StdVectorString()
    for c in coordinates(exported):
        if c.get_locked():
            locked.append(c.getJoint().getName())
    if len(locked):
        processor.append(osim.ModOpReplaceJointsWithWelds(locked))
    processor.append(osim.ModOpReplaceMusclesWithDeGrooteFregly2016())
    processor.append(osim.ModOpIgnoreTendonCompliance())
    model = processor.process()
    model.initSystem()
    muscles = [model.getMuscles().get(i).getName() for i in range(model.getMuscles().getSize())]

    study = osim.MocoStudy()
    problem = study.updProblem()
    problem.setModelProcessor(osim.ModelProcessor(model))
    T = float(req["T"])
    problem.setTimeBounds(0.0, T)
    for c in coordinates(model):
        if c.get_locked() or c.getName() not in req["q0"]:
            continue
        path = c.getAbsolutePathString()
        problem.setStateInfo(f"{path}/value", [c.getRangeMin(), c.getRangeMax()], req["q0"][c.getName()],
                             req["qf"][c.getName()])
        problem.setStateInfo(f"{path}/speed", [-50.0, 50.0], 0.0, 0.0)
    for m in muscles:
        a0 = float(req["activation0"][m])
        problem.setStateInfo(f"/forceset/{m}/activation", [0.0, 1.0], a0)
        problem.setControlInfo(f"/forceset/{m}", [0.0, 1.0])
    if req["task"] == "reach":
        problem.addGoal(osim.MocoControlGoal("effort", 1.0))
    else:
        table = osim.TimeSeriesTable()
        labels = osim.StdVectorString()
        for m in muscles:
            labels.append(f"/forceset/{m}")
        table.setColumnLabels(labels)
        row = osim.RowVector([float(req["reference"][m]) for m in muscles])
        for k in range(11):      # Moco splines the reference: it needs more than a few points
            table.appendRow(k * T / 10, row)
        goal = osim.MocoControlTrackingGoal("deviation", 1.0)
        goal.setReference(osim.TableProcessor(table))
        problem.addGoal(goal)

    solver = study.initCasADiSolver()
    solver.set_num_mesh_intervals(int(req["N"]))
    solver.set_transcription_scheme("hermite-simpson")
    solver.set_optim_solver("ipopt")
    solver.set_optim_convergence_tolerance(float(req.get("tol", 1e-8)))
    solver.set_optim_constraint_tolerance(float(req.get("tol", 1e-8)))
    solver.set_optim_max_iterations(int(req.get("max_iter", 1000)))
    solver.set_verbosity(0)
    if "parallel" in req:     # 0: the model evaluated in one thread
        solver.set_parallel(int(req["parallel"]))
    c0, t0 = time.process_time(), time.perf_counter()
    solution = study.solve()
    cpu, wall = time.process_time() - c0, time.perf_counter() - t0
    success = bool(solution.success())
    solution.unseal()
    names = list(solution.getStateNames())
    final = {}
    for c in coordinates(model):
        key = f"{c.getAbsolutePathString()}/value"
        if key in names:
            final[c.getName()] = float(solution.getStateMat(key)[-1]) if hasattr(solution, "getStateMat") \
                else float(solution.getState(key).to_numpy()[-1])
    return {"status": solution.getStatus(), "success": success, "iterations": int(solution.getNumIterations()),
            "objective": float(solution.getObjective()), "solver_duration_s": float(solution.getSolverDuration()),
            "cpu_s": cpu, "wall_s": wall, "final": final, "n_states": len(names), "muscles": muscles,
            "load": os.getloadavg()[0]}


def main():
    with open(sys.argv[1]) as fh:
        req = json.load(fh)
    result = solve(req)
    with open(sys.argv[2], "w") as fh:
        json.dump(result, fh, indent=1)


if __name__ == "__main__":
    main()
