"""The paper's sweeps (Fig. 2a undamped, Fig. 4a damped): KE ratio over a log grid of M/M0, V/V0.

    python -m harness sweep --damping undamped --out out/sweep_undamped
    python -m harness sweep --damping damped --out out/sweep_damped
    python -m harness sweep-compare out/cmp_fmu_undamped out/cmp_ref_undamped

Every cell runs both materials and gets two quality numbers:

convergence  the estimated relative error of ke_ratio: |r_k - r_{k-1}| / |r_k| for the last two
             tolerances of a ladder (default rtol 1e-11, 1e-12, 1e-13). A cell is refined until
             two successive values agree to the target (1e-3); a cell that reaches the end of
             the ladder without agreeing is *flagged*, with the reason.
robustness   the relative spread (max - min) / |mean| of ke_ratio over an ensemble of
             physically identical impacts, V scaled by 1 + k*1e-9 (k = -3..3), at the final
             tolerance. A cell whose spread exceeds the target is *sensitive* (hatched on the
             maps): its point value is one sample of a distribution, and the ensemble mean and
             spread are what one can rely on. Where such a cell also fails the convergence test
             the reason reads "chaotic: ...": tolerance refinement cannot converge it.

The sweep writes DIR/sweep.csv (one row per cell, appended as cells finish, so an interrupted
or partly failed sweep resumes: cells already done are kept, failed ones are retried) and
DIR/sweep.json (parameters, versions, tolerances, timing, summary). Cells run in worker
processes (spawn), all cores by default; each worker holds one FMU instance.
"""
from __future__ import annotations

import argparse
import csv
import dataclasses
import hashlib
import json
import math
import os
import platform
import subprocess
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from multiprocessing import get_context
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
#: The FMU a sweep uses by default: built without per-layer outputs (built on first use).
SWEEP_FMU = ROOT / "dist" / "BistableAbsorber_sweep.fmu"
SWEEP_BACKENDS = ("fmu", "core", "reference", "ode45")
#: "ode45": SciPy's RK45 (the Dormand-Prince 5(4) pair of MATLAB's ode45) in harness.reference
#: with a scalar atol, at MATLAB's default tolerances: rtol 1e-3, atol 1e-6.
ODE45_RTOL, ODE45_ATOL = 1e-3, 1e-6
DEFAULT_SWEEP_BACKEND = "fmu"
DAMPING = {"undamped": 0.0, "damped": 0.164}
#: The paper's grid: 0.125-decade steps from 10^-1 to 10^0.75 on both axes (MODEL.md).
PAPER_EXPONENTS = tuple(-1.0 + 0.125 * k for k in range(15))
GRIDS = {"paper": PAPER_EXPONENTS, "quarter": PAPER_EXPONENTS[::2]}
DEFAULT_RTOLS = (1e-11, 1e-12, 1e-13)
DEFAULT_TARGET = 1e-3
DEFAULT_ENSEMBLE = 3          # k = -3..3: 7 impacts
DEFAULT_ENSEMBLE_STEP = 1e-9  # V scaled by 1 + k * step

#: The columns the issue asks for, in its order; the quality and bookkeeping columns follow.
CSV_COLUMNS = ("log10_mass_ratio", "log10_velocity_ratio", "mass_ratio", "velocity_ratio", "eta",
               "ke_mid_max_bistable", "ke_mid_max_linear", "ke_ratio", "energy_error",
               "convergence")
EXTRA_COLUMNS = ("robustness", "ensemble_mean", "ensemble_std", "ensemble_min", "ensemble_max",
                 "ensemble_n", "rtol", "rtol_ladder", "ke_ratio_ladder", "converged", "sensitive",
                 "flag", "status", "error", "backend", "n_pairs", "wall_s")
ALL_COLUMNS = CSV_COLUMNS + EXTRA_COLUMNS
FLOAT_COLUMNS = ("log10_mass_ratio", "log10_velocity_ratio", "mass_ratio", "velocity_ratio", "eta",
                 "ke_mid_max_bistable", "ke_mid_max_linear", "ke_ratio", "energy_error",
                 "convergence", "robustness", "ensemble_mean", "ensemble_std", "ensemble_min",
                 "ensemble_max", "rtol", "wall_s")
INT_COLUMNS = ("ensemble_n", "n_pairs")
BOOL_COLUMNS = ("converged", "sensitive")


