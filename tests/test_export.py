"""C export: generated and compiled functions, the fixed-step integrator, the
standalone C example, the compiled CVODES path and the refusals.

References are independent computations: the arm's own SX graph evaluated by CasADi's
virtual machine (for the compiled code), finite differences (for the Jacobians), a dense
numpy/LAPACK evaluation of the ROS2 formula (for the generated step and its sparse LU),
adaptive CVODES at tight tolerances (for the fixed-step simulation).  Only va6 is compiled,
once per module.
"""

import json
import re
import shutil
import subprocess
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from armocp import export
from armocp.arm import VirtualArm
from armocp.cli import main as cli_main
from armocp.errors import BuildError, UnknownNameError
from armocp.simulation import simulate

REPO = Path(__file__).resolve().parents[1]
EXAMPLE_C = REPO / "examples" / "c" / "main.c"
# a movement of a few tenths of a rad in 1 s: unbalanced constant drives from a settled state
MOVE_ALPHA = [0.2, 0.05, 0.25, 0.05, 0.1, 0.05]
# a fast one (both joints travel more than a radian, into the end stops)
FAST_ALPHA = [0.8] * 6


@pytest.fixture(scope="module")
def arm():
    return VirtualArm("va6")


@pytest.fixture(scope="module")
def exported(arm, tmp_path_factory):
    """One export of va6 (compiled once): (directory, library path, loaded functions)."""
    out = tmp_path_factory.mktemp("export")
    lib = export.export_c(arm, out)
    return out, lib, export.load_compiled(lib)


def _random_states(arm, rng, n):
    """Settled states at random angles and drives, then perturbed (joint velocities in
    rad/s, fascicle velocities in L0/s), with other random inputs: not equilibria."""
    lo, hi = arm.skeleton.lower, arm.skeleton.upper
    nm = len(arm.muscles)
    out = []
    for _ in range(n):
        q = lo + (hi - lo) * rng.uniform(0.15, 0.85, arm.nq)
        a, gs, gd = rng.uniform(0, 1, (3, nm))
        x = arm.steady_state(q, a, gs, gd)
        x[arm.nq:2 * arm.nq] = rng.uniform(-2, 2, arm.nq)
        for m in arm.muscles:
            x[arm.index(f"{m}.Vce")] = rng.uniform(-0.5, 0.5) * arm.muscle[m].L0
        u = arm.inputs(*rng.uniform(0, 1, (3, nm)))
        out.append((x, u))
    return out


def _dense(v):
    return np.asarray(ca.densify(ca.DM(v)))


def _assert_rel(actual, expected, rtol, what):
    actual, expected = _dense(actual), _dense(expected)
    assert actual.shape == expected.shape, what
    scale = max(np.abs(expected).max(), 1e-300)
    err = np.abs(actual - expected).max() / scale
    assert err <= rtol, f"{what}: max error {err:.3g} relative to max |value| {scale:.3g} (allowed {rtol:g})"


# ----------------------------------------------------------------------------- files
def test_export_writes_the_files_and_a_manifest(arm, exported):
    out, lib, fns = exported
    assert lib == out / "libarmocp_va6.so" and lib.is_file()
    for name in ("armocp_va6.c", "armocp_va6.h", "armocp_va6_step.c", "armocp_va6_step.h", "armocp_va6_model.h",
                 "armocp_va6_example.h", "armocp_va6.json"):
        assert (out / name).is_file(), name
    assert not [p for p in out.iterdir() if p.name.startswith(".armocp-export-")], "staging directory left behind"
    manifest = json.loads((out / "armocp_va6.json").read_text())
    assert manifest["x_names"] == arm.x_names and manifest["u_names"] == arm.u_names
    assert manifest["y_names"] == arm.y_names and manifest["step_s"] == 1e-3
    assert set(fns) == set(export.FUNCTIONS)
    assert set(manifest["c_sources"]) == {"armocp_va6.c", "armocp_va6_step.c"}
    assert all({"-O2", "-fPIC"} <= set(cmd) for cmd in manifest["compile_commands"])
    assert "-shared" in manifest["compile_commands"][-1]


