"""harness.results.figures and harness.results.table on small inputs (a synthetic map, coarse
histories, a two-row table at coarse tolerances)."""
import csv
import math

import numpy as np
import pytest

from harness.results import figures, table
from harness.sweep import PAPER_EXPONENTS, CellConfig, run_sweep, write_csv


def _synthetic_rows(exps=PAPER_EXPONENTS[::3]):
    rows = []
    for lm in exps:
        for lv in exps:
            ratio = 10 ** (-(lm + lv))  # > 1 at low energy, < 1 at high
            rows.append({"log10_mass_ratio": lm, "log10_velocity_ratio": lv,
                         "mass_ratio": 10 ** lm, "velocity_ratio": 10 ** lv, "eta": 0.0,
                         "ke_ratio": ratio, "ensemble_mean": ratio, "robustness": 0.1 if lv > 0 else 1e-6,
                         "sensitive": lv > 0, "flag": "chaotic: x" if lv > 0.5 else "",
                         "status": "ok", "convergence": 1e-4})
    return rows


def test_ratio_map_png_pdf(tmp_path):
    rows = _synthetic_rows()
    paths = figures.plot_ratio_map(rows, "undamped", tmp_path)
    assert {p.suffix for p in paths} == {".png", ".pdf"}
    assert all(p.stat().st_size > 5_000 for p in paths)


def test_colormap_white_at_ratio_one():
    cmap, norm = figures.ratio_colormap(-1.0, 1.5)
    white = np.array(cmap(norm(0.0))[:3])
    assert np.allclose(white, 1.0, atol=0.02)
    assert cmap(norm(1.0))[2] > cmap(norm(1.0))[0]          # above 1: blue
    lo = cmap(norm(-1.0))[:3]
    assert abs(lo[0] - lo[2]) < 0.05 and lo[0] < 0.9         # below 1: grey


def test_histories_kappa_and_strain(tmp_path):
    h = figures.histories(0.0, 0.0, "undamped", "bistable", rtol=1e-7, samples=121)
    N = h["params"].n_layers
    assert h["kappa"].shape == (121, N + 1) and h["strain"].shape == (121, N)
    # at t = 0 all the energy is in the impactor: kappa_{N+1} = N
    assert h["kappa"][0, N] == pytest.approx(N, rel=1e-12)
    assert h["tau"][-1] == pytest.approx(120.0, rel=1e-9)  # T_s = 1.2 N sqrt(m/b1)
    for field in ("kappa", "strain"):
        paths = figures.plot_field(h, field, "test", tmp_path, f"t_{field}", formats=("png",))
        assert paths[0].stat().st_size > 5_000


def test_figures_command_maps_from_sweep_dirs(tmp_path):
    for damping in ("undamped", "damped"):
        d = tmp_path / "sweeps" / f"sweep_{damping}"
        d.mkdir(parents=True)
        write_csv(d / "sweep.csv", _synthetic_rows())
    import argparse
    ap = argparse.ArgumentParser()
    figures.register(ap.add_subparsers(dest="command", required=True))
    args = ap.parse_args(["figures", "--out", str(tmp_path / "fig"), "--sweeps", str(tmp_path / "sweeps"),
                          "--which", "maps", "--formats", "png"])
    assert args.func(args) == 0
    assert sorted(p.name for p in (tmp_path / "fig").iterdir()) == [
        "fig2a_ke_ratio_undamped.png", "fig4a_ke_ratio_damped.png"]


def test_table_two_rows_coarse(tmp_path):
    """A tiny sweep, one named case computed here and the best-of-sweep case, with ode45-like values."""
    sweeps = tmp_path / "out"
    run_sweep(sweeps / "sweep_undamped", CellConfig(backend="core", rtols=(1e-7, 1e-8), ensemble=0),
              (-1.0,), (-1.0, -0.875), jobs=1, progress=False)
    cases = (("undamped", "best of sweep (Fig. 2a)", None, None, 20.9, ""),
             ("undamped", "test point", -1.0, -0.75, 1.0, ""))
    rows, meta = table.build_table(sweeps, backend="core", ensemble=1, jobs=1, cases=cases,
                                   rtols=(1e-7, 1e-8), samples=4, log=lambda *a: None)
    assert [r["case"] for r in rows] == ["best of sweep (Fig. 2a)", "test point"]
    best, pt = rows
    assert best["ours_source"].startswith("sweep") and pt["ours_source"].startswith("computed")
    assert best["rel_diff_ours"] == pytest.approx(best["ours"] / 20.9 - 1)
    for r in rows:
        assert math.isfinite(r["ode45"]) and math.isfinite(r["ode45_robustness"])
        assert r["ours_convergence"] <= 1e-3 and r["ours_verdict"] == "converged"
        # the distribution brackets the point value (a smooth, low-speed cell) ...
        assert r["local_n"] == 4 and r["local_min"] <= r["local_median"] <= r["local_max"]
        assert r["local_min"] < r["ours"] * 1.05 and r["local_max"] > r["ours"] * 0.95
        # ... and the other reading gives another, converged value
        assert math.isfinite(r["mass_ratio_reading"]) and r["mass_ratio_reading"] != r["ours"]
    # the paper's 20.9 lies far above this low-speed cell's distribution; 1.0 below it
    assert best["paper_percentile"] == 100.0 and pt["paper_percentile"] == 0.0
    md, cp = table.write_table(rows, meta, tmp_path / "docs")
    text = md.read_text()
    assert "| undamped | test point |" in text and "MATLAB's ode45" in text
    with open(cp) as fh:
        got = list(csv.DictReader(fh))
    assert len(got) == 2 and set(table.COLUMNS) == set(got[0])


def test_local_maps_plot_the_median_and_the_band(tmp_path, monkeypatch):
    rows = _synthetic_rows()
    for r in rows:
        r.update(local_uncertainty=0.01, local_n=8, local_median=2 * r["ke_ratio"],
                 local_p10=r["ke_ratio"], local_p90=3 * r["ke_ratio"])
    assert figures.has_local(rows) and not figures.has_local(_synthetic_rows())
    meshes = []
    import matplotlib.axes
    real = matplotlib.axes.Axes.pcolormesh

    def spy(self, *a, **kw):
        m = real(self, *a, **kw)
        meshes.append(m)
        return m
    monkeypatch.setattr(matplotlib.axes.Axes, "pcolormesh", spy)
    paths = figures.plot_local_maps(rows, "damped", tmp_path, formats=("png",))
    assert [p.name for p in paths] == ["fig4a_local_median_damped.png", "fig4a_local_band_damped.png"]
    lm, lv, want = figures._grid(rows, "local_median")
    maps = [m for m in meshes if np.ma.getdata(m.get_array()).size == want.size]  # not colour bars
    median, band = (np.ma.getdata(m.get_array()).ravel() for m in maps)
    assert np.allclose(median, np.log10(want).ravel())      # the median map shows the medians
    assert np.allclose(band, np.log10(3.0))                  # p90 / p10 = 3 in every cell
