"""`oavat bench confidence`: does the tracker's confidence c_t say when its box is wrong?

    oavat bench confidence --maps parking_lot,urban_city,complex_room --seed 5000 --episodes 10 --json

The confidence-aware Kalman filter (Eq. 9) only helps if c_t falls when the box goes off the
target. This flies the full pipeline (`--tracker`, default ``oavat``) closed loop, lock-step, and
at every step that ends in TRACK records the correlation filter's peak-to-sidelobe ratio (PSR),
its appearance term (prototype similarity of the raw tracker box), the step's c_t, and whether
the tracker box is *on target*: its centre inside the target's ground-truth amodal box while the
target is visible (ground truth labels the steps, it never reaches the pipeline).

Reported: the number of TRACK steps and the off-target fraction; for each signal the AUC of
telling off-target steps from on-target ones (1.0: perfect, 0.5: chance; low values flag a bad
box); similarity quantiles of on- and off-target boxes; the fraction of steps at c_t >= 0.99; and
the appearance range this run suggests for `DCFConfig.sim_low` / `sim_high` (`sim_high` at the
10th percentile of on-target similarity, `sim_low` so that a box as similar as eta_s has c_t =
eta_c; see `algorithms.pipeline_config.SIMILARITY_THRESHOLDS`). Writes `confidence.png` (histograms)
and `confidence.json` to `--out`; `--json` prints, last,
``{"steps", "off_target_fraction", "auc": {"confidence", "psr", "similarity"} (null without off-target steps),
"similarity_quantiles": {"on": {...}, "off": {...}}, "confident_fraction", "suggested": {"sim_low", "sim_high"}}``.
Blocking, CPU: the cost of `oavat bench track` for the same episodes.
"""
from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import sys
from pathlib import Path
from typing import Optional

import numpy as np

from algorithms.pipeline_config import appearance_sim_low
from bench import pipeline_runs, track

COLUMNS = ("psr", "similarity", "confidence", "on_target")
QUANTILES = (0.05, 0.1, 0.25, 0.5, 0.75)


def on_target(box: np.ndarray, gt: Optional[np.ndarray], visible: bool) -> bool:
    """Whether the (cx, cy, w, h) px ``box`` centre lies inside the ground-truth box ``gt``."""
    if gt is None or not visible:
        return False
    return abs(box[0] - gt[0]) < gt[2] / 2 and abs(box[1] - gt[1]) < gt[3] / 2


def run_episode(tracker: str, map_name: str, seed: int, max_steps: int) -> np.ndarray:
    """(N, 4) rows of `COLUMNS` for the TRACK steps of one lock-step episode (blocking)."""
    rows: list[tuple[float, float, float, float]] = []

    def record(policy, info: dict, obs) -> None:
        res, sot = policy.last, policy.pipe.tracking.tracker
        if res.phase.name == "TRACK" and sot.last_similarity is not None:
            rows.append((float(sot.last_psr), float(sot.last_similarity), float(res.confidence),
                         float(on_target(sot.box, info.get("amodal_box"), bool(info["visible"])))))

    track.run_episode(tracker, map_name, 0, seed, max_steps, on_step=record)
    return np.asarray(rows, dtype=np.float64).reshape(-1, len(COLUMNS))


def _task(args: tuple) -> np.ndarray:
    return run_episode(*args)


def auc(score: np.ndarray, positive: np.ndarray) -> float:
    """Probability that a random positive scores lower than a random negative (ties count half):
    how well a *low* score flags a positive. NaN without both classes."""
    score, positive = np.asarray(score, dtype=np.float64), np.asarray(positive, dtype=bool)
    pos, neg = score[positive], score[~positive]
    if not len(pos) or not len(neg):
        return float("nan")
    allv = np.concatenate([neg, pos])
    _, inverse, counts = np.unique(allv, return_inverse=True, return_counts=True)
    ranks = (np.cumsum(counts) - (counts - 1) / 2.0)[inverse]   # 1-based average ranks of ties
    rank_neg = ranks[:len(neg)].sum() - len(neg) * (len(neg) + 1) / 2
    return float(rank_neg / (len(neg) * len(pos)))


