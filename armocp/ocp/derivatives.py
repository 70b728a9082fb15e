"""The derivatives IPOPT needs of a collocation NLP, assembled from one point's.

Only the dynamics -f(z, u)/s in the defects are nonlinear; their Jacobian and Lagrangian
Hessian are block diagonal by collocation point ([z_p; u_k(p)]: a point's state rows are its
own, the d points of an interval share its controls).  One point's derivatives (SX, compiled
to C when the ODE has a key) are mapped over all N*d points, and each mapped nonzero is placed
at its (row, column) of the stage-ordered matrices by a constant index map (a sparse sum
where several land on one entry: the d points' control-control blocks).  The mesh algebra is a
constant matrix; the goals' rows and the objective are differentiated by CasADi (constant
results evaluated once), except goals that are one function of a mesh point repeated over
points (:class:`~armocp.ocp.goals.PointRows`, e.g. a stiffness floor at every mesh point),
whose derivatives are taken at one point and mapped like the dynamics'.  Equal to CasADi's
AD of the whole NLP (tested), at a fraction of its cost (measurements: ``docs/performance.md``).
"""

from __future__ import annotations

from pathlib import Path

import casadi as ca
import numpy as np

__all__ = ["assemble", "point_functions", "point_row_functions", "COMPILE_OPT", "POINT_ROWS_COMPILED_FROM"]

#: optimisation flag of compiled point derivatives: -O1 compiles the arm's Hessian faster than
#: -O2 or -O3 and runs it as fast (measurements: docs/performance.md)
COMPILE_OPT = "-O1"
#: a goal's point function is compiled when it applies at this many mesh points or more (a
#: floor along a trajectory): its Hessian takes ~3 ms per point in the virtual machine and
#: ~0.2 ms compiled, and the compilation ~1 min once per machine (the stiffness goals of va6);
#: at one point (a goal at T) the virtual machine costs less than the compilation ever saves
POINT_ROWS_COMPILED_FROM = 25


def assemble(lay, w, P, g, gg, J, K, n_dyn, rows_per_stage, jac_fn, hess_fn, Xm=None, U=None, point_rows=(),
             generic=None):
    """IPOPT's ``nlp_jac_g`` and ``nlp_hess_l`` for the NLP (w, P, f = J, g): the
    dynamics' part from the point derivatives ``jac_fn``, ``hess_fn`` mapped over the
    mesh and scattered into place, the mesh algebra ``K`` (the constant Jacobian of the
    first ``n_dyn`` rows with the dynamics free), the goals' rows ``gg`` and the objective
    by CasADi's AD (constant ones evaluated once) -- except the goal rows of ``point_rows``,
    (first row in gg, :class:`~armocp.ocp.goals.PointRows`, its :func:`point_row_functions`),
    whose derivatives are mapped over their points like the dynamics' (``Xm``: the mesh
    states, ``U``: the controls, as expressions of w and P); ``generic``: (the other goal
    rows as one expression, their positions in gg), when there are point rows."""
    N, d, nx, nu = lay.N, lay.d, lay.nx, lay.nu
    n_pts, nw, ng = N * d, lay.n, g.numel()
    Zp = ca.reshape(w[lay.points.ravel().tolist()], nx, n_pts)
    Ua = ca.reshape(w[np.repeat(lay.controls, d, axis=0).ravel().tolist()], nu, n_pts)
    lam_g, lam_f = ca.MX.sym("lam_g", ng), ca.MX.sym("lam_f")
    # defect row of state i at point p (stage-ordered rows)
    prow = (np.arange(N)[:, None, None] * rows_per_stage + np.arange(d)[None, :, None] * nx
            + np.arange(nx)[None, None, :]).reshape(n_pts, nx)
    Lp = ca.reshape(lam_g[prow.ravel().tolist()], nx, n_pts)
    zcol = lay.points                                       # (n_pts, nx)
    ucol = np.repeat(lay.controls, d, axis=0)               # (n_pts, nu)

    def nonzeros(r):
        return ca.sparsity_cast(r, ca.Sparsity.dense(r.nnz(), 1))

    def triplets(spr, rmap, cmap):
        # the (row, col) in the global matrix of every nonzero of every point's block:
        # point p's nonzeros are contiguous in the mapped output, in the block's order
        r, c = (np.asarray(v, dtype=int) for v in spr.get_triplet())
        return rmap[:, r].ravel(), cmap[:, c].ravel()

    jx, ju = jac_fn.map(n_pts, "serial")(Zp, Ua)
    hxx, hxu, huu = hess_fn.map(n_pts, "serial")(Zp, Ua, Lp)
    parts = [triplets(jac_fn.sparsity_out(0), prow, zcol), triplets(jac_fn.sparsity_out(1), prow, ucol)]
    jac_dyn = _scatter(ca.vertcat(nonzeros(jx), nonzeros(ju)), np.concatenate([p[0] for p in parts]),
                       np.concatenate([p[1] for p in parts]), (ng, nw), upper=False)
    parts = [triplets(hess_fn.sparsity_out(0), zcol, zcol), triplets(hess_fn.sparsity_out(1), zcol, ucol),
             triplets(hess_fn.sparsity_out(2), ucol, ucol)]
    hess = _scatter(ca.vertcat(nonzeros(hxx), nonzeros(hxu), nonzeros(huu)),
                    np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts]), (nw, nw),
                    upper=True)
    Kfull = ca.vertcat(K, ca.DM(ng - n_dyn, nw))
    jac = jac_dyn + Kfull
    # the other goal rows: given apart (a selection from gg would differentiate the point
    # rows' expressions too, with zero seeds)
    gk, keep = (gg, np.arange(gg.numel())) if generic is None else generic
    if keep.size:
        Jg = _constant_or(ca.jacobian(gk, w), [w, P])
        if keep.size < gg.numel():  # the generic rows back into their places
            Jg = ca.mtimes(ca.DM(ca.Sparsity.triplet(gg.numel(), keep.size, keep.tolist(), list(range(keep.size))), 1.0), Jg)
        jac = jac + ca.vertcat(ca.MX(n_dyn, nw), Jg)
        Hg = ca.triu(ca.hessian(ca.dot(lam_g[(n_dyn + keep).tolist()], gk), w)[0])
        if Hg.nnz():
            hess = hess + Hg
    for r0, pr, (pjac, phess) in point_rows:
        dj, dh = _point_rows_derivatives(lay, pr, pjac, phess, n_dyn + r0, Xm, U, lam_g, (ng, nw))
        jac, hess = jac + dj, hess + dh
    Hf = _constant_or(ca.triu(ca.hessian(J, w)[0]), [w, P])
    if Hf.nnz():
        hess = hess + lam_f * Hf
    jac_g = ca.Function("nlp_jac_g", [w, P], [g, jac], ["x", "p"], ["g", "jac_g_x"])
    hess_lag = ca.Function("nlp_hess_l", [w, P, lam_f, lam_g], [hess], ["x", "p", "lam_f", "lam_g"],
                           ["hess_gamma_x_x"])
    return jac_g, hess_lag


