"""Drive the absorber FMU through fmpy: extract once, instantiate once, fmi2Reset between runs.

    fmu = AbsorberFMU()                      # the default FMU (fmubuild.default_fmu_path)
    res = fmu.run(M, V, material="bistable", eta=0.0, rtol=1e-12)
    res["KE_mid_max"], res["energy_error"]

(fmpy and the FMU's Python share one interpreter per process; one instance per process is
reused for every run, which also avoids loading the FMU's library twice.) The fmpy layer
underneath -- extraction, logger, calls by name, statuses, FMUError -- is
harness/hosts/fmpy_host.py's.
"""
from __future__ import annotations

import math
import sys
from pathlib import Path

from bistable_absorber import UNDAMPED

from ..fmu import build as fmubuild
from .fmpy_host import (FMUError, FMUInputError, FMUIntegrationError, Fmi2Status, HostedFMU,
                        check_fmu_file, log_text, shared_host)

#: The names other modules import from here (the host's error types and helpers among them).
__all__ = ["AbsorberFMU", "DEFAULT_FMU", "MATERIAL_CODE", "FMUError", "FMUInputError",
           "FMUIntegrationError", "Fmi2Status", "check_fmu_file", "default_fmu", "fmu_of_n",
           "fmu_pair", "log_text", "shared_fmu"]

#: Where the default FMU is (dist/BistableAbsorber.fmu in a checkout, else the per-user cache):
#: ``default_fmu()`` builds it there when it is missing.
DEFAULT_FMU = fmubuild.default_fmu_path("default")
MATERIAL_CODE = {"bistable": 0, "linear": 1}


class AbsorberFMU(HostedFMU):
    """One extracted, instantiated absorber FMU, reused for many runs (harness/hosts/fmpy_host.py
    hosts it: ``fmu``, ``vr``, ``messages``, ``close()`` are the host's)."""

    def __init__(self, path: str | Path | None = None, instance_name: str = "absorber"):
        super().__init__(path or default_fmu(), instance_name)
        self.n_layers = int(self.get_integers("N")[0])

    # -- one run --------------------------------------------------------------------
    def run(self, mass_kg: float, velocity_m_per_s: float, material: str = "bistable",
            eta: float = 0.0, rtol: float | None = None, stop_time: float | None = None,
            step_size: float | None = None, outputs=("KE_mid_max", "energy_error"),
            layer_mass_kg: float | None = None, params: dict | None = None) -> dict:
        """Initialise, step to stop_time (default T_s) with step_size (default: one step),
        read the outputs, and fmi2Reset. Raises FMUError with the FMU's log on failure
        (FMUInputError for a refused value, FMUIntegrationError for a discarded step).
        layer_mass_kg sets the FMU's parameter m (default: the FMU's own, 0.011 kg); params
        sets other chain parameters by their FMU names (b1, b2, b3, k_lin, m, K_c, a)."""
        if stop_time is None:
            stop_time = UNDAMPED.with_(n_layers=self.n_layers).T_s_s
        step_size = stop_time if step_size is None else step_size
        self.messages.clear()
        try:
            reals = {"eta": eta, "M": mass_kg, "V": velocity_m_per_s}
            if layer_mass_kg is not None:
                reals["m"] = layer_mass_kg
            reals.update(params or {})
            self.start(0.0, stop_time, tolerance=rtol,
                       integers={"material": MATERIAL_CODE[material]}, reals=reals)
            n_steps = max(1, int(math.ceil(stop_time / step_size - 1e-9)))
            t = 0.0
            for k in range(n_steps):
                h = min(step_size, stop_time - t) if k < n_steps - 1 else stop_time - t
                if self.do_step(t, h, no_set_fmu_state_prior=True) == Fmi2Status.Discard:
                    raise self.error("fmi2DoStep", Fmi2Status.Discard)
                t += h
            values = dict(zip(outputs, self.get(*outputs)))
        except FMUError:
            self._reset_quietly()
            raise
        except Exception as exc:
            log = self.log_line()
            self._reset_quietly()
            raise FMUError(f"{exc}: {log}", None, None, log) from exc
        self.reset()
        return values

    def _reset_quietly(self) -> None:
        try:
            self.reset()
        except Exception:
            pass


_DEFAULT_READY: dict = {}


def default_fmu() -> Path:
    """The default FMU, built first where it is missing (fmubuild.ensure_default_fmu: a line on
    stderr says so), and warned about where it is stale; checked once per process."""
    if "default" not in _DEFAULT_READY:
        path = fmubuild.ensure_default_fmu("default")
        warn_if_stale(path)
        _DEFAULT_READY["default"] = path
    return _DEFAULT_READY["default"]


def fmu_of_n(n_layers: int) -> Path:
    """The harness's sweep build of a chain of n_layers (fmubuild's "sweep-n<N>"), built first
    where it is missing or stale (what ``point --set N=...`` runs through the FMU)."""
    return fmubuild.ensure_default_fmu(f"sweep-n{int(n_layers)}")


_WARNED: set = set()


def stale_warning(path, model: str = "BistableAbsorber") -> str | None:
    """A one-line warning if the FMU at ``path`` was built from other sources than this
    harness's FMU sources (its results would not be this code's), else None."""
    try:
        check_fmu_file(path)
        if not fmubuild.is_stale(path, model):
            return None
    except Exception:  # not an FMU, or unreadable: check_fmu_file's error says so, not this
        return None
    where = "this checkout's fmu_src/" if fmubuild.checkout_root() else "this installed harness's"
    from fmpy import read_model_description
    version = " --fmi-version 3" if read_model_description(str(path)).fmiVersion == "3.0" else ""
    return (f"warning: {path} was built from other sources than {where}: "
            f"rebuild it with `{fmubuild.build_command()}{version} --out {path}` (with its "
            "options)")


def warn_if_stale(path, model: str = "BistableAbsorber") -> None:
    """Print stale_warning once per path and process."""
    key = str(Path(path).resolve())
    if key not in _WARNED:
        _WARNED.add(key)
        text = stale_warning(path, model)
        if text:
            print(text, file=sys.stderr)


def shared_fmu(fmu_path=None) -> AbsorberFMU:
    """The process's instance for this FMU path (created on first use)."""
    return shared_host(fmu_path or default_fmu(), "absorber", AbsorberFMU)


def fmu_pair(mass_kg: float, velocity_m_per_s: float, eta: float = 0.0, rtol: float = 1e-12,
             fmu_path=None, layer_mass_kg: float | None = None,
             stop_time: float | None = None, params: dict | None = None,
             materials=("bistable", "linear")) -> dict:
    """Both materials through the FMU (or those named: ("bistable",) alone leaves the linear
    control's value NaN); the same keys as bistable_absorber.scene.impact_pair."""
    fmu = shared_fmu(fmu_path)
    runs = {mat: fmu.run(mass_kg, velocity_m_per_s, mat, eta=eta, rtol=rtol,
                         layer_mass_kg=layer_mass_kg, stop_time=stop_time, params=params)
            for mat in materials}
    b = runs["bistable"]["KE_mid_max"]
    lin = runs["linear"]["KE_mid_max"] if "linear" in runs else float("nan")
    return {"ke_mid_max_bistable": b, "ke_mid_max_linear": lin,
            "energy_error": max(r["energy_error"] for r in runs.values())}