def test_header_lists_names_in_order(arm, exported):
    text = (exported[0] / "armocp_va6_model.h").read_text()

    def array(var):
        body = re.search(rf"{var}\[\] = \{{(.*?)\}};", text, re.S).group(1)
        return re.findall(r'"([^"]*)"', body)

    assert array("ARMOCP_X_NAMES") == arm.x_names
    assert array("ARMOCP_U_NAMES") == arm.u_names
    assert array("ARMOCP_Y_NAMES") == arm.y_names
    assert array("ARMOCP_R_NAMES") == export.equilibrium_names(arm)
    assert array("ARMOCP_X_UNITS")[:4] == ["rad", "rad", "rad/s", "rad/s"]
    assert f"#define ARMOCP_NX {arm.nx}\n" in text and f"#define ARMOCP_NU {arm.nu}\n" in text
    i = arm.index("BS.Lce")
    assert f"#define ARMOCP_X_BS_Lce {i}\n" in text


# ----------------------------------------------------------------------------- compiled == symbolic
def test_compiled_functions_equal_the_symbolic_graph(arm, exported, rng):
    fns = exported[2]
    x_sym, u_sym = arm.dae["x"], arm.dae["p"]
    jac_x = ca.Function("jx", [x_sym, u_sym], [ca.jacobian(arm.dae["ode"], x_sym)])
    jac_u = ca.Function("ju", [x_sym, u_sym], [ca.jacobian(arm.dae["ode"], u_sym)])
    step_sym = export.ros2_step(arm)
    nq = arm.nq
    for x, u in _random_states(arm, rng, 4):
        _assert_rel(fns["f"](x, u), arm.f(x, u), 1e-12, "f")
        _assert_rel(fns["ode"](x, u), arm.f(x, u), 1e-12, "ode")
        _assert_rel(fns["h"](x, u), arm.h(x, u), 1e-12, "h")
        _assert_rel(fns["dfdx"](x, u), jac_x(x, u), 1e-12, "dfdx")
        _assert_rel(fns["dfdu"](x, u), jac_u(x, u), 1e-12, "dfdu")
        at_rest = x.copy()
        at_rest[nq:2 * nq] = 0.0
        _assert_rel(fns["equilibrium"](x, u), np.asarray(arm.f(at_rest, u)).ravel()[nq:], 1e-12, "equilibrium")
        _assert_rel(fns["step"](x, u), step_sym(x, u), 1e-12, "step")


def test_jacobians_match_finite_differences(arm, exported, rng):
    fns = exported[2]
    x, u = _random_states(arm, rng, 1)[0]
    Jx, Ju = _dense(fns["dfdx"](x, u)), _dense(fns["dfdu"](x, u))
    f = lambda xx, uu: np.asarray(arm.f(xx, uu)).ravel()  # noqa: E731
    cols = [0, 1, 2, 3, arm.index("BS.Lce"), arm.index("Tlh.Vce"), arm.index("DP.spindle.bag1.v_PR")]
    for j in cols:
        d = 1e-7 * max(1.0, abs(x[j]))
        e = np.zeros(arm.nx)
        e[j] = d
        fd = (f(x + e, u) - f(x - e, u)) / (2 * d)
        assert np.allclose(Jx[:, j], fd, rtol=1e-4, atol=1e-5 * np.abs(Jx[:, j]).max() + 1e-9), arm.x_names[j]
    for j in (0, arm.nu - 1):
        e = np.zeros(arm.nu)
        e[j] = 1e-6
        fd = (f(x, u + e) - f(x, u - e)) / 2e-6
        assert np.allclose(Ju[:, j], fd, rtol=1e-4, atol=1e-5 * np.abs(Ju[:, j]).max() + 1e-9), arm.u_names[j]


def test_equilibrium_residual_vanishes_at_a_static_equilibrium(arm, exported):
    """At a settled state the muscle/spindle rows vanish; the joint rows are the net
    acceleration at rest (zero only where the torques balance)."""
    fns = exported[2]
    q = 0.5 * (arm.skeleton.lower + arm.skeleton.upper)
    alpha = [0.2, 0.3, 0.4, 0.25, 0.35, 0.3]
    x, u = arm.steady_state(q, alpha, 0.3, 0.3), arm.inputs(alpha, 0.3, 0.3)
    x[arm.nq:2 * arm.nq] = [1.0, -1.0]  # ignored: the residual is taken at rest
    r = np.asarray(fns["equilibrium"](x, u)).ravel()
    assert r.shape == (arm.nx - arm.nq,)
    assert np.abs(r[arm.nq:]).max() < 1e-6
    x[arm.nq:2 * arm.nq] = 0.0
    assert np.allclose(r[:arm.nq], np.asarray(arm.f(x, u)).ravel()[arm.nq:2 * arm.nq], rtol=1e-12, atol=0)