def _point_rows_derivatives(lay, pr, pjac, phess, row0, Xm, U, lam_g, shape):
    """The Jacobian (shape) and triu Hessian (w x w) of the rows ``pr`` (numbered from
    ``row0`` in g): the point derivatives mapped over the points and scattered into place;
    the entries of states that are not variables (a given X_0) are left out."""
    nx, nu = Xm.size1(), U.size1()
    m, n_p = pr.function.size1_out(0), len(pr.points)
    ks, js = [k for k, _ in pr.points], [j for _, j in pr.points]
    Xp = ca.horzcat(*[Xm[:, k] for k in ks])
    Up = ca.horzcat(*[U[:, j] for j in js])
    rows = row0 + np.arange(n_p * m).reshape(n_p, m)
    # the w column of every local variable [x; u] of every point (-1: not a variable)
    cols = np.full((n_p, nx + nu), -1, dtype=int)
    for i, (k, j) in enumerate(pr.points):
        if lay.X[k] is not None:
            cols[i, :nx] = lay.X[k]
        cols[i, nx:] = lay.controls[j]
    Lp = ca.reshape(lam_g[rows.ravel().tolist()], m, n_p)

    def place(values, spr, rmap, cmap, upper, out_shape):
        r, c = (np.asarray(v, dtype=int) for v in spr.get_triplet())
        R, C = rmap[:, r], cmap[:, c]
        ok = ((R >= 0) & (C >= 0)).ravel()
        if not ok.any():
            return ca.MX(*out_shape)
        vals = ca.sparsity_cast(values, ca.Sparsity.dense(values.nnz(), 1))
        if not ok.all():
            vals = vals[np.flatnonzero(ok).tolist()]
        return _scatter(vals, R.ravel()[ok], C.ravel()[ok], out_shape, upper=upper)

    jac = place(pjac.map(n_p, "serial")(Xp, Up), pjac.sparsity_out(0), rows, cols, False, shape)
    hess = place(phess.map(n_p, "serial")(Xp, Up, Lp), phess.sparsity_out(0), cols, cols, True, (shape[1], shape[1]))
    return jac, hess


_POINT_ROWS = {}


