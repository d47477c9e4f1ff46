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


def wait_for(cond, timeout_s, step_s=0.02):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(step_s)
    return cond()
