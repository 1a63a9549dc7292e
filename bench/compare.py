"""`oavat bench compare`: is one tracker really ahead of another, episode by episode?

    oavat bench compare runs/a runs/b --a oavat --b oavat-pid --json

Reads the ``results.csv`` files that `oavat bench track` writes (files, or folders searched for
them), pairs the two trackers' episodes that were flown on the same map with the same seed (the
same walker routes, distractors, textures and light: only the tracker differs), and reports:

- each tracker's SR over the pairs, and their difference A - B;
- the discordant pairs: episodes only A succeeded in (``a_only``) and only B did (``b_only``);
  the concordant ones say nothing about which is better;
- McNemar's exact two-sided test on them (``mcnemar_p``: the chance of a split at least this
  uneven if both trackers were equally good, the two-sided binomial tail with p = 0.5);
- a 95 % interval for the SR difference and for the AR difference, from a paired bootstrap
  stratified by map (episodes are resampled within each map, so every resample keeps the
  design's map mix; ``--resamples`` draws, seeded by ``--seed``, so the figures reproduce);
- the same per map.

Why: two configurations of the pipeline that differ in one switch typically churn 10-20 of 180
episodes each way, so a net gain of a few episodes is what chance gives; the interval says how
large a difference the data can vouch for (e.g. a goal of "higher by 0.1 SR" is met with
confidence only when the interval's lower end is above 0.1). Episodes flown by only one of the
two are counted (``unpaired``) and left out. ``--alias OLD=NEW`` renames a tracker as read
(runs made under an earlier name of the same configuration). ``--plot FILE`` draws the
differences with their intervals per map and overall.

``--json`` prints one JSON object on the last line::

    {"a": NAME, "b": NAME, "pairs": N, "unpaired": N, "sr_a": .., "sr_b": .., "sr_diff": ..,
     "sr_diff_ci95": [lo, hi], "a_only": N, "b_only": N, "mcnemar_p": .., "ar_a": .., "ar_b": ..,
     "ar_diff": .., "ar_diff_ci95": [lo, hi], "resamples": N,
     "maps": {MAP: {"pairs", "sr_a", "sr_b", "sr_diff", "sr_diff_ci95", "a_only", "b_only", "mcnemar_p"}}}

Pure and quick (reading a few CSV files and 10,000 resamples: well under a second).
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Optional, Sequence

import numpy as np

REQUIRED_COLUMNS = ("tracker", "map", "seed", "AR", "success")


@dataclass(frozen=True)
class EpisodeRow:
    """One episode of one tracker as `oavat bench track` wrote it (results.csv)."""

    tracker: str
    map_name: str
    seed: int
    reward: float    # the episode's accumulated reward (the AR of one episode)
    success: bool


@dataclass(frozen=True)
class Pairs:
    """Episodes of trackers A and B flown on the same (map, seed); arrays of shape (N,), sorted by
    (map, seed)."""

    a: str
    b: str
    maps: np.ndarray        # (N,) str
    seeds: np.ndarray       # (N,) int
    success_a: np.ndarray   # (N,) bool
    success_b: np.ndarray   # (N,) bool
    reward_a: np.ndarray    # (N,) float
    reward_b: np.ndarray    # (N,) float
    unpaired: int           # episodes of A or B without a partner


def _csv_files(paths: Sequence[Path]) -> list[Path]:
    files: list[Path] = []
    for p in paths:
        p = Path(p)
        if p.is_dir():
            found = sorted(p.rglob("results.csv"))
            if not found:
                raise FileNotFoundError(f"no results.csv under {p}")
            files.extend(found)
        elif p.is_file():
            files.append(p)
        else:
            raise FileNotFoundError(f"no such file or folder: {p}")
    return files


def load_results(paths: Sequence[Path], aliases: Optional[dict[str, str]] = None) -> list[EpisodeRow]:
    """Every episode in the results.csv files found at ``paths`` (files or folders searched
    recursively), tracker names renamed by ``aliases``. The same episode read twice (a folder and
    a file in it) counts once; two different outcomes for one (tracker, map, seed) are an error.

    Raises:
        FileNotFoundError: a path that does not exist, or a folder without results.csv.
        ValueError: a file without the columns `oavat bench track` writes, an unreadable value, or
            conflicting duplicates.
    """
    aliases = aliases or {}
    seen: dict[tuple[str, str, int], EpisodeRow] = {}
    for f in _csv_files(paths):
        with f.open(newline="") as fh:
            reader = csv.DictReader(fh)
            missing = [c for c in REQUIRED_COLUMNS if c not in (reader.fieldnames or [])]
            if missing:
                raise ValueError(f"{f}: not an `oavat bench track` results.csv (missing columns {missing})")
            for line, r in enumerate(reader, start=2):
                try:
                    row = EpisodeRow(aliases.get(r["tracker"], r["tracker"]), r["map"], int(r["seed"]),
                                     float(r["AR"]), bool(int(r["success"])))
                except (TypeError, ValueError) as e:
                    raise ValueError(f"{f}:{line}: unreadable episode row {r!r}: {e}") from None
                key = (row.tracker, row.map_name, row.seed)
                if key in seen and seen[key] != row:
                    raise ValueError(f"{f}:{line}: {row.tracker} on {row.map_name} seed {row.seed} appears twice "
                                     f"with different outcomes ({seen[key]} and {row}); give each run once")
                seen[key] = row
    return list(seen.values())


def trackers_in(rows: Sequence[EpisodeRow]) -> list[str]:
    """Tracker names in order of first appearance."""
    return list(dict.fromkeys(r.tracker for r in rows))


def pair(rows: Sequence[EpisodeRow], a: str, b: str, maps: Optional[Sequence[str]] = None) -> Pairs:
    """Pair A's and B's episodes by (map, seed), optionally on ``maps`` only.

    Raises:
        ValueError: A or B has no episodes, A is B, or no episode pairs up.
    """
    if a == b:
        raise ValueError(f"compare two different trackers, got {a!r} twice")
    known = trackers_in(rows)
    for name in (a, b):
        if name not in known:
            raise ValueError(f"no episodes of tracker {name!r}; the results hold {', '.join(known) or 'none'}")
    keep = set(maps) if maps else None
    by = {name: {(r.map_name, r.seed): r for r in rows if r.tracker == name and (keep is None or r.map_name in keep)}
          for name in (a, b)}
    keys = sorted(set(by[a]) & set(by[b]))
    if not keys:
        raise ValueError(f"no episode of {a!r} and {b!r} shares a map and a seed")
    unpaired = len(by[a]) + len(by[b]) - 2 * len(keys)
    ra, rb = [by[a][k] for k in keys], [by[b][k] for k in keys]
    return Pairs(a, b, np.array([k[0] for k in keys]), np.array([k[1] for k in keys], dtype=np.int64),
                 np.array([r.success for r in ra]), np.array([r.success for r in rb]),
                 np.array([r.reward for r in ra], dtype=np.float64), np.array([r.reward for r in rb], dtype=np.float64),
                 unpaired)


def mcnemar_exact_p(a_only: int, b_only: int) -> float:
    """Two-sided exact McNemar p-value: the binomial(n = a_only + b_only, 1/2) probability of a
    split at least as uneven as the one seen (1.0 without discordant pairs)."""
    if a_only < 0 or b_only < 0:
        raise ValueError(f"counts must be >= 0, got {a_only}, {b_only}")
    n, k = a_only + b_only, min(a_only, b_only)
    if n == 0:
        return 1.0
    tail = sum(math.comb(n, i) for i in range(k + 1)) / 2.0 ** n
    return float(min(1.0, 2.0 * tail))


def stratified_bootstrap(diff: np.ndarray, strata: np.ndarray, resamples: int, rng: np.random.Generator) -> np.ndarray:
    """Means of ``diff`` (N,) over ``resamples`` paired resamples drawn within each stratum
    (``strata`` (N,) labels, each keeping its own size) -> (resamples,)."""
    if resamples < 1:
        raise ValueError(f"resamples must be >= 1, got {resamples}")
    total = np.zeros(resamples)
    for s in np.unique(strata):
        d = diff[strata == s]
        total += d[rng.integers(0, len(d), size=(resamples, len(d)))].sum(axis=1)
    return total / len(diff)


def _interval(samples: np.ndarray) -> list[float]:
    lo, hi = np.quantile(samples, [0.025, 0.975])
    return [round(float(lo), 4), round(float(hi), 4)]


def _summary(p: Pairs, mask: np.ndarray, resamples: int, seed: int) -> dict[str, Any]:
    sa, sb = p.success_a[mask], p.success_b[mask]
    a_only, b_only = int(np.sum(sa & ~sb)), int(np.sum(sb & ~sa))
    rng = np.random.default_rng(seed)
    d_sr = sa.astype(np.float64) - sb.astype(np.float64)
    return {"pairs": int(mask.sum()), "sr_a": round(float(sa.mean()), 4), "sr_b": round(float(sb.mean()), 4),
            "sr_diff": round(float(d_sr.mean()), 4),
            "sr_diff_ci95": _interval(stratified_bootstrap(d_sr, p.maps[mask], resamples, rng)),
            "a_only": a_only, "b_only": b_only, "mcnemar_p": float(f"{mcnemar_exact_p(a_only, b_only):.3g}")}


def compare(p: Pairs, resamples: int = 10_000, seed: int = 0) -> dict[str, Any]:
    """The figures of the module docstring's JSON for one set of pairs (deterministic for a seed)."""
    everything = np.ones(len(p.maps), dtype=bool)
    out: dict[str, Any] = {"a": p.a, "b": p.b, "pairs": len(p.maps), "unpaired": p.unpaired}
    out.update(_summary(p, everything, resamples, seed))
    d_ar = p.reward_a - p.reward_b
    out.update(ar_a=round(float(p.reward_a.mean()), 2), ar_b=round(float(p.reward_b.mean()), 2),
               ar_diff=round(float(d_ar.mean()), 2),
               ar_diff_ci95=[round(v, 2) for v in _interval(
                   stratified_bootstrap(d_ar, p.maps, resamples, np.random.default_rng(seed + 1)))],
               resamples=int(resamples))
    out["maps"] = {str(m): _summary(p, p.maps == m, resamples, seed) for m in sorted(set(p.maps.tolist()))}
    return out


