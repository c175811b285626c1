"""Simulation: spec x solver joined in one place.

``simulate(spec)`` builds the kernel problem, integrates it (compiled
``dopri5``/``rk4`` or scipy ``solve_ivp``), recomputes every signal on the
output grid from the stored states and returns a :class:`SimResult` with the
time-series table and its metrics. It has no store side effect unless a store
is given.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from fjrun.build import Problem, build
from fjrun.errors import SimulationError
from fjrun.result import Columns, SimResult
from fjrun.spec import Experiment, run_id

__all__ = ["simulate", "SimResult", "output_grid", "timeseries_table", "timeseries_columns",
           "compile_for"]


def output_grid(t_end: float, dt_out: float) -> np.ndarray:
    """0, dt_out, 2 dt_out, ... and t_end itself."""
    m = int(np.floor(t_end / dt_out + 1e-9))
    T = np.arange(m + 1, dtype=np.float64) * dt_out
    if t_end - T[-1] > 1e-9 * t_end:
        T = np.append(T, t_end)
    else:
        T[-1] = t_end
    return T


def _integrate(problem: Problem, T: np.ndarray) -> tuple[np.ndarray, dict[str, Any]]:
    """The states on T by the spec's method (fjrun.solvers.METHODS, else scipy), and the
    solver's statistics (SolverStats, stored as a dict)."""
    from fjrun._jit import activate, compile_notice
    from fjrun.solvers import method as compiled_method

    sim = problem.spec.sim
    _check_bound(problem.x0, sim.max_abs_state, T[0], "initial state")
    TS = sample_instants(problem, T)
    m = compiled_method(sim.method)
    if m is None:
        max_step = sim.max_step if sim.max_step is not None else sim.dt_out
        return _integrate_scipy(problem, T, max_step)
    run = m.runner()
    activate(m.module)
    with compile_notice(f"the {m.name} solver and the closed loop", m.compile_seconds):
        X, status, t_fail, stats = run(problem, T, TS)
    if status != 0:
        from fjrun.solvers.common import STATUS_TEXT

        raise SimulationError(f"{STATUS_TEXT[int(status)]} at t = {t_fail:.6g} s")
    return X, stats.as_dict()


def sample_instants(problem: Problem, T: np.ndarray) -> np.ndarray:
    """Instants in (T[0], T[-1]) at which the compiled integrators land, restart a step
    and (sampled-data loop) run the per-sample update: k / rate_hz for k = 1, 2, ...
    below t_end (none for the continuous loop). A sample within 1e-10 max(1, t_end) s
    of an output time is moved onto it (the same instant: no step of one rounding
    error); the update itself uses t_k = k / rate_hz (fjrun.blocks.sampled)."""
    imp = problem.spec.implementation
    if imp is None or not imp.sampled:
        return np.zeros(0)
    from fjrun.blocks.sampled import sample_count

    t_end = float(T[-1])
    tol = 1e-10 * max(1.0, t_end)
    TS = np.arange(1, sample_count(t_end, float(imp.rate_hz)), dtype=np.float64) / imp.rate_hz
    if TS.size:
        j = np.clip(np.searchsorted(T, TS), 1, T.size - 1)
        for near in (T[j - 1], T[j]):
            close = np.abs(TS - near) <= tol
            TS[close] = near[close]
    return TS


def _check_bound(x: np.ndarray, bound: float, t: float, what: str) -> None:
    if not np.all(np.isfinite(x)):
        raise SimulationError(f"{what} is not finite at t = {t:.6g} s")
    if np.max(np.abs(x)) > bound:
        raise SimulationError(
            f"{what} exceeded sim.max_abs_state = {bound:g} at t = {t:.6g} s "
            "(the closed loop diverged, or the bound is too small)"
        )


def _integrate_scipy(problem: Problem, T: np.ndarray, max_step: float):
    from scipy.integrate import solve_ivp

    from fjrun.blocks.loop import rhs

    sim = problem.spec.sim
    args = problem.args
    bound = sim.max_abs_state

    def fun(t, x):
        # scipy may pass a strided view (e.g. a column of its finite-difference Jacobian)
        return rhs(t, np.ascontiguousarray(x, dtype=np.float64), *args)

    def diverged(t, x):
        return bound - float(np.max(np.abs(x))) if np.all(np.isfinite(x)) else -1.0

    diverged.terminal = True
    try:
        sol = solve_ivp(
            fun, (T[0], T[-1]), problem.x0, method=sim.method, t_eval=T, rtol=sim.rtol,
            atol=problem.atol, max_step=max_step, events=diverged,
        )
    except (ValueError, ArithmeticError, np.linalg.LinAlgError) as exc:
        raise SimulationError(f"solver {sim.method} failed: {exc}") from None
    if sol.status != 0 or sol.y.shape[1] != T.shape[0]:
        t_fail = sol.t[-1] if sol.t.size else T[0]
        reason = "a state exceeded sim.max_abs_state or became non-finite" if sol.status == 1 \
            else sol.message
        raise SimulationError(f"solver {sim.method} failed at t = {t_fail:.6g} s: {reason}")
    X = np.ascontiguousarray(sol.y.T)
    # the divergence event needs a sign change; a stored state that is non-finite or
    # beyond the bound is caught here, at the first output time it occurs
    bad = ~np.isfinite(X).all(axis=1) | (np.abs(X).max(axis=1) > bound)
    if bad.any():
        k = int(np.argmax(bad))
        _check_bound(X[k], bound, T[k], "a state")
    stats = {"method": sim.method, "nfev": int(sol.nfev), "njev": int(sol.njev),
             "nlu": int(sol.nlu)}
    return X, stats


