"""Build an FMU from a model folder of the FMU sources (fmu_src/models/), and find the harness's
default FMUs.  In a checkout: ``python build_fmu.py [--model NAME] [--out PATH]``; anywhere
(an installed package): ``python -m harness.fmu.build [--model NAME] [--out PATH]``.

Every model is one folder, fmu_src/models/<NAME>/, holding its slave <NAME>.py (a subclass of
fmu_base.SlaveBase), any modules it loads from beside itself, and a README.md.  The FMU
bundles the slave and those modules with the shared pieces beside the model folders:
fmu_src/fmu_base.py, fmu_src/pythonfmu_fixes.py, the model's bundle (the absorber's: the core
package bistable_absorber) and, as the FMU's Linux binary, the status shim compiled from
fmu_src/status_shim/ (refused input gives fmi2Error).

Every FMU also carries ``resources/python_env.json`` (the building interpreter: the status shim
starts that Python in a host process that has none; ``BISTABLE_ABSORBER_PYTHON`` names another),
``resources/source_digest.txt`` (the hash of the sources it was built from: ``is_stale``),
``documentation/index.html`` (what it is, its variables with units and causality, the coupling
recipe, the Python it needs) and ``documentation/<model>_ref.csv`` (the default experiment's
outputs, run through fmpy at build time), all written from the built modelDescription and the
same build (fmu_src/fmu_docs.py).

The default is the absorber in the paper's scene: N = 100 layers with the kinetic energy of
every layer as an output.  A scene models only what it needs: a sweep FMU can drop the
per-layer outputs (--outputs none) and keep the scalar ones (KE at N/2, its running maximum,
impactor motion, contact force, energies, energy-balance error).

    python build_fmu.py                                     # dist/BistableAbsorber.fmu
    python build_fmu.py --outputs none --out dist/BistableAbsorber_sweep.fmu
    python build_fmu.py --model DropCarriage --out dist/DropCarriage.fmu

Where things are: this module is the build's one entry point and its command line (``main``);
the work is done by four modules, each importing only those above it in this list, and every
name of theirs is importable from here (``from harness.fmu import build``):

* harness/fmu/paths.py: ``source_dir()`` (the checkout's fmu_src/, else the copy the
  installed package ships), ``fmu_dir()`` (the checkout's dist/, else the per-user cache
  ``cache_dir()/fmus``), ``checkout_root``, ``display_path``, ``build_command``;
* harness/fmu/models.py: the models (``ModelBuild``, ``MODELS``, ``available_models``,
  ``model_build``; ``model_modules``: a model folder's modules besides its slave, bundled
  beside it) and the sources an FMU of one is built from (``SHARED``, ``bundle_path``: a
  bundled package missing from the sources is the installed one; ``source_files``,
  ``source_digest``, ``is_stale``);
* harness/fmu/builder.py: the build: ``build(out, model="BistableAbsorber", **options)``
  returns the FMU's path; ``rewrite_fmu``, ``add_status_shim``, ``warm_up``;
* harness/fmu/defaults.py: the harness's default FMUs: ``default_fmu_path(kind)`` ("default":
  what ``point --backend fmu`` runs, "sweep": what the sweeps run), ``ensure_default_fmu(kind)``
  (builds one that is missing, or stale where it is the harness's own, saying so on stderr).
"""
from __future__ import annotations

import argparse
import sys

# the names of the build, from their owners (the public interface stays harness.fmu.build)
from .builder import (  # noqa: F401
    ENV_RECORD,
    FMI_OPTIONS,
    MODEL_IDENTIFIER,
    _stage,
    add_status_shim,
    build,
    rewrite_fmu,
    warm_up,
)
from .defaults import (  # noqa: F401
    DEFAULT_FMUS,
    default_fmu_path,
    ensure_default_fmu,
    owns_default_fmu,
)
from .models import (  # noqa: F401
    CARRIAGE_PORTS,
    DEFAULT_MODEL,
    FMI_VERSIONS,
    MODELS,
    PER_LAYER,
    SHARED,
    SHARED_FMI3,
    SOURCE_DIGEST,
    ModelBuild,
    _docs,
    available_models,
    built_digest,
    bundle_path,
    is_stale,
    model_build,
    model_modules,
    parse_outputs,
    slave_file,
    source_digest,
    source_files,
)
from .paths import (  # noqa: F401
    ENV_PROBE,
    MODELS_DIR,
    SHIM3_SOURCE,
    SHIM_SOURCE,
    SRC,
    build_command,
    cache_dir,
    checkout_root,
    display_path,
    fmu_dir,
    source_dir,
)


