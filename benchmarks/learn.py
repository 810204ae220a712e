"""Thickness models: the cross-validated comparison table over simulated campaigns, and query speed.

    nice python benchmarks/learn.py [--seeds 5] [--methods elastica,paper-esn]
    nice python benchmarks/learn.py --auto [--seed 0] [--pool 2] [--cli]

``--auto``: what ``bendlab train CAMPAIGN --method auto`` spends in training, on one simulated 45-tube campaign,
in one run: every fold refitted from scratch (``loo="refit"``, the way it was done before each method had its
own leave-one-out) against the default (``loo="fast"``), serial, and with ``--pool N`` also through a process
pool of N workers; the ratio, the method each picks, and per method how far the fast leave-one-out predictions
are from the refits' (max |t_hat| difference, mm; max relative forward-M difference) and the score each gives.
``--cli`` also times the whole ``bendlab train ... --method auto`` process on that campaign (as a CSV export).

For each seed a 45-tube campaign is simulated from the physics (design.models.synthetic: SLS material
E0 15 MPa, E_inf 10 MPa, tau 4 s, photo 3 s into a 0.373 N hold on 90 mm; noise phi 0.2 deg, deflection
0.05 mm, arc length 0.1 mm), every method is cross-validated (leave-one-out + 200 held-out tubes against the
true material), and the table prints the mean and the spread over seeds.  Then 10,000 queries per method are
timed (best of 5, after a warm-up that builds any table) against the 50 ms budget and against the closed-form
elastica as the baseline, for design queries (reachable (D, M)) and for random (D, M) over the campaign box.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
import warnings
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

# run as a script, this folder comes first on sys.path and its dataset.py would shadow the dataset package
# that design.models.synthetic imports: put the repository root there instead
_HERE = Path(__file__).resolve().parent
sys.path[:] = [str(_HERE.parent)] + [p for p in sys.path if Path(p or ".").resolve() != _HERE]

import numpy as np  # noqa: E402

from design.models import METHODS, compare, simulate_campaign, train, train_with_results  # noqa: E402
from design.models.validation import design_queries  # noqa: E402

BUDGET_MS = 50.0
COLUMNS = [
    ("LOO ach. M RMS %", "loo_achieved_rms_pct"), ("LOO ach. M max %", "loo_achieved_max_pct"),
    ("t RMS mm", "t_rms_mm"), ("t max mm", "t_max_mm"),
    ("held-out ach. M RMS %", "holdout_achieved_rms_pct"), ("held-out ach. M max %", "holdout_achieved_max_pct"),
    ("held-out t RMS mm", "holdout_t_rms_mm"), ("spread", "prediction_spread"), ("E MPa", "modulus_mpa"),
    ("train s", "train_time_s"),
]


def _time_queries(model, d, m, repeats=5):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model.thickness_mm(d, m)  # warm-up
        best = np.inf
        for _ in range(repeats):
            t0 = time.perf_counter()
            model.thickness_mm(d, m)
            best = min(best, time.perf_counter() - t0)
    return 1e3 * best


def _timed_auto(sim, **options):
    t0 = time.perf_counter()
    result = train_with_results(sim.frame, sim.metadata, method="auto", **options)
    return time.perf_counter() - t0, result


def _cli_auto(sim):
    """Wall time (s) of the whole ``bendlab train CSV --method auto`` process and the method it wrote, or the
    reason it could not run."""
    exe = Path(sys.executable).with_name("bendlab")
    with tempfile.TemporaryDirectory() as tmp:
        csv, out = Path(tmp) / "campaign.csv", Path(tmp) / "m.json"
        sim.frame.to_csv(csv, index=False)
        t0 = time.perf_counter()
        done = subprocess.run([str(exe), "train", str(csv), "--method", "auto", "--out", str(out), "--json"],
                              capture_output=True, text=True, env={**os.environ, "COLUMNS": "200"})
        wall = time.perf_counter() - t0
        if done.returncode != 0:
            return None, f"exit {done.returncode}: {(done.stderr or done.stdout).strip().splitlines()[-1:]}"
        import json
        return wall, json.loads(out.read_text())["method"]


def auto_timing(seed: int, pool: int, cli: bool):
    """The ``--auto`` mode (module docstring)."""
    sim = simulate_campaign(seed=seed)
    print(f"train --method auto on a simulated 45-tube campaign (seed {seed}), {os.cpu_count()} cores, "
          f"load average {os.getloadavg()[0]:.1f} at the start", flush=True)
    runs = {}
    runs["refit"] = _timed_auto(sim, seed=seed, loo="refit")
    runs["fast"] = _timed_auto(sim, seed=seed, loo="fast")
    if pool:
        with ProcessPoolExecutor(pool) as ex:
            runs[f"fast, pool {pool}"] = _timed_auto(sim, seed=seed, executor=ex)
    base = runs["refit"][0]
    print(f"{'leave-one-out':18s} {'wall s':>8s} {'x faster':>9s}  picked")
    for name, (wall, result) in runs.items():
        print(f"{name:18s} {wall:8.2f} {base / wall:9.1f}  {result.model.method}")
    picks = {r.model.method for _, r in runs.values()}
    print("same method picked: " + ("yes" if len(picks) == 1 else f"NO ({', '.join(sorted(picks))})"))
    print(f"\n{'method':16s} {'max |dt| mm':>12s} {'max |dM/M|':>11s} {'score refit %':>14s} {'score fast %':>13s}")
    fast = {r.method: r for r in runs["fast"][1].results}
    for r in runs["refit"][1].results:
        f = fast[r.method]
        dt = np.abs(f.loo_thickness_mm - r.loo_thickness_mm).max()
        dm = np.abs(f.loo_metric_per_mm / r.loo_metric_per_mm - 1).max()
        print(f"{r.method:16s} {dt:12.3g} {dm:11.3g} {r.score_pct:14.4f} {f.score_pct:13.4f}")
    if cli:
        wall, what = _cli_auto(sim)
        if wall is None:
            print(f"\nbendlab train --method auto (whole process): could not run ({what})")
        else:
            print(f"\nbendlab train --method auto (whole process, the command's own executor): {wall:.2f} s, "
                  f"picked {what}")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--methods", default=",".join(METHODS))
    ap.add_argument("--auto", action="store_true", help="time train --method auto, refit vs fast (docstring)")
    ap.add_argument("--seed", type=int, default=0, help="--auto: the campaign's seed")
    ap.add_argument("--pool", type=int, default=0, help="--auto: also through a process pool of N workers")
    ap.add_argument("--cli", action="store_true", help="--auto: also time the whole bendlab train process")
    args = ap.parse_args()
    if args.auto:
        auto_timing(args.seed, args.pool, args.cli)
        return
    methods = args.methods.split(",")

    per_method = {m: [] for m in methods}
    floors = []
    t_start = time.perf_counter()
    sim = simulate_campaign(seed=0)
    for seed in range(args.seeds):
        sim = simulate_campaign(seed=seed)
        results = compare(sim.frame, sim.metadata, methods=methods, seed=seed)
        floors.append(results[0].noise_floor_pct)
        for r in results:
            per_method[r.method].append(r)
        print(f"seed {seed}: done ({time.perf_counter() - t_start:.0f} s)", flush=True)

    print(f"\nComparison over {args.seeds} simulated 45-tube campaigns (mean +- std over seeds); true effective "
          f"modulus {sim.oracle.modulus_mpa:.3f} MPa; measurement-noise floor of M "
          f"{np.mean(floors):.2f} +- {np.std(floors):.2f} % RMS")
    head = ["method"] + [c[0] for c in COLUMNS]
    rows = []
    for m in methods:
        row = [m]
        for _, attr in COLUMNS:
            v = np.array([getattr(r, attr) for r in per_method[m]])
            row.append(f"{v.mean():.3g} +- {v.std():.2g}")
        rows.append(row)
    widths = [max(len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(head)]
    print("  ".join(h.rjust(w) for h, w in zip(head, widths)))
    for r in rows:
        print("  ".join(c.rjust(w) for c, w in zip(r, widths)))
    for m in methods:
        ratio = np.mean([r.loo_achieved_rms_pct for r in per_method[m]]) / np.mean(floors)
        print(f"  {m:16s} LOO achieved-M RMS / noise floor = {ratio:.2f}")

    print("\nQuery time, 10,000 queries (best of 5), against the 50 ms budget and the closed-form elastica:")
    sim = simulate_campaign(seed=0)
    models = {m: train(sim.frame, sim.metadata, method=m, cross_validated=False) for m in methods}
    rng = np.random.default_rng(0)
    base = models.get("elastica") or train(sim.frame, sim.metadata, method="elastica", cross_validated=False)
    d_design, m_design = design_queries(base, 10_000, rng)
    env = base.envelope
    d_box = rng.uniform(*env.diameter_range_mm, 10_000)
    m_box = np.exp(rng.uniform(*np.log(env.metric_range_per_mm), 10_000))
    times = {name: (_time_queries(model, d_design, m_design), _time_queries(model, d_box, m_box))
             for name, model in models.items()}
    base_ms = times["elastica"][0] if "elastica" in times else _time_queries(base, d_design, m_design)
    print(f"{'method':16s} {'design ms':>10s} {'/budget':>8s} {'/elastica':>10s} {'box ms':>8s} {'/budget':>8s}")
    for name, (t_design, t_box) in times.items():
        print(f"{name:16s} {t_design:10.2f} {t_design / BUDGET_MS:8.3f} {t_design / base_ms:10.2f} "
              f"{t_box:8.2f} {t_box / BUDGET_MS:8.3f}")


if __name__ == "__main__":
    main()
