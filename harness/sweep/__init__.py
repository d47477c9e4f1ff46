"""The paper's sweeps (Fig. 2a undamped, Fig. 4a damped): KE ratio over a log grid of M/M0, V/V0.

    python -m harness sweep --damping undamped --out out/sweep_undamped
    python -m harness sweep --damping damped --out out/sweep_damped
    python -m harness sweep-compare out/cmp_fmu_undamped out/cmp_ref_undamped

Every cell runs both materials and gets two quality numbers:

convergence  the estimated relative error of ke_ratio: |r_k - r_{k-1}| / |r_k| for the last two
             tolerances of a ladder (default rtol 1e-11, 1e-12, 1e-13). A cell is refined until
             two successive values agree to the target (1e-3); a cell that reaches the end of
             the ladder without agreeing is *flagged*, with the reason.
robustness   the relative spread (max - min) / |mean| of ke_ratio over an ensemble of
             physically identical impacts, V scaled by 1 + k*1e-9 (k = -3..3), at the final
             tolerance. A cell whose spread exceeds the target is *sensitive* (hatched on the
             maps): its point value is one sample of a distribution, and the ensemble mean and
             spread are what one can rely on. Where such a cell also fails the convergence test
             the reason reads "chaotic: ...": tolerance refinement cannot converge it.

The sweep writes DIR/sweep.csv (one row per cell, appended as cells finish, so an interrupted
or partly failed sweep resumes: cells already done are kept, failed ones are retried) and
DIR/sweep.json (parameters, versions, tolerances, timing, summary). Cells run in worker
processes (spawn), all cores by default; each worker holds one FMU instance.
"""
from .cell import *  # noqa: F401,F403
from .cell import _relative  # noqa: F401
from .command import register  # noqa: F401
from .compare import *  # noqa: F401,F403
from .runner import *  # noqa: F401,F403
from .runner import _worker, _worker_init  # noqa: F401
from .store import *  # noqa: F401,F403
from .store import _cell_key, _fmt, _parse  # noqa: F401
