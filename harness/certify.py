"""Certifying a KE ratio: converged in the tolerance, sensitive only by evidence, and its local
distribution over a stated input uncertainty. One owner for the rules that `point`, the sweep
and the paper table apply.

A *run* is any ``run(m_scale, v_scale, rtol) -> dict`` with a ``"ke_ratio"`` key: both materials
at M = m_scale M_cell, V = v_scale V_cell, at tolerance rtol (see ``harness.backends.point``).
Every rule below certifies the value under one key of that dict, ``"ke_ratio"`` unless told
otherwise (``key=``): the design search certifies ``"ke_mid_fraction"``, max_t KE_{N/2} of the
bistable chain over the impactor's KE, by the same rules.

The rules (docs/numerics.md, "Certifying a value"):

ladder       rtol climbs a ladder (default 1e-11 .. 1e-16, the core's precision floor) until
             two successive values agree: |r_k - r_{k-1}| / |r_k| <= target. That difference
             is the value's *convergence* estimate; ``rtol`` is the tolerance it needed.
ensemble     V scaled by 1 + k step (k = -K..K, step 1e-9): physically identical impacts. Their
             relative spread (max - min) / |mean|. A spread above the target is only believed
             when it is a property of the impacts: the same impacts, measured again one decade
             tighter, must show it within a factor 2. A spread that shrinks (or grows) by more
             is each member's own integration error: the ladder climbs on.
             The ensemble is run only as far as the verdict needs (``settle``): the nearest
             member (k = 1) first. Where it and the value agree to SETTLE * target, those two
             are the ensemble (a spread 100x below the target is no evidence of sensitivity).
             Where they already differ by more than the target, that pair alone is measured
             again one decade tighter, and where it shows its spread again the whole ensemble
             is run once, there (the spread reported); where it does not, the whole ensemble
             at both tolerances, as with ``settle=None`` (the whole ensemble everywhere).
verdict      "converged"   the value converged and its ensemble spread is <= target;
             "sensitive"   the value converged, and its spread is > target and
                           tolerance-independent: a single value is one sample (use the local
                           distribution);
             "chaotic"     the value does not converge down to the floor, and its spread is
                           tolerance-independent: the ensemble, not the value, is the result;
             "unresolved"  not converged at the end of the ladder, and no tolerance-independent
                           spread explains it (tighter than the floor would be needed);
local        M and V sampled independently and uniformly within +-uncertainty (relative),
             each sample converged on its own ladder: median, p10, p90, min, max, n.
"""
from __future__ import annotations

import dataclasses
import math
import zlib
from typing import Callable

import numpy as np

#: The tolerance ladder, loosest first, down to the core's precision floor
#: (bistable_absorber.simulation.RTOL_FLOOR; measured by `python -m harness precision-floor`).
DEFAULT_LADDER = (1e-11, 1e-12, 1e-13, 1e-14, 1e-15, 1e-16)
DEFAULT_TARGET = 1e-3
DEFAULT_ENSEMBLE = 3           # k = -3..3: 7 impacts
DEFAULT_ENSEMBLE_STEP = 1e-9   # V scaled by 1 + k * step
#: A spread is tolerance-independent when one decade tighter moves it by less than this factor.
STABLE_FACTOR = 2.0
#: The ensemble's nearest member settles it where it and the value agree to SETTLE * target:
#: then the other members are not run. Measured on both default sweeps: every verdict, value and
#: tolerance the same as with the whole ensemble (docs/numerics.md, "Certifying a value").
SETTLE = 1e-2
DEFAULT_SAMPLES = 32
VERDICTS = ("converged", "sensitive", "chaotic", "unresolved")

Run = Callable[[float, float, float], dict]


def relative(a: float, b: float) -> float:
    """|a - b| / |a| (inf where a is 0 and b is not, nan where either is nan)."""
    if not (math.isfinite(a) and math.isfinite(b)):
        return float("nan")
    if a == b:
        return 0.0
    return abs(a - b) / abs(a) if a != 0 else float("inf")


def spread(values) -> float:
    """(max - min) / |mean| of the values (nan for fewer than two, or any non-finite)."""
    v = np.asarray(values, dtype=float)
    if v.size < 2 or not np.all(np.isfinite(v)):
        return float("nan")
    mean = float(v.mean())
    return float((v.max() - v.min()) / abs(mean)) if mean != 0 else float("inf")


