"""The harness of the bistable-absorber FMU: it builds the FMU, hosts it, runs impacts through it
(and through the core and two independent solvers), sweeps the paper's (M, V) plane, reproduces
the paper's results and measures speed. ``python -m harness --help`` lists the commands.

Its folders are its architecture, roughly bottom to top. Each package says in its ``__init__``
what it owns and, on its "May import:" line, what it may import: imports flow one way, and
nothing imports in a circle (tests/harness/test_layout_imports.py checks both):

    fmu/          the FMU build: paths, models, builder, default FMUs
    reference/    the independent solvers: the SciPy reference, its chain, MATLAB's ode45
    hosts/        hosting an FMU: the fmpy host, the absorber FMU on it, the C host
    sweep/        the paper's sweeps, every cell certified, and sweeps over any chain parameter
    design/       the robust design search over material parameters (differential evolution)
    cosim/        the absorber FMU coupled to a drop-tower carriage FMU
    bench/        measuring speed: work-precision, profiles, start-up, precision floor
    results/      the paper's results: table, figures, sensitivity

and the shared top, the modules outside any package, each with what it may import:

    paper         nothing of the harness: what the paper reports (a leaf: the sweep reads its grid)
    io_checks     nothing of the harness: output folders checked before a command writes
    certify       nothing of the harness: the rules that certify a KE ratio
    backends      harness.reference, harness.hosts: one impact through one of four backends
    point         harness.backends, harness.certify, harness.fmu: the ``point`` command
    cli           nothing by name: the command line, which imports each command's module by its
                  name (cli.COMMAND_MODULES) and fails loudly where one cannot be imported
    __main__      harness.cli: ``python -m harness``

Installed, the package also holds fmu_src/ (harness/fmu_src/: the FMU sources, package data
that the build reads; in a checkout the build reads the checkout's fmu_src/).
"""