def test_step_is_the_ros2_formula_with_a_dense_lapack_solve(arm, exported, rng):
    """The generated step (with its pivot-free sparse LU) against ROS2 evaluated with the
    dense Jacobian and LAPACK's pivoted solve."""
    fns = exported[2]
    h, g = export.STEP_S, export.ROS2_GAMMA
    for x, u in _random_states(arm, rng, 4):
        f = lambda z: np.asarray(arm.f(z, u)).ravel()  # noqa: E731
        A = np.eye(arm.nx) - g * h * _dense(fns["dfdx"](x, u))
        k1 = np.linalg.solve(A, f(x))
        k2 = np.linalg.solve(A, f(x + h * k1) - 2 * k1)
        expected = x + 1.5 * h * k1 + 0.5 * h * k2
        _assert_rel(fns["step"](x, u), expected, 1e-10, "step vs dense ROS2")


# ----------------------------------------------------------------------------- accuracy
@pytest.mark.parametrize("alpha", [MOVE_ALPHA, FAST_ALPHA], ids=["moderate", "fast"])
def test_fixed_step_simulation_matches_adaptive_cvodes(arm, exported, alpha):
    fns = exported[2]
    q0 = 0.5 * (arm.skeleton.lower + arm.skeleton.upper)
    x0, u = arm.steady_state(q0, alpha, 0.3, 0.3), arm.inputs(alpha, 0.3, 0.3)
    n = export.n_steps_per_second()
    X = np.asarray(fns["steps"](x0, np.tile(u, (n, 1)).T))  # column k: after step k + 1
    ref = simulate(arm, 1.0, u, x0, dt=0.01, rtol=1e-10, atol=1e-12, method="cvodes")
    q_fixed = X[: arm.nq, 9::10].T  # at 10 ms, 20 ms, ..., 1 s
    assert np.abs(ref.x[:, : arm.nq] - x0[: arm.nq]).max() > 0.05, "the test movement is too small to mean much"
    err = np.abs(q_fixed - ref.x[1:, : arm.nq]).max()
    assert err < 1e-3, f"fixed-step (1 ms) joint angles differ from CVODES by {err:.3g} rad"
    assert np.all(np.isfinite(X))


# ----------------------------------------------------------------------------- standalone C
def test_standalone_c_program_equals_the_python_run(arm, exported, tmp_path):
    out = exported[0]
    cc = export.find_compiler()
    exe = tmp_path / "arm_va6"
    cmd = [cc, "-O2", "-Wall", f"-I{out}", str(EXAMPLE_C), f"-L{out}", "-larmocp_va6",
           f"-Wl,-rpath,{out}", "-lm", "-o", str(exe)]
    build = subprocess.run(cmd, capture_output=True, text=True)
    assert build.returncode == 0, build.stderr
    assert "warning" not in build.stderr, build.stderr
    run = subprocess.run([str(exe)], capture_output=True, text=True, timeout=60, env={"PATH": "/usr/bin:/bin"})
    assert run.returncode == 0, run.stderr
    printed = dict((k, float(v)) for k, v in (line.split() for line in run.stdout.splitlines()))

    # Python: the same scheme, symbolic (CasADi's virtual machine), from the same settings
    x0, u, t_end = export.example_setup(arm)
    n = int(round(t_end / export.STEP_S))
    xf = np.asarray(export.ros2_step(arm).mapaccum(n)(x0, np.tile(u, (n, 1)).T))[:, -1]
    y = dict(zip(arm.y_names, np.asarray(arm.h(xf, u)).ravel()))
    assert printed["t"] == pytest.approx(1.0)
    for j, name in enumerate(arm.joints):
        assert abs(printed[f"{name}.q"] - xf[j]) <= 1e-9, name
    aff = [f"{m}.{s}" for m in arm.muscles for s in ("Ia", "II", "Ib")]
    assert set(printed) == {"t", *[f"{j}.q" for j in arm.joints], *aff}
    for name in aff:
        assert abs(printed[name] - y[name]) <= 1e-9 * max(1.0, abs(y[name])), name