# ---------------------------------------------------------------------------------------------
# the ladder
# ---------------------------------------------------------------------------------------------
@dataclasses.dataclass
class Ladder:
    """The rungs climbed so far: rtols[k] gave results[k]."""

    target: float
    rtols: list = dataclasses.field(default_factory=list)
    results: list = dataclasses.field(default_factory=list)
    key: str = "ke_ratio"   # the value certified: results[k][key]

    def add(self, rtol: float, result: dict) -> None:
        self.rtols.append(float(rtol))
        self.results.append(result)

    @property
    def values(self) -> list[float]:
        return [float(r[self.key]) for r in self.results]

    @property
    def value(self) -> float:
        return self.values[-1]

    @property
    def rtol(self) -> float:
        return self.rtols[-1]

    @property
    def convergence(self) -> float:
        """Relative change over the last rung (nan with one rung)."""
        v = self.values
        return relative(v[-1], v[-2]) if len(v) >= 2 else float("nan")

    @property
    def converged(self) -> bool:
        c = self.convergence
        return math.isfinite(c) and c <= self.target


def climb(run_at: Callable[[float], dict], rtols, target: float = DEFAULT_TARGET,
          ladder: Ladder | None = None, key: str = "ke_ratio") -> Ladder:
    """Run rtols in order until two successive values agree to target (or the rtols end)."""
    ladder = ladder or Ladder(target, key=key)
    for rtol in rtols:
        ladder.add(rtol, run_at(rtol))
        if ladder.converged:
            break
    return ladder


# ---------------------------------------------------------------------------------------------
# the verdict
# ---------------------------------------------------------------------------------------------
@dataclasses.dataclass
class Certificate:
    """A KE ratio with its evidence: the ladder, the ensembles and the verdict."""

    ladder: Ladder
    verdict: str
    evidence: str
    members: list = dataclasses.field(default_factory=list)   # the ensemble reported: its values
    spreads: list = dataclasses.field(default_factory=list)   # (rtol, spread) compared, in order

    @property
    def robustness(self) -> float:
        """The spread of the ensemble reported (members)."""
        return spread(self.members) if self.members else float("nan")

    @property
    def sensitive(self) -> bool:
        return self.verdict in ("sensitive", "chaotic")


class _Ensemble:
    """The ensemble at one tolerance: the centre (k = 0, the ladder's value there) and the
    members V (1 + k step) run so far, each run once."""

    def __init__(self, run: Run, rtol: float, centre: float, half_width: int, step: float,
                 key: str):
        self.run, self.rtol, self.step, self.key = run, rtol, step, key
        self.ks = [k for k in range(-half_width, half_width + 1) if k]
        self.value = {0: centre}

    def measure(self, ks) -> float:
        """Run the members ks not run yet; the spread of the centre and ks."""
        for k in ks:
            if k not in self.value:
                self.value[k] = float(self.run(1.0, 1.0 + k * self.step, self.rtol)[self.key])
        return spread([self.value[0]] + [self.value[k] for k in ks])

    def whole(self) -> list[float]:
        """Every member (the ones not run yet now), as [centre, k = -K..K without 0]."""
        self.measure(self.ks)
        return [self.value[0]] + [self.value[k] for k in self.ks]


def _stable(previous: float, current: float) -> bool:
    if not (math.isfinite(previous) and math.isfinite(current)) or previous <= 0:
        return False
    return 1.0 / STABLE_FACTOR <= current / previous <= STABLE_FACTOR


def _fmt_spreads(spreads) -> str:
    return ", ".join(f"{s:.2g} at rtol {r:g}" for r, s in spreads)


