"""Another checkout's core, timed beside this one in the same bench session
(``python -m harness bench --baseline DIR``): e.g. the core before a change,

    git archive 50df1de | tar -x -C /tmp/before      # or: git worktree add /tmp/before 50df1de
    python -m harness bench --baseline /tmp/before

It runs in a child process (its own bistable_absorber on PYTHONPATH), kept for the session,
that answers the same (max KE at N/2, wall s, accepted steps, right-hand sides) as
bench._core, timed in the child the same way.
"""
from __future__ import annotations

import json
from pathlib import Path

#: The child process that runs another checkout's core: one JSON request per line in, one
#: JSON answer per line out (the same numbers as _core, timed in the child).
_BASELINE_SERVER = """
import json, sys
from bistable_absorber import UNDAMPED
from bistable_absorber.scene import run_scene
for line in sys.stdin:
    q = json.loads(line)
    p = UNDAMPED.with_(eta_Ns_per_m=q["eta"])
    r = run_scene(q["M"], q["V"], q["material"], eta_Ns_per_m=q["eta"], rtol=q["rtol"], params=p)
    print(json.dumps([r.ke_mid_max_J, r.wall_s, r.stats["n_accepted"], r.stats["nfev"]]),
          flush=True)
"""


class BaselineCore:
    """Another checkout's core (DIR/fmu_src), run in a child process kept for the session."""

    def __init__(self, checkout):
        import os
        import subprocess
        import sys
        src = Path(checkout) / "fmu_src" / "bistable_absorber"
        if not src.is_dir():
            raise ValueError(f"--baseline {checkout!r} is invalid: no fmu_src/bistable_absorber "
                             "there (give a checkout, e.g. `git worktree add DIR 50df1de`)")
        env = dict(os.environ, PYTHONPATH=str(Path(checkout).resolve() / "fmu_src"))
        self.label = f"core DOP853 (numba), baseline {Path(checkout).name}"
        self._proc = subprocess.Popen([sys.executable, "-c", _BASELINE_SERVER], env=env,
                                      cwd=str(checkout), stdin=subprocess.PIPE,
                                      stdout=subprocess.PIPE, text=True)

    def __call__(self, M, V, eta, p, material, rtol):
        self._proc.stdin.write(json.dumps({"M": M, "V": V, "eta": eta, "material": material,
                                           "rtol": rtol}) + "\n")
        self._proc.stdin.flush()
        line = self._proc.stdout.readline()
        if not line:
            raise RuntimeError("the baseline core's process ended")
        return tuple(json.loads(line))

    def close(self):
        self._proc.stdin.close()
        self._proc.wait(timeout=30)