# ----------------------------------------------------------------------------- compiled CVODES
def test_simulate_compiled_equals_symbolic_and_is_cached(arm, exported, tmp_path, monkeypatch):
    monkeypatch.setenv("ARMOCP_CACHE", str(tmp_path / "cache"))
    q0 = 0.5 * (arm.skeleton.lower + arm.skeleton.upper)
    x0, u = arm.steady_state(q0, MOVE_ALPHA, 0.3, 0.3), arm.inputs(MOVE_ALPHA, 0.3, 0.3)
    fast = simulate(arm, 0.5, u, x0, dt=0.01, compiled=True)
    slow = simulate(arm, 0.5, u, x0, dt=0.01, method="cvodes")
    assert fast.settings["compiled"] and not slow.settings["compiled"]
    assert np.abs(fast.x[:, : arm.nq] - slow.x[:, : arm.nq]).max() < 1e-8
    assert np.allclose(fast.y, slow.y, rtol=1e-6, atol=1e-8)
    # the exported library's ode (with its jac_ function) works the same way
    ode = export.dae_function(exported[2]["ode"], arm.nx, arm.nu)
    lib = simulate(arm, 0.5, u, x0, dt=0.01, compiled=ode)
    assert np.abs(lib.x[:, : arm.nq] - slow.x[:, : arm.nq]).max() < 1e-8
    libs = list((tmp_path / "cache").glob("armocp_va6_ode-*.so"))
    assert len(libs) == 1
    assert export.compiled_ode(arm) is export.compiled_ode(arm)  # memo per arm
    # a new arm object finds the cached library instead of compiling again
    monkeypatch.setattr(export, "_compile", lambda *a: pytest.fail("compiled again despite the cache"))
    other = export.compiled_ode(VirtualArm("va6"))
    _assert_rel(other.call({"x": x0, "u": u, "t": 0, "z": [], "p": []})["ode"], arm.f(x0, u), 1e-12, "cached ode")


# ----------------------------------------------------------------------------- refusals
def test_compiled_or_symbolic_falls_back_with_a_warning(tmp_path, monkeypatch):
    """Nothing cached and no compiler: the functions themselves (CasADi's virtual machine),
    with a warning naming the reason; with a compiler: externals giving the same values."""
    import casadi as ca

    x = ca.SX.sym("x", 2)
    fn = ca.Function("armocp_test_square", [x], [ca.vertcat(x[0] ** 2, ca.sin(x[1]))])
    monkeypatch.setenv("ARMOCP_CACHE", str(tmp_path / "cache"))
    monkeypatch.setenv("CC", "armocp-no-such-compiler")
    with pytest.warns(RuntimeWarning, match=r"test functions not compiled.*armocp-no-such-compiler"):
        fns, compiled = export.compiled_or_symbolic([fn], "armocp_test", "test functions")
    assert not compiled and fns[0] is fn
    monkeypatch.delenv("CC")
    (ext,), compiled = export.compiled_or_symbolic([fn], "armocp_test", "test functions")
    assert compiled and ext.name() == fn.name() and ext is not fn
    assert float(ca.norm_inf(ext([3.0, 0.5]) - ca.DM([9.0, np.sin(0.5)]))) < 1e-15


def test_a_library_keyed_by_its_inputs_is_loaded_without_building_its_functions(tmp_path, monkeypatch):
    """compiled_or_symbolic_from: the first call builds the functions and compiles them; a
    second call with the same key text loads the library without calling build (nor the
    compiler); another key text builds a library of its own; with no compiler, build's
    functions are returned, with the warning."""
    import casadi as ca

    x = ca.SX.sym("x", 2)
    calls = []

    def build(power=2):
        calls.append(power)
        return [ca.Function("armocp_test_keyed", [x], [ca.vertcat(x[0] ** power, ca.sin(x[1]))])]

    monkeypatch.setenv("ARMOCP_CACHE", str(tmp_path / "cache"))
    (ext,), compiled = export.compiled_or_symbolic_from("square", build, ["armocp_test_keyed"], "armocp_test",
                                                        "test functions")
    assert compiled and calls == [2]
    assert float(ca.norm_inf(ext([3.0, 0.5]) - ca.DM([9.0, np.sin(0.5)]))) < 1e-15
    real_compile = export._compile
    monkeypatch.setattr(export, "_compile", lambda *a, **k: pytest.fail("compiled again despite the cache"))
    (again,), compiled = export.compiled_or_symbolic_from("square", build, ["armocp_test_keyed"], "armocp_test",
                                                          "test functions")
    assert compiled and calls == [2]
    assert float(ca.norm_inf(again([3.0, 0.5]) - ca.DM([9.0, np.sin(0.5)]))) < 1e-15
    monkeypatch.setattr(export, "_compile", real_compile)
    (cube,), compiled = export.compiled_or_symbolic_from("cube", lambda: build(3), ["armocp_test_keyed"],
                                                         "armocp_test", "test functions")
    assert compiled and calls == [2, 3]
    assert float(ca.norm_inf(cube([3.0, 0.5]) - ca.DM([27.0, np.sin(0.5)]))) < 1e-15
    assert len(list((tmp_path / "cache").glob("armocp_test-*.so"))) == 2
    monkeypatch.setenv("CC", "armocp-no-such-compiler")
    with pytest.warns(RuntimeWarning, match=r"test functions not compiled.*armocp-no-such-compiler"):
        (fn,), compiled = export.compiled_or_symbolic_from("fourth", lambda: build(4), ["armocp_test_keyed"],
                                                           "armocp_test", "test functions")
    assert not compiled and calls == [2, 3, 4] and not fn.has_free() and float(fn([2.0, 0.0])[0]) == 16.0


