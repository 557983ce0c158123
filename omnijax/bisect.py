"""Batched gain search and the Uncertainty Impact Factor (section "Fabrication Considerations").

UIF = max(k_n) / max(k_o) (NOTES 6). ``k_o`` is the robust gain of the controller *designed*
for the original system: the SMC's ``k = kappa_o k_base`` with the sweep's designed scale
kappa_o (1 unless set). The "original behaviour" is the nominal plant flown at k_o (the
``baseline``). A perturbed draw passes at kappa when it is stable, settles no later than the
baseline plus a tolerance, and its RMS and peak errors exceed the baseline's by no more than
stated floors (``PassCriterion``). kappa*_n is the smallest kappa >= kappa_o that passes,
found per draw by a bracket scan and then bisection steps (several probes per round where a call
has lanes to spare), or a safeguarded root finder where a signed margin is given (``search``),
all draws advancing together (one vmapped rollout per round). UIF = kappa*_n / kappa_o >= 1; the
nominal cell is 1 by definition.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields, replace

import numpy as np
import pandas as pd

from . import defaults as D, metrics, perturbations, runner, stats

# Relative tolerances: result column <= baseline column + tolerance.
RELATIVE = dict(settle_tol="settling_time", rms_pos_tol="rms_pos", max_pos_tol="max_pos",
                rms_att_tol_deg="rms_att_deg", max_att_tol_deg="max_att_deg")
# Optional absolute bounds: result column <= bound.
ABSOLUTE = dict(max_chatter_omega="chatter_omega", max_chatter_beta="chatter_beta",
                max_sat_omega_frac="sat_omega_frac", max_sat_angle_frac="sat_angle_frac")
BASELINE_COLUMNS = tuple(RELATIVE.values())
READINGS = ("scalar", "vector")
MAX_PROBES = 16  # probes per draw and round at most (a nearly empty call: 16 points shrink a bracket 16-fold)
K_BASE = np.array([1.0, 1.0, 1.0, 2.0, 2.0, 2.0])  # the SMC's default k (control.smc), for tests without a cell
_RENAMED = dict(rms_pos="rms_pos_tol", rms_att_deg="rms_att_tol_deg", settle_by="settle_tol",
                max_pos="max_pos_tol", max_att_deg="max_att_tol_deg")


@dataclass(frozen=True)
class PassCriterion:
    """"Closely matches the original behaviour in stability, settling time and tracking error":
    status ok, and each relative quantity at most the baseline's plus its tolerance (None: not
    checked). Defaults: +1 s settling (two time constants of the position sliding surface,
    lambda = 2 1/s), +1 cm RMS and peak position error (1 % of maneuver 3's 1 m amplitude),
    +0.5 deg RMS and peak attitude error (2.5 % of its 20 deg); they equal the settling band
    (criteria.settle_pos, settle_att_deg), so a draw that settles before the evaluation window
    meets the error floors. The absolute chattering and saturation bounds are off by default."""

    settle_tol: float | None = D.PASS["settle_tol"]  # s, settling_time <= baseline + this
    rms_pos_tol: float | None = D.PASS["rms_pos_tol"]  # m, over the evaluation window
    max_pos_tol: float | None = D.PASS["max_pos_tol"]  # m
    rms_att_tol_deg: float | None = D.PASS["rms_att_tol_deg"]  # deg
    max_att_tol_deg: float | None = D.PASS["max_att_tol_deg"]  # deg
    max_chatter_omega: float | None = D.PASS["max_chatter_omega"]  # rad/s per s (total variation), absolute
    max_chatter_beta: float | None = D.PASS["max_chatter_beta"]  # deg per s, absolute
    max_sat_omega_frac: float | None = D.PASS["max_sat_omega_frac"]  # absolute
    max_sat_angle_frac: float | None = D.PASS["max_sat_angle_frac"]  # absolute

    @classmethod
    def from_dict(cls, d: dict | None) -> PassCriterion:
        d = dict(d or {})
        allowed = [f.name for f in fields(cls)]
        for k in d:
            if k in _RENAMED:
                raise ValueError(f"pass.{k}: replaced by {_RENAMED[k]} (a tolerance over the baseline: the nominal "
                                 f"plant flown at the designed gain kappa_o)")
        unknown = set(d) - set(allowed)
        if unknown:
            raise ValueError(f"pass: unknown key(s) {sorted(unknown)}; expected some of {allowed}")
        for k, v in d.items():
            if v is not None and (isinstance(v, bool) or not isinstance(v, (int, float)) or not v >= 0
                                  or not math.isfinite(v)):
                raise ValueError(f"pass.{k}: expected a non-negative number or null, got {v!r}")
        return cls(**{k: None if v is None else float(v) for k, v in d.items()})

    def scaled(self, factor: float) -> PassCriterion:
        """The same criterion with every relative tolerance times ``factor`` (criterion sensitivity)."""
        return replace(self, **{k: None if getattr(self, k) is None else getattr(self, k) * factor
                                for k in RELATIVE})

    def passes(self, res: dict, base: dict) -> np.ndarray:
        """Pass flags (n,) of results ``res`` against the baseline ``base`` (arrays broadcastable
        to (n,)); a NaN metric (failed draw, or failed baseline) never passes."""
        ok = np.asarray(res["status"]) == 0
        for field, col in RELATIVE.items():
            tol = getattr(self, field)
            if tol is not None:
                ok &= np.asarray(res[col], float) <= np.asarray(base[col], float) + tol
        for field, col in ABSOLUTE.items():
            lim = getattr(self, field)
            if lim is not None:
                ok &= np.asarray(res[col], float) <= lim
        return ok

    def margin(self, res: dict, base: dict) -> np.ndarray:
        """The signed margin (n,): the smallest, over the checked columns, of (bound - value) / scale,
        bound = baseline + tolerance (or the absolute bound), scale = the tolerance (the bound; 1 in
        the column's unit where it is 0): the fraction of its tolerance a draw has left (1: the
        baseline's own value, 0: at the tolerance). -inf for a draw not ok or a NaN metric, +inf if
        nothing is checked. ``margin >= 0`` exactly where ``passes``: the sign is the comparison's."""
        out = np.where(np.asarray(res["status"]) == 0, np.inf, -np.inf)
        checks = [(col, np.asarray(base[col], float) + getattr(self, f), getattr(self, f))
                  for f, col in RELATIVE.items() if getattr(self, f) is not None]
        checks += [(col, np.float64(getattr(self, f)), getattr(self, f))
                    for f, col in ABSOLUTE.items() if getattr(self, f) is not None]
        for col, bound, scale in checks:
            v = np.asarray(res[col], float)
            with np.errstate(invalid="ignore", over="ignore"):
                d = np.abs((bound - v) / (scale if scale > 0 else 1.0))
                ok = v <= bound
            # the comparison decides the sign; its size is the distance (0 for inf <= inf,
            # at least the smallest normal number where an underflow would hide a failure)
            out = np.fmin(out, np.where(ok, np.nan_to_num(d, nan=0.0),
                                        np.where(np.isnan(d), -np.inf, -np.maximum(d, np.finfo(float).tiny))))
        return out

    def bounds(self, base: dict) -> np.ndarray:
        """(len(metrics.DECIDABLE),) upper bounds that a passing draw stays within: a draw whose
        lower bound on one of them is already past it (``rollout``) has failed this criterion, and
        may stop. inf where a column is not checked; NaN where the baseline failed (never stops)."""
        out = np.full(len(metrics.DECIDABLE), np.inf)
        for field, col in RELATIVE.items():
            if getattr(self, field) is not None:
                out[metrics.DECIDABLE.index(col)] = float(np.asarray(base[col], float).reshape(-1)[0]) + getattr(
                    self, field)
        for field, col in ABSOLUTE.items():
            if getattr(self, field) is not None:
                out[metrics.DECIDABLE.index(col)] = getattr(self, field)
        return out

    def as_dict(self):
        return asdict(self)


def require_robust_gain(controller: str) -> None:
    """The UIF is a ratio of robust gains: refuse a controller that declares none (``ROBUST_GAIN``)."""
    from . import control

    if control.robust_gain(controller) is None:
        raise ValueError(f"controller {controller!r} has no robust gain (the PID-based controller's gains are "
                         "not a sliding-mode switching gain), so kappa* and the UIF are undefined for it; use "
                         "controller 'smc', or mode: simulate to fly it")


def kappa_array(kappa, reading: str):
    """The runner's kappa for a per-draw scale: (n,) in the scalar reading, (n, 2) =
    [translational, rotational] in the vector reading (here both equal)."""
    kappa = np.asarray(kappa, float)
    return np.stack([kappa, kappa], axis=-1) if reading == "vector" else kappa


def baseline(sim, cell, seed, kappa_o=D.BISECT["kappa_o"], reading=D.BISECT["reading"], chunk=1024,
             devices=None) -> dict:
    """The original behaviour: the nominal plant (every perturbation off) flown at kappa_o.
    The nominal plant draws nothing at random, so one run serves every draw: {column: (1,)}."""
    nominal = cell._replace(pert=perturbations.build([], cell.nominal.m.dtype))
    return runner.run_draws(sim, nominal, seed, np.arange(1), kappa=kappa_array([kappa_o], reading), chunk=chunk,
                            devices=devices)


def run_packed(sim, cell, seed, entries, chunk=1024, devices=None) -> list[dict]:
    """One runner call for several (draws, kappa[, bounds]) batches, concatenated and padded to a
    whole number of ``chunk`` draws, so that every call of a cell has one compiled shape (a new
    batch shape costs a compilation); returns the results of each batch. ``bounds`` (m, C) or
    None (inf): the runner's early-stopping bounds (only where failed rows are not reported).

    A (draw, kappa) pair asked for by several batches (the criterion-sensitivity searches share
    their brackets with the main search until the criteria disagree) is flown once, with the
    loosest of its bounds: a flight stopped on that bound has failed every batch's criterion, and
    one not stopped is the whole flight, so every batch reads the pass flags it would have read."""
    C = len(metrics.DECIDABLE)
    sizes = [len(e[0]) for e in entries]
    idx = np.concatenate([np.asarray(e[0]) for e in entries])
    kap = np.concatenate([np.asarray(e[1], float) for e in entries])
    bnd = np.concatenate([np.full((len(e[0]), C), np.inf) if len(e) < 3 or e[2] is None else
                          np.broadcast_to(np.asarray(e[2], float), (len(e[0]), C)) for e in entries])
    pairs = np.column_stack([idx.astype(float), kap.reshape(len(idx), -1)])
    _, first, where = np.unique(pairs, axis=0, return_index=True, return_inverse=True)
    where = where.reshape(-1)
    loosest = np.full((len(first), C), -np.inf)
    np.maximum.at(loosest, where, np.where(np.isnan(bnd), np.inf, bnd))  # NaN (never stop) as inf
    idx, kap, bnd = idx[first], kap[first], loosest
    n = len(idx)
    pad = max(chunk, -(-n // chunk) * chunk) - n
    if pad:
        idx = np.concatenate([idx, np.repeat(idx[-1:], pad)])
        kap = np.concatenate([kap, np.repeat(kap[-1:], pad, axis=0)])
        bnd = np.concatenate([bnd, np.full((pad, C), runner.STOP)])  # padding rows stop at once
    res = runner.run_draws(sim, cell, seed, idx, kappa=kap, chunk=chunk, devices=devices, bounds=bnd)
    res = {k: np.asarray(v)[:n][where] for k, v in res.items()}  # back to every batch's rows
    bounds = np.cumsum([0] + sizes)
    return [{k: v[a:b] for k, v in res.items()} for a, b in zip(bounds[:-1], bounds[1:])]


def _expand(res: dict | None, sel, n: int, like: dict | None = None) -> dict:
    """Rows ``res`` of the draws ``sel`` placed among n rows; the others empty (NaN, status -1)."""
    src = like if res is None else res
    out = {}
    for k, v in src.items():
        v = np.asarray(v)
        fill = -1 if v.dtype.kind in "iu" else False if v.dtype.kind == "b" else np.nan
        full = np.full((n,) + v.shape[1:], fill, dtype=v.dtype if v.dtype.kind in "iubf" else object)
        if res is not None:
            full[sel] = v
        out[k] = full
    return out


class _Search:
    """One bracket-and-root search over the draws ``idx`` (indices into the cell's draws): the
    bracket [lo fails, hi passes] in log kappa, the margins at its ends (NaN: unknown), and the
    width ``width`` (log of the resolution) below which a draw's search is done."""

    def __init__(self, idx, crit, lift, scans, grid, keep, width):
        self.idx, self.crit, self.lift, self.width = idx, crit, lift, width
        passed = np.stack([p for p, _, _ in scans])  # (points, m)
        margin = np.stack([mg for _, mg, _ in scans])
        m = len(idx)
        self.any_pass = passed.any(axis=0)
        first = np.where(self.any_pass, passed.argmax(axis=0), len(grid) - 1)
        below = np.maximum(first - 1, 0)
        self.at_lo = passed[0]
        self.lo, self.hi = np.log(grid[below]), np.log(grid[first])
        self.m_lo, self.m_hi = margin[below, np.arange(m)], margin[first, np.arange(m)]
        self.best = None if not keep or scans[0][2] is None else {
            k: np.stack([r[k] for _, _, r in scans])[first, np.arange(m)] for k in scans[0][2]}
        self.rounds = np.zeros(m, int)
        w0 = math.log(grid[1] / grid[0])
        self.k1 = 0.2 / w0
        self.n_max = math.ceil(math.log2(w0 / width) - 1e-9) + 1  # ITP's budget: bisection's steps, plus n0 = 1
        self.k0 = grid[0]

    @property
    def active(self):
        return self.any_pass & ~self.at_lo & (self.hi - self.lo > self.width * (1 + 1e-9))

    def probes(self, sel, q: int) -> np.ndarray:
        """(len(sel), q) log-kappa probes of one round for the draws ``sel``: the ITP point (Oliveira
        and Takahashi 2020, k1 = 0.2 / initial width, k2 = 2, n0 = 1) of the margin in log kappa,
        and q - 1 points evenly inside the bracket. ITP is regula falsi, truncated towards the
        midpoint and projected within r of it, so no round leaves more than half the bracket plus
        r, and it needs at most one round more than bisection; then kept 0.9 ``width`` inside the
        bracket (Dekker's least step: a root that close to an end closes it next round); where an
        end's margin is unknown or infinite (a failed flight) it is the midpoint, a bisection step."""
        lo, hi, m_lo, m_hi = (a[sel][:, None] for a in (self.lo, self.hi, self.m_lo, self.m_hi))
        j = self.rounds[sel][:, None]
        half = 0.5 * (lo + hi)
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            falsi = (m_hi * lo - m_lo * hi) / (m_hi - m_lo)
            ok = np.isfinite(falsi) & (m_lo < 0) & (m_hi >= 0)
            falsi = np.where(ok, falsi, half)
            sigma = np.sign(half - falsi)
            delta = self.k1 * (hi - lo) ** 2
            x_t = np.where(delta <= np.abs(half - falsi), falsi + sigma * delta, half)
            r = np.maximum(0.5 * self.width * 2.0 ** (self.n_max - j) - 0.5 * (hi - lo), 0.0)
            x = np.where(np.abs(x_t - half) <= r, x_t, half - sigma * r)
        step = np.minimum(0.9 * self.width, 0.5 * (hi - lo))  # Dekker's least step: a root that close
        x = np.clip(x, lo + step, hi - step)  # to an end closes the bracket next round
        return np.concatenate([x, lo + (hi - lo) * np.arange(1, q) / q], axis=1)

    def update(self, sel, probes, passed, margin, res):
        """The bracket of draws ``sel`` after a round at ``probes`` (len(sel), q) with their pass
        flags and margins: [the last failing point, the first passing point] of lo, the probes and
        hi; ``res`` (q rows dicts, or None) gives the rows at the new hi."""
        order = np.argsort(probes, axis=1)
        probes, passed, margin = (np.take_along_axis(a, order, axis=1) for a in (probes, passed, margin))
        first = np.where(passed.any(axis=1), passed.argmax(axis=1), probes.shape[1])  # q: none passed
        rows = np.arange(len(sel))
        below = first - 1
        lo_new = np.where(below >= 0, probes[rows, np.maximum(below, 0)], self.lo[sel])
        m_lo = np.where(below >= 0, margin[rows, np.maximum(below, 0)], self.m_lo[sel])
        got = first < probes.shape[1]
        self.hi[sel] = np.where(got, probes[rows, np.minimum(first, probes.shape[1] - 1)], self.hi[sel])
        self.m_hi[sel] = np.where(got, margin[rows, np.minimum(first, probes.shape[1] - 1)], self.m_hi[sel])
        self.lo[sel], self.m_lo[sel] = lo_new, m_lo
        self.rounds[sel] += 1
        if self.best is not None and res is not None:
            col = order[rows, np.minimum(first, probes.shape[1] - 1)]  # the probe that became hi
            for k, v in self.best.items():
                at = np.stack([np.asarray(r[k]) for r in res], axis=1)[rows, col]
                v[sel] = np.where(got.reshape((-1,) + (1,) * (v.ndim - 1)), at, v[sel])

    @property
    def kappa_star(self):
        return np.where(self.at_lo, self.k0, np.where(self.any_pass, np.exp(self.hi), np.nan))


def search(sim, cell, seed, draws, criterion: PassCriterion, base: dict | None = None, kappa_o=D.BISECT["kappa_o"],
           kappa_hi=D.BISECT["kappa_hi"], iterations=D.BISECT["iterations"], scan_points=D.BISECT["scan_points"],
           reading=D.BISECT["reading"], extra: dict | None = None, chunk=1024, devices=None,
           passes=None, margins=None, early_stop=True) -> dict:
    """kappa*_n per draw (the smallest kappa >= kappa_o that passes) and the UIF, with metrics at kappa*.

    Bracket first: every draw is run on ``scan_points`` geometric points from kappa_o to kappa_hi
    (ends included). A draw passing at kappa_o gets kappa_o (UIF 1); one passing at none of them
    is unreachable (NaN), never a made-up number; otherwise its bracket is [last failing point,
    first passing point]. The scan matters because the pass region is not monotone: with
    actuator lags a high gain destabilises the loop, so kappa_hi alone would call a reachable draw
    unreachable. Then the bracket [lo fails, hi passes] is narrowed to a factor ``resolution`` =
    (first scan ratio)^(1 / 2^iterations), the width ``iterations`` bisection steps reach, by
    ``_Search.probes``: ITP, a safeguarded root finder in log kappa, on the margins that ``margins``
    gives (at most ``iterations`` + 1 rounds), bisection steps where there are none (flown probes:
    ``evaluate``); more probes per draw where a call has lanes to spare (``runner.free_lanes``);
    kappa* = hi, within a factor ``resolution`` of a pass/fail threshold. Only draws with an open
    bracket are flown in a round, every search of the call in one runner call (``run_packed``).

    ``reading='vector'``: the paper's k is a vector; the translational and rotational scales are
    searched separately, each with the other at kappa_o, and together, and the draw keeps the
    passing direction of least max(k_n): UIF = max(k_n) / max(k_o), kappa_star = max(k_n) /
    max(k_base). ``extra = {name: (criterion, m)}`` repeats the (scalar) search with another
    criterion on the first m draws, reusing the scan: columns kappa_star_<name>, unreachable_<name>.
    ``base`` is the baseline (``baseline``); ``margins(kappa, draws, criterion)`` (signed margins) or
    ``passes(kappa, draws, criterion)`` (pass flags alone: every round a bisection step) may replace
    the rollout (tests with a known threshold; kappa is (n,) or (n, 2)). ``early_stop``: a probe's draw
    stops once it has failed the criterion (``rollout``), and a draw is not flown at the scan points
    after its first passing one; False: every draw flies every probe whole (the same results)."""
    if not (0 < kappa_o < kappa_hi and math.isfinite(kappa_hi)):
        raise ValueError(f"bisect: need 0 < kappa_o < kappa_hi, got kappa_o={kappa_o}, kappa_hi={kappa_hi}")
    for name, v, least in (("iterations", iterations, 1), ("scan_points", scan_points, 2)):
        if isinstance(v, bool) or int(v) != v or v < least:
            raise ValueError(f"bisect.{name} must be an integer >= {least}, got {v!r}")
    if reading not in READINGS:
        raise ValueError(f"bisect.reading: expected one of {list(READINGS)}, got {reading!r}")
    hooked = passes is not None or margins is not None  # no rollout: tests with a known threshold
    if not hooked and base is None:
        raise ValueError("bisect.search needs the baseline (bisect.baseline) for the relative criterion")
    draws = np.asarray(draws)
    n = len(draws)
    grid = np.geomspace(kappa_o, kappa_hi, int(scan_points))
    resolution = (grid[1] / grid[0]) ** (1.0 / 2 ** int(iterations))
    width = math.log(resolution)

    free = runner.free_lanes(chunk, devices)

    def per_draw(lanes: int) -> int:
        """Probes per draw that fill the lanes a call of ``lanes`` draws flies anyway (``runner.free_lanes``)."""
        return max(1, min(MAX_PROBES, free // lanes))

    def evaluate(jobs):
        """jobs: [(idx, kappa, criterion, bounds)] -> [(passed, margin (NaN: unknown), results or
        None)], one runner call for all; ``bounds`` (len(idx), C) or (C,) let a draw stop once it has
        failed (None: inf). A flown probe gives the root finder no margin (docs/searches.md: a failing
        probe that stopped early sits just past the bound it crossed, and the settling term jumps by
        the flight's length), so rollouts take bisection steps and early stopping changes no probe."""
        if margins is not None:  # pass flags from the margins' signs
            return [(mg >= 0, mg, None) for mg in (np.asarray(margins(k, draws[i], c), float) for i, k, c, _ in jobs)]
        if passes is not None:
            return [(np.asarray(passes(k, draws[i], c), bool), np.full(len(i), np.nan), None) for i, k, c, _ in jobs]
        results = run_packed(sim, cell, seed, [(draws[i], k, b) for i, k, _, b in jobs], chunk, devices)
        return [(c.passes(r, base), np.full(len(i), np.nan), r) for (i, _, c, _), r in zip(jobs, results)]

    # Early stopping (rollout): a probe's failed rows are only read for their pass flags, except
    # at the scan's last point, whose rows are kept for the draws that pass nowhere (unreachable):
    # that point flies the whole flight. The scan's flags are also read with the extra criteria
    # on their first m draws: those draws stop only when the loosest of them has failed.
    stop = early_stop and not hooked
    scan_bounds = np.tile(criterion.bounds(base), (n, 1)) if stop else None
    for crit, m in ((extra or {}).values() if stop else []):
        scan_bounds[:m] = np.maximum(scan_bounds[:m], crit.bounds(base))  # NaN (failed baseline): never stops

    everyone = np.arange(n)
    k_base = K_BASE if cell is None else np.asarray(cell.gains.k, float).reshape(-1)
    kt, kr = float(np.max(k_base[:3])), float(np.max(k_base[3:]))
    if reading == "scalar":
        lifts = {"scalar": lambda s: s}
    else:
        # ties go to the first: raise one gain group rather than both
        lifts = {"t": lambda s: np.stack([s, np.full_like(s, kappa_o)], axis=-1),
                 "r": lambda s: np.stack([np.full_like(s, kappa_o), s], axis=-1),
                 "scalar": lambda s: np.stack([s, s], axis=-1)}
    scans = {name: [] for name in lifts}
    # Only a draw's first passing point of the scan is read (its bracket, and its rows at kappa*).
    # Once a draw has passed under every criterion that reads its flags (the criterion; on the
    # scalar direction's first m draws also the extra ones), it is not flown at the later points:
    # its rows there are left empty (status -1, which never passes).
    readers = {name: [(criterion, n)] + (list((extra or {}).values()) if name == "scalar" else []) for name in lifts}
    passed_once = {name: np.zeros((len(readers[name]), n), bool) for name in lifts}
    i = 0
    while i < len(grid):  # the bracket scan: every direction at the next point(s) in one call
        need = {name: np.nonzero(~passed_once[name].all(axis=0))[0] if stop else everyone
                for name in lifts}
        todo = [name for name in lifts if len(need[name])]
        # as many points as fill the call's chunks (a deterministic cell's one draw: every point at once)
        pts = range(i, min(len(grid), i + (1 if hooked else per_draw(max(1, sum(len(need[k]) for k in todo))))))
        i = pts.stop
        got_all = iter(evaluate([(need[name], lifts[name](np.full(len(need[name]), grid[k])), criterion,
                                  None if not stop or k == len(grid) - 1 else scan_bounds[need[name]])
                                 for k in pts for name in todo]) if todo else [])
        for _ in pts:
            got = {name: next(got_all) for name in todo}
            for name in lifts:
                sel = need[name]
                if len(sel) == n:
                    scans[name].append(got[name])
                    p, _, r = got[name]
                else:  # some draws settled: their rows stay empty
                    p, mg = np.zeros(n, bool), np.full(n, np.nan)
                    r = None
                    if name in got:
                        p[sel], mg[sel] = got[name][0], got[name][1]
                        r = _expand(got[name][2], sel, n) if got[name][2] is not None else None
                    elif not hooked:
                        r = _expand(None, sel, n, like=scans[name][0][2])
                    scans[name].append((p, mg, r))
                for j, (crit, m) in enumerate(readers[name]):
                    ok = p if j == 0 or r is None else crit.passes(r, base)
                    passed_once[name][j] |= ok | (np.arange(n) >= m)
    searches = {name: _Search(everyone, criterion, lifts[name], scans[name], grid, True, width) for name in lifts}
    for name, (crit, m) in (extra or {}).items():
        sub = np.arange(int(min(m, n)))
        if not hooked:
            sc = [(crit.passes({k: v[sub] for k, v in r.items()}, base), np.full(len(sub), np.nan), None)
                  for _, _, r in scans["scalar"]]
        else:
            sc = [evaluate([(sub, lifts["scalar"](np.full(len(sub), g)), crit, None)])[0] for g in grid]
        searches[name] = _Search(sub, crit, lifts["scalar"], sc, grid, False, width)
    for _ in range(int(iterations) + 1):  # a round of every open bracket's probes in one call (ITP's bound)
        sel = {name: np.nonzero(sr.active)[0] for name, sr in searches.items()}
        sel = {name: v for name, v in sel.items() if len(v)}
        if not sel:
            break
        q = 1 if passes is not None else per_draw(sum(map(len, sel.values())))
        pr = {name: searches[name].probes(v, q) for name, v in sel.items()}
        jobs = [(searches[name].idx[v], searches[name].lift(np.exp(pr[name][:, j])), searches[name].crit,
                 searches[name].crit.bounds(base) if stop else None) for name, v in sel.items() for j in range(q)]
        got = iter(evaluate(jobs))
        for name, v in sel.items():
            out = [next(got) for _ in range(q)]
            searches[name].update(v, pr[name], np.stack([o[0] for o in out], 1), np.stack([o[1] for o in out], 1),
                                  None if out[0][2] is None else [o[2] for o in out])
    found = {name: (searches[name].kappa_star, ~searches[name].any_pass, searches[name].at_lo,
                    searches[name].best) for name in lifts}

    def max_k(name, s):  # max(k_n) / max(k_base) of direction ``name`` at scale s
        t, r = {"scalar": (s, s), "t": (s, kappa_o), "r": (kappa_o, s)}[name]
        return np.maximum(t * kt, r * kr) / max(kt, kr)

    ks, unreachable, at_lo, best = found["scalar"]
    out = {}
    if reading == "vector":
        cost = np.stack([np.where(found[d][1], np.inf, max_k(d, found[d][0])) for d in lifts])
        pick = np.argmin(cost, axis=0)
        names = list(lifts)
        k_vec = np.full((n, 2), np.nan)
        for j, d in enumerate(names):
            sel = pick == j
            t, r = {"scalar": (found[d][0], found[d][0]), "t": (found[d][0], np.full(n, kappa_o)),
                    "r": (np.full(n, kappa_o), found[d][0])}[d]
            k_vec[sel] = np.stack([t, r], axis=-1)[sel]
            if best is not None and found[d][3] is not None:
                best = {k: np.where(sel.reshape((-1,) + (1,) * (np.ndim(v) - 1)), found[d][3][k], v)
                        for k, v in best.items()}
        unreachable = np.all(np.isinf(cost), axis=0)
        k_vec[unreachable] = np.nan
        out.update(kappa_t_star=k_vec[:, 0], kappa_r_star=k_vec[:, 1], kappa_scalar_star=ks,
                   direction=np.where(unreachable, "none", np.array(names)[pick]))
        ks = np.where(unreachable, np.nan, cost.min(axis=0))
    for name in extra or {}:
        m = len(searches[name].idx)
        k_x, u_x = searches[name].kappa_star, ~searches[name].any_pass
        out[f"kappa_star_{name}"] = np.concatenate([k_x, np.full(n - m, np.nan)])
        out[f"unreachable_{name}"] = np.concatenate([u_x, np.zeros(n - m, bool)])
        out[f"criterion_subset_{name}"] = np.arange(n) < m
    metrics = {} if best is None else {k: v for k, v in best.items() if k not in ("kappa", "draw")}
    return {"draw": draws, "kappa_star": ks, "uif": ks / kappa_o, "unreachable": unreachable,
            "at_lower_bound": at_lo, "kappa_o": np.full(n, float(kappa_o)), "kappa_hi": np.full(n, float(kappa_hi)),
            "resolution": np.full(n, resolution), **out, **metrics}


def nominal(base: dict, n: int, search_opts: dict, extra: dict | None = None) -> dict:
    """Rows of the nominal cell: it is the baseline, so UIF = 1 by definition (no search); if the
    designed system itself fails (baseline status not ok), kappa* is NaN (unreachable)."""
    o = {**D.BISECT, **search_opts}
    ok = bool(np.asarray(base["status"])[0] == 0)
    rep = {k: np.repeat(np.asarray(v)[:1], n, axis=0) for k, v in base.items() if k not in ("kappa", "draw")}
    k_o = float(o["kappa_o"])
    res = dict(draw=np.arange(n), kappa_star=np.full(n, k_o if ok else np.nan), uif=np.full(n, 1.0 if ok else np.nan),
               unreachable=np.full(n, not ok), at_lower_bound=np.full(n, ok), kappa_o=np.full(n, k_o),
               kappa_hi=np.full(n, float(o["kappa_hi"])),
               resolution=np.full(n, (o["kappa_hi"] / k_o) ** (1.0 / (o["scan_points"] - 1) / 2 ** o["iterations"])),
               kappa_cert=np.full(n, k_o if ok else np.nan), cert_pass=np.full(n, float(ok)),
               holdout_pass=np.full(n, float(ok)), holdout_status=np.repeat(np.asarray(base["status"])[:1], n))
    for name, (_, m) in (extra or {}).items():
        sub = np.arange(n) < m
        res.update({f"kappa_star_{name}": np.where(sub, res["kappa_star"], np.nan),
                    f"unreachable_{name}": sub & (not ok), f"criterion_subset_{name}": sub})
    return {**rep, **res}


def certify(sim, cell, seed, draws, criterion: PassCriterion, base: dict | None, kappa_star, at_lower_bound,
            kappa_o=D.BISECT["kappa_o"], reading=D.BISECT["reading"], holdout=D.BISECT["holdout"],
            holdout_draws=None, chunk=1024, devices=None, passes=None, early_stop=True) -> dict:
    """The certificate gain and its held-out check, per draw.

    kappa_cert = max kappa* over the draws (NaN if any is unreachable): the scenario solution
    with one decision variable. All the search draws are flown at kappa_cert (``cert_pass``;
    the pass region need not be monotone, so this is checked, not assumed). Then a fresh batch
    of as many draws, with indices after the search's (disjoint; or ``holdout_draws``), is flown at
    kappa_cert (``holdout_draw``, ``holdout_pass``, ``holdout_status``). Flags are 1.0 / 0.0, NaN
    where not flown."""
    draws = np.asarray(draws)
    n = len(draws)
    kappa_star = np.asarray(kappa_star, float)
    k_cert = float(np.max(kappa_star)) if n and np.all(np.isfinite(kappa_star)) else math.nan
    hold = int(draws.max()) + 1 + np.arange(n) if holdout_draws is None else np.asarray(holdout_draws)
    out = dict(kappa_cert=np.full(n, k_cert), cert_pass=np.full(n, np.nan), holdout_draw=hold,
               holdout_pass=np.full(n, np.nan), holdout_status=np.full(n, -1, np.int32))
    if not math.isfinite(k_cert):
        return out

    # Early stopping only in the certificate's batch: only its pass flags are read; the held-out
    # batch reports its status, which a draw stopped on the criterion would not have finished.
    jobs = ([("cert", draws)] if k_cert != kappa_o else []) + ([("hold", hold)] if holdout else [])
    bounds = {"cert": criterion.bounds(base) if early_stop and passes is None else None, "hold": None}
    if not jobs:
        got = []
    elif passes is not None:
        got = [(np.asarray(passes(kappa_array(np.full(len(d), k_cert), reading), d, criterion), bool),
                np.zeros(len(d), np.int32)) for _, d in jobs]
    else:  # both batches in one call (one compiled shape)
        results = run_packed(sim, cell, seed, [(d, kappa_array(np.full(len(d), k_cert), reading), bounds[name])
                                               for name, d in jobs], chunk, devices)
        got = [(criterion.passes(r, base), np.asarray(r["status"], np.int32)) for r in results]
    got = dict(zip([name for name, _ in jobs], got))
    out["cert_pass"] = (got["cert"][0] if "cert" in got else np.asarray(at_lower_bound, bool)).astype(float)
    if "hold" in got:
        out.update(holdout_pass=got["hold"][0].astype(float), holdout_status=got["hold"][1])
    return out


# ----------------------------------------------------------------------------------------- tables

def _group_columns(df) -> list[str]:
    """Every label column except the cell id and the perturbation: tables never pool across them."""
    labels = df.attrs.get("label_columns") or [c for c in ("config", "controller", "maneuver", "gains")
                                                if c in df.columns]
    return [c for c in labels if c in df.columns and c not in ("cell_id", "perturbation")]


def _cells(df, by):
    key = ["cell_id"] if "cell_id" in df.columns else by + ["perturbation"]
    return df.groupby(key, sort=False, dropna=False, observed=True)


def _uif_values(h, suffix=""):
    """UIF per draw, +inf where unreachable (ranked as the largest)."""
    k_o = h["kappa_o"].to_numpy(float) if "kappa_o" in h else np.ones(len(h))
    ks = h[f"kappa_star{suffix}"].to_numpy(float)
    return np.where(h[f"unreachable{suffix}"].to_numpy(bool), np.inf, ks / k_o)


def uif_table(df: pd.DataFrame, level=0.95, beta=None) -> tuple[pd.DataFrame, str]:
    """One row per cell: the UIF's median, p95 (each with its distribution-free ``level`` CI), p5
    and max over draws; unreachable draws (counted as +inf); the pass fraction at kappa_o with its
    Clopper-Pearson interval; the certificate kappa_cert with eps at ``beta`` for the cell's N; the
    held-out pass fraction at kappa_cert with its interval; the median UIF with the tolerances
    halved and doubled (on the criterion subset). The text gives, per group of label columns,
    the Kendall tau between the rankings of the uncertainties under the three criteria."""
    if beta is None:
        beta = ((df.attrs.get("manifest") or {}).get("sweep", {}).get("bisect") or {}).get("beta", D.BISECT["beta"])
    by = _group_columns(df)
    rows = []
    for _, h in _cells(df, by):
        first = h.iloc[0]
        n = len(h)
        u = _uif_values(h)
        med = stats.quantile_ci(u, 0.5, level, lower_end=1.0)
        p95 = stats.quantile_ci(u, 0.95, level, lower_end=1.0)
        k0 = int(h["at_lower_bound"].sum()) if "at_lower_bound" in h else 0
        row = {**{c: first[c] for c in by}, "perturbation": first.get("perturbation", "?"),
               "kappa_o": float(first.get("kappa_o", D.BISECT["kappa_o"])), "draws": n,
               "uif_median": med[0], "uif_median_lo": med[1], "uif_median_hi": med[2],
               "uif_p95": p95[0], "uif_p95_lo": p95[1], "uif_p95_hi": p95[2],
               "uif_p5": stats.quantile_ci(u, 0.05, level)[0], "uif_max": float(np.max(u)),
               "unreachable": int(np.isinf(u).sum())}
        row["pass_kappa_o"] = k0 / n
        row["pass_kappa_o_lo"], row["pass_kappa_o_hi"] = stats.clopper_pearson(k0, n, level)
        k_cert = float(first["kappa_cert"]) if "kappa_cert" in h else math.nan
        cert_ok = math.isfinite(k_cert) and bool((h["cert_pass"] == 1.0).all())
        row["kappa_cert"] = k_cert if cert_ok else math.nan
        row["eps"] = stats.certificate_eps(n, beta) if cert_ok else math.nan
        hp = h["holdout_pass"].dropna() if "holdout_pass" in h else pd.Series(dtype=float)
        kh = int(hp.sum())
        row["holdout"] = kh / len(hp) if len(hp) else math.nan
        row["holdout_lo"], row["holdout_hi"] = stats.clopper_pearson(kh, len(hp), level) if len(hp) else (
            math.nan, math.nan)
        for name in ("half", "double"):
            if f"criterion_subset_{name}" in h:
                s = h[h[f"criterion_subset_{name}"].astype(bool)]
                row["criterion_draws"] = len(s)
                row["uif_median_sub"] = stats.quantile_ci(_uif_values(s), 0.5)[0] if len(s) else math.nan
                row[f"uif_median_{name}"] = stats.quantile_ci(_uif_values(s, f"_{name}"), 0.5)[0] if len(s) \
                    else math.nan
        row["resolution"] = float(first.get("resolution", math.nan))
        if "deterministic" in h:
            row["deterministic"] = bool(first["deterministic"])
        rows.append(row)
    table = pd.DataFrame(rows)
    return table, criterion_text(table, by)


def criterion_rankings(table: pd.DataFrame, by) -> pd.DataFrame:
    """Per group of label columns: Kendall tau between the rankings of the uncertainties (nominal
    left out) by median UIF under the default tolerances and under halved / doubled ones."""
    if "uif_median_half" not in table:
        return pd.DataFrame()
    rows = []
    groups = table.groupby(by, sort=False, dropna=False, observed=True) if by else [((), table)]
    for key, g in groups:
        g = g[g["perturbation"] != "none"]
        key = key if isinstance(key, tuple) else (key,)
        rows.append({**dict(zip(by, key)), "uncertainties": len(g),
                     "tau_half": stats.kendall_tau(g["uif_median_sub"], g["uif_median_half"]),
                     "tau_double": stats.kendall_tau(g["uif_median_sub"], g["uif_median_double"])})
    return pd.DataFrame(rows)


def criterion_text(table: pd.DataFrame, by) -> str:
    ranks = criterion_rankings(table, by)
    if ranks.empty:
        return ""
    m = int(table["criterion_draws"].max()) if "criterion_draws" in table else 0
    lines = [f"Criterion sensitivity (first {m} draws of each cell; the five pass tolerances halved or doubled, "
             "the settling band kept; Kendall tau-b between the rankings of the uncertainties by median UIF, "
             "1 = same order):"]
    for _, r in ranks.iterrows():
        where = ", ".join(f"{c}={r[c]}" for c in by) or "all"
        lines.append(f"- {where}: tau(default, halved) = {r['tau_half']:.3f}, tau(default, doubled) = "
                     f"{r['tau_double']:.3f} over {r['uncertainties']} uncertainties")
    return "\n".join(lines)


def uif_figure(table: pd.DataFrame, path) -> None:
    """Median UIF per perturbation and configuration with its 95 % CI, and the p95 (marker, CI);
    one panel per group of the other label columns; unreachable (inf) values are annotated."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    others = [c for c in table.columns if c not in _TABLE_VALUES and c not in ("config", "perturbation")
              and table[c].nunique(dropna=False) > 1]
    panels = list(table.groupby(others, sort=False, dropna=False, observed=True)) if others else [((), table)]
    perts = list(dict.fromkeys(table["perturbation"]))
    configs = list(dict.fromkeys(table["config"])) if "config" in table else [None]
    width = 0.8 / len(configs)
    fig, axes = plt.subplots(len(panels), 1, figsize=(max(8, len(perts) * 0.9), 4.2 * len(panels)), squeeze=False)
    for ax, (key, tab) in zip(axes[:, 0], panels):
        finite = tab[["uif_median_hi", "uif_p95_hi"]].to_numpy(float)
        top = np.nanmax(np.where(np.isfinite(finite), finite, np.nan)) if np.isfinite(finite).any() else 10.0
        top = max(2.0, 1.5 * top)
        for j, c in enumerate(configs):
            t = tab if c is None else tab[tab["config"] == c]
            t = t.set_index("perturbation").reindex(perts)
            x = np.arange(len(perts)) + (j - (len(configs) - 1) / 2) * width
            med = t["uif_median"].to_numpy(float)
            shown = np.where(np.isposinf(med), top, med)  # NaN: no such cell in this panel
            lo = np.minimum(t["uif_median_lo"].to_numpy(float), shown)
            hi = np.where(np.isfinite(t["uif_median_hi"].to_numpy(float)), t["uif_median_hi"].to_numpy(float), top)
            ax.bar(x, shown, width, yerr=np.nan_to_num(np.vstack([shown - lo, np.maximum(hi - shown, 0)])),
                   capsize=2, label=c)
            p95 = t["uif_p95"].to_numpy(float)
            ax.plot(x, np.where(np.isfinite(p95), p95, np.nan), "k_", ms=8)
            for xi, (m, u) in enumerate(zip(med, t["unreachable"].to_numpy())):
                if np.isfinite(u) and u > 0:
                    ax.annotate(f"{int(u)} unreach.", (x[xi], 1.0 if not np.isfinite(m) else m), fontsize=6,
                                rotation=90, ha="center", va="bottom")
        ax.set_yscale("log")
        ax.set_ylim(0.8, top * 1.5)
        ax.axhline(1.0, color="k", lw=0.6)
        ax.set_xticks(np.arange(len(perts)), perts, rotation=35, ha="right", fontsize=8)
        ax.set_ylabel("UIF = kappa*_n / kappa_o")
        key = key if isinstance(key, tuple) else (key,)
        ax.set_title("UIF, SMC: median (bar, 95 % CI), p95 (dash)" +
                     ("" if not others else " — " + ", ".join(f"{c}={v}" for c, v in zip(others, key))), fontsize=9)
        if configs[0] is not None:
            ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


_TABLE_VALUES = ("kappa_o", "draws", "uif_median", "uif_median_lo", "uif_median_hi", "uif_p95", "uif_p95_lo",
                 "uif_p95_hi", "uif_p5", "uif_max", "unreachable", "pass_kappa_o", "pass_kappa_o_lo",
                 "pass_kappa_o_hi", "kappa_cert", "eps", "holdout", "holdout_lo", "holdout_hi", "criterion_draws",
                 "uif_median_sub", "uif_median_half", "uif_median_double", "resolution", "deterministic", "cell_id")