def suggest_range(on_similarity: np.ndarray, eta_s: float, eta_c: float) -> dict[str, float]:
    """sim_high at the 10th percentile of on-target similarity; sim_low from
    `algorithms.pipeline_config.appearance_sim_low` (a box as similar as eta_s at c = eta_c)."""
    hi = float(np.quantile(on_similarity, 0.1))
    return {"sim_low": round(appearance_sim_low(eta_s, eta_c, hi), 3), "sim_high": round(hi, 3)}


def _finite_or_none(v: float) -> Optional[float]:
    return None if v != v else v   # NaN (one class only) -> JSON null


def summarize(rows: np.ndarray, eta_s: float, eta_c: float) -> dict:
    """The reported figures (module doc) of (N, 4) `COLUMNS` rows; ValueError when N is 0."""
    if not len(rows):
        raise ValueError("no TRACK steps recorded: nothing to measure")
    psr, sim, conf, on = (rows[:, i] for i in range(len(COLUMNS)))
    off = on < 0.5
    q = {name: {str(p): round(float(np.quantile(sim[sel], p)), 4) for p in QUANTILES} if sel.any() else {}
         for name, sel in (("on", ~off), ("off", off))}
    return {"steps": int(len(rows)), "off_target_fraction": round(float(off.mean()), 4),
            "auc": {name: _finite_or_none(round(auc(v, off), 3))
                    for name, v in (("confidence", conf), ("psr", psr), ("similarity", sim))},
            "similarity_quantiles": q, "confident_fraction": round(float(np.mean(conf >= 0.99)), 4),
            "suggested": suggest_range(sim[~off], eta_s, eta_c) if (~off).any() else {}}


def _plot(rows: np.ndarray, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    off = rows[:, 3] < 0.5
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.5))
    for ax, col, title in ((axes[0], 1, "appearance similarity of the tracker box"), (axes[1], 2, "confidence c_t")):
        bins = np.linspace(0, 1, 41)
        for sel, name in ((~off, "on target"), (off, "off target")):
            if sel.any():
                ax.hist(rows[sel, col], bins, density=True, alpha=0.6, label=f"{name} ({int(sel.sum())})")
        ax.set_title(title)
        ax.set_yscale("log")
        ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main(argv: Optional[list[str]] = None) -> int:
    from algorithms.perception.descriptor import HSVStripeDescriptor
    from algorithms.pipeline_config import PipelineConfig, calibrated_config

    p = argparse.ArgumentParser(prog="oavat bench confidence", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    pipeline_runs.add_arguments(p, episodes=10, seed=5000, out="runs/bench-confidence")
    args = p.parse_args(argv)
    tasks = pipeline_runs.episode_tasks(p, args)
    if tasks is None:
        return 2
    maps = pipeline_runs.map_names(args)
    print(f"running {len(tasks)} episodes of {args.tracker} on {args.jobs} processes", flush=True)
    parts = []
    with mp.get_context("spawn").Pool(args.jobs) as pool:
        for k, r in enumerate(pool.imap(_task, tasks), 1):
            parts.append(r)
            print(f"[{k}/{len(tasks)}] {tasks[k - 1][1]} seed {tasks[k - 1][2]}: {len(r)} TRACK steps", flush=True)
    rows = np.concatenate(parts)
    cfg = calibrated_config(PipelineConfig(), HSVStripeDescriptor().name)
    result = summarize(rows, cfg.eta_s, cfg.eta_c)
    args.out.mkdir(parents=True, exist_ok=True)
    _plot(rows, args.out / "confidence.png")
    (args.out / "confidence.json").write_text(json.dumps({"result": result, "tracker": args.tracker, "maps": maps,
                                                          "seed": args.seed, "episodes": args.episodes}, indent=1))
    a = {k: "n/a" if v is None else f"{v:.3f}" for k, v in result["auc"].items()}
    print(f"{result['steps']} TRACK steps, {100 * result['off_target_fraction']:.1f} % off target; AUC (low flags "
          f"off target): confidence {a['confidence']}, PSR {a['psr']}, similarity {a['similarity']}; "
          f"c_t >= 0.99 in {100 * result['confident_fraction']:.0f} %; suggested range {result['suggested']}")
    print(f"wrote {args.out / 'confidence.png'}, {args.out / 'confidence.json'}")
    if args.json:
        print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