# ---------------------------------------------------------------------------------------------
# one cell
# ---------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class CellConfig:
    """How every cell of a sweep is computed (the part of the configuration a resume must match)."""

    backend: str = DEFAULT_SWEEP_BACKEND
    eta: float = 0.0
    rtols: tuple = DEFAULT_RTOLS
    target: float = DEFAULT_TARGET
    ensemble: int = DEFAULT_ENSEMBLE
    ensemble_step: float = DEFAULT_ENSEMBLE_STEP
    fmu_path: str | None = None

    def key(self) -> dict:
        d = dataclasses.asdict(self)
        d["rtols"] = [float(r) for r in self.rtols]
        d.pop("fmu_path")
        if self.backend == "ode45":
            d["atol"] = ODE45_ATOL
            d["method"] = "RK45"
            d["split_at_contact"] = False
        return d


def _relative(a: float, b: float) -> float:
    """|a - b| / |a| (inf where a is 0 and b is not, nan where either is nan)."""
    if not (math.isfinite(a) and math.isfinite(b)):
        return float("nan")
    if a == b:
        return 0.0
    return abs(a - b) / abs(a) if a != 0 else float("inf")


def evaluate_cell(log10_m: float, log10_v: float, config: CellConfig) -> dict:
    """One grid cell: the tolerance ladder, then the ensemble at the final tolerance.

    Never raises: a failure is returned as a row with status "failed" and the error text."""
    start = time.perf_counter()
    mr, vr = 10.0 ** log10_m, 10.0 ** log10_v
    row = {c: float("nan") for c in FLOAT_COLUMNS}
    row.update(log10_mass_ratio=log10_m, log10_velocity_ratio=log10_v, mass_ratio=mr,
               velocity_ratio=vr, eta=config.eta, backend=config.backend, status="failed",
               error="", flag="", rtol_ladder="", ke_ratio_ladder="", converged=False,
               sensitive=False, ensemble_n=0, n_pairs=0)
    n_pairs = 0
    try:
        ladder = []
        conv = float("nan")
        for rtol in config.rtols:
            res = pair(mr, vr, config, rtol)
            n_pairs += 1
            ladder.append((rtol, res))
            if len(ladder) >= 2:
                conv = _relative(res["ke_ratio"], ladder[-2][1]["ke_ratio"])
                if conv <= config.target:
                    break
        rtol, final = ladder[-1]
        row.update({k: final[k] for k in ("ke_mid_max_bistable", "ke_mid_max_linear", "ke_ratio",
                                           "energy_error")})
        row["rtol"] = rtol
        row["convergence"] = conv
        row["converged"] = bool(conv <= config.target)
        row["rtol_ladder"] = ";".join(f"{r:g}" for r, _ in ladder)
        row["ke_ratio_ladder"] = ";".join(repr(float(x["ke_ratio"])) for _, x in ladder)
        members = [final["ke_ratio"]]
        for k in range(-config.ensemble, config.ensemble + 1):
            if k == 0:
                continue
            res = pair(mr, vr * (1.0 + k * config.ensemble_step), config, rtol)
            n_pairs += 1
            members.append(res["ke_ratio"])
        ens = np.asarray(members, dtype=float)
        row["ensemble_n"] = int(ens.size)
        row["ensemble_mean"] = float(ens.mean())
        row["ensemble_std"] = float(ens.std(ddof=1)) if ens.size > 1 else float("nan")
        row["ensemble_min"] = float(ens.min())
        row["ensemble_max"] = float(ens.max())
        row["robustness"] = (float((ens.max() - ens.min()) / abs(ens.mean()))
                             if ens.size > 1 else float("nan"))
        row["sensitive"] = bool(ens.size > 1 and row["robustness"] > config.target)
        row["flag"] = flag_reason(row, config.target)
        row["status"] = "ok"
    except Exception as exc:  # a failed cell is recorded; the sweep goes on
        row["error"] = f"{type(exc).__name__}: {exc}".replace("\n", " ")[:500]
        row["flag"] = "failed: " + row["error"]
    row["n_pairs"] = n_pairs
    row["wall_s"] = time.perf_counter() - start
    return row


def pair(mass_ratio: float, velocity_ratio: float, config: CellConfig, rtol: float) -> dict:
    """Both materials at one impact condition through the sweep's backend."""
    from .backends import point
    if config.backend != "ode45":
        kw = {"fmu_path": config.fmu_path} if config.backend == "fmu" else {}
        return point(mass_ratio, velocity_ratio, eta=config.eta, backend=config.backend, rtol=rtol,
                     **kw)
    from bistable_absorber import UNDAMPED
    from .reference import reference_ke_ratio
    p = UNDAMPED.with_(eta_Ns_per_m=config.eta)
    M, V = mass_ratio * p.M0_kg, velocity_ratio * p.V0_m_per_s
    res = reference_ke_ratio(M, V, eta=config.eta, n_layers=p.n_layers, b1=p.b1_N_per_m,
                             b2=p.b2_N_per_m2, b3=p.b3_N_per_m3, k_lin=p.k_lin_N_per_m, m=p.m_kg,
                             K_c=p.K_c_N_per_m1p5, rtol=rtol, atol=ODE45_ATOL, method="RK45",
                             # MATLAB's ode45 integrates straight through the contact's kink
                             split_at_contact=False)
    return {"ke_mid_max_bistable": res["ke_mid_max_bistable"],
            "ke_mid_max_linear": res["ke_mid_max_linear"], "ke_ratio": res["ke_ratio"],
            "energy_error": res["energy_error"], "rtol": rtol}


