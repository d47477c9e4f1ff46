"""The FMU build: from the FMU sources (fmu_src/; harness/fmu_src/ when installed) to a built
.fmu, and the harness's default FMUs.

Owns, each module importing only those above it in this list:

* ``paths``: where the build finds its sources and puts FMUs (checkout or installed package,
  dist/ or the per-user cache), how messages name a path and the build command;
* ``models``: the models (one folder of fmu_src/models/ each) and the sources an FMU of one is
  built from, with their digest (``is_stale``);
* ``builder``: the build itself (``build``), the status shim, the reference run, the FMU's
  documentation;
* ``defaults``: the harness's default FMUs (``default_fmu_path``, ``ensure_default_fmu``; the
  default build, the sweep build, and the sweep build of another N, "sweep-n<N>");
* ``build``: the one entry point: every name of the four above, and the command line
  (``python -m harness.fmu.build``; in a checkout ``python build_fmu.py``).

May import: nothing else of the harness (the bottom layer: everything that builds or runs an
FMU imports it, it imports none of them).

This file imports nothing, so that importing one module of the package loads only what that
module needs.
"""