# -- the command line -----------------------------------------------------------------------------
def main(argv=None, prog: str | None = None) -> int:
    """The command line (``prog``: its name in the help; build_fmu.py passes its own)."""
    args = _parser(prog).parse_args(argv)
    given = {"n_layers": args.n_layers,
             "outputs": None if args.outputs is None else parse_outputs(args.outputs),
             "force_input": args.force_input, "drive_input": args.drive_input,
             "port": args.port}
    options = {k: v for k, v in given.items() if v is not None}
    try:
        spec = model_build(args.model)
        wrong = [f"--{k.replace('_', '-')}" for k in options if k not in spec.options]
        if wrong:
            raise ValueError(f"{', '.join(wrong)} {'does' if len(wrong) == 1 else 'do'} not apply "
                             f"to {args.model}")
        path = build(args.out, args.model, warm=not args.no_warm,
                     status_shim=not args.no_status_shim, reference=not args.no_reference,
                     verbose=not args.quiet, fmi_version=args.fmi_version,
                     self_contained=args.self_contained, **options)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(path)
    return 0


def _parser(prog: str | None) -> argparse.ArgumentParser:
    """The options of the command line: the build's, then each model's (None: not given)."""
    absorber = MODELS["BistableAbsorber"].options
    default_out = display_path(fmu_dir() / "NAME.fmu")
    ap = argparse.ArgumentParser(prog=prog or "python -m harness.fmu.build",
                                 description=__doc__.split("\nWhere things are")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", default=DEFAULT_MODEL, metavar="NAME",
                    help=f"the model folder fmu_src/models/NAME/ to build: "
                         f"{', '.join(available_models())} (default {DEFAULT_MODEL})")
    ap.add_argument("--fmi-version", type=int, choices=FMI_VERSIONS, default=2,
                    help="2: an FMI 2.0 Co-Simulation FMU (pythonfmu 0.7); 3: FMI 3.0 "
                         "(pythonfmu3; the same model and numbers, the per-layer outputs as "
                         "arrays of dimension N; BistableAbsorber only; default 2)")
    ap.add_argument("--out", metavar="PATH",
                    help=f"the FMU file to write, ending in .fmu (default {default_out}, e.g. "
                         f"{default_out.replace('NAME', DEFAULT_MODEL)})")
    ap.add_argument("--no-warm", action="store_true",
                    help="with --no-reference: skip the warm-up run (models with compiled code: "
                         "BistableAbsorber) that fills numba's compilation cache, so that the "
                         "first simulation does not compile (default: warm up; the reference run "
                         "warms it too)")
    ap.add_argument("--no-reference", action="store_true",
                    help="do not run the default experiment for the reference result "
                         "documentation/NAME_ref.csv (default: run it, through fmpy in a child "
                         "process)")
    ap.add_argument("--no-status-shim", action="store_true",
                    help="leave pythonfmu's library alone: refused input then gives fmi2Fatal "
                         "instead of fmi2Error, and a host without Python must preload libpython "
                         "and set PYTHONHOME/PYTHONPATH itself (default: compile the shim with gcc "
                         "on Linux; without gcc the FMU is built without it, with a warning)")
    ap.add_argument("--self-contained", action="store_true",
                    help="the FMU carries the Python it runs on (CPython, numpy, numba and "
                         "llvmlite, the core compiled for a generic x86-64 CPU): it runs on a "
                         "Linux x86-64 machine with no Python at all (~100 MB; the build takes a "
                         "minute or two more; docs/fmu.md, \"Giving the FMU to someone\"; "
                         "default: the FMU runs on this machine's Python)")
    ap.add_argument("--quiet", action="store_true",
                    help="no progress messages (default: progress on stderr, the FMU's path on stdout)")
    group = ap.add_argument_group("BistableAbsorber options (the absorber's scene, fixed at build time)")
    group.add_argument("--n-layers", type=int, metavar="N",
                       help=f"number of layers N, an integer >= 2 (default {absorber['n_layers']})")
    group.add_argument("--outputs", metavar="LIST",
                       help="per-layer outputs, comma-separated from ke (KE[n]), strain (strain[n]), "
                            "ke_max (KE_max[n]), or none (default "
                            f"{','.join(absorber['outputs'])})")
    group.add_argument("--force-input", action="store_true", default=None,
                       help="add the coupling port: input F_ext [N], an external force on the "
                            "impactor read every communication step (default: no port)")
    group.add_argument("--drive-input", action="store_true", default=None,
                       help="add the kinematic coupling port: inputs y_drive, v_drive, a_drive "
                            "(a driving body's motion, extrapolated over each step), parameters "
                            "k_drive, c_drive, outputs F_drive, dF_drive; and F_ext (default: no "
                            "port; docs/cosim.md)")
    group = ap.add_argument_group("DropCarriage options")
    group.add_argument("--port", choices=CARRIAGE_PORTS, default=None,
                       help="force (default: output F_striker, inputs y_striker, v_striker) or "
                            "kinematic (inputs F_drive, dF_drive; outputs y_carriage, v_carriage, "
                            "a_carriage: the partner of the absorber's --drive-input)")
    return ap


if __name__ == "__main__":
    raise SystemExit(main())