def flag_reason(row: dict, target: float) -> str:
    """Why a cell's convergence is not <= target ("" if it is)."""
    conv, rob = row["convergence"], row["robustness"]
    if isinstance(conv, float) and math.isfinite(conv) and conv <= target:
        return ""
    if not (isinstance(conv, float) and math.isfinite(conv)):
        return "convergence not estimated: one tolerance only (give two or more --rtols)"
    where = f"rtol {row['rtol_ladder'].replace(';', ', ')}"
    if isinstance(rob, float) and math.isfinite(rob) and rob > target:
        return (f"chaotic: ensemble spread {rob:.2g} exceeds {target:g} "
                f"(successive tolerances differ by {conv:.2g}; {where})")
    return f"not converged: successive tolerances differ by {conv:.2g} ({where}; end of ladder)"


# ---------------------------------------------------------------------------------------------
# worker processes
# ---------------------------------------------------------------------------------------------
def _worker_init() -> None:
    """Worker start: skip interpreter teardown at exit (the results are already sent; tearing
    down a process that holds an FMU instance has been seen to abort in glibc)."""
    import atexit
    atexit.register(os._exit, 0)


def _worker(args) -> dict:
    return evaluate_cell(*args)


# ---------------------------------------------------------------------------------------------
# CSV / JSON
# ---------------------------------------------------------------------------------------------
def _fmt(value) -> str:
    if isinstance(value, bool):
        return "1" if value else "0"
    if isinstance(value, float):
        return repr(value)
    return str(value)


def _parse(row: dict) -> dict:
    out = dict(row)
    for c in FLOAT_COLUMNS:
        if c in out:
            try:
                out[c] = float(out[c])
            except (TypeError, ValueError):
                out[c] = float("nan")
    for c in INT_COLUMNS:
        if c in out:
            try:
                out[c] = int(out[c])
            except (TypeError, ValueError):
                out[c] = 0
    for c in BOOL_COLUMNS:
        if c in out:
            out[c] = str(out[c]).strip().lower() in ("1", "true")
    return out


def read_csv(path: str | Path) -> list[dict]:
    """Rows of a sweep.csv with numbers parsed (missing quality columns are left out)."""
    with open(path, newline="") as fh:
        return [_parse(r) for r in csv.DictReader(fh)]


def write_csv(path: Path, rows: list[dict]) -> None:
    tmp = path.with_suffix(".csv.tmp")
    with open(tmp, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(ALL_COLUMNS)
        for r in rows:
            w.writerow([_fmt(r.get(c, "")) for c in ALL_COLUMNS])
    os.replace(tmp, path)


def _append_csv(path: Path, row: dict) -> None:
    with open(path, "a", newline="") as fh:
        csv.writer(fh).writerow([_fmt(row.get(c, "")) for c in ALL_COLUMNS])
        fh.flush()


def _cell_key(log10_m: float, log10_v: float) -> tuple:
    return (round(float(log10_m), 9), round(float(log10_v), 9))


def versions() -> dict:
    import importlib.metadata as md
    out = {"python": platform.python_version(), "platform": platform.platform()}
    for name in ("numpy", "scipy", "numba", "fmpy", "pythonfmu", "bistable-absorber", "matplotlib"):
        try:
            out[name] = md.version(name)
        except md.PackageNotFoundError:
            out[name] = None
    try:
        rev = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True,
                             text=True, timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(ROOT), "status", "--porcelain"],
                               capture_output=True, text=True, timeout=10).stdout.strip()
        out["git_commit"] = rev + ("+dirty" if dirty else "")
    except Exception:
        out["git_commit"] = None
    return out


def _fmu_info(path) -> dict:
    path = Path(path)
    info = {"path": str(path), "sha256": hashlib.sha256(path.read_bytes()).hexdigest()}
    try:
        from fmpy import read_model_description
        md = read_model_description(str(path))
        info.update(guid=md.guid, generationTool=md.generationTool,
                    n_variables=len(md.modelVariables))
    except Exception as exc:
        info["error"] = str(exc)
    return info


