"""The calibration plan: which tubes to print and test, as a CSV a technician can read, print and edit.

The paper's campaign (Sec. 4.1) is 45 tubes of 100 mm, D 6-14 mm, t 1-6 mm, "25 spaced uniformly across D
and t" and 20 at random.  A rectangular grid does not fit that range: a tube needs a bore, and a 6 mm tube
cannot have a 6 mm wall.  The paper is vague here; we take the physically meaningful constraint, a bore
*diameter* of at least ``min_bore_mm``::

    D - 2 t >= min_bore_mm     i.e.   t <= t_max(D) = min(t_hi, (D - min_bore_mm) / 2)

(with the default 2 mm bore, t_max is 2 mm at D = 6 mm and exactly the paper's 6 mm at D = 14 mm).

Layout of the 25 (:func:`grid_points`): a boundary-fitted grid.  ``n_d`` diameters evenly spaced over
[D_lo, D_hi]; at each diameter ``n_t`` thicknesses evenly spaced over that diameter's whole feasible range
[t_lo, t_max(D)].  So every diameter is tested from its thinnest to its thickest printable wall (what the
thickness model needs at each D), the region's boundary is on the grid, and points at one D share it
(``M`` falling with ``t`` at fixed ``D`` can be read straight off the table).  The price: where the feasible
range is narrow (small D) the points are closer together per mm of t.  The random 20 (:func:`random_points`)
are drawn uniformly *by area* over the feasible region (rejection sampling, seeded), which weights the wide
part of the region where the grid is sparse.
"""

from __future__ import annotations

import csv
import io
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dataset.csvio import CsvError, RowError, parse_number, read_rows
from dataset.record import check_sample_id

PLAN_COLUMNS = ("sample_id", "material", "diameter_mm", "thickness_mm", "length_mm", "notes")


@dataclass(frozen=True)
class PlannedSample:
    """One tube to print and test (mm)."""

    sample_id: str
    material: str
    diameter_mm: float
    thickness_mm: float
    length_mm: float
    notes: str = ""


def max_thickness_mm(diameter_mm, *, t_hi_mm: float, min_bore_mm: float):
    """Thickest feasible wall at each diameter: ``min(t_hi, (D - min_bore) / 2)`` (mm).

    >>> float(max_thickness_mm(6.0, t_hi_mm=6.0, min_bore_mm=2.0)), float(max_thickness_mm(14.0, t_hi_mm=6.0, min_bore_mm=2.0))
    (2.0, 6.0)
    """
    return np.minimum(t_hi_mm, (np.asarray(diameter_mm, dtype=float) - min_bore_mm) / 2.0)


def grid_points(*, d_range_mm=(6.0, 14.0), t_range_mm=(1.0, 6.0), min_bore_mm=2.0, n_d=5, n_t=5) -> np.ndarray:
    """The boundary-fitted grid over the feasible (D, t) region (see the module docstring).

    Returns
    -------
    (n_d * n_t, 2) float, mm
        Rows (D, t), D-major.

    >>> grid_points(n_d=2, n_t=2).tolist()
    [[6.0, 1.0], [6.0, 2.0], [14.0, 1.0], [14.0, 6.0]]
    """
    d_lo, d_hi = d_range_mm
    t_lo, t_hi = t_range_mm
    if max_thickness_mm(d_lo, t_hi_mm=t_hi, min_bore_mm=min_bore_mm) < t_lo:
        raise ValueError(f"no feasible wall at D = {d_lo} mm: t >= {t_lo} mm leaves a bore under "
                         f"{min_bore_mm} mm; raise the smallest diameter or lower min_bore_mm")
    diameters = np.linspace(d_lo, d_hi, n_d)
    rows = []
    for d in diameters:
        t_max = float(max_thickness_mm(d, t_hi_mm=t_hi, min_bore_mm=min_bore_mm))
        for t in np.linspace(t_lo, t_max, n_t):
            rows.append((d, t))
    return np.round(np.array(rows, dtype=float), 2)


def random_points(n: int, *, rng: np.random.Generator, d_range_mm=(6.0, 14.0), t_range_mm=(1.0, 6.0),
                  min_bore_mm=2.0, resolution_mm=0.1, avoid: np.ndarray | None = None) -> np.ndarray:
    """``n`` points uniform by area over the feasible region, rounded to ``resolution_mm`` (a printer does
    not do better) and distinct from each other and from ``avoid`` (rows (D, t), mm)."""
    d_lo, d_hi = d_range_mm
    t_lo, t_hi = t_range_mm
    taken = {tuple(p) for p in np.round(np.asarray(avoid if avoid is not None else np.empty((0, 2))), 2)}
    out: list[tuple[float, float]] = []
    for _ in range(10000 * max(n, 1)):
        if len(out) == n:
            break
        d = round(rng.uniform(d_lo, d_hi) / resolution_mm) * resolution_mm
        t = round(rng.uniform(t_lo, t_hi) / resolution_mm) * resolution_mm
        d, t = round(d, 2), round(t, 2)
        if not (d_lo <= d <= d_hi and t_lo <= t <= max_thickness_mm(d, t_hi_mm=t_hi, min_bore_mm=min_bore_mm)):
            continue
        if (d, t) in taken:
            continue
        taken.add((d, t))
        out.append((d, t))
    if len(out) < n:
        raise ValueError(f"could not place {n} distinct random tubes at {resolution_mm} mm resolution")
    return np.array(out, dtype=float).reshape(-1, 2)


