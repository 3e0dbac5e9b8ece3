"""Time stepping of the heat model (θ-scheme) with its energy ledger.

The semi-discrete system of :class:`~fem_reference.heat.HeatProblem`, M Ṫ + A T = F(t),
is advanced by the θ-scheme (θ = 1 backward Euler, first order, L-stable; θ = ½
Crank–Nicolson, second order, A-stable but not damping stiff modes)::

    (M/Δt + θ A) T¹ = (M/Δt − (1−θ) A) T⁰ + θ F(t¹) + (1−θ) F(t⁰),     T¹_D = g(t¹)

The matrix S = M/Δt + θA is factorised (or its AMG hierarchy built) once per (Δt, θ) and
kept (the last few pairs): a fixed step factorises once; a step of another length —
``step(dt)``, a new ``solver.dt``, the last step of ``advance(to)`` — factorises its own S
on first use, so a changed Δt can never reuse a stale factorisation. Any schedule of steps
runs in one solver with one ledger. ``startup_steps`` backward Euler steps before
Crank–Nicolson damp the stiff modes a non-smooth start excites (Rannacher's remedy; one
more factorisation).

Energy ledger (DESIGN.md: every term from its own fluxes, never as the balance of the
others). Multiplying the step equation by Δt and summing over every DOF (Σ_i φ_i = 1)::

    ∫C (T¹ − T⁰) = Δt [ Σ_D r_D + ∫ h_a (T_a − T^θ) + Σ_R ∫ H (T_r − T^θ) + Σ_F ∫ q^θ + ∫ s ]
                   − Δt 1·r_free

with T^θ = θT¹ + (1−θ)T⁰, r_D the reaction (the step residual at imposed-temperature
DOFs) and r_free the residual the linear solver leaves at the others. With a direct solver
r_free is round-off — a backward-stable solve leaves ‖r_free‖₂ ≲ ε·‖S‖·‖T‖₂ — and the
ledger closes to ``bound = Σ_steps Δt·√n_free·ε·‖S_ff‖∞·‖T_free‖₂``; with CG
‖r_free‖₂ ≤ tol·‖b‖₂ and |1·r_free| ≤ √n_free·‖r_free‖₂, so the ledger's residual is
bounded by ``bound = Σ_steps Δt·√n_free·tol·‖b‖₂``. The ledger reports the bound of the
solver used.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from numbers import Real

import numpy as np
import scipy.sparse as sp

from cases.errors import InputError
from fem_reference.boundary import call_field
from fem_reference.heat import HeatProblem
from fem_reference.solvers import LinearSolver, SolverOptions

__all__ = ["EnergyLedger", "TransientSolver"]

_EPSILON = float(np.finfo(np.float64).eps)
#: Step operators kept (each holds a factorisation): a fixed step, a startup step, and the
#: last one or two steps of other lengths (a final step shortened to land on an output).
_KEPT_OPERATORS = 4


@dataclass
class EnergyLedger:
    """Energy balance of a run since its start [J].

    Attributes
    ----------
    stored : float
        ∫ C (T − T_start): the heat stored in the domain.
    terms : dict name -> float
        Net heat into the domain of every boundary part with a condition, of
        ``"convection"`` and of ``"source"``, each accumulated from its own flux.
    heat_in, heat_out : float
        The positive and (as a positive number) negative contributions of the terms,
        summed step by step: heat_in − heat_out = Σ terms.
    residual : float
        stored − Σ terms.
    bound : float
        What the linear solver may leave in ``residual``: the round-off scale
        Σ Δt·√n_free·ε·‖S_ff‖∞·‖T_free‖₂ with a direct solver, Σ Δt·√n_free·tol·‖b‖₂
        with CG (module docstring).
    """

    stored: float
    terms: dict[str, float]
    heat_in: float
    heat_out: float
    residual: float
    bound: float

    @property
    def scale(self) -> float:
        """The size of the ledger's largest entries [J], to judge ``residual`` against."""
        return max(abs(self.stored), self.heat_in, self.heat_out)


@dataclass
class _Operator:
    theta: float
    solver: LinearSolver
    explicit: sp.csr_matrix  # M/Δt − (1−θ) A
    free_coupling: sp.csr_matrix  # S[free, D]
    dirichlet_rows: sp.csr_matrix  # S[D, :]
    norm: float  # ‖S_ff‖∞, the scale of a direct solve's round-off