def ensure_sweep_fmu(path: str | Path | None = None) -> Path:
    """The sweep FMU (no per-layer outputs); built with build_fmu.build if it is missing."""
    path = Path(path) if path else SWEEP_FMU
    if not path.exists():
        from .fmu_backend import build_fmu_module
        build_fmu_module().build(path, outputs=())
    return path


# ---------------------------------------------------------------------------------------------
# the sweep
# ---------------------------------------------------------------------------------------------
def run_sweep(out_dir: str | Path, config: CellConfig, m_exponents=PAPER_EXPONENTS,
              v_exponents=PAPER_EXPONENTS, jobs: int | None = None, fresh: bool = False,
              progress: bool = True, label: str | None = None) -> dict:
    """Run (or resume) a sweep into out_dir; returns the JSON record (also DIR/sweep.json)."""
    from bistable_absorber import UNDAMPED
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    csv_path, json_path = out / "sweep.csv", out / "sweep.json"
    if config.backend not in SWEEP_BACKENDS:
        raise ValueError(f"backend = {config.backend!r} is invalid: use one of {SWEEP_BACKENDS}")
    if len(config.rtols) < 1 or any(not (0 < r < 1) for r in config.rtols):
        raise ValueError(f"rtols = {config.rtols!r} is invalid: give one or more values in (0, 1)")
    if config.ensemble < 0:
        raise ValueError(f"ensemble = {config.ensemble!r} is invalid: must be >= 0")
    if config.backend == "fmu":
        config = dataclasses.replace(config, fmu_path=str(ensure_sweep_fmu(config.fmu_path)))
    cells = [(float(lm), float(lv)) for lm in m_exponents for lv in v_exponents]
    wanted = {_cell_key(*c) for c in cells}

    # resume: keep the finished cells of a sweep with the same configuration
    done: dict = {}
    previous_wall = 0.0
    if csv_path.exists() and not fresh:
        old = json.loads(json_path.read_text()) if json_path.exists() else {}
        if old.get("config") not in (None, config.key()):
            raise ValueError(f"{out} holds a sweep with another configuration "
                             f"({old.get('config')}); use --fresh to overwrite it or another --out")
        previous_wall = float(old.get("timing", {}).get("wall_s_total", 0.0) or 0.0)
        for r in read_csv(csv_path):
            k = _cell_key(r["log10_mass_ratio"], r["log10_velocity_ratio"])
            if r.get("status") == "ok" and k in wanted:
                done[k] = r
    write_csv(csv_path, sorted(done.values(), key=lambda r: (r["log10_mass_ratio"],
                                                             r["log10_velocity_ratio"])))
    todo = [c for c in cells if _cell_key(*c) not in done]
    jobs = max(1, int(jobs or os.cpu_count() or 1))
    record = {
        "command": "sweep", "label": label, "argv": sys.argv,
        "config": config.key(),
        "grid": {"log10_mass_ratio": [float(x) for x in m_exponents],
                 "log10_velocity_ratio": [float(x) for x in v_exponents],
                 "n_cells": len(cells)},
        "parameters": {**dataclasses.asdict(UNDAMPED.with_(eta_Ns_per_m=config.eta)),
                       **UNDAMPED.derived()},
        "metric": "ke_ratio = max_t KE_{N/2}(linear) / max_t KE_{N/2}(bistable), continuous time",
        "quality": {
            "convergence": "|r_k - r_{k-1}| / |r_k| for the last two tolerances of the ladder",
            "robustness": "(max - min) / |mean| of ke_ratio over V * (1 + k * ensemble_step), "
                          "k = -ensemble..ensemble, at the final tolerance",
            "target": config.target},
        "versions": versions(),
        "fmu": _fmu_info(config.fmu_path) if config.backend == "fmu" else None,
        "jobs": jobs, "status": "running",
    }
    json_path.write_text(json.dumps(record, indent=1))

    start = time.perf_counter()
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=len(cells), initial=len(cells) - len(todo), unit="cell",
                   desc=label or f"sweep {config.backend}", file=sys.stderr, dynamic_ncols=True)
    results = dict(done)

    def take(row):
        results[_cell_key(row["log10_mass_ratio"], row["log10_velocity_ratio"])] = row
        _append_csv(csv_path, row)
        if bar is not None:
            bar.update(1)
            if row["status"] != "ok":
                bar.write(f"cell ({row['log10_mass_ratio']:g}, {row['log10_velocity_ratio']:g}) "
                          f"failed: {row['error']}")

    if jobs == 1:
        for c in todo:
            take(evaluate_cell(c[0], c[1], config))
    else:
        pending = list(todo)
        for attempt in range(2):  # a worker that dies takes its pool down: retry once
            if not pending:
                break
            with ProcessPoolExecutor(max_workers=min(jobs, len(pending)),
                                     mp_context=get_context("spawn"),
                                     initializer=_worker_init) as pool:
                futures = {pool.submit(_worker, (c[0], c[1], config)): c for c in pending}
                broken = []
                for fut in as_completed(futures):
                    try:
                        take(fut.result())
                    except BrokenProcessPool:
                        broken.append(futures[fut])
                    except Exception as exc:  # pickling etc.: record and go on
                        c = futures[fut]
                        row = evaluate_failed(c, config, exc)
                        take(row)
            pending = broken
        for c in pending:
            take(evaluate_failed(c, config, RuntimeError("worker process died (twice)")))
    if bar is not None:
        bar.close()
    wall = time.perf_counter() - start

    rows = sorted((results[_cell_key(*c)] for c in cells),
                  key=lambda r: (r["log10_mass_ratio"], r["log10_velocity_ratio"]))
    write_csv(csv_path, rows)
    new_rows = [r for r in rows if _cell_key(r["log10_mass_ratio"], r["log10_velocity_ratio"])
                not in done]
    n_pairs = sum(int(r.get("n_pairs", 0) or 0) for r in new_rows)
    cell_s = sum(float(r.get("wall_s", 0.0) or 0.0) for r in new_rows)
    record["timing"] = {
        "wall_s_this_run": wall, "wall_s_total": previous_wall + wall,
        "cells_this_run": len(todo), "cells_resumed": len(done),
        "pairs_this_run": n_pairs, "simulations_this_run": 2 * n_pairs,
        "cell_seconds_sum": cell_s,
        "seconds_per_pair": cell_s / n_pairs if n_pairs else None,
        "jobs": jobs,
    }
    record["summary"] = summarize(rows, config.target)
    record["status"] = "done"
    json_path.write_text(json.dumps(record, indent=1, default=str))
    return record