def point_row_functions(fn, key, compiled: bool):
    """(jacobian, hessian) of a point function ``fn`` (x, u) -> rows: d rows/d[x; u] and the
    triu Hessian of lam . rows in [x; u], SX; compiled to C where ``compiled`` and the ODE has
    a ``key`` (as :func:`point_functions`; no compiler: the virtual machine, with a warning).
    Cached per process by the function's serialised graph."""
    digest = (fn.serialize(), bool(compiled and key is not None))
    if digest not in _POINT_ROWS:
        x, u = ca.SX.sym("x", fn.size1_in(0)), ca.SX.sym("u", fn.size1_in(1))
        lam = ca.SX.sym("lam", fn.size1_out(0))
        r = fn(x, u)
        v = ca.vertcat(x, u)
        fns = (ca.Function(f"{fn.name()}_jacobian", [x, u], [ca.jacobian(r, v)], {"cse": True}),
               ca.Function(f"{fn.name()}_hessian", [x, u, lam], [ca.triu(ca.hessian(ca.dot(lam, r), v)[0])],
                           {"cse": True}))
        if digest[1]:
            from ..export import compiled_or_symbolic
            fns, _ = compiled_or_symbolic(fns, f"{key}_{fn.name()}", f"derivatives of {fn.name()}", COMPILE_OPT)
        _POINT_ROWS[digest] = fns
    return _POINT_ROWS[digest]


def point_functions(ode, compiled: bool):
    """(point_jacobian, point_hessian), compiled or not: d(-f/s)/dx, d(-f/s)/du at one
    point, and the triu Hessian blocks of lam . (-f/s) in (x, u); SX with common
    subexpressions eliminated, or compiled to C (``ode.key`` names the library; compiled
    once per machine, cached; several times faster than the virtual machine, see
    ``docs/performance.md``).  The compiled library is keyed by what determines the
    derivatives -- the ODE's serialised Function, its defect scales and this module's
    source -- so a cached one is loaded without deriving them again (about 1.5 s for the
    arm).  Returns the pair and whether it is compiled (no compiler: the virtual machine,
    with a warning).  Cached on the ODE."""
    cache = ode.point_functions
    compiled = bool(compiled and ode.key is not None)
    if compiled not in cache:
        if compiled:
            from ..export import compiled_or_symbolic, compiled_or_symbolic_from

            def build():
                if False not in cache:
                    cache[False] = _symbolic_point_functions(ode)
                return cache[False]

            try:
                serialised = ode.f.serialize()
            except RuntimeError:    # e.g. a Function that calls back into Python: keyed by its C
                serialised = None
            if serialised is None:
                fns, compiled = compiled_or_symbolic(build(), ode.key, "collocation derivatives", COMPILE_OPT)
            else:
                key_text = "\n".join((Path(__file__).read_text(), repr(ode.defect_scale.tolist()), serialised))
                fns, compiled = compiled_or_symbolic_from(key_text, build, ("point_jacobian", "point_hessian"),
                                                          ode.key, "collocation derivatives", COMPILE_OPT)
            if compiled:
                cache[True] = fns
        if not compiled and False not in cache:
            cache[False] = _symbolic_point_functions(ode)
    return cache[compiled], compiled


def _symbolic_point_functions(ode):
    nx, nu = ode.nx, ode.nu
    x, u, lam = ca.SX.sym("x", nx), ca.SX.sym("alpha", nu), ca.SX.sym("lam", nx)
    F = -ode.f(x, u) * ca.DM(1.0 / ode.defect_scale)
    H = ca.hessian(ca.dot(lam, F), ca.vertcat(x, u))[0]
    return (ca.Function("point_jacobian", [x, u], [ca.jacobian(F, x), ca.jacobian(F, u)], {"cse": True}),
            ca.Function("point_hessian", [x, u, lam], [ca.triu(H[:nx, :nx]), H[:nx, nx:], ca.triu(H[nx:, nx:])],
                        {"cse": True}))


def _constant_or(expr, syms):
    """``expr`` as a constant DM if it depends on none of ``syms``, else itself.  (A call
    whose outputs do not depend on its inputs, e.g. the Jacobian of a linear output
    Function, passes ``depends_on`` but still names the symbols: it stays an expression.)"""
    if not ca.depends_on(expr, ca.vertcat(*[ca.vec(s) for s in syms])):
        try:
            return ca.sparsify(ca.evalf(expr))
        except RuntimeError:
            return expr
    return expr


def _scatter(values, rows, cols, shape, upper):
    """The sparse MX matrix of ``shape`` with ``values[i]`` added at (rows[i], cols[i]);
    ``upper``: mirror every entry into the upper triangle (for a triu Hessian)."""
    rows, cols = np.asarray(rows, int), np.asarray(cols, int)
    if upper:
        rows, cols = np.minimum(rows, cols), np.maximum(rows, cols)
    key = cols * shape[0] + rows              # column-major order = CasADi's nonzero order
    uniq, inv = np.unique(key, return_inverse=True)
    sp = ca.Sparsity.triplet(shape[0], shape[1], (uniq % shape[0]).tolist(), (uniq // shape[0]).tolist())
    if uniq.size == key.size:
        order = np.empty(key.size, int)
        order[inv] = np.arange(key.size)
        nz = values[order.tolist()]
    else:
        S = ca.DM(ca.Sparsity.triplet(uniq.size, key.size, inv.tolist(), list(range(key.size))), 1.0)
        nz = ca.mtimes(S, values)
    return ca.sparsity_cast(nz, sp)
