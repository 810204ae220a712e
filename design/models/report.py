"""Plots of trained models against their campaign (matplotlib, Agg backend; files only, no windows).

- ``thickness_vs_metric.png``: t against M for several diameters, the campaign's tubes as points (coloured by
  diameter) and each model's curve t(D, M) (one line style per model);
- ``predicted_vs_measured.png``: LOO predicted t against the true t, and LOO forward M against measured M,
  one marker per method;
- ``comparison.csv``: the comparison table.
"""

from __future__ import annotations

import csv
import warnings
from pathlib import Path

import numpy as np

from design.models.data import TrainingData
from design.models.validation import TABLE_COLUMNS, CVResult, table_rows

_STYLES = ["-", "--", ":", "-.", (0, (5, 1, 1, 1))]


def write_report(out_dir, *, data: TrainingData, models: dict, results: list[CVResult] | None = None) -> list[Path]:
    """Write the plots (and the table when ``results`` are given) into ``out_dir``; returns the files written.

    Parameters
    ----------
    out_dir : path
    data : TrainingData
        The campaign's ok tubes.
    models : dict of str -> ThicknessModel
        The models to draw (e.g. every method, or the one trained).
    results : list of CVResult, optional
        Cross-validation results; adds the predicted-vs-measured plot and ``comparison.csv``.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = []

    # the diameters tested most often (the campaign grid), else evenly spread quantiles; one panel each
    values, counts = np.unique(np.round(data.diameter_mm, 2), return_counts=True)
    if np.sum(counts >= 3) >= 2:
        d_levels = np.sort(values[np.argsort(-counts, kind="stable")[:min(5, int(np.sum(counts >= 3)))]])
    else:
        d_levels = np.quantile(data.diameter_mm, np.linspace(0, 1, 5)).round(1)
    m = np.geomspace(data.metric_per_mm.min() * 0.7, data.metric_per_mm.max() * 1.3, 300)
    fig, axes = plt.subplots(1, d_levels.size, figsize=(3.2 * d_levels.size, 4.2), sharey=True, squeeze=False)
    for ax, d in zip(axes[0], d_levels):
        sel = np.abs(data.diameter_mm - d) <= 0.05 * d
        ax.scatter(data.metric_per_mm[sel], data.thickness_mm[sel], color="k", s=16, zorder=3,
                   label="campaign tubes (D within 5 %)")
        for k, (name, model) in enumerate(models.items()):
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                t = model.thickness_mm(np.full_like(m, d), m)
            ax.plot(m, t, linestyle=_STYLES[k % len(_STYLES)], lw=1.4, label=name)
        ax.set_xscale("log")
        ax.set_title(f"D = {d:g} mm")
        ax.set_xlabel("M = phi / s (rad/mm)")
    axes[0, 0].set_ylabel("wall thickness t (mm)")
    axes[0, 0].legend(fontsize=7)
    fig.suptitle("t(D, M): campaign tubes and each model's curve (clipped to the printable range)")
    fig.tight_layout()
    path = out / "thickness_vs_metric.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    written.append(path)

    if results:
        fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 5))
        markers = "os^vDP*"
        for k, r in enumerate(results):
            a1.scatter(data.thickness_mm, r.loo_thickness_mm, s=14, marker=markers[k % len(markers)], label=r.method)
            a2.scatter(data.metric_per_mm, r.loo_metric_per_mm, s=14, marker=markers[k % len(markers)],
                       label=r.method)
        lim = [data.thickness_mm.min() * 0.9, data.thickness_mm.max() * 1.05]
        a1.plot(lim, lim, "k-", lw=0.8)
        a1.set_xlabel("true wall t (mm)")
        a1.set_ylabel("LOO predicted t(D, M measured) (mm)")
        mlim = [data.metric_per_mm.min() * 0.8, data.metric_per_mm.max() * 1.2]
        a2.plot(mlim, mlim, "k-", lw=0.8)
        a2.set_xscale("log")
        a2.set_yscale("log")
        a2.set_ylim(mlim[0] / 3, mlim[1] * 3)
        a2.set_xlabel("measured M (rad/mm)")
        a2.set_ylabel("LOO forward M(D, t) (rad/mm)")
        a1.legend(fontsize=8)
        fig.suptitle("leave-one-out: predicted against measured")
        fig.tight_layout()
        path = out / "predicted_vs_measured.png"
        fig.savefig(path, dpi=120)
        plt.close(fig)
        written.append(path)

        path = out / "comparison.csv"
        with open(path, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow([c[0] for c in TABLE_COLUMNS])
            w.writerows(table_rows(results))
        written.append(path)
    return written
