"""The paper's sweeps (Fig. 2a undamped, Fig. 4a damped): KE ratio over a log grid of M/M0, V/V0.

    python -m harness sweep --damping undamped --out out/sweep_undamped
    python -m harness sweep --damping damped --out out/sweep_damped
    python -m harness sweep-compare out/cmp_fmu_undamped out/cmp_ref_undamped

Every cell runs both materials and is certified (harness/certify.py has the rules):

convergence  |r_k - r_{k-1}| / |r_k| for the last two tolerances of the ladder (default rtol
             1e-11 .. 1e-16, the core's precision floor); a cell climbs until two successive
             values agree to the target (1e-3), and `rtol` records the tolerance it needed.
robustness   the relative spread (max - min) / |mean| of ke_ratio over physically identical
             impacts, V scaled by 1 + k*1e-9 (k = -3..3). A spread above the target is
             measured again one decade tighter: if it shrinks (or grows) by more than 2x it is
             integration error and the cell climbs on; if it stays, it is the impact's own.
verdict      converged; sensitive (converged, with a tolerance-independent spread: hatched on
             the maps, its point value is one sample); chaotic (not converged at the floor,
             tolerance-independent spread); unresolved (neither). The last two are *flagged*,
             with the numbers in the `evidence` column.
local        with --uncertainty U: each cell's KE ratio over M, V sampled within +-U (16
             samples, each converged): median, p10, p90, min, max (columns local_*).

Where it runs: worker processes on this machine (default, --jobs), or a Dask cluster
(--scheduler tcp://HOST:8786, or local:N for a LocalCluster; docs/distributed.md). Grids: the
paper's 15 x 15 (--grid paper), finer with --grid-step 0.0625 or 0.03125 (the paper's points
kept), or explicit lists; --etas LIST adds a damping axis (one folder per eta + a combined CSV).

The sweep writes DIR/sweep.csv (one row per cell, appended as cells finish, so an interrupted
or partly failed sweep resumes: cells already done are kept, failed ones are retried) and
DIR/sweep.json (parameters, versions, tolerances, timing, summary). Cells run in worker
processes (spawn), all cores by default; each worker holds one FMU instance.
"""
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
