"""The adaptive integrator with exact delays: the driver's delayed inputs (the method of steps)
against an analytic delay-differential solution, and the closed spinal loop against an
independent high-order Padé run on CVODES."""

import casadi as ca
import numpy as np
import pytest

import armocp
from armocp import reflex, spinal_fixed
from armocp.errors import ParameterError
from armocp.rosenbrock import METHODS, Session, Stepper
from armocp.simulation import simulate
from armocp.spinal import ClosedLoopArm


def test_rodas4_stage_times_and_time_weights_are_hairer_and_wanners():
    """The non-autonomous coefficients derived from the transformed tableau are those of
    Hairer & Wanner's code RODAS (C2..C6 and D1..D6)."""
    alpha, gamma = METHODS["rodas4"].nonautonomous()
    assert np.allclose(alpha, [0.0, 0.386, 0.21, 0.63, 1.0, 1.0], rtol=0, atol=1e-12)
    assert np.allclose(gamma, [0.25, -0.1043, 0.1035, -0.0362, 0.0, 0.0], rtol=0, atol=1e-12)


def _dde_exact(t):
    """x' = -x(t - 1), x = 1 for t <= 0, by the method of steps (a polynomial on each unit interval)."""
    t = np.asarray(t, float)
    x = 1.0 - t
    x = np.where(t > 1, x + (t - 1) ** 2 / 2, x)
    return np.where(t > 2, x - (t - 2) ** 3 / 6, x)


def test_delayed_input_integrates_a_linear_delay_equation():
    x, s = ca.SX.sym("x"), ca.SX.sym("s")
    st = Stepper("armocp_test_dde", x, s, -s, delayed=(x, [1.0]))
    session = Session(st, rtol=1e-9, atol=1e-9, max_steps=100000)
    with pytest.raises(ParameterError, match="start_history"):
        session.run(np.array([1.0]), np.zeros(0), np.array([0.0, 0.5]))
    session.start_history([1.0])
    t = np.linspace(0.0, 3.0, 31)
    res = session.run(np.array([1.0]), np.zeros(0), t)
    assert res.ok
    assert np.max(np.abs(res.x[:, 0] - _dde_exact(t))) < 1e-7
    assert abs(res.x[-1, 0] + 1.0 / 6.0) < 1e-7
    # the delayed input at the output times is x one second earlier
    assert np.max(np.abs(res.delayed[:, 0] - np.where(t >= 1.0, _dde_exact(t - 1.0), 1.0))) < 1e-7


@pytest.fixture(scope="module")
def full_loop():
    arm = armocp.VirtualArm("va6")
    closed = ClosedLoopArm(arm, "full")
    d, x0 = closed.descending_for(np.radians([60.0, 80.0]), np.full(len(arm.muscles), 0.3), 0.3, 0.3)
    return arm, closed, x0, closed.inputs(d, 0.3, 0.3)


def test_closed_loop_with_exact_delays_matches_a_high_order_pade_reference(full_loop):
    """The arm falling from (60, 80) deg with every pathway of ``full`` engaged: the default
    run (exact delays) against the loop whose delays are Padé lines of order 8 integrated by
    CVODES at rtol = atol = 1e-10 (an independent path: other states, other integrator).  At
    rtol 1e-9 the two agree to 1e-8 rad, so the difference at the defaults is the default
    tolerance's error."""
    arm, closed, x0, u = full_loop
    T, dt = 0.5, 0.005
    t = np.round(np.arange(0.0, T + 1e-9, dt), 12)
    ref = ClosedLoopArm(arm, "full", delay_order=8)
    _, x0_ref = ref.descending_for(np.radians([60.0, 80.0]), np.full(len(arm.muscles), 0.3), 0.3, 0.3)
    U = np.tile(np.asarray(u, float), (len(t), 1))
    X = reflex.integrate(ref, t, U, x0_ref, rtol=1e-10, atol=1e-10)
    y_ref = dict(zip(ref.y_names, np.asarray(ref.h.map(len(t))(X.T, U.T))))
    res = simulate(closed, T, u, x0, dt=dt)
    tight = simulate(closed, T, u, x0, dt=dt, rtol=1e-9, atol=1e-9)
    assert res.x_names == spinal_fixed.exact_states(closed) and not any(".delay." in n for n in res.x_names)
    assert res.y_names == closed.y_names and "delays" in res.settings
    assert np.max(np.abs(res["elbow.q"] - res["elbow.q"][0])) > 0.05  # it moves
    for name in ("shoulder.q", "elbow.q"):
        assert np.max(np.abs(res[name] - y_ref[name])) < 2e-5
        assert np.max(np.abs(tight[name] - y_ref[name])) < 1e-7
    for m in closed.muscles:
        assert np.max(np.abs(res[f"{m}.mn"] - y_ref[f"{m}.mn"])) < 2e-5
        assert np.max(np.abs(res[f"{m}.Ia"] - y_ref[f"{m}.Ia"])) < 5e-3  # pulses/s


