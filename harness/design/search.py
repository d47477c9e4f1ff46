"""The search: scipy.optimize.differential_evolution over the problem's bounds, seeded, its
candidates evaluated in parallel, every candidate kept in the history.

Why differential evolution: it is scipy's (already a dependency), global and derivative-free
(the objective is a tail measure over impacts in a rough landscape: no gradient to follow), it
takes nonlinear constraints (Lampinen's rule: an infeasible candidate is never run) and whole
numbers (N), it is seeded (``rng``), and with ``workers=map`` it hands one generation at a time
to any map: this module's process pool (the sweep's worker start, harness.sweep.workers) or a
Dask cluster (harness.sweep.dask_runner's connection). The objective is deterministic (certified
runs on a fixed sample of impacts) and the map keeps the order, so a seed gives the same search
whatever runs it (tested).

Settings: ``updating="deferred"`` (a generation at a time: what a parallel map needs), no
polishing (L-BFGS-B on a tail measure of a rough landscape would only spend runs), the initial
population a Latin hypercube with the paper's material as its first member where it lies in
the bounds and is feasible (the search then never ends worse than the paper on its sample).
"""
from __future__ import annotations

import math
import os
import time
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context

import numpy as np
from scipy.optimize import NonlinearConstraint, differential_evolution

from ..backends import chain_for
from .objective import Objective
from .problem import DesignProblem

#: The paper's chain by point's --set names (the first member of the initial population).
_PAPER_FIELDS = {"eta": "eta_Ns_per_m", "N": "n_layers", "b1": "b1_N_per_m",
                 "b2": "b2_N_per_m2", "b3": "b3_N_per_m3", "k_lin": "k_lin_N_per_m",
                 "m": "m_kg", "K_c": "K_c_N_per_m1p5"}


def paper_x(problem: DesignProblem) -> np.ndarray:
    """The paper's material as a candidate (its values of the design parameters)."""
    base = chain_for(0.0, problem.reading)
    return np.array([float(getattr(base, _PAPER_FIELDS[n])) for n in problem.parameters])


class LocalMap:
    """A map over worker processes of this machine (spawn, the sweep's worker start: they die
    with this process and ignore Ctrl-C, which this process handles); jobs = 1 maps here."""

    def __init__(self, jobs: int | None = None):
        if jobs is not None and (isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1):
            raise ValueError(f"jobs = {jobs!r} is invalid: must be an integer >= 1")
        self.jobs = jobs or os.cpu_count() or 1
        self.pool = None

    def __enter__(self):
        if self.jobs > 1:
            from ..sweep.workers import _worker_init
            self.pool = ProcessPoolExecutor(max_workers=self.jobs, mp_context=get_context("spawn"),
                                            initializer=_worker_init, initargs=(os.getpid(),))
        return self

    def __exit__(self, *exc):
        if self.pool is not None:
            if exc[0] is not None:  # Ctrl-C above all: do not wait for the queued candidates
                from ..sweep.workers import _kill_pool
                _kill_pool(self.pool)
            else:
                self.pool.shutdown()

    def map(self, fn, items) -> list:
        items = list(items)
        if self.pool is None or len(items) < 2:
            return [fn(i) for i in items]
        return list(self.pool.map(fn, items))

    def describe(self) -> dict:
        return {"kind": "local", "jobs": self.jobs}


class DaskMap:
    """A map over a Dask cluster (``--scheduler``: an address or local:N), connected the way
    the sweep connects (harness.sweep.dask_runner.DaskExecutor)."""

    def __init__(self, scheduler: str):
        from ..sweep.dask_runner import DaskExecutor
        self.executor = DaskExecutor(scheduler)

    def __enter__(self):
        self.executor.start(None)
        return self

    def __exit__(self, *exc):
        self.executor.close()

    def map(self, fn, items) -> list:
        client = self.executor.client
        return client.gather(client.map(fn, list(items), pure=False))

    def describe(self) -> dict:
        return self.executor.describe()


class _Generation:
    """differential_evolution's ``workers``: each generation's candidates evaluated through the
    map as full records (kept in the history), DE handed their objectives."""

    def __init__(self, problem: DesignProblem, mapper, history: list, progress):
        self.objective = Objective(problem)
        self.mapper, self.history, self.progress = mapper, history, progress
        self.generation = 0   # the next map call's: 0 the initial population, then DE's
        self.evaluations = 0

    def __call__(self, func, population) -> list:
        records = self.mapper.map(self.objective, [np.asarray(x, dtype=float) for x in population])
        for r in records:
            self.evaluations += 1
            r.update(evaluation=self.evaluations, generation=self.generation, feasible=True)
            self.history.append(r)
        if self.progress:
            best = min((h["objective"] for h in self.history if h["feasible"]), default=math.inf)
            self.progress(f"generation {self.generation}: {len(records)} candidates run, best "
                          f"objective so far {best:.6g}")
        self.generation += 1
        return [r["objective"] for r in records]


def run_search(problem: DesignProblem, seed: int = 1, popsize: int = 8, generations: int = 12,
               mapper=None, progress=None, start_from_paper: bool = True) -> dict:
    """Search; returns {"best": record, "history": [records], "de": DE's summary, "wall_s"}.

    The history has every candidate in the order DE made them: the feasible ones with their
    objective (status "ok" or "failed"), the infeasible ones (status "infeasible") with their
    violations, never run."""
    for name, value in (("seed", seed), ("popsize", popsize), ("generations", generations)):
        least = 0 if name == "seed" else 1
        if isinstance(value, bool) or not isinstance(value, int) or value < least:
            raise ValueError(f"{name} = {value!r} is invalid: give a whole number "
                             f"{'>= 0' if name == 'seed' else '>= 1'}")
    mapper = mapper or LocalMap(1)
    history: list = []
    generation = _Generation(problem, mapper, history, progress)

    def violations(x):
        g = problem.violations(x)
        if np.any(g > 0):
            history.append({"x": [float(v) for v in x], "settings": problem.settings_of(x),
                            "objective": math.nan, "status": "infeasible", "feasible": False,
                            "generation": generation.generation,
                            "violations": dict(zip(problem.constraint_names, g.tolist()))})
        return g

    x0 = paper_x(problem)
    inside = all(lo <= v <= hi for v, (lo, hi) in zip(x0, problem.bounds))
    start = time.perf_counter()
    res = differential_evolution(
        lambda x: math.nan,  # never called: _Generation evaluates the records (Objective)
        bounds=list(problem.bounds), strategy="best1bin", maxiter=generations, popsize=popsize,
        tol=0.0, mutation=(0.5, 1.0), recombination=0.7, rng=seed,
        disp=False, polish=False, init="latinhypercube", updating="deferred",
        workers=generation, constraints=NonlinearConstraint(violations, -np.inf, 0.0),
        x0=x0 if start_from_paper and inside and problem.feasible(x0) else None,
        integrality=problem.integrality if problem.integrality.any() else None)
    feasible = [h for h in history if h["feasible"] and h["status"] == "ok"]
    if not feasible:
        raise ValueError("no feasible candidate ran: widen the bounds or loosen the constraints "
                         f"(the last violations: {history[-1].get('violations')})")
    best = min(feasible, key=lambda h: h["objective"])
    return {"best": best, "history": history, "wall_s": time.perf_counter() - start,
            "de": {"message": str(res.message), "nit": int(res.nit), "nfev": int(res.nfev),
                   "x": [float(v) for v in res.x], "fun": float(res.fun)},
            "started_from_paper": bool(start_from_paper and inside and problem.feasible(x0))}