def evaluate_failed(cell, config: CellConfig, exc: Exception) -> dict:
    mr, vr = 10.0 ** cell[0], 10.0 ** cell[1]
    row = {c: float("nan") for c in FLOAT_COLUMNS}
    row.update(log10_mass_ratio=cell[0], log10_velocity_ratio=cell[1], mass_ratio=mr,
               velocity_ratio=vr, eta=config.eta, backend=config.backend, status="failed",
               error=f"{type(exc).__name__}: {exc}", converged=False, sensitive=False,
               ensemble_n=0, n_pairs=0, rtol_ladder="", ke_ratio_ladder="")
    row["flag"] = "failed: " + row["error"]
    return row


def summarize(rows: list[dict], target: float = DEFAULT_TARGET) -> dict:
    """Counts and extremes of a sweep's rows."""
    ok = [r for r in rows if r.get("status") == "ok"]
    flagged = [r for r in rows if r.get("flag")]
    sensitive = [r for r in ok if r.get("sensitive")]
    reasons: dict = {}
    for r in flagged:
        kind = r["flag"].split(":")[0]
        reasons[kind] = reasons.get(kind, 0) + 1

    def cell(r, key="ke_ratio"):
        return {"log10_mass_ratio": r["log10_mass_ratio"],
                "log10_velocity_ratio": r["log10_velocity_ratio"], "ke_ratio": r[key],
                "ensemble_mean": r.get("ensemble_mean"), "robustness": r.get("robustness"),
                "convergence": r.get("convergence"), "flag": r.get("flag", "")}

    finite = [r for r in ok if math.isfinite(r["ke_ratio"])]
    out = {
        "n_cells": len(rows), "n_ok": len(ok), "n_failed": len(rows) - len(ok),
        "target": target,
        "n_flagged": len(flagged), "flag_reasons": reasons,
        "flagged_cells": [[r["log10_mass_ratio"], r["log10_velocity_ratio"], r["flag"]]
                          for r in flagged],
        "n_sensitive": len(sensitive),
        "n_converged": sum(1 for r in ok if r.get("converged")),
        "max_convergence_unflagged": max((r["convergence"] for r in ok if not r.get("flag")),
                                         default=None),
        "max_robustness": max((r["robustness"] for r in ok if math.isfinite(r["robustness"])),
                              default=None),
        "max_energy_error": max((r["energy_error"] for r in ok), default=None),
        "n_bistable_better": sum(1 for r in finite if r["ke_ratio"] > 1),
    }
    if finite:
        out["best"] = cell(max(finite, key=lambda r: r["ke_ratio"]))
        out["worst"] = cell(min(finite, key=lambda r: r["ke_ratio"]))
        ens = [r for r in finite if math.isfinite(r.get("ensemble_mean", float("nan")))]
        if ens:
            out["best_ensemble_mean"] = cell(max(ens, key=lambda r: r["ensemble_mean"]),
                                             "ensemble_mean")
            out["worst_ensemble_mean"] = cell(min(ens, key=lambda r: r["ensemble_mean"]),
                                              "ensemble_mean")
    return out