def test_refuses_without_a_c_compiler(arm, tmp_path, monkeypatch):
    monkeypatch.setenv("CC", "armocp-no-such-compiler")
    with pytest.raises(BuildError, match=r"armocp-no-such-compiler.*apt-get install gcc"):
        export.export_c(arm, tmp_path / "a")
    monkeypatch.delenv("CC")
    monkeypatch.setenv("PATH", str(tmp_path / "empty"))
    with pytest.raises(BuildError, match=r"none of cc, gcc, clang.*apt-get install gcc"):
        export.export_c(arm, tmp_path / "b")
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()
    # the sources alone need no compiler
    src = export.export_c(arm, tmp_path / "c", functions=["f"], compile=False)
    assert src == tmp_path / "c" / "armocp_va6.c" and src.is_file()
    assert not list((tmp_path / "c").glob("*.so"))
    with pytest.raises(BuildError, match="without compiling"):
        export.load_compiled(tmp_path / "c")


def test_refuses_an_unwritable_output_directory(arm, tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a directory")
    with pytest.raises(BuildError, match="not writable"):
        export.export_c(arm, blocker / "sub")  # cannot be created: a parent is a regular file
    with pytest.raises(BuildError, match="not a directory"):
        export.export_c(arm, blocker)
    assert blocker.read_text() == "not a directory"


def _snapshot(directory):
    return {p.name: p.read_bytes() for p in sorted(Path(directory).iterdir())}


@pytest.mark.parametrize("failure", ["compiler error", "interrupted"])
def test_failed_export_keeps_the_previous_good_one(arm, exported, tmp_path, monkeypatch, failure):
    out = tmp_path / "export"
    shutil.copytree(exported[0], out)
    before = _snapshot(out)
    if failure == "compiler error":
        # a compiler that writes half a library and fails
        fake = tmp_path / "bin" / "cc"
        fake.parent.mkdir()
        fake.write_text('#!/bin/sh\nwhile [ "$1" != "-o" ]; do shift; done; echo partial > "$2"; exit 1\n')
        fake.chmod(0o755)
        monkeypatch.setenv("CC", str(fake))
        expected = BuildError
    else:
        def interrupted(cc, sources, library):
            library.write_bytes(b"half")
            raise KeyboardInterrupt

        monkeypatch.setattr(export, "_compile", interrupted)
        expected = KeyboardInterrupt
    with pytest.raises(expected):
        export.export_c(arm, out, functions=["f", "h"])
    assert _snapshot(out) == before
    assert export.load_compiled(out / "libarmocp_va6.so").keys() == set(export.FUNCTIONS)


def test_bad_arguments_are_named(arm, tmp_path):
    with pytest.raises(UnknownNameError, match="'fx'"):
        export.export_c(arm, tmp_path, functions=["f", "fx"])
    with pytest.raises(BuildError, match="no compiled library"):
        export.load_compiled(tmp_path / "missing.so")
    with pytest.raises(BuildError, match="0 exports"):
        export.load_compiled(tmp_path)


# ----------------------------------------------------------------------------- CLI
def test_cli_export(tmp_path, monkeypatch, capsys):
    real = export.export_c
    # the full export is tested above; here the wiring, with a small function set
    monkeypatch.setattr(export, "export_c", lambda arm, out: real(arm, out, functions=["f"]))
    assert cli_main(["export", "--config", "va6", "--out", str(tmp_path / "cli")]) == 0
    printed = capsys.readouterr().out.split()
    assert str(tmp_path / "cli" / "libarmocp_va6.so") in printed
    assert all(Path(p).is_file() for p in printed)
    fns = export.load_compiled(tmp_path / "cli")
    assert set(fns) == {"f"}
