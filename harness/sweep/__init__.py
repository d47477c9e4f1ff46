"""The paper's sweeps: the KE ratio over a log grid of M/M0, V/V0, every cell certified
(``python -m harness sweep``, ``sweep-compare``; the commands and their help: ``command``).

Owns:

* ``cell``: one cell, certified (``CellConfig``, ``evaluate_cell``), and the row schema;
* ``grid``: what a sweep accepts (``check_config``) and its cells (``grid_cells``);
* ``axes``: axes beyond the (M, V) plane, any chain parameter (``sweep --axis``: parse_axis,
  axis_cells, check_points) and the ``point`` command that reruns a row (point_argv);
* ``runner`` with ``workers``: running or resuming a sweep on the local pool; ``dask_runner``:
  the same cells on a Dask cluster;
* ``store``: sweep.csv and sweep.json, versions, the sweep FMU; ``summary``: a sweep's counts
  and extremes; ``compare``: two sweeps cell by cell;
* ``command``: the ``sweep`` and ``sweep-compare`` sub-commands (``register``).

May import: harness.backends, harness.certify, harness.fmu, harness.hosts, harness.paper,
harness.io_checks (the backends a cell runs, the rules that certify it, the sweep FMU, the
paper's grid).

Every module's names are importable from here (``from harness import sweep``), which imports
them all.
"""
from .axes import *  # noqa: F401,F403
from .cell import *  # noqa: F401,F403
from .cell import _relative  # noqa: F401
from .command import register  # noqa: F401
from .compare import *  # noqa: F401,F403
from .grid import *  # noqa: F401,F403
from .runner import *  # noqa: F401,F403
from .store import *  # noqa: F401,F403
from .store import _cell_key, _fmt, _parse  # noqa: F401
from .summary import *  # noqa: F401,F403
from .workers import *  # noqa: F401,F403
from .workers import _worker, _worker_init  # noqa: F401