def format_summary(record: dict) -> str:
    s, t, c = record["summary"], record.get("timing", {}), record["config"]
    lines = [f"sweep: {s['n_cells']} cells ({s['n_ok']} ok, {s['n_failed']} failed), backend "
             f"{c['backend']}, eta {c['eta']:g} N s/m, rtol ladder "
             f"{', '.join(f'{r:g}' for r in c['rtols'])}, ensemble "
             f"{2 * c['ensemble'] + 1 if c['ensemble'] else 1} impacts (V * (1 + k*{c['ensemble_step']:g}))"]
    lines.append(f"  convergence <= {s['target']:g}: {s['n_converged']} cells; flagged: "
                 f"{s['n_flagged']} ({', '.join(f'{k} {v}' for k, v in s['flag_reasons'].items()) or 'none'})")
    for lm, lv, reason in s["flagged_cells"][:30]:
        lines.append(f"    flagged (10^{lm:g}, 10^{lv:g}): {reason}")
    if len(s["flagged_cells"]) > 30:
        lines.append(f"    ... and {len(s['flagged_cells']) - 30} more (see sweep.csv)")
    mr = s.get("max_robustness")
    lines.append(f"  robustness > {s['target']:g} (sensitive, hatched): {s['n_sensitive']} cells; "
                 f"largest spread {mr:.3g}" if mr is not None else "  robustness: not measured "
                 "(no ensemble)")
    for key, name in (("best", "best"), ("worst", "worst")):
        if key in s:
            b = s[key]
            lines.append(f"  {name}: KE ratio {b['ke_ratio']:.4g} at M/M0 = 10^{b['log10_mass_ratio']:g}, "
                         f"V/V0 = 10^{b['log10_velocity_ratio']:g} (ensemble mean "
                         f"{b['ensemble_mean']:.4g}, spread {b['robustness']:.2g}, convergence "
                         f"{b['convergence']:.2g})")
    if "best_ensemble_mean" in s:
        b = s["best_ensemble_mean"]
        lines.append(f"  best ensemble mean: {b['ke_ratio']:.4g} at (10^{b['log10_mass_ratio']:g}, "
                     f"10^{b['log10_velocity_ratio']:g})")
    me = s.get("max_energy_error")
    lines.append(f"  bistable better than linear (ratio > 1) in {s['n_bistable_better']} cells; "
                 f"largest energy-balance error " + (f"{me:.2g}" if me is not None else "–"))
    if t:
        spp = t.get("seconds_per_pair")
        lines.append(f"  time: {t['wall_s_this_run']:.1f} s wall this run ({t['cells_this_run']} cells, "
                     f"{t['simulations_this_run']} simulations, {t['jobs']} processes"
                     + (f", {spp:.3f} s per pair per process" if spp else "")
                     + f"); {t['cells_resumed']} cells resumed; total {t['wall_s_total']:.1f} s")
    return "\n".join(lines)