@dataclass
class _Totals:
    terms: dict[str, float] = field(default_factory=dict)
    heat_in: float = 0.0
    heat_out: float = 0.0
    bound: float = 0.0


class TransientSolver:
    """Advances a :class:`~fem_reference.heat.HeatProblem` in time.

    Parameters
    ----------
    problem : HeatProblem
    dt : float
        Default time step Δt [s], > 0; ``solver.dt = new`` changes it (the next step
        factorises its matrix), ``step(dt)`` takes one step of another length.
    theta : float
        θ in [½, 1]: 1 backward Euler, ½ Crank–Nicolson (unconditionally stable range).
    initial : number, ndarray (n_dofs,) or callable
        T at the start [K]: uniform, nodal values, or f(x, t) (or f(x)) of the DOF
        locations x (dim, n) [m] at the start time t.
        Imposed temperatures replace it on their parts, at the start time.
    time : float
        Start time [s].
    solver : SolverOptions
    startup_steps : int
        Backward Euler steps taken first when θ < 1.

    Attributes
    ----------
    temperature : ndarray (n_dofs,)   current field [K]
    time : float                      current time [s]
    steps : int                       steps taken
    rates : dict name -> float        heat flow into the domain over the last step
                                      (θ-average, the reaction on imposed parts) [W]
    """

    def __init__(
        self,
        problem: HeatProblem,
        dt: float,
        *,
        theta: float = 1.0,
        initial: float | np.ndarray | Callable[[np.ndarray], np.ndarray] = 0.0,
        time: float = 0.0,
        solver: SolverOptions | None = None,
        startup_steps: int = 0,
    ) -> None:
        if not 0.5 <= theta <= 1.0:
            raise InputError("theta", theta, "must be in [0.5, 1] (unconditionally stable)")
        if startup_steps < 0:
            raise InputError("startup_steps", startup_steps, "must be ≥ 0")
        self.problem = problem
        self.dt = dt
        self.theta = float(theta)
        self.startup_steps = int(startup_steps)
        self.options = solver or SolverOptions()
        self.time = float(time)
        self.steps = 0
        self._operators: dict[tuple[float, float], _Operator] = {}
        self.temperature = self._initial_field(initial)
        self.temperature[problem.dirichlet_dofs] = problem.dirichlet_values(self.time)
        self._start = self.temperature.copy()
        self._load = problem.load(self.time)
        self._zero = np.zeros(problem.n_dofs)
        self._rates = problem.heat_rates(self.temperature, self.time, self._zero)
        self.rates: dict[str, float] = {}
        self._totals = _Totals(terms={name: 0.0 for name in self._rates})

    @property
    def dt(self) -> float:
        """The default step Δt [s] (setting it makes the next step use its own matrix)."""
        return self._dt

    @dt.setter
    def dt(self, value: float) -> None:
        self._dt = _checked_step(value)

    def _initial_field(self, initial) -> np.ndarray:
        n = self.problem.n_dofs
        if callable(initial):
            values = np.asarray(
                call_field(initial, self.problem.basis.doflocs, self.time), dtype=np.float64
            )
            if values.ndim == 0:  # uniform
                values = np.full(n, float(values))
        elif isinstance(initial, Real):
            values = np.full(n, float(initial))
        else:
            values = np.array(initial, dtype=np.float64)
        if values.shape != (n,) or not np.all(np.isfinite(values)):
            raise InputError(
                "initial", f"shape {values.shape}", f"expected {n} finite nodal values"
            )
        return values.copy()

    def operator(self, theta: float, dt: float | None = None) -> _Operator:
        """The prepared step operator for ``theta`` and the step ``dt`` (default ``self.dt``),
        built on first use; the last few are kept (:data:`_KEPT_OPERATORS`)."""
        dt = self._dt if dt is None else dt
        key = (float(theta), float(dt))
        if key in self._operators:  # least recently used last out
            self._operators[key] = self._operators.pop(key)
        else:
            problem = self.problem
            free, fixed = problem.free_dofs, problem.dirichlet_dofs
            matrix = sp.csr_matrix(problem.mass / dt + theta * problem.stiffness)
            free_rows = matrix[free]
            reduced = free_rows[:, free]
            if len(self._operators) >= _KEPT_OPERATORS:
                del self._operators[next(iter(self._operators))]  # the least recently used
            self._operators[key] = _Operator(
                theta=theta,
                solver=LinearSolver(reduced, self.options, problem.dim),
                explicit=sp.csr_matrix(problem.mass / dt - (1.0 - theta) * problem.stiffness),
                free_coupling=sp.csr_matrix(free_rows[:, fixed]),
                dirichlet_rows=sp.csr_matrix(matrix[fixed]),
                norm=float(abs(reduced).sum(axis=1).max()) if free.size else 0.0,
            )
        return self._operators[key]

    def step(self, dt: float | None = None) -> None:
        """One θ-step from ``time`` to ``time + dt`` (default ``self.dt``) [s], with its
        ledger entries."""
        dt = self._dt if dt is None else _checked_step(dt)
        problem = self.problem
        theta = 1.0 if self.steps < self.startup_steps else self.theta
        operator = self.operator(theta, dt)
        old_field = self.temperature
        new_time = self.time + dt
        new_load = problem.load(new_time)
        rhs = operator.explicit @ old_field + theta * new_load + (1.0 - theta) * self._load
        free, fixed = problem.free_dofs, problem.dirichlet_dofs
        new_field = np.empty_like(old_field)
        new_field[fixed] = problem.dirichlet_values(new_time)
        reduced = rhs[free] - operator.free_coupling @ new_field[fixed]
        new_field[free] = operator.solver.solve(reduced, old_field[free])
        reaction = self._zero.copy()
        reaction[fixed] = operator.dirichlet_rows @ new_field - rhs[fixed]

        new_rates = problem.heat_rates(new_field, new_time, reaction)
        totals = self._totals
        self.rates = {}
        for name, new_rate in new_rates.items():
            if name in problem.dirichlet_parts:
                rate = new_rate  # the reaction is already the step's θ-average
            else:
                rate = theta * new_rate + (1.0 - theta) * self._rates[name]
            self.rates[name] = rate
            heat = dt * rate
            totals.terms[name] += heat
            if heat >= 0:
                totals.heat_in += heat
            else:
                totals.heat_out -= heat
        if operator.solver.method == "cg":
            totals.bound += (
                dt * math.sqrt(free.size) * self.options.tolerance * np.linalg.norm(reduced)
            )
        else:
            totals.bound += (
                dt * math.sqrt(free.size) * _EPSILON * operator.norm
                * np.linalg.norm(new_field[free])
            )  # fmt: skip
        self._rates, self._load = new_rates, new_load
        self.temperature, self.time = new_field, new_time
        self.steps += 1

    def run(
        self,
        steps: int,
        observer: Callable[[TransientSolver], None] | None = None,
        every: int = 1,
    ) -> None:
        """Take ``steps`` steps, calling ``observer(self)`` after every ``every``-th one."""
        for _ in range(int(steps)):
            self.step()
            if observer is not None and self.steps % every == 0:
                observer(self)

    def advance(
        self,
        to: float,
        observer: Callable[[TransientSolver], None] | None = None,
        every: int = 1,
    ) -> None:
        """Step to the time ``to`` [s] exactly: steps of ``dt``, the last one shortened
        (a remainder under 10⁻⁹·dt is merged into the step before: no step of round-off
        length; a last step within 10⁻⁹·dt of ``dt`` is taken as ``dt``, so that targets on
        a grid of steps, k·dt summed in floating point, reuse the one factorisation).
        ``observer`` as in :meth:`run`."""
        to = float(to)
        if not math.isfinite(to) or to < self.time - 1e-9 * self._dt:
            raise InputError("to", to, f"must be a time at or after the solver's {self.time} s")
        while to - self.time > 1e-9 * self._dt:
            left = to - self.time
            close = abs(left - self._dt) <= 1e-9 * self._dt
            self.step(self._dt if close or left > self._dt else left)
            if observer is not None and self.steps % every == 0:
                observer(self)

    @property
    def ledger(self) -> EnergyLedger:
        """The energy ledger since the start (see the module docstring)."""
        totals = self._totals
        stored = self.problem.stored_heat(self.temperature - self._start)
        terms = dict(totals.terms)
        return EnergyLedger(
            stored=stored,
            terms=terms,
            heat_in=totals.heat_in,
            heat_out=totals.heat_out,
            residual=stored - sum(terms.values()),
            bound=totals.bound,
        )

    @property
    def iterations(self) -> int:
        """CG iterations of the last step (0 with the direct solver)."""
        return max((op.solver.iterations for op in self._operators.values()), default=0)


def _checked_step(value) -> float:
    if not (isinstance(value, Real) and math.isfinite(value) and value > 0):
        raise InputError("dt", value, "the time step must be a positive number of seconds")
    return float(value)