def timeseries_table(problem: Problem, T: np.ndarray, X):
    """:func:`timeseries_columns` as a pandas DataFrame."""
    return timeseries_columns(problem, T, X).to_pandas()


def timeseries_columns(problem: Problem, T: np.ndarray, X) -> Columns:
    """The store's columns: t, per joint q_ref_i, q_link_i, ..., then controller signals.

    X: the states on T. A sampled-data run (its held values are states, hold.*)
    also gets q_link_meas_i, q_motor_meas_i."""
    from fjrun._jit import compile_notice
    from fjrun.blocks.loop import signals_on_grid

    with compile_notice("the signal table", 5.0):
        if problem.sampled:
            from fjrun.blocks.sampled import sampled_signals

            Y = sampled_signals(T, np.ascontiguousarray(X), *problem.args)
        else:
            Y = signals_on_grid(T, X, *problem.args)
    n = problem.n
    cols: dict[str, np.ndarray] = {"t": T}
    for i in range(1, n + 1):
        cols[f"q_ref_{i}"] = Y[:, problem.signal_index(f"q_ref_{i}")]
        cols[f"dq_ref_{i}"] = Y[:, problem.signal_index(f"dq_ref_{i}")]
        cols[f"q_link_{i}"] = X[:, problem.state_index(f"plant.q_link_{i}")]
        cols[f"dq_link_{i}"] = X[:, problem.state_index(f"plant.dq_link_{i}")]
        cols[f"q_motor_{i}"] = X[:, problem.state_index(f"plant.q_motor_{i}")]
        cols[f"dq_motor_{i}"] = X[:, problem.state_index(f"plant.dq_motor_{i}")]
        for s in ("tau", "tau_cmd", "e", "tau_dl", "tau_dr"):
            cols[f"{s}_{i}"] = Y[:, problem.signal_index(f"{s}_{i}")]
        if problem.sampled:  # what the controller received, held between samples
            cols[f"q_link_meas_{i}"] = X[:, problem.state_index(f"hold.q_link_meas_{i}")]
            cols[f"q_motor_meas_{i}"] = X[:, problem.state_index(f"hold.q_motor_meas_{i}")]
    common = set(cols)
    for k, name in enumerate(problem.signal_names):
        if name not in common:
            cols[name] = Y[:, k]
    extra = getattr(problem.blocks["controller"].module, "extra_columns", None)
    if extra is not None:
        extra(cols, n)
    columns_of_problem = getattr(problem.blocks["controller"].module, "problem_columns", None)
    if columns_of_problem is not None:
        columns_of_problem(problem, cols)
    # one float64 block held column by column (each column contiguous, as pandas
    # stores the transpose): a DataFrame of it costs no copy, and every later column
    # read (metrics, Parquet) is contiguous
    names = list(cols)
    block = np.empty((len(names), T.shape[0]))
    for k, name in enumerate(names):
        block[k] = cols[name]
    return Columns(names, block)


def compile_for(spec: Experiment) -> None:
    """Compile (or load from the cache) every kernel ``spec`` runs: its blocks, its solver
    with the closed loop and the signal table, by a run of a few output steps (nothing
    stored, no metrics)."""
    dt = spec.sim.dt_out
    short = spec.model_copy(update={"sim": spec.sim.model_copy(
        update={"t_end": min(spec.sim.t_end, 3 * dt)})})
    problem = build(short)
    T = output_grid(short.sim.t_end, dt)
    try:
        X, _ = _integrate(problem, T)
    except SimulationError:
        return  # compiled all the same
    timeseries_columns(problem, T, X)


def simulate(spec: Experiment, store: Any = None, *, use_cache: bool = True,
             provenance: dict[str, str] | None = None) -> SimResult:
    """Run one experiment. With ``store`` (a path or :class:`fjrun.store.Store`) the
    run is written there, or reused if a run with the same id is already stored.
    ``provenance`` (catalog columns ``source``, ``overrides``, ``label``, ``point``)
    goes into the run's catalog row, a fresh or a reused one.

    A run whose tracking error leaves ``metrics.error_bound`` has status
    ``diverged`` (stored like any other run); otherwise ``ok`` (``cached`` when
    reused from the store)."""
    from fjrun.metrics import metrics_of

    rid = run_id(spec)
    if store is not None:
        from fjrun.store import Store

        store = store if isinstance(store, Store) else Store(store)
        if use_cache and store.intact(rid):  # a damaged run file is run again
            if provenance:
                store.annotate(rid, **provenance)
            return store.load_result(rid)
    t0 = time.perf_counter()
    problem = build(spec)
    T = output_grid(spec.sim.t_end, spec.sim.dt_out)
    try:
        X, stats = _integrate(problem, T)
    except SimulationError as exc:
        if store is not None:
            store.record_failure(spec, rid, str(exc))
        raise
    table = timeseries_columns(problem, T, X)
    metrics = metrics_of(table, spec)
    wall = time.perf_counter() - t0
    # the loop stayed finite but the arm does not follow: a result to keep, flagged
    status = "diverged" if metrics["max_abs_error"] > spec.metrics.error_bound else "ok"
    result = SimResult(spec=spec, run_id=rid, timeseries=table, metrics=metrics, stats=stats,
                       wall_time=wall, built=problem, status=status)
    if store is not None:
        result.path = str(store.write(result, provenance=provenance))
    return result