# ---------------------------------------------------------------------------------------------
# comparing two sweeps cell by cell
# ---------------------------------------------------------------------------------------------
def compare_sweeps(a_dir, b_dir, tol: float = DEFAULT_TARGET, quality_dir=None) -> dict:
    """Cell-by-cell relative difference of ke_ratio between two sweeps (same grid).

    A cell agrees if the difference is <= tol, or, where the cell is sensitive, <= its
    robustness (ensemble spread): from ``quality_dir`` (a full sweep) if given, else the larger
    of the two sweeps' own robustness values."""
    a = {_cell_key(r["log10_mass_ratio"], r["log10_velocity_ratio"]): r
         for r in read_csv(Path(a_dir) / "sweep.csv")}
    b = {_cell_key(r["log10_mass_ratio"], r["log10_velocity_ratio"]): r
         for r in read_csv(Path(b_dir) / "sweep.csv")}
    q = ({_cell_key(r["log10_mass_ratio"], r["log10_velocity_ratio"]): r
          for r in read_csv(Path(quality_dir) / "sweep.csv")} if quality_dir else {})
    common = sorted(set(a) & set(b))
    cells = []
    for k in common:
        ra, rb = a[k], b[k]
        d = _relative(ra["ke_ratio"], rb["ke_ratio"])
        if k in q:
            spread = q[k].get("robustness", float("nan"))
        else:
            spread = max((x for x in (ra.get("robustness", float("nan")),
                                      rb.get("robustness", float("nan"))) if math.isfinite(x)),
                         default=float("nan"))
        qrow = q.get(k) or {}
        conv = qrow.get("convergence", float("nan"))
        within_tol = math.isfinite(d) and d <= tol
        within_spread = math.isfinite(d) and math.isfinite(spread) and d <= spread
        cells.append({"log10_mass_ratio": k[0], "log10_velocity_ratio": k[1],
                      "ke_ratio_a": ra["ke_ratio"], "ke_ratio_b": rb["ke_ratio"],
                      "rel_diff": d, "spread": spread, "within_tol": within_tol,
                      "within_spread": within_spread, "agree": within_tol or within_spread,
                      "quality_convergence": conv,
                      "quality_flag": qrow.get("flag", "") if q else ""})
    diffs = np.array([c["rel_diff"] for c in cells], dtype=float)
    fin = diffs[np.isfinite(diffs)]
    ja = json.loads((Path(a_dir) / "sweep.json").read_text()) if (Path(a_dir) / "sweep.json").exists() else {}
    jb = json.loads((Path(b_dir) / "sweep.json").read_text()) if (Path(b_dir) / "sweep.json").exists() else {}
    return {
        "a": str(a_dir), "b": str(b_dir), "tol": tol, "quality": str(quality_dir) if quality_dir else None,
        "n_common": len(common), "only_a": len(set(a) - set(b)), "only_b": len(set(b) - set(a)),
        "n_within_tol": sum(c["within_tol"] for c in cells),
        "n_within_spread_only": sum(c["within_spread"] and not c["within_tol"] for c in cells),
        "n_agree": sum(c["agree"] for c in cells),
        "max_rel_diff": float(fin.max()) if fin.size else None,
        "median_rel_diff": float(np.median(fin)) if fin.size else None,
        "disagree": [c for c in cells if not c["agree"]],
        "n_disagree_flagged": sum(1 for c in cells if not c["agree"] and c["quality_flag"]),
        "wall_a": ja.get("timing", {}).get("wall_s_total"),
        "wall_b": jb.get("timing", {}).get("wall_s_total"),
        "sims_a": ja.get("timing", {}).get("simulations_this_run"),
        "sims_b": jb.get("timing", {}).get("simulations_this_run"),
        "backend_a": ja.get("config", {}).get("backend"),
        "backend_b": jb.get("config", {}).get("backend"),
        "cells": cells,
    }


def format_compare(cmp: dict) -> str:
    lines = [f"compare {cmp['a']} ({cmp['backend_a']}) vs {cmp['b']} ({cmp['backend_b']}): "
             f"{cmp['n_common']} common cells",
             f"  |difference| <= {cmp['tol']:g}: {cmp['n_within_tol']}; within the cell's ensemble "
             f"spread only: {cmp['n_within_spread_only']}; disagree: {len(cmp['disagree'])}",
             f"  relative difference: median {cmp['median_rel_diff']:.2g}, max {cmp['max_rel_diff']:.2g}"]
    if cmp["quality"] and cmp["disagree"]:
        lines.append(f"  of the disagreeing cells, {cmp['n_disagree_flagged']} are flagged "
                     f"(not converged) in {cmp['quality']}")
    for c in cmp["disagree"][:20]:
        extra = ""
        if cmp["quality"]:
            qc = c.get("quality_convergence", float("nan"))
            extra = (f", convergence {qc:.2g}" if math.isfinite(qc) else "") + (
                ", flagged" if c.get("quality_flag") else "")
        lines.append(f"    (10^{c['log10_mass_ratio']:g}, 10^{c['log10_velocity_ratio']:g}): "
                     f"{c['ke_ratio_a']:.6g} vs {c['ke_ratio_b']:.6g}, diff {c['rel_diff']:.2g}, "
                     f"spread {c['spread']:.2g}{extra}")
    if cmp["wall_a"] is not None and cmp["wall_b"] is not None:
        lines.append(f"  wall time: {cmp['backend_a']} {cmp['wall_a']:.1f} s "
                     f"({cmp['sims_a']} simulations), {cmp['backend_b']} {cmp['wall_b']:.1f} s "
                     f"({cmp['sims_b']} simulations); ratio {cmp['wall_b'] / cmp['wall_a']:.1f}x")
    return "\n".join(lines)


# ---------------------------------------------------------------------------------------------
# command line
# ---------------------------------------------------------------------------------------------
def _floats(text: str) -> tuple:
    try:
        return tuple(float(x) for x in text.replace(" ", "").split(",") if x)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a comma-separated list of numbers") from None


