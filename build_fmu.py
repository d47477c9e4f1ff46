"""Build the absorber FMU: ``python build_fmu.py [--n-layers N] [--outputs ke,strain,ke_max] [--out PATH]``.

The default is the paper's scene: N = 100 layers with the kinetic energy of every layer as an
output (``dist/BistableAbsorber.fmu``). A scene models only what it needs: a sweep FMU can
drop the per-layer outputs (``--outputs none``) and keep the scalar ones (KE at N/2, its
running maximum, impactor motion, contact force, energies, energy-balance error).
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent
SRC = ROOT / "fmu_src"
PER_LAYER = {"ke": "ke_per_layer", "strain": "strain_per_layer", "ke_max": "ke_max_per_layer"}


def build(out: str | Path = ROOT / "dist" / "BistableAbsorber.fmu", n_layers: int = 100,
          outputs=("ke",), force_input: bool = False, warm: bool = True,
          status_shim: bool = True) -> Path:
    """Build the FMU and return its path.

    ``outputs``: per-layer output groups to include; ``force_input``: add the coupling port
    F_ext (an external force on the impactor, read every communication step); ``warm``: run
    the FMU once in a separate process so that numba's compilation (tens of seconds, once
    per version of the core and per user) happens now and not in the first simulation;
    ``status_shim``: put fmu_src/status_shim in front of pythonfmu's Linux library, so that
    refused input gives fmi2Error rather than pythonfmu's fmi2Fatal (needs gcc; without it
    the FMU is built without the shim and says so)."""
    from pythonfmu import FmuBuilder
    if int(n_layers) != n_layers or n_layers < 2:
        raise ValueError(f"n_layers = {n_layers!r} is invalid: must be an integer >= 2")
    bad = set(outputs) - set(PER_LAYER)
    if bad:
        raise ValueError(f"per-layer outputs {sorted(bad)} are unknown: choose from {sorted(PER_LAYER)}")
    scene = {"n_layers": int(n_layers), "force_input": bool(force_input),
             **{flag: (key in outputs) for key, flag in PER_LAYER.items()}}
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        scene_file = Path(tmp) / "scene.json"
        scene_file.write_text(json.dumps(scene, indent=1))
        path = FmuBuilder.build_FMU(
            SRC / "BistableAbsorber.py", dest=out,
            project_files=[SRC / "bistable_absorber", SRC / "pythonfmu_fixes.py", scene_file],
            canGetAndSetFMUstate=True, canSerializeFMUstate=True,
            canHandleVariableCommunicationStepSize=True, needsExecutionTool=True)
    if status_shim:
        add_status_shim(path)
    if warm:
        warm_up(path)
    return Path(path)


MODEL_IDENTIFIER = "BistableAbsorber"
SHIM_SOURCE = SRC / "status_shim" / "fmi2_status_shim.c"


def add_status_shim(fmu_path, model_identifier: str = MODEL_IDENTIFIER) -> bool:
    """Compile the status shim and make it the FMU's Linux binary (pythonfmu's library is kept
    beside it as <id>_pythonfmu.so); False, with a message, where gcc is missing."""
    import shutil
    import subprocess
    import zipfile
    gcc = shutil.which("gcc") or shutil.which("cc")
    if gcc is None:
        print("warning: gcc not found: the FMU is built without its status shim, so refused "
              "input gives pythonfmu's fmi2Fatal instead of fmi2Error", file=sys.stderr)
        return False
    binary = f"binaries/linux64/{model_identifier}.so"
    real = f"{model_identifier}_pythonfmu.so"
    with tempfile.TemporaryDirectory() as tmp:
        shim = Path(tmp) / "shim.so"
        cmd = [gcc, "-shared", "-fPIC", "-O2", "-fvisibility=hidden", "-o", str(shim),
               str(SHIM_SOURCE), "-ldl", f'-DREAL_LIBRARY="{real}"']
        proc = subprocess.run(cmd, capture_output=True, text=True)
        if proc.returncode != 0:
            print(f"warning: compiling the status shim failed ({' '.join(cmd)}):\n{proc.stderr}"
                  "the FMU is built without it: refused input gives fmi2Fatal", file=sys.stderr)
            return False
        rebuilt = Path(tmp) / "rebuilt.fmu"
        with zipfile.ZipFile(fmu_path) as src, zipfile.ZipFile(rebuilt, "w", zipfile.ZIP_DEFLATED) as dst:
            names = src.namelist()
            if binary not in names:
                raise RuntimeError(f"{fmu_path} has no {binary} to put the status shim in front of")
            for name in names:
                data = src.read(name)
                if name == binary:
                    dst.writestr(f"binaries/linux64/{real}", data)
                    dst.write(shim, binary)
                else:
                    dst.writestr(src.getinfo(name), data)
        shutil.move(str(rebuilt), str(fmu_path))
    return True


def warm_up(fmu_path) -> None:
    """Instantiate the FMU and run a few steps in a child process (fills the compile cache)."""
    import subprocess
    code = ("import fmpy, sys; fmpy.simulate_fmu(sys.argv[1], stop_time=1e-4, output_interval=1e-4, "
            "output=['KE_mid_max'])")
    subprocess.run([sys.executable, "-c", code, str(fmu_path)], check=True)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n-layers", type=int, default=100, help="number of layers N (>= 2; default 100)")
    ap.add_argument("--outputs", default="ke",
                    help="comma-separated per-layer outputs: ke, strain, ke_max, or none (default ke)")
    ap.add_argument("--force-input", action="store_true",
                    help="add the coupling port: input F_ext [N], an external force on the impactor")
    ap.add_argument("--no-warm", action="store_true",
                    help="skip the warm-up run that fills the compilation cache")
    ap.add_argument("--no-status-shim", action="store_true",
                    help="leave pythonfmu's library alone (refused input then gives fmi2Fatal)")
    ap.add_argument("--out", default=str(ROOT / "dist" / "BistableAbsorber.fmu"), help="FMU path")
    args = ap.parse_args(argv)
    groups = () if args.outputs.strip() in ("", "none") else tuple(s.strip() for s in args.outputs.split(","))
    try:
        path = build(args.out, args.n_layers, groups, force_input=args.force_input,
                     warm=not args.no_warm, status_shim=not args.no_status_shim)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
