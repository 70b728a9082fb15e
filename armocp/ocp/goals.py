"""Goals and constraints of an optimal-control problem, over named variables.

Every goal computes one quantity (a column of expressions) from the problem's variables
through the :class:`~armocp.ocp.transcription.Points` it is given -- of a trajectory, or of
an equilibrium (:class:`~armocp.ocp.static.StaticPoints`: one settled state at every time,
integrals over time replaced by their integrands) -- and is used either

- as a weighted cost (``weight=w``): w * |quantity|^2, or w * quantity for goals whose
  quantity is already a cost (:class:`Effort`, :class:`Deviation`); or
- as a constraint (no weight): ``bounds[0] <= quantity <= bounds[1]`` (default 0 = 0, or
  +-``tolerance`` for targets).

Times: ``at="final"`` (T), ``"initial"`` (0) or a time in s (the nearest mesh point); the
stiffness goals also take ``at="every"`` (one row per mesh point).
Names are the ODE's own (``elbow.q``, ``alpha.BS``, ``hand.x``, ``BS.Ia``).  Target values
may be numbers or problem parameters (:meth:`~armocp.ocp.transcription.DynamicProblem.parameter`),
which change between solves without a rebuild.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from ..errors import ParameterError

__all__ = ["Goal", "GoalTerms", "PointRows", "evaluate_goals", "Effort", "Deviation", "StateAt", "InitialState", "FinalState", "AtRest", "JointTarget",
           "HandAt", "MinimumTime", "Settled", "OutputBand", "OutputTracking", "Periodic", "JointStiffness", "EndpointStiffness", "Maximise"]

EIG_EPS = 1e-6   # N m/rad: regularisation of the closed-form smallest eigenvalue at isotropy


class Goal:
    """Base class: a named quantity, a cost or a constraint (module docstring)."""

    #: unit of the quantity, for reports
    unit = ""
    #: a goal whose quantity is a cost itself (weighted linearly, not squared)
    linear_cost = False

    def __init__(self, *, weight=None, bounds=None, tolerance=None, name=None):
        if weight is not None and not (isinstance(weight, (int, float)) and math.isfinite(weight) and weight >= 0):
            raise ParameterError(f"{type(self).__name__}: weight = {weight!r}; expected a non-negative number")
        if tolerance is not None and bounds is not None:
            raise ParameterError(f"{type(self).__name__}: give bounds or a tolerance, not both")
        if tolerance is not None and not (isinstance(tolerance, (int, float)) and tolerance >= 0):
            raise ParameterError(f"{type(self).__name__}: tolerance = {tolerance!r}; expected a number >= 0")
        self.weight, self.bounds, self.tolerance = weight, bounds, tolerance
        self.name = name or type(self).__name__

    @property
    def is_cost(self) -> bool:
        return self.weight is not None

    def quantity(self, pts):
        raise NotImplementedError

    def point_rows(self, pts) -> "PointRows | None":
        """The quantity as one function of a mesh point's state and controls repeated over
        points (:class:`PointRows`), where it is that; None (the default) otherwise."""
        return None

    def cost(self, pts):
        q = self.quantity(pts)
        return self.weight * (ca.sum1(q) if self.linear_cost else ca.sumsqr(q))

    def limits(self, n: int):
        """Lower and upper bounds of the constraint rows."""
        if self.tolerance is not None:
            return np.full(n, -self.tolerance), np.full(n, self.tolerance)
        lo, hi = (0.0, 0.0) if self.bounds is None else self.bounds
        lo = -np.inf if lo is None else lo
        hi = np.inf if hi is None else hi
        return np.broadcast_to(np.asarray(lo, float), (n,)).copy(), np.broadcast_to(np.asarray(hi, float), (n,)).copy()

    def __repr__(self):
        role = f"cost weight {self.weight:g}" if self.is_cost else "constraint"
        return f"{type(self).__name__}({self.name!r}, {role})"


class PointRows:
    """A goal's rows as one function of a mesh point: row block i is ``function(x_k, u_j)``
    for ``points[i] = (k, j)`` (mesh point k, the controls of interval j).  The transcription
    differentiates the function once, at one point, and maps its derivatives over the points,
    as it does the dynamics (:mod:`armocp.ocp.derivatives`), instead of differentiating every
    row through the NLP's expression graph.  ``make()`` builds the function (SX, of the ODE's
    x and u), on first use: a goal at one point stays on the graph and never needs it."""

    def __init__(self, points, make):
        self.points, self._make, self._function = list(points), make, None

    @property
    def function(self) -> ca.Function:
        if self._function is None:
            self._function = self._make()
        return self._function


@dataclass
class GoalTerms:
    """The goals of a problem evaluated on its variables: each goal's quantity by name, the
    cost terms, and the constraint rows with their limits and row numbers (``groups``:
    (goal name, row indices in the problem's constraint vector))."""

    values: dict = field(default_factory=dict)
    costs: list = field(default_factory=list)
    rows: list = field(default_factory=list)
    lower: list = field(default_factory=list)
    upper: list = field(default_factory=list)
    groups: list = field(default_factory=list)
    #: (first row, :class:`PointRows`) of the constraint goals that are point functions
    point_rows: list = field(default_factory=list)


def evaluate_goals(goals, pts, first_row: int, point_rows: bool = False) -> GoalTerms:
    """Every goal of ``goals`` on the points ``pts``, as costs or constraint rows (numbered
    from ``first_row``).  A cost of zero weight reports its value and adds no term (nor its
    derivatives).  ``point_rows``: also collect the constraint goals' :class:`PointRows`."""
    terms, r0 = GoalTerms(), first_row
    for g in goals:
        v = g.quantity(pts)
        terms.values[g.name] = v
        if g.is_cost:
            if g.weight:
                terms.costs.append(g.cost(pts))
        else:
            lo, hi = g.limits(v.numel())
            pr = g.point_rows(pts) if point_rows else None
            if pr is not None:
                terms.point_rows.append((r0, pr))
            terms.rows.append(v)
            terms.lower.append(lo)
            terms.upper.append(hi)
            terms.groups.append((g.name, np.arange(r0, r0 + v.numel())))
            r0 += v.numel()
    return terms


def _names(names, pool, what):
    names = [names] if isinstance(names, str) else list(names)
    bad = [n for n in names if n not in pool]
    if bad:
        from ..errors import UnknownNameError
        raise UnknownNameError(f"unknown {what} {bad}; expected names such as {pool[:6]} ...")
    return names


class Effort(Goal):
    """Effort, the integral of sum_m w_m u_m^p over [0, T] (s, for dimensionless drives).

    ``controls``: the control names (default every ``alpha.*``); ``weights``: {name: w_m}
    (default 1); ``power`` p (default 2).  The controls are piecewise constant, so the
    integral is exact: sum_k h sum_m w_m u_km^p (on a static problem: sum_m w_m u_m^p, per
    s).  A cost by default (weight 1); as a constraint, ``bounds=(None, E)`` caps it."""

    unit = "s"
    linear_cost = True

    def __init__(self, controls=None, *, weights=None, power: float = 2, weight=None, bounds=None, name=None):
        super().__init__(weight=1.0 if weight is None and bounds is None else weight, bounds=bounds,
                         name=name or "effort")
        if not (isinstance(power, (int, float)) and power >= 1):
            raise ParameterError(f"Effort: power = {power!r}; expected a number >= 1")
        self.controls, self.weights, self.power = controls, dict(weights or {}), power

    def _selection(self, pts):
        names = self.controls or [n for n in pts.ode.u_names if n.startswith("alpha.")]
        names = _names(names, pts.ode.u_names, "control")
        unknown = set(self.weights) - set(names)
        if unknown:
            raise ParameterError(f"{self.name}: weights for {sorted(unknown)}, which are not among its controls")
        idx = [pts.ode.u_names.index(n) for n in names]
        return idx, ca.DM([float(self.weights.get(n, 1.0)) for n in names])

    def _integrand(self, u, idx, w):
        v = u[idx]
        return ca.dot(w, v * v if self.power == 2 else ca.fabs(v) ** self.power)

    def quantity(self, pts):
        idx, w = self._selection(pts)
        return pts.integral_controls(lambda u: self._integrand(u, idx, w))


class Deviation(Effort):
    """Deviation from a reference pattern, the integral of sum_m w_m (u_m - r_m)^2 (s).

    ``reference``: one value per control (array, {name: value} or a parameter)."""

    def __init__(self, reference, controls=None, *, weights=None, weight=None, bounds=None, name=None):
        super().__init__(controls, weights=weights, power=2, weight=weight, bounds=bounds, name=name or "deviation")
        self.reference = reference

    def quantity(self, pts):
        idx, w = self._selection(pts)
        ref = pts.value(self.reference, len(idx), [pts.ode.u_names[i] for i in idx])
        return pts.integral_controls(lambda u: ca.dot(w, (u[idx] - ref) ** 2))


class StateAt(Goal):
    """States by name at a time: quantity x_i(t) - value_i (the states' units).

    ``value``: {name: value}, or a sequence / parameter in the order of ``names``."""

    def __init__(self, value, names=None, *, at="final", weight=None, bounds=None, tolerance=None, name=None):
        super().__init__(weight=weight, bounds=bounds, tolerance=tolerance, name=name)
        if isinstance(value, dict):
            names, value = list(value), [float(v) for v in value.values()]
        self.names, self.value, self.at = names, value, at

    def selected(self, ode):
        return _names(self.names if self.names is not None else ode.state_names, ode.x_names, "state")

    def quantity(self, pts):
        names = self.selected(pts.ode)
        k = pts.k_at(self.at)
        idx = [pts.ode.x_names.index(n) for n in names]
        return pts.x(k)[idx] - pts.value(self.value, len(idx), names)


class InitialState(StateAt):
    """The states (all, or ``names``) at t = 0.  With every state given, as a constraint,
    under a stiffly accurate scheme, X_0 is the value itself (no variables, no rows)."""

    def __init__(self, value, names=None, **kw):
        kw.setdefault("name", "initial state")
        super().__init__(value, names, at="initial", **kw)


class FinalState(StateAt):
    """The states (all, or ``names``) at t = T."""

    def __init__(self, value, names=None, **kw):
        kw.setdefault("name", "final state")
        super().__init__(value, names, at="final", **kw)


class JointTarget(StateAt):
    """Joint angles (rad) at a time: {joint.q: rad} or a sequence over the ODE's positions."""

    unit = "rad"

    def __init__(self, value, *, at="final", **kw):
        kw.setdefault("name", "joint target")
        super().__init__(value, None if isinstance(value, dict) else "positions", at=at, **kw)

    def selected(self, ode):
        return ode.positions if self.names == "positions" else super().selected(ode)


class AtRest(StateAt):
    """Every generalised speed zero at a time (rad/s): the ODE's ``speeds``."""

    unit = "rad/s"

    def __init__(self, *, at="final", **kw):
        kw.setdefault("name", "at rest")
        super().__init__(0.0, "speeds", at=at, **kw)

    def selected(self, ode):
        return ode.speeds


class HandAt(Goal):
    """The hand (x, z) in the thorax frame at a time (m): quantity hand(t) - target.

    A via point is a HandAt at an intermediate time.  ``tolerance`` (m) makes it a box of
    half-width ``tolerance`` about the target."""

    unit = "m"

    def __init__(self, target, *, at="final", axes=("hand.x", "hand.z"), weight=None, tolerance=None, name=None):
        super().__init__(weight=weight, tolerance=tolerance, name=name or "hand target")
        self.target, self.at, self.axes = target, at, list(axes)

    def quantity(self, pts):
        k = pts.k_at(self.at)
        y = ca.vertcat(*[pts.signal(a, k) for a in self.axes])
        return y - pts.value(self.target, len(self.axes), self.axes)


class OutputBand(Goal):
    """A named signal (state, control or output; e.g. ``BS.Ia`` in pulses/s) within
    ``bounds`` at the mesh points of a time or of an interval ``over=(t0, t1)`` (s)."""

    def __init__(self, signal, bounds, *, at=None, over=None, name=None):
        super().__init__(bounds=bounds, name=name or f"{signal} band")
        if (at is None) == (over is None):
            raise ParameterError(f"{self.name}: give at= (a time) or over= (t0, t1), not both or neither")
        self.signal, self.at, self.over = signal, at, over

    def row(self, value):
        """The constraint row of a signal value (here the value itself)."""
        return value

    def _ks(self, pts):
        return [pts.k_at(self.at)] if self.at is not None else pts.ks_over(self.over)

    def quantity(self, pts):
        return ca.vertcat(*[self.row(pts.signal(self.signal, k)) for k in self._ks(pts)])

    def point_rows(self, pts):
        """An output's band (e.g. an afferent rate at every mesh point) as a point function of
        the state and the controls of the interval starting there (as :meth:`Points.y`)."""
        ode = pts.ode
        if ode.kind(self.signal) != "output" or not ode.outputs.is_a("SXFunction"):
            return None     # a state or control (linear rows, nothing to gain), or outputs not in SX

        def make():
            x, u = ca.SX.sym("x", ode.nx), ca.SX.sym("u", ode.nu)
            y = ode.outputs(x, u)[ode.y_names.index(self.signal)]
            name = "point_output_" + "".join(c if c.isalnum() else "_" for c in self.signal)
            return ca.Function(name, [x, u], [self.row(y)], {"cse": True})

        return PointRows([(k, min(k, pts.N - 1)) for k in self._ks(pts)], make)


class OutputTracking(Goal):
    """A named signal tracking a value: quantity sqrt(h) (s(t_k) - value) over the mesh
    points of ``over``, h the interval in s (a cost w |.|^2 is then the rectangle-rule
    integral of w (s - value)^2, in the signal's unit squared times s)."""

    def __init__(self, signal, value, *, over=None, weight=1.0, name=None):
        super().__init__(weight=weight, name=name or f"{signal} tracking")
        self.signal, self.value, self.over = signal, value, over

    def quantity(self, pts):
        ks = pts.ks_over(self.over or (0.0, pts.T))
        v = pts.value(self.value, 1, [self.signal])
        return ca.vertcat(*[ca.sqrt(pts.dt(k)) * (pts.signal(self.signal, k) - v) for k in ks])


class Periodic(Goal):
    """x_i(T) - x_i(0) for the states ``names`` (default all): a periodic movement."""

    def __init__(self, names=None, *, weight=None, name=None):
        super().__init__(weight=weight, name=name or "periodicity")
        self.names = names

    def quantity(self, pts):
        names = _names(self.names if self.names is not None else pts.ode.state_names, pts.ode.x_names, "state")
        idx = [pts.ode.x_names.index(n) for n in names]
        return pts.x(pts.N)[idx] - pts.x(0)[idx]


class MinimumTime(Goal):
    """The duration T (s) of a free-final-time problem (``ODE.with_free_time``): a cost
    (weight 1 by default) or, with ``bounds``, a constraint on T."""

    unit = "s"
    linear_cost = True

    def __init__(self, *, weight=None, bounds=None, name=None):
        super().__init__(weight=1.0 if weight is None and bounds is None else weight, bounds=bounds,
                         name=name or "duration")

    def quantity(self, pts):
        if not pts.ode.free_time:
            raise ParameterError("MinimumTime needs a free final time: build the problem on ode.with_free_time() "
                                 "(ArmProblem: free_time=(T_min, T_max))")
        return pts.duration()


class Settled(Goal):
    """Muscles settled at a time: the muscle (non-joint) states' derivatives zero under the
    drive of the interval at that time (units of the states per s, the fascicle speeds'
    divided by their defect scale), together with the joints at rest if ``at_rest``.

    As a constraint it suits a free initial state (the start settled under its drive); at
    the end of a movement it asks every filter of every motor unit to have settled, more
    equalities than a short plan has controls (the va6 arm at 10 intervals: 2207 equalities,
    2160 variables), which IPOPT refuses -- use it there as a weighted cost."""

    def __init__(self, *, at="initial", at_rest=True, weight=None, name=None):
        super().__init__(weight=weight, name=name or "settled")
        self.at, self.at_rest = at, at_rest

    def quantity(self, pts):
        k = pts.k_at(self.at)
        ode = pts.ode
        joint = set(ode.positions) | set(ode.speeds)
        rows = [i for i, n in enumerate(ode.x_names) if n not in joint and n in ode.state_names]
        xdot = ode.f(pts.x(k), pts.u(min(k, pts.N - 1)))
        parts = [xdot[rows] * ca.DM(1.0 / ode.defect_scale[rows])]
        if self.at_rest:
            parts.append(pts.x(k)[[ode.x_names.index(n) for n in ode.speeds]])
        return ca.vertcat(*parts)


def _static_args(ode, x, u):
    """q (rad), alpha (-), Lce (L0) of an arm ODE's state x and controls u, for the static
    stiffness of :mod:`armocp.stiffness`."""
    arm = getattr(ode, "arm", None)
    if arm is None:
        raise ParameterError("stiffness goals need an arm ODE (armocp.ocp.arm_ode)")
    q = x[[ode.x_names.index(n) for n in ode.positions]]
    alpha = u[[ode.u_names.index(f"alpha.{m}") for m in arm.muscles]]
    lce = x[[ode.x_names.index(f"{m}.Lce") for m in arm.muscles]]
    return arm, q, alpha, lce


def _stiffness_points(pts, at):
    """(mesh point, interval of its drive) of a stiffness goal: the drive of the interval
    ending at the point (the first interval's at 0); ``at="every"``: every mesh point."""
    ks = sorted({pts.k_at(float(t)) for t in pts.t}) if at == "every" else [pts.k_at(at)]
    return [(k, max(k - 1, 0)) for k in ks]


class _StiffnessGoal(Goal):
    """A stiffness quantity at one mesh point or at every one (``at``): a point function."""

    def of(self, arm, q, a, lce):
        """The quantity from q, alpha, Lce (expressions)."""
        raise NotImplementedError

    def quantity(self, pts):
        return ca.vertcat(*[self.of(*_static_args(pts.ode, pts.x(k), pts.u(j))) for k, j in _stiffness_points(pts, self.at)])

    def point_rows(self, pts):
        ode = pts.ode

        def make():
            x, u = ca.SX.sym("x", ode.nx), ca.SX.sym("u", ode.nu)
            return ca.Function("point_" + type(self).__name__.lower(), [x, u],
                               [self.of(*_static_args(ode, x, u))], {"cse": True})

        return PointRows(_stiffness_points(pts, self.at), make)


def _lambda_min(K):
    return 0.5 * (ca.trace(K) - ca.sqrt((K[0, 0] - K[1, 1]) ** 2 + 4 * K[0, 1] ** 2 + EIG_EPS ** 2))


class JointStiffness(_StiffnessGoal):
    """Joint stiffness K_q (N m/rad; :mod:`armocp.stiffness`, the static stiffness at the
    state's q and fascicle lengths with the drive of the interval ending there: exact for
    settled muscles) at a time (``at="every"``: at every mesh point): its smallest
    eigenvalue (two joints; closed form), or d^T K_q d along a unit ``direction`` in joint
    space.  E.g. ``bounds=(2.0, None)``.

    At the end of a movement the drive of the last interval has not settled the activation
    (its rise time is tens of ms), so the stiffness the arm has there is lower than this
    static value; a hold at the end (or a cost on the settling) makes it the stiffness the
    arm keeps."""

    unit = "N m/rad"

    def __init__(self, *, at="final", direction=None, bounds=None, weight=None, name=None):
        super().__init__(weight=weight, bounds=bounds, name=name or "joint stiffness")
        self.at, self.direction = at, direction

    def of(self, arm, q, a, lce):
        from ..stiffness import static_model

        K = static_model(arm).joint_stiffness(q, a, lce)
        if self.direction is None:
            if arm.nq != 2:
                raise ParameterError("the closed-form smallest eigenvalue needs two joints; give a direction")
            return _lambda_min(K)
        d = np.asarray(self.direction, float).ravel()
        d = ca.DM(d / np.linalg.norm(d))
        return ca.mtimes([d.T, K, d])


class EndpointStiffness(_StiffnessGoal):
    """End-point stiffness K_x in the horizontal plane (N/m; :mod:`armocp.stiffness`, same
    static evaluation as :class:`JointStiffness`) at a time: d^T K_x d along a unit
    ``direction`` (x, z), or with ``measure="area"`` the stiffness ellipse's area
    pi det(K_x) (N^2/m^2), or ``"minor"`` its smallest eigenvalue (N/m)."""

    unit = "N/m"

    def __init__(self, *, at="final", direction=None, measure=None, bounds=None, weight=None, name=None):
        super().__init__(weight=weight, bounds=bounds, name=name or "end-point stiffness")
        if (direction is None) == (measure is None):
            raise ParameterError(f"{self.name}: give a direction (x, z) or measure='area'/'minor', one of them")
        if measure not in (None, "area", "minor"):
            raise ParameterError(f"{self.name}: measure {measure!r}; expected 'area' or 'minor'")
        self.at, self.direction, self.measure = at, direction, measure
        if measure == "area":
            self.unit = "N^2/m^2"

    def of(self, arm, q, a, lce):
        from ..stiffness import static_model

        Kx = static_model(arm).endpoint_stiffness(q, a, lce)
        if self.measure == "area":
            return math.pi * ca.det(Kx)
        if self.measure == "minor":
            return _lambda_min(Kx)
        d = np.asarray(self.direction, float).ravel()
        d = ca.DM(d / np.linalg.norm(d))
        return ca.mtimes([d.T, Kx, d])


class Maximise(Goal):
    """Another goal's quantity as a reward: the cost -weight * (sum of its rows), e.g.
    ``Maximise(EndpointStiffness(direction=(1, 0)))``, the stiffest pattern along x.  The
    wrapped goal's own weight and bounds are not used (keep it as a second goal to bound it)."""

    linear_cost = True

    def __init__(self, goal: Goal, *, weight: float = 1.0, name=None):
        if not isinstance(goal, Goal):
            raise ParameterError(f"Maximise: {goal!r} is not a goal")
        super().__init__(weight=weight, name=name or f"most {goal.name}")
        self.goal = goal
        self.unit = goal.unit
        self.signal, self.axes = getattr(goal, "signal", None), getattr(goal, "axes", None)

    def quantity(self, pts):
        return -ca.sum1(self.goal.quantity(pts))
