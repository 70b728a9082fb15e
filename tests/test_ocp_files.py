"""Optimal-control problem files and the ``armocp ocp`` command: the two shipped problems run
and meet their goals, a bad file is refused naming the key, an infeasible problem names
IPOPT's status and the violated goal."""

import json
import math
from pathlib import Path

import numpy as np
import pytest

from armocp.cli import main
from armocp.errors import ModelFileError
from armocp.ocp.files import read_ocp

PROBLEMS = Path(__file__).resolve().parents[1] / "armocp" / "problems"


def _sto(path):
    """A plain reader of an OpenSim storage file: header fields, column labels, table."""
    lines = Path(path).read_text().splitlines()
    end = lines.index("endheader")
    header = dict(ln.split("=", 1) for ln in lines[1:end] if "=" in ln)
    labels = lines[end + 1].split("\t")
    table = np.array([[float(v) for v in ln.split("\t")] for ln in lines[end + 2:]])
    return header, labels, table


def _write(tmp_path, text):
    p = tmp_path / "problem.toml"
    p.write_text(text)
    return p


GOOD = """kind = "ocp"
[problem]
T = 0.5
N = 10
coarse = 10
[start]
q_deg = { shoulder = 50.0, elbow = 70.0 }
stiffness = 2.0
perturbation_deg = { shoulder = 2.0, elbow = -2.0 }
[solver]
first = "adaptive"
retry = false
[[goal]]
type = "deviation"
[[goal]]
type = "joint_target"
q_deg = { shoulder = 50.0, elbow = 70.0 }
[[goal]]
type = "at_rest"
"""


@pytest.mark.parametrize("edit, match", [
    (lambda s: s.replace('type = "at_rest"', 'type = "at_rest"\ntolerence = 1.0'), r"unknown key 'tolerence'"),
    (lambda s: s.replace("N = 10", 'N = "ten"'), r"problem.N = 'ten'"),
    (lambda s: s.replace('type = "deviation"', 'type = "deviaton"'), r"goal.0"),
    (lambda s: s.replace("[start]\n", "[start]\nhand_m = { x = 0.4, z = 0.1 }\n"), r"\[start\]: give q_deg .* or hand_m"),
    (lambda s: s.replace('kind = "ocp"', 'kind = "ladder"'), r"kind = 'ladder'"),
])
def test_bad_problem_files_name_the_key(tmp_path, edit, match):
    path = _write(tmp_path, edit(GOOD))
    with pytest.raises(ModelFileError, match=match):
        from armocp.ocp.files import build
        build(read_ocp(path), str(path))


def test_unknown_joint_is_named(tmp_path):
    path = _write(tmp_path, GOOD.replace("q_deg = { shoulder = 50.0, elbow = 70.0 }\n[[goal]]",
                                         "q_deg = { shoulder = 50.0, elbo = 70.0 }\n[[goal]]"))
    with pytest.raises(ModelFileError, match=r"goal\[1\]\.q_deg: unknown joint 'elbo'; did you mean 'elbow'"):
        read_ocp(path)  # refused when the file is read, before anything is built


def test_infeasible_problem_names_ipopt_status_and_the_goal(tmp_path, capsys):
    """A joint-stiffness floor of 1000 N m/rad (the capacity at B is ~6 N m/rad): the command
    fails, naming IPOPT's status and the goal, and keeps the partial solution."""
    text = GOOD.replace("retry = false", "retry = false\nipopt = { max_iter = 40 }") + \
        '[[goal]]\ntype = "joint_stiffness"\nmin = 1000.0\nname = "stiff at the end"\n'
    rc = main(["ocp", str(_write(tmp_path, text)), "--out", str(tmp_path / "out"), "--quiet"])
    err = capsys.readouterr().err
    assert rc != 0
    assert "IPOPT status" in err and "stiff at the end" in err
    assert (tmp_path / "out" / "solution_partial.json").exists()


def test_a_stiffness_floor_at_every_mesh_point_reads_from_a_file(tmp_path):
    from armocp.ocp import goals as G
    from armocp.ocp.files import build

    text = GOOD + '[[goal]]\ntype = "joint_stiffness"\nat = "every"\nmin = 2.0\nname = "floor"\n'
    path = _write(tmp_path, text)
    _, prob, _, _ = build(read_ocp(path), str(path))
    floor = [g for g in prob.goals if g.name == "floor"]
    assert len(floor) == 1 and isinstance(floor[0], G.JointStiffness) and floor[0].at == "every"
    with pytest.raises(ModelFileError, match=r"at"):
        read_ocp(_write(tmp_path, text.replace('at = "every"', 'at = "always"')))


