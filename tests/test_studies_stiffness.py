"""The stiffness studies (armocp.studies): their files, the command, and each study's claim
on a reduced problem.  Reference values are independent of the code under test: the
end-point stiffness by finite differences of the arm's dynamics, CVODES re-simulations."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from armocp import schema
from armocp.cli import main
from armocp.errors import ModelFileError
from armocp.problems import builtin
from armocp.studies import STUDIES, read_study, shipped_files

MINE = ("stiffness_arrival", "hold_floor", "static_ellipses")


def _write(tmp_path, text, name="study.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


@pytest.mark.parametrize("name", MINE)
def test_every_study_ships_a_file_that_armocp_check_accepts(name, capsys):
    assert f"study_{name}" in shipped_files()
    assert main(["check", str(builtin(f"study_{name}"))]) == 0
    assert "a valid 'study' problem" in capsys.readouterr().out


def test_a_bad_key_is_refused_naming_it_and_the_nearest_valid_one(tmp_path):
    p = _write(tmp_path, 'kind = "study"\nstudy = "static_ellipses"\n[posture]\nq_deg = { shoulder = 35.0, '
                         'elbow = 55.0 }\n[patterns]\nacross_ration = 0.5\n')
    with pytest.raises(ModelFileError, match=r"across_ration.*did you mean 'across_ratio'"):
        read_study(p)


def test_an_unknown_study_is_refused_naming_the_studies(tmp_path):
    p = _write(tmp_path, 'kind = "study"\nstudy = "static_elipses"\n')
    with pytest.raises(ModelFileError, match=r"static_elipses.*did you mean 'static_ellipses'"):
        schema.read(p)
    assert set(MINE) <= set(STUDIES)


def test_static_ellipses_patterns_turn_the_major_axis_checked_by_finite_differences(tmp_path):
    """At one posture: a pattern stiff along x and one stiff along z (and at most 0.8 k
    across); the floors, ceilings and axes checked on K_x by central differences of the
    arm's net torque (numeric Pinocchio inertia times the ODE's accelerations)."""
    from armocp.studies.arm_checks import fd_endpoint_stiffness
    from armocp.stiffness import stiffness_ellipse

    p = _write(tmp_path, 'kind = "study"\nstudy = "static_ellipses"\n[posture]\nq_deg = { shoulder = 35.0, '
                         'elbow = 55.0 }\n[patterns]\nlevels_N_per_m = [20.0]\nacross_ratio = 0.8\n')
    out = tmp_path / "out"
    assert main(["study", str(p), "--out", str(out), "--quiet"]) == 0
    folder = out / "static_ellipses"
    summary = json.loads((folder / "static_ellipses.json").read_text())
    assert (folder / "static_ellipses.png").stat().st_size > 10_000
    assert np.load(folder / "static_ellipses.npz")["Kx_fd"].shape == (3, 2, 2)
    rows = {r["name"]: r for r in summary["patterns"]}
    from armocp.arm import VirtualArm

    arm = VirtualArm("va6", smooth=20.0)
    angles = {}
    for name, d in (("x20", np.array([1.0, 0.0])), ("z20", np.array([0.0, 1.0]))):
        q = np.radians(summary["q_deg"])
        fd = fd_endpoint_stiffness(arm, q, rows[name]["alpha"], h=1e-4)
        assert np.abs(fd["tau"]).max() < 1e-6            # the pattern holds the posture
        assert d @ fd["Kx"] @ d >= 20.0 * (1 - 1e-3)      # the floor along d
        assert d[::-1] @ fd["Kx"] @ d[::-1] <= 0.8 * 20.0 * (1 + 1e-3)   # the ceiling across
        angles[name] = math.degrees(stiffness_ellipse(fd["Kx"]).angle)
    assert abs(angles["x20"]) < 45.0 < abs(angles["z20"])   # mostly along x; mostly along z
    assert abs(angles["z20"]) - abs(angles["x20"]) > 15.0   # the axis turned by the pattern
    assert all(summary["checks"].values())


def _run(tmp_path, text, name):
    p = _write(tmp_path, text)
    out = tmp_path / "out"
    code = main(["study", str(p), "--out", str(out), "--quiet"])
    folder = out / name
    summary = json.loads((folder / f"{name}.json").read_text())
    assert (folder / f"{name}.png").stat().st_size > 10_000
    return code, summary


def test_the_directional_capacity_is_the_stiffest_pattern_along_the_direction():
    """At B along a direction: the capacity's pattern holds B (net torque ~0) with d^T K_x d
    equal to the capacity by finite differences of the arm's dynamics, and no static
    pattern holding B reaches 1 % more (the static problem with that floor is infeasible)."""
    from armocp.arm import VirtualArm
    from armocp.errors import SolverError
    from armocp.ocp import K_MIN, StaticProblem, goals as G
    from armocp.studies.arm_checks import directional_capacity, fd_endpoint_stiffness

    arm = VirtualArm("va6", smooth=20.0)
    q = np.radians([50.0, 70.0])
    d = np.array([np.cos(0.4), -np.sin(0.4)])
    capacity, pattern, _ = directional_capacity(arm, q, d, k_min=K_MIN)
    fd = fd_endpoint_stiffness(arm, q, pattern.alpha, h=1e-4)
    assert np.abs(fd["tau"]).max() < 1e-6
    assert d @ fd["Kx"] @ d == pytest.approx(capacity, rel=1e-3)
    target = {f"{j}.q": float(v) for j, v in zip(arm.joints, q)}
    with pytest.raises(SolverError):
        StaticProblem(arm, [G.JointTarget(target), G.Effort(), G.JointStiffness(bounds=(K_MIN, None)),
                            G.EndpointStiffness(direction=tuple(d), bounds=(1.01 * capacity, None))],
                      ipopt={"max_iter": 200}).solve(q)


@pytest.mark.slow
def test_stiffness_at_arrival_is_met_by_the_resimulated_arm_and_costs_effort(tmp_path):
    """A reduced reach (from A halfway towards B in 0.5 s; the shipped file's meshes: 50
    intervals and one pass of local-error refinement; the plain reach and one floor at 80 % of
    the capacity): each plan re-simulated by CVODES within 1 mm, the
    static stiffness of the re-simulated final state within 2 % of the floor, and the
    stiffer arrival costs more effort."""
    code, summary = _run(tmp_path, 'kind = "study"\nstudy = "stiffness_arrival"\n[reach]\n'
                         'start_q_deg = { shoulder = 75.0, elbow = 100.0 }\ntarget_q_deg = { shoulder = 62.0, '
                         'elbow = 85.0 }\nT = 0.5\nN = 50\ncoarse = 10\n[levels]\nfractions = [0.0, 0.8]\n',
                         "stiffness_arrival")
    plain, stiff = summary["levels"]
    assert plain["k_N_per_m"] == 0.0 and stiff["k_N_per_m"] == pytest.approx(0.8 * summary["capacity_N_per_m"])
    for row in (plain, stiff):
        assert row["success"]
        assert row["resimulation_error_m"] <= 1e-3
    assert stiff["stiffness_at_T_resimulated_N_per_m"] >= 0.98 * stiff["k_N_per_m"]
    assert stiff["effort_s"] > plain["effort_s"]
    assert code == 0 and all(summary["checks"].values())


@pytest.mark.slow
def test_hold_with_a_stiffness_floor_meets_it_at_every_mesh_point_and_costs_effort(tmp_path):
    """A reduced hold (20 intervals; floors 20 % and 80 % of the capacity at B; least drive
    beyond the floor's static pattern): the floor met at every mesh point of the plan and of
    its CVODES re-simulation (2 %), the re-simulation within 1 mm; the trade-off: the
    stiffer hold costs more effort and needs less corrective drive, and the arm strays less
    (RMS deviation from the posture)."""
    code, summary = _run(tmp_path, 'kind = "study"\nstudy = "hold_floor"\n[hold]\nq_deg = { shoulder = 50.0, '
                         'elbow = 70.0 }\nperturbation_deg = { shoulder = 2.0, elbow = -2.0 }\nN = 20\ncoarse = 10\n'
                         'objective = "deviation"\n'
                         '[levels]\nfractions = [0.2, 0.8]\n', "hold_floor")
    low, high = summary["levels"]
    for row in (low, high):
        assert row["success"]
        assert row["resimulation_error_m"] <= 1e-3
        assert min(row["lambda_min_planned_min"], row["lambda_min_resimulated_min"]) >= 0.98 * row["k_Nm_per_rad"]
    assert high["effort_s"] > low["effort_s"]
    assert high["corrective_drive_s"] < low["corrective_drive_s"]
    assert high["rms_deviation_deg"] < low["rms_deviation_deg"]
    assert code == 0 and all(summary["checks"].values())


def test_a_hold_level_warm_started_from_the_level_below_reaches_the_staged_solve_s_optimum(tmp_path):
    """The floor of 80 % of the capacity on 10 intervals, solved once warm-started from the
    20 % level's plan and once on its own (5 intervals first, then refined): the same plan."""
    from armocp.studies import hold_floor

    spec = read_study(_write(tmp_path, 'kind = "study"\nstudy = "hold_floor"\n[hold]\nq_deg = { shoulder = 50.0, '
                             'elbow = 70.0 }\nperturbation_deg = { shoulder = 2.0, elbow = -2.0 }\nN = 10\ncoarse = 5\n'
                             '[levels]\nfractions = [0.2, 0.8]\n'))
    result = hold_floor.solve_levels(spec, progress=False)
    level = result["levels"][1]
    target = {f"{j}.q": float(v) for j, v in zip(result["arm"].joints, result["q"])}
    alpha = np.clip(level["static"].alpha, 0, 1)
    goals = hold_floor.hold_goals(target, level["k"], alpha, spec.hold.objective)
    _, staged = hold_floor.solve_level(result["arm"], goals, level["start"], alpha, spec.hold, None)
    warm = level["solution"]
    assert [s["N"] for s in warm.stages] == [10] and [s["N"] for s in staged.stages] == [5, 10]
    assert warm.success and staged.success
    assert warm.objective == pytest.approx(staged.objective, rel=1e-5)
    assert np.abs(warm.alpha - staged.alpha).max() < 1e-3