def _cmd_sweep(args) -> int:
    if args.grid not in GRIDS:
        raise ValueError(f"grid = {args.grid!r} is invalid: use one of {sorted(GRIDS)}")
    m_exp = args.log10_mass_ratios or GRIDS[args.grid]
    v_exp = args.log10_velocity_ratios or GRIDS[args.grid]
    if args.target <= 0:
        raise ValueError(f"target = {args.target!r} is invalid: must be > 0")
    config = CellConfig(backend=args.backend, eta=DAMPING[args.damping] if args.eta is None else args.eta,
                        rtols=tuple(args.rtols or ((ODE45_RTOL,) if args.backend == "ode45"
                                                   else DEFAULT_RTOLS)), target=args.target, ensemble=args.ensemble,
                        ensemble_step=args.ensemble_step, fmu_path=args.fmu)
    out = args.out or f"out/sweep_{args.damping}"
    record = run_sweep(out, config, m_exp, v_exp, jobs=args.jobs, fresh=args.fresh,
                       progress=not args.no_progress, label=f"{args.damping} {args.backend}")
    text = format_summary(record)
    print(text)
    (Path(out) / "summary.txt").write_text(text + "\n")
    print(f"wrote {Path(out) / 'sweep.csv'} and {Path(out) / 'sweep.json'}")
    return 0 if record["summary"]["n_failed"] == 0 else 1


def _cmd_compare(args) -> int:
    cmp = compare_sweeps(args.a, args.b, tol=args.tol, quality_dir=args.quality)
    text = format_compare(cmp)
    print(text)
    if args.json:
        Path(args.json).write_text(json.dumps(cmp, indent=1))
    return 0 if not cmp["disagree"] and cmp["n_common"] > 0 else 1


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "sweep", help="the paper's KE-ratio sweep (Fig. 2a / 4a) with convergence and robustness",
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--damping", choices=sorted(DAMPING), default="undamped",
                   help="undamped (eta = 0) or damped (eta = 0.164 N s/m)")
    p.add_argument("--eta", type=float, default=None, help="override eta [N s/m]")
    p.add_argument("--backend", choices=SWEEP_BACKENDS, default=DEFAULT_SWEEP_BACKEND,
                   help="fmu (default: the FMU through fmpy), core (numba core directly), "
                        "reference (SciPy solve_ivp DOP853, slow) or ode45 (SciPy RK45 with "
                        "atol 1e-6: MATLAB ode45's method and default tolerances)")
    p.add_argument("--grid", default="paper", help=f"named grid: {', '.join(GRIDS)} (default paper, 15 x 15)")
    p.add_argument("--log10-mass-ratios", type=_floats, default=None, metavar="LIST",
                   help="explicit log10(M/M0) values, e.g. --log10-mass-ratios=-1,-0.875 (overrides --grid)")
    p.add_argument("--log10-velocity-ratios", type=_floats, default=None, metavar="LIST",
                   help="explicit log10(V/V0) values (overrides --grid)")
    p.add_argument("--rtols", type=_floats, default=None, metavar="LIST",
                   help="tolerance ladder, loosest first (default 1e-11,1e-12,1e-13; "
                        "for --backend ode45: 1e-3 with atol 1e-6)")
    p.add_argument("--target", type=float, default=DEFAULT_TARGET,
                   help="convergence / robustness threshold (default 1e-3)")
    p.add_argument("--ensemble", type=int, default=DEFAULT_ENSEMBLE,
                   help="ensemble half-width K: V * (1 + k*step), k = -K..K (default 3; 0 = none)")
    p.add_argument("--ensemble-step", type=float, default=DEFAULT_ENSEMBLE_STEP,
                   help="relative V step of the ensemble (default 1e-9)")
    p.add_argument("--jobs", type=int, default=None, help="worker processes (default: all cores)")
    p.add_argument("--fmu", default=None, help=f"FMU for --backend fmu (default {SWEEP_FMU.relative_to(ROOT)}, built if missing)")
    p.add_argument("--out", default=None, help="output folder (default out/sweep_DAMPING)")
    p.add_argument("--fresh", action="store_true", help="discard an earlier sweep in --out instead of resuming")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_sweep)

    c = subparsers.add_parser("sweep-compare", help="compare two sweeps cell by cell")
    c.add_argument("a", help="folder of the first sweep (its sweep.csv)")
    c.add_argument("b", help="folder of the second sweep")
    c.add_argument("--tol", type=float, default=DEFAULT_TARGET, help="agreement threshold (default 1e-3)")
    c.add_argument("--quality", default=None,
                   help="folder of a full sweep whose robustness column judges sensitive cells")
    c.add_argument("--json", default=None, help="also write the comparison as JSON here")
    c.set_defaults(func=_cmd_compare)