def plot(result: dict[str, Any], path: Path) -> Path:
    """SR difference A - B with its 95 % interval, per map and overall, to a PNG."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [(m, r) for m, r in result["maps"].items()] + [("overall", result)]
    fig, ax = plt.subplots(figsize=(6.5, 0.6 * len(rows) + 1.2))
    for i, (name, r) in enumerate(reversed(rows)):
        lo, hi = r["sr_diff_ci95"]
        ax.plot([lo, hi], [i, i], color="tab:blue", lw=2)
        ax.plot(r["sr_diff"], i, "o", color="tab:blue" if name != "overall" else "black")
        ax.annotate(f"{r['a_only']} / {r['b_only']} of {r['pairs']}", (max(hi, r["sr_diff"]), i),
                    xytext=(6, -3), textcoords="offset points", fontsize=8)
    ax.axvline(0.0, color="grey", lw=1, ls="--")
    ax.set_yticks(range(len(rows)), [n for n, _ in reversed(rows)])
    ax.set_xlabel(f"SR({result['a']}) - SR({result['b']}), 95 % paired bootstrap interval")
    ax.set_title(f"{result['a']} vs {result['b']}: only-A / only-B successes", fontsize=10)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _aliases(items: Sequence[str]) -> dict[str, str]:
    out = {}
    for item in items:
        old, sep, new = item.partition("=")
        if not sep or not old or not new:
            raise ValueError(f"--alias must be OLD=NEW, got {item!r}")
        out[old] = new
    return out


def main(argv: Optional[Sequence[str]] = None) -> int:
    ap = argparse.ArgumentParser(prog="oavat bench compare", description=__doc__.split("\n")[0])
    ap.add_argument("results", nargs="+", type=Path, help="results.csv files or folders holding them")
    ap.add_argument("--a", help="tracker A (default: the first tracker in the results)")
    ap.add_argument("--b", help="tracker B (default: the second)")
    ap.add_argument("--alias", action="append", default=[], metavar="OLD=NEW",
                    help="rename a tracker as read (repeatable)")
    ap.add_argument("--maps", help="comma-separated maps to compare on (default: all the pairs share)")
    ap.add_argument("--resamples", type=int, default=10_000)
    ap.add_argument("--seed", type=int, default=0, help="the bootstrap's seed")
    ap.add_argument("--plot", type=Path, help="write the differences and intervals to this PNG")
    ap.add_argument("--json", action="store_true", help="print one JSON object on the last line")
    args = ap.parse_args(argv)
    try:
        rows = load_results(args.results, _aliases(args.alias))
        names = trackers_in(rows)
        a = args.a or (names[0] if names else None)
        b = args.b or next((n for n in names if n != a), None)
        if a is None or b is None:
            raise ValueError(f"need two trackers to compare; the results hold {', '.join(names) or 'none'}")
        maps = [m for m in args.maps.split(",") if m] if args.maps else None
        result = compare(pair(rows, a, b, maps), args.resamples, args.seed)
    except (OSError, ValueError) as e:
        print(f"oavat bench compare: {e}", file=sys.stderr)
        return 2
    print(f"{result['a']} vs {result['b']}: {result['pairs']} paired episodes ({result['unpaired']} unpaired)")
    for name, r in [*result["maps"].items(), ("overall", result)]:
        lo, hi = r["sr_diff_ci95"]
        print(f"  {name:<20} SR {r['sr_a']:.3f} vs {r['sr_b']:.3f}  diff {r['sr_diff']:+.3f} [{lo:+.3f}, {hi:+.3f}]"
              f"  only A {r['a_only']:>3}  only B {r['b_only']:>3}  McNemar p {r['mcnemar_p']:.3g}")
    lo, hi = result["ar_diff_ci95"]
    print(f"  AR {result['ar_a']:.1f} vs {result['ar_b']:.1f}  diff {result['ar_diff']:+.1f} [{lo:+.1f}, {hi:+.1f}]")
    if args.plot:
        print(f"wrote {plot(result, args.plot)}")
    if args.json:
        print(json.dumps(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