def make_plan(*, material: str, seed: int = 1, grid: tuple[int, int] = (5, 5), n_random: int = 20,
              d_range_mm=(6.0, 14.0), t_range_mm=(1.0, 6.0), min_bore_mm: float = 2.0,
              length_mm: float = 100.0, prefix: str = "S") -> list[PlannedSample]:
    """The calibration plan: the grid (``grid`` = (n_D, n_t)) then ``n_random`` seeded random tubes.

    >>> plan = make_plan(material="tpu-a", seed=1)
    >>> len(plan), plan[0], plan[-1].notes
    (45, PlannedSample(sample_id='S01', material='tpu-a', diameter_mm=6.0, thickness_mm=1.0, length_mm=100.0, notes='grid D 1/5, t 1/5'), 'random (seed 1)')
    """
    n_d, n_t = grid
    g = grid_points(d_range_mm=d_range_mm, t_range_mm=t_range_mm, min_bore_mm=min_bore_mm, n_d=n_d, n_t=n_t)
    r = random_points(n_random, rng=np.random.default_rng(seed), d_range_mm=d_range_mm, t_range_mm=t_range_mm,
                      min_bore_mm=min_bore_mm, avoid=g)
    width = max(2, len(str(len(g) + len(r))))
    plan = []
    for k, (d, t) in enumerate(g):
        notes = f"grid D {k // n_t + 1}/{n_d}, t {k % n_t + 1}/{n_t}"
        plan.append(PlannedSample(f"{prefix}{k + 1:0{width}d}", material, float(d), float(t), float(length_mm), notes))
    for k, (d, t) in enumerate(r, start=len(g)):
        plan.append(PlannedSample(f"{prefix}{k + 1:0{width}d}", material, float(d), float(t), float(length_mm),
                                  f"random (seed {seed})"))
    return plan


def plan_to_csv(plan: list[PlannedSample]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(PLAN_COLUMNS)
    for s in plan:
        w.writerow([s.sample_id, s.material, f"{s.diameter_mm:g}", f"{s.thickness_mm:g}", f"{s.length_mm:g}", s.notes])
    return buf.getvalue()


def write_plan_csv(path: str | Path, plan: list[PlannedSample]) -> None:
    Path(path).write_text(plan_to_csv(plan), encoding="utf-8")


def read_plan_csv(path: str | Path, *, min_bore_mm: float = 0.0) -> list[PlannedSample]:
    """Read (and validate) a plan CSV; every bad line is reported in one :class:`CsvError`.

    Columns: ``sample_id, material, diameter_mm, thickness_mm, length_mm`` and optional ``notes``; lines
    a technician blanks out are skipped.  ``min_bore_mm`` rejects walls that leave too small a bore.
    """
    header, rows = read_rows(path)
    errors: list[RowError] = []
    missing = [c for c in PLAN_COLUMNS[:-1] if c not in header]
    if missing:
        raise CsvError(path, [RowError(1, c, "missing column (the header needs "
                                                 + ", ".join(PLAN_COLUMNS[:-1]) + ")") for c in missing])
    plan: list[PlannedSample] = []
    seen: dict[str, int] = {}
    for line, row in rows:
        if row is None:
            errors.append(RowError(line, "", "more cells than header columns"))
            continue
        bad = len(errors)
        try:
            check_sample_id(row["sample_id"])
        except ValueError as exc:
            errors.append(RowError(line, "sample_id", str(exc)))
        if row["sample_id"] in seen:
            errors.append(RowError(line, "sample_id", f"duplicate of line {seen[row['sample_id']]}"))
        seen.setdefault(row["sample_id"], line)
        if not row["material"]:
            errors.append(RowError(line, "material", "empty"))
        nums = {}
        for col in ("diameter_mm", "thickness_mm", "length_mm"):
            try:
                nums[col] = parse_number(row[col], column=col)
                if nums[col] <= 0:
                    raise ValueError(f"must be > 0 mm, got {nums[col]:g}")
            except ValueError as exc:
                errors.append(RowError(line, col, str(exc)))
        if len(nums) == 3 and nums["diameter_mm"] - 2 * nums["thickness_mm"] < max(min_bore_mm, 1e-9):
            errors.append(RowError(line, "thickness_mm",
                                   f"a {nums['thickness_mm']:g} mm wall leaves a bore of "
                                   f"{nums['diameter_mm'] - 2 * nums['thickness_mm']:g} mm in a "
                                   f"{nums['diameter_mm']:g} mm tube (needs at least {min_bore_mm:g} mm)"))
        if len(errors) == bad:
            plan.append(PlannedSample(row["sample_id"], row["material"], nums["diameter_mm"],
                                      nums["thickness_mm"], nums["length_mm"], row.get("notes", "")))
    if errors:
        raise CsvError(path, errors)
    if not plan:
        raise CsvError(path, [RowError(2, "", "the plan has no samples")])
    return plan