def certify(run: Run, rtols=DEFAULT_LADDER, target: float = DEFAULT_TARGET,
            ensemble: int = DEFAULT_ENSEMBLE, ensemble_step: float = DEFAULT_ENSEMBLE_STEP,
            settle: float | None = SETTLE, key: str = "ke_ratio") -> Certificate:
    """Climb the ladder, then judge the ensemble spread as the module docstring says
    (``settle``: SETTLE, or None for the whole ensemble at every tolerance; ``key``: the value
    certified)."""
    rtols = [float(r) for r in rtols]
    settle_below = None if settle is None else settle * target
    ladder = climb(lambda r: run(1.0, 1.0, r), rtols, target, key=key)
    where = len(ladder.rtols)           # rungs of `rtols` used so far
    spreads: list = []                  # the spreads compared, (rtol, spread)
    members: list = []                  # the whole ensemble (or the settled pair) reported
    physical, by_pair = False, False    # by_pair: the last two spreads are the pair's
    if ensemble > 0:
        settling = settle_below is not None and ensemble > 1

        def at(i):
            return _Ensemble(run, ladder.rtols[i], ladder.values[i], ensemble, ensemble_step,
                             key)

        def look(ens):
            """The nearest member first where settling; the pair where it settles."""
            p = ens.measure([1]) if settling else math.nan
            return p, (math.isfinite(p) and p < settle_below)

        ens = at(-1)
        deferred = None   # the first rung, where the pair alone already differed by > target

        def run_deferred():
            """The whole ensemble at the deferred rung after all, as without the shortcut."""
            nonlocal members
            members = deferred.whole()
            spreads[-1] = (deferred.rtol, spread(members))

        while True:
            if deferred is not None:
                # the pair again, one decade tighter: where it shows the same spread, that is a
                # property of the two impacts, and the whole ensemble is run here only
                q = ens.measure([1])
                if q > target and _stable(spreads[-1][1], q):
                    spreads.append((ens.rtol, q))
                    members = ens.whole()
                    physical, by_pair = True, True
                    break
                run_deferred()                    # not shown again
                deferred = None
            p, settled = look(ens)
            if settled:
                members = [ens.value[0], ens.value[1]]
                spreads.append((ens.rtol, p))
                break                                   # a spread far below the target
            if math.isfinite(p) and p > target and not spreads and where < len(rtols):
                deferred = ens                          # the pair alone is above the target
                spreads.append((ens.rtol, p))
            else:
                members = ens.whole()
                spreads.append((ens.rtol, spread(members)))
                s = spreads[-1][1]
                if math.isfinite(s) and s <= target:
                    break                               # nothing to explain
                if len(spreads) >= 2 and _stable(spreads[-2][1], s):
                    physical = True
                    break                               # tolerance-independent: physical
                if where >= len(rtols):                 # at the floor: no tighter rung, so
                    if len(spreads) == 1 and len(ladder.rtols) >= 2:   # compare one rung looser
                        looser = at(-2)
                        p, settled = look(looser)
                        spreads.insert(0, (looser.rtol, p if settled else spread(looser.whole())))
                        physical = _stable(spreads[0][1], s)
                    break
            ladder.add(rtols[where], run(1.0, 1.0, rtols[where]))  # one decade tighter
            where += 1
            if not ladder.converged:                    # the value moved too: keep climbing
                ladder = climb(lambda r: run(1.0, 1.0, r), rtols[where:], target, ladder)
                where = len(ladder.rtols)
                if deferred is not None:                # (the pair is looked at one decade apart)
                    run_deferred()
                    deferred = None
            ens = at(-1)
    return _judge(ladder, spreads, members, target, physical, by_pair)


def _judge(ladder: Ladder, spreads: list, members: list, target: float, physical: bool,
           by_pair: bool) -> Certificate:
    conv = ladder.convergence
    rungs = ", ".join(f"{r:g}" for r in ladder.rtols)
    if not math.isfinite(conv):
        if len(ladder.rtols) < 2:
            why = "one tolerance only (give two or more rtols to estimate convergence)"
        else:
            why = f"the KE ratio is not finite ({ladder.values[-1]!r})"
        return Certificate(ladder, "unresolved", f"convergence not estimated: {why}",
                           members, spreads)
    s = spread(members) if members else float("nan")
    if ladder.converged:
        if not spreads or s <= target:
            return Certificate(ladder, "converged", "", members, spreads)
        if physical:
            return Certificate(ladder, "sensitive",
                               f"sensitive: ensemble spread {s:.2g} > {target:g}, "
                               f"tolerance-independent ({'impacts k = 0, 1: ' if by_pair else ''}"
                               f"{_fmt_spreads(spreads[-2:])}); the value converged to "
                               f"{conv:.2g} at rtol {ladder.rtol:g}",
                               members, spreads)
        return Certificate(ladder, "unresolved",
                           f"unresolved: the value converged to {conv:.2g} at rtol {ladder.rtol:g} "
                           f"but the ensemble spread still changes with the tolerance "
                           f"({_fmt_spreads(spreads)}) at the end of the ladder",
                           members, spreads)
    if physical:
        return Certificate(ladder, "chaotic",
                           f"chaotic: successive tolerances differ by {conv:.2g} down to rtol "
                           f"{ladder.rtol:g}, and the ensemble spread is tolerance-independent "
                           f"({_fmt_spreads(spreads[-2:])}): the ensemble is the result",
                           members, spreads)
    detail = f"; ensemble spread {_fmt_spreads(spreads)}" if spreads else ""
    return Certificate(ladder, "unresolved",
                       f"unresolved: successive tolerances differ by {conv:.2g} at the end of the "
                       f"ladder (rtol {rungs}){detail}", members, spreads)


