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
          outputs=("ke",), force_input: bool = False) -> Path:
    """Build the FMU and return its path.

    ``outputs``: per-layer output groups to include; ``force_input``: add the coupling port
    F_ext (an external force on the impactor, read every communication step)."""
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
            project_files=[SRC / "bistable_absorber", scene_file],
            canGetAndSetFMUstate=True, canSerializeFMUstate=True,
            canHandleVariableCommunicationStepSize=True, needsExecutionTool=True)
    return Path(path)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n-layers", type=int, default=100, help="number of layers N (>= 2; default 100)")
    ap.add_argument("--outputs", default="ke",
                    help="comma-separated per-layer outputs: ke, strain, ke_max, or none (default ke)")
    ap.add_argument("--force-input", action="store_true",
                    help="add the coupling port: input F_ext [N], an external force on the impactor")
    ap.add_argument("--out", default=str(ROOT / "dist" / "BistableAbsorber.fmu"), help="FMU path")
    args = ap.parse_args(argv)
    groups = () if args.outputs.strip() in ("", "none") else tuple(s.strip() for s in args.outputs.split(","))
    try:
        path = build(args.out, args.n_layers, groups, force_input=args.force_input)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
