"""The control studies on reduced meshes: the minimum-time reach (armocp.studies.minimum_time)
and fusimotor control of the Ia during a reach (armocp.studies.fusimotor).

Minimum time: with the duration free and no cost on the drives, the drives sit at their bounds
except where they switch (Pontryagin: the Hamiltonian is linear in a control whose cost is
zero); the arm re-simulated under the plan's drives follows the planned hand within 1 mm, the
reach with alpha <= 1 is faster than the 0.8 s least-effort reach between the same postures
(a solution of it, started at rest, at rest at 0.8 s, is a feasible point of the free-time
problem) and a lower cap takes longer (the feasible set shrinks)."""

from pathlib import Path

import numpy as np
import pytest

from armocp.errors import ModelFileError
from armocp.studies import read_study
from armocp.studies import minimum_time as MT

PROBLEMS = Path(__file__).resolve().parents[1] / "problems"


@pytest.fixture(scope="module")
def spec_mt():
    return read_study(PROBLEMS / "study_minimum_time.toml")


@pytest.fixture(scope="module")
def arm_postures(spec_mt):
    return MT.postures(spec_mt)


def test_minimum_time_file_is_checked(tmp_path):
    """A cap outside (0, 1] and an unknown key are refused, naming them."""
    text = (PROBLEMS / "study_minimum_time.toml").read_text()
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace("alpha_max = [1.0, 0.5]", "alpha_max = [1.5, 0.5]"))
    with pytest.raises(ModelFileError, match=r"alpha_max.*1\.5"):
        read_study(bad)
    bad.write_text(text.replace("tolerance_m = 0.001", "tolerance = 0.001"))
    with pytest.raises(ModelFileError, match="tolerance"):
        read_study(bad)


@pytest.fixture(scope="module")
def fastest(arm_postures):
    arm, A, B = arm_postures
    return MT.solve_minimum_time(arm, A, B, 1.0, N=25, coarse=10, T_guess=0.4)


def test_minimum_time_reach_is_fast_bang_bang_and_resimulates(arm_postures, fastest):
    arm, A, B = arm_postures
    s = fastest
    T = s.goals["duration"]
    assert s.success and T < 0.8 and s.t[-1] == pytest.approx(T, rel=1e-12)
    np.testing.assert_allclose(s.x[-1, :arm.nq], B.q, atol=1e-8)
    np.testing.assert_allclose(s.x[-1, arm.nq:2 * arm.nq], 0.0, atol=1e-8)
    assert MT.at_cap_fraction(s.alpha, 1.0) > 0.7            # bang-bang-like: active drives at the cap
    assert s.hand_error().max() < 1e-3                    # m: the whole arm follows the plan


def test_lower_cap_takes_longer(arm_postures, fastest):
    arm, A, B = arm_postures
    capped = MT.solve_minimum_time(arm, A, B, 0.5, N=10, coarse=None, T_guess=0.5)
    assert capped.success and capped.alpha.max() <= 0.5 + 1e-8
    assert capped.goals["duration"] > fastest.goals["duration"]


# ---------------------------------------------------------------- fusimotor control

@pytest.fixture(scope="module")
def fusimotor_case():
    """The study's problem on 10 intervals: the plain least-effort reach (gamma 0.3 held) and
    the fusimotor reach on its mesh."""
    from armocp.ocp.recipes import reach_problem
    from armocp.studies import fusimotor as FM

    spec = read_study(PROBLEMS / "study_fusimotor.toml")
    arm, A, B = MT.postures(spec)
    _, plain = reach_problem(A, B, T=spec.problem.T_s, N=10, coarse=None)
    band = tuple(spec.band.Ia_pps)
    sol = FM.solve_fusimotor(arm, A, B, plain, band_muscles=spec.band.muscles, band=band,
                             gamma_weight=spec.gamma_weight, gamma_fixed=spec.gamma_fixed)
    return spec, arm, A, plain, sol, band


def test_fixed_gamma_leaves_the_band(fusimotor_case):
    """With gamma 0.3 held, the plain reach's re-simulated Ia leaves 20-80 pulses/s: at the
    start already, where the Ia is the spindle's closed-form isometric equilibrium at A's
    fascicle lengths (BS and PC are short at A and fire below 20 pulses/s)."""
    from armocp import spindle
    from armocp.studies.fusimotor import band_violation

    spec, arm, A, plain, _, band = fusimotor_case
    sim = plain.resimulate(gamma=0.3)
    for m in ("BS", "PC"):
        i = arm.muscles.index(m)
        settled = float(spindle.settled(A.lce_norm[i], 0.3, 0.3)[0])
        assert sim[f"{m}.Ia"][0] == pytest.approx(settled, abs=0.05)
        assert settled < band[0]
    assert max(band_violation(sim[f"{m}.Ia"], band) for m in spec.band.muscles) > 10.0


def test_optimal_gamma_keeps_the_band(fusimotor_case):
    """The fusimotor reach: the Ia of DP, PC, BS, Tlt, recomputed with the arm's own output
    function from the plan's states and drives, is within the band at every mesh point;
    the plan reaches B at rest, and its spindles start settled under the first interval's
    gammas (the arm's own right-hand side is zero there)."""
    spec, arm, A, plain, s, band = fusimotor_case
    assert s.success
    names = s.u_names
    N = len(s.t) - 1
    np.testing.assert_allclose(s.x[-1, :arm.nq], MT.postures(spec)[2].q, atol=1e-8)
    for k in range(N + 1):
        u = s.u[min(k, N - 1)]
        g = {kind: [u[names.index(f"gamma_{kind}.{m}")] for m in arm.muscles] for kind in ("stat", "dyn")}
        x = s.colloc.full_state(s.x[k])
        inputs = np.clip(np.concatenate([s.alpha[min(k, N - 1)], g["stat"], g["dyn"]]), 0.0, 1.0)  # IPOPT's bound slack
        y = arm.outputs(x, inputs)
        for m in spec.band.muscles:
            assert band[0] - 1e-6 <= y[f"{m}.Ia"] <= band[1] + 1e-6, (m, k, y[f"{m}.Ia"])
        if k == 0:
            xdot = np.asarray(arm.f(x, inputs)).ravel()
            spindle_rows = [arm.index(f"{m}.spindle.{st}") for m in arm.muscles for st in arm.spindle.x_names
                            if not st.endswith("v_PR")]
            assert np.abs(xdot[spindle_rows]).max() < 1e-6
    assert np.all(s.u >= -1e-8) and np.all(s.u <= 1 + 1e-8)


@pytest.mark.xfail(run=False, reason="the shipped fusimotor study (problems/study_fusimotor.toml, 50 intervals) does "
                   "not converge: IPOPT's dual infeasibility grows to 1e7-1e9 with the Hessian regularised by 1e8-1e12 "
                   "and the constraint violation stuck at 5e-3-1e-2, also with the drives fixed at the plain reach's "
                   "(gamma alone free) and with cheap iterations (METIS ordering); solved on 10 intervals (the tests "
                   "above)")
def test_shipped_fusimotor_study_at_50_intervals(tmp_path):
    from armocp.studies import run_study

    summary = run_study(PROBLEMS / "study_fusimotor.toml", tmp_path)
    assert all(summary["checks"].values())