def test_exact_delay_run_from_a_settled_loop_stays_settled():
    """The settled history holds a settled loop at rest: at the loop's equilibrium (held by the
    external torque that balances it) nothing moves.  (The arm and preset of
    test_spinal.py's input-range test: one compiled integrator for both.)"""
    closed = ClosedLoopArm(armocp.VirtualArm("va6", smooth=20), "stretch_reflex", perturbation=True)
    x, u = reflex.posture(closed, np.radians([49.0, 75.5]), 0.2, 0.3, 0.3)
    res = simulate(closed, 0.1, u, x, dt=0.01)
    assert np.max(np.abs(res.x - res.x[0])) < 1e-9
    hist = spinal_fixed.initial_history(closed, x, u)
    y0 = closed.outputs(x, u)
    assert np.allclose(hist[:len(closed.muscles)], [y0[f"{m}.Ia"] for m in closed.muscles], rtol=1e-12)


def test_stretch_reflex_to_a_torque_pulse_with_exact_delays_is_the_limit_of_pade_lines():
    """The README's reflex experiment (a 1.5 N m, 50 ms extending elbow pulse on the arm holding
    its posture): inputs that change mid-run restart the one-step method but keep the delayed
    signals' history.  The loop with Padé lines of rising order on CVODES at 1e-10 approaches
    the exact-delay run (the approximants' own error: order 6 to 8 moves the reflex excitation
    by 5e-6), and the exact run's tolerance error is 1e-9."""
    arm = armocp.VirtualArm("va6", smooth=20)
    closed = ClosedLoopArm(arm, "stretch_reflex", perturbation=True)
    t = np.round(np.arange(0.0, 0.2 + 1e-9, 0.001), 12)
    x, u = reflex.posture(closed, reflex.POSTURE, 0.2, 0.3, 0.3)
    U = reflex.pulse_inputs(closed, u, t, [(0.02, 0.05, -1.5)])
    res = simulate(closed, 0.2, [(0.0, u), (0.02, U[20]), (0.07, u)], x, t_grid=t, rtol=1e-9, atol=1e-9)
    gap = {}
    for order in (6, 10):
        ref = ClosedLoopArm(arm, "stretch_reflex", perturbation=True, delay_order=order)
        x_ref, u_ref = reflex.posture(ref, reflex.POSTURE, 0.2, 0.3, 0.3)
        U_ref = reflex.pulse_inputs(ref, u_ref, t, [(0.02, 0.05, -1.5)])
        y_ref = reflex.response(ref, t, reflex.integrate(ref, t, U_ref, x_ref, rtol=1e-10, atol=1e-10), U_ref)
        assert np.max(y_ref["BS.mn"]) - y_ref["BS.mn"][0] > 0.01  # the reflex fires
        gap[order] = np.max(np.abs(res["BS.mn"] - y_ref["BS.mn"]))
        assert np.max(np.abs(res["elbow.q"] - y_ref["elbow.q"])) < 1e-8
    assert gap[10] < gap[6] / 5 and gap[10] < 1e-6