def test_shipped_hold_with_a_stiffness_floor(tmp_path, capsys):
    """problems/ocp_hold_stiff.toml: back at B at rest at T with lambda_min(K_q) >= 4 N m/rad;
    a progress line per stage; the .sto reads back with the CSV's columns and values."""
    out = tmp_path / "hold"
    assert main(["ocp", str(PROBLEMS / "ocp_hold_stiff.toml"), "--out", str(out)]) == 0
    cap = capsys.readouterr()
    assert cap.err.count("armocp ocp: N = ") == 2 and "N = 50: Solve_Succeeded" in cap.err
    summary = json.loads((out / "solution.json").read_text())
    goals = {g["name"]: g for g in summary["goals"]}
    assert summary["success"] and goals["joint stiffness"]["value"] >= 4.0 - 1e-6
    header, labels, table = _sto(out / "solution.sto")
    assert header["inDegrees"] == "no" and int(header["nRows"]) == 51 and int(header["nColumns"]) == len(labels)
    k = labels.index("elbow.q")
    assert table[-1, k] == pytest.approx(math.radians(70.0), abs=1e-8)
    assert abs(table[-1, labels.index("elbow.qdot")]) < 1e-8
    csv_head = (out / "solution.csv").read_text().splitlines()[0].split(",")
    assert csv_head == labels
    assert (out / "solution.png").stat().st_size > 10_000


def test_shipped_reach_to_a_hand_target_stiff_at_arrival(tmp_path):
    """problems/ocp_reach_stiff.toml: the hand within 1 mm of its target at T, at rest, with
    K_x along x >= 150 N/m."""
    out = tmp_path / "reach"
    assert main(["ocp", str(PROBLEMS / "ocp_reach_stiff.toml"), "--out", str(out), "--quiet"]) == 0
    summary = json.loads((out / "solution.json").read_text())
    goals = {g["name"]: g for g in summary["goals"]}
    assert summary["success"]
    assert np.abs(goals["hand target"]["value"]).max() <= 1e-3 + 1e-9
    assert goals["end-point stiffness"]["value"] >= 150.0 - 1e-6
    header, labels, table = _sto(out / "solution.sto")
    assert np.abs(table[-1, [labels.index("shoulder.qdot"), labels.index("elbow.qdot")]]).max() < 1e-8


def test_a_stiffness_reward_from_a_file_stiffens_the_hold(tmp_path):
    """The hold of GOOD with lambda_min(K_q) at T as a reward (maximise = 0.01): the plan ends
    stiffer than the plain hold's, by the static stiffness of its final state
    (armocp.stiffness); a reward with a bound as well is refused."""
    from armocp.ocp import goals as G
    from armocp.ocp.files import build
    from armocp.stiffness import joint_stiffness

    def final_lambda_min(text):
        path = _write(tmp_path, text)
        arm, prob, _, guess = build(read_ocp(path), str(path))
        sol = prob.solve(w0=guess(prob))
        assert sol.success
        x = prob.full_state(sol.x[-1])
        q = np.array([x[arm.index(f"{j}.q")] for j in arm.joints])
        lce = np.array([x[arm.index(f"{m}.Lce")] for m in arm.muscles])
        return prob, float(np.linalg.eigvalsh(joint_stiffness(arm, q, np.clip(sol.alpha[-1], 0, 1), lce))[0])

    reward = '[[goal]]\ntype = "joint_stiffness"\nmaximise = 0.01\nname = "stiff at T"\n'
    _, plain = final_lambda_min(GOOD)
    prob, stiff = final_lambda_min(GOOD + reward)
    assert isinstance([g for g in prob.goals if g.name == "stiff at T"][0], G.Maximise)
    assert stiff > plain + 0.5
    with pytest.raises(ModelFileError, match=r"maximise = 0.01 takes no min, max or weight"):
        path = _write(tmp_path, GOOD + reward + "min = 2.0\n")
        build(read_ocp(path), str(path))
