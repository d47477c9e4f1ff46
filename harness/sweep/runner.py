"""Running (or resuming) a sweep over worker processes, and its summary."""
from __future__ import annotations

import dataclasses
import json
import math
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from multiprocessing import get_context
from pathlib import Path

from .cell import (
    DEFAULT_TARGET,
    FLOAT_COLUMNS,
    PAPER_EXPONENTS,
    SWEEP_BACKENDS,
    CellConfig,
    evaluate_cell,
)
from .store import (
    _append_csv,
    _cell_key,
    _fmu_info,
    ensure_sweep_fmu,
    read_csv,
    versions,
    write_csv,
)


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