# ---------------------------------------------------------------------------------------------
# the local distribution
# ---------------------------------------------------------------------------------------------
def sample_seed(*coordinates: float) -> int:
    """A reproducible seed for a cell (the same cell always draws the same samples)."""
    return zlib.crc32(",".join(repr(float(c)) for c in coordinates).encode())


def uniform_scales(uncertainty: float, samples: int, seed: int) -> np.ndarray:
    """(samples, 2) scales (1 + U a, 1 + U b) of M and V, a and b uniform in [-1, 1], drawn
    from numpy's default_rng(seed): the impacts of a local distribution."""
    if not (math.isfinite(uncertainty) and 0 < uncertainty < 1):
        raise ValueError(f"uncertainty = {uncertainty!r} is invalid: give a relative "
                         "uncertainty in (0, 1), e.g. 0.01 for +-1 %")
    if int(samples) != samples or samples < 2:
        raise ValueError(f"samples = {samples!r} is invalid: give an integer >= 2")
    rng = np.random.default_rng(seed)
    return 1.0 + uncertainty * rng.uniform(-1.0, 1.0, size=(int(samples), 2))


def local_distribution(run: Run, uncertainty: float, samples: int = DEFAULT_SAMPLES,
                       rtols=DEFAULT_LADDER, target: float = DEFAULT_TARGET, seed: int = 0,
                       progress=None, key: str = "ke_ratio", scales=None) -> dict:
    """The value under ``key`` (default the KE ratio) over M (1 + U a), V (1 + U b), a and b
    uniform in [-1, 1] (uniform_scales), or over the given ``scales`` ((n, 2) factors of M
    and V: another distribution's sample; ``uncertainty`` then only labels it), each sample on
    its own ladder. Returns uncertainty, n, median, p10, p90, min, max, n_converged,
    max_convergence, values (in the samples' order)."""
    if scales is None:
        scales = uniform_scales(uncertainty, samples, seed)
    values, n_conv, worst = [], 0, 0.0
    for m_scale, v_scale in scales:
        lad = climb(lambda r, a=m_scale, b=v_scale: run(float(a), float(b), r), rtols, target,
                    key=key)
        values.append(lad.value)
        n_conv += lad.converged
        if math.isfinite(lad.convergence):
            worst = max(worst, lad.convergence)
        if progress is not None:
            progress()
    return summarize_samples(values, uncertainty) | {"n_converged": n_conv,
                                                     "max_convergence": worst}


def summarize_samples(values, uncertainty: float | None = None) -> dict:
    """median, p10, p90, min, max and n of the finite values (numpy's linear percentiles)."""
    v = np.asarray([x for x in values if math.isfinite(x)], dtype=float)
    out = {"uncertainty": uncertainty, "n": int(v.size), "n_nonfinite": len(values) - int(v.size)}
    if v.size:
        out.update(median=float(np.median(v)), p10=float(np.percentile(v, 10)),
                   p90=float(np.percentile(v, 90)), min=float(v.min()), max=float(v.max()))
    else:
        out.update(median=float("nan"), p10=float("nan"), p90=float("nan"), min=float("nan"),
                   max=float("nan"))
    out["values"] = [float(x) for x in values]
    return out


def percentile_of(value: float, values) -> float:
    """Where value lies in the sample, in percent: (#below + #equal / 2) / n * 100."""
    v = np.asarray([x for x in values if math.isfinite(x)], dtype=float)
    if v.size == 0 or not math.isfinite(value):
        return float("nan")
    return float((np.sum(v < value) + 0.5 * np.sum(v == value)) / v.size * 100.0)
