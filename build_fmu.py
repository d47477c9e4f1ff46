"""Build an FMU from a model folder of fmu_src/models/: ``python build_fmu.py [--model NAME] [--out PATH]``.

The checkout's command line for harness/fmu/build.py, which does the build (and is installed
with the package: ``python -m harness.fmu.build`` is the same command anywhere; from Python,
``from harness.fmu import build; build.build(out, model="BistableAbsorber", **options)``).

    python build_fmu.py                                     # dist/BistableAbsorber.fmu
    python build_fmu.py --outputs none --out dist/BistableAbsorber_sweep.fmu
    python build_fmu.py --model DropCarriage --out dist/DropCarriage.fmu
    python build_fmu.py --help                              # every option and its default
"""
from harness.fmu.build import main

if __name__ == "__main__":
    raise SystemExit(main(prog="build_fmu.py"))
