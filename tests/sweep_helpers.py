"""What the sweep tests share: easy cells, fast settings, the sweep commands without the rest of
the CLI, and process-group helpers for the fault tests."""
import argparse
import os
import sys
import time

import pytest

from harness import sweep

# easy cells: low velocity, far from the rough region; converge to ~1e-8 by rtol 1e-8
EASY_M = (-1.0, -0.875)
EASY_V = (-1.0, -0.875)
COARSE = (1e-7, 1e-8)
FAST_ARGS = ["--backend", "core", "--rtols", "1e-7,1e-8", "--ensemble", "0", "--no-progress"]
linux_only = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")


def cli_main(argv):
    """`python -m harness ARGV` for the sweep commands only (as harness.cli runs them), so that
    these tests do not depend on the other command modules."""
    ap = argparse.ArgumentParser(prog="python -m harness")
    sweep.register(ap.add_subparsers(dest="command", required=True))
    args = ap.parse_args(argv)
    try:
        return args.func(args)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


def group_members(pgid: int) -> list[int]:
    """Live processes of a process group (zombies are dead: they only wait to be reaped)."""
    pids = []
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                with open(f"/proc/{d}/stat") as fh:
                    stat = fh.read()
            except OSError:
                continue
            state, _ppid, pgrp = stat[stat.rindex(")") + 2:].split()[:3]
            if int(pgrp) == pgid and state != "Z":
                pids.append(int(d))
    return pids


def n_rows(path) -> int:
    """Data rows of a CSV file (0 if it does not exist)."""
    return max(0, len(path.read_text().splitlines()) - 1) if path.exists() else 0


def wait_for(cond, timeout_s, step_s=0.02):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(step_s)
    return cond()


#: The sweep command with a slow pair (PAIR_DELAY_S seconds; with PAIR_MARKS, each pair call
#: leaves a file named by its pid there), written to a file and run as a script by the fault
#: and Dask tests.
SLOW_SWEEP = '''
"""The sweep command with a slow pair. Spawned workers run this file's top level too (as
__mp_main__), so the patch reaches them; each pair call leaves a file named by its pid."""
import os, sys, time
from harness.sweep import cell

_pair = cell.pair

def slow_pair(*args):
    mark = os.environ.get("PAIR_MARKS")
    if mark:
        open(os.path.join(mark, str(os.getpid())), "w").close()
    time.sleep(float(os.environ.get("PAIR_DELAY_S", "0")))
    return _pair(*args)

cell.pair = slow_pair

if __name__ == "__main__":
    import argparse
    from harness import sweep
    ap = argparse.ArgumentParser()
    sweep.register(ap.add_subparsers(dest="command", required=True))
    args = ap.parse_args(sys.argv[1:])
    try:
        sys.exit(args.func(args))
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        sys.exit(2)
'''
