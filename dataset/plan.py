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

Every input is checked before anything is drawn (:func:`check_plan_options`), and every loop is bounded: a
plan is printed and tested by hand, so sizes beyond :data:`MAX_GRID` per grid axis or :data:`MAX_TUBES`
tubes are typos, and a request for more random tubes than the feasible region holds at the printer's
resolution is refused with the number it does hold (the tubes must be distinct).
"""

from __future__ import annotations

import csv
import io
import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dataset.csvio import CsvError, RowError, parse_number, read_rows
from dataset.record import check_sample_id

PLAN_COLUMNS = ("sample_id", "material", "diameter_mm", "thickness_mm", "length_mm", "notes")

#: Most diameters or walls per diameter on the grid (50 x 50 = 2500 tubes is already beyond any campaign).
MAX_GRID = 50
#: Most tubes in one plan (grid and random together): each is printed and bend-tested by hand.
MAX_TUBES = 2500
#: A plan CSV with more problems than this is reported up to here (it is probably not a plan at all).
MAX_REPORTED_ERRORS = 50
#: Largest outer diameter and longest tube a plan may ask for, mm.  Generous bounds for a desk-top bend rig
#: (its vise and camera frame take tubes of about 6-14 mm by 100 mm): they catch typos and keep the
#: feasible region's lattice small, they are not the rig's limits (``campaign run`` checks the rig's own).
MAX_DIAMETER_MM = 100.0
MAX_LENGTH_MM = 1000.0
#: Printer resolution the random tubes are rounded to, mm.
RESOLUTION_MM = 0.1

#: A material label: it names campaigns and lands in CSV cells and file metadata, so plain characters only.
MATERIAL_RE = re.compile(r"^[A-Za-z0-9](?:[A-Za-z0-9_.+ -]{0,62}[A-Za-z0-9_.+-])?$")


def check_material(material: str) -> str:
    """Return ``material`` if it is a usable label, else raise ValueError saying why.

    >>> check_material("tpu-a")
    'tpu-a'
    >>> check_material(" ")
    Traceback (most recent call last):
    ...
    ValueError: material ' ' is not usable: use 1-64 letters, digits, spaces, '_', '-', '.' or '+', starting with a letter or digit and not ending in a space (for example tpu-a)
    """
    if not isinstance(material, str) or not MATERIAL_RE.match(material):
        raise ValueError(f"material {material!r} is not usable: use 1-64 letters, digits, spaces, '_', '-', '.' or "
                         "'+', starting with a letter or digit and not ending in a space (for example tpu-a)")
    return material


class PlanOptionError(ValueError):
    """A plan option that cannot make a sane plan: ``option`` (the :func:`make_plan` keyword), its ``value``
    and the ``rule`` it breaks (the CLI words it with its own option names)."""

    def __init__(self, option: str, value, rule: str):
        self.option, self.value, self.rule = option, value, rule
        super().__init__(f"{option}={value!r}: {rule}")


def _range(option: str, value, what: str, *, hi_max: float) -> tuple[float, float]:
    try:
        lo, hi = (float(v) for v in value)
    except (TypeError, ValueError):
        raise PlanOptionError(option, value, f"the {what} must be two numbers LO, HI in mm") from None
    if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo < hi <= hi_max):
        raise PlanOptionError(option, value, f"the {what} must be 0 < LO < HI <= {hi_max:g} mm")
    return lo, hi


def check_plan_options(*, material: str, grid: tuple[int, int], n_random: int, d_range_mm, t_range_mm,
                       min_bore_mm: float, length_mm: float) -> None:
    """Refuse plan options that cannot make a sane plan, naming the option and the allowed range.

    Raises
    ------
    PlanOptionError
        A blank or unusable material, a grid axis outside 1..MAX_GRID, a random count that is not >= 0,
        more than MAX_TUBES tubes, a diameter or wall range that is not 0 < LO < HI (diameters up to
        MAX_DIAMETER_MM), a negative bore, or a length outside (0, MAX_LENGTH_MM] mm.

    >>> check_plan_options(material="m", grid=(0, 0), n_random=0, d_range_mm=(6, 14), t_range_mm=(1, 6),
    ...                    min_bore_mm=2, length_mm=100)
    Traceback (most recent call last):
    ...
    dataset.plan.PlanOptionError: grid=(0, 0): each of N_D and N_t must be 1 to 50
    """
    try:
        check_material(material)
    except ValueError as exc:
        raise PlanOptionError("material", material, "not usable: " + str(exc).split(": ", 1)[-1]) from None
    try:
        n_d, n_t = (int(v) for v in grid)
    except (TypeError, ValueError):
        raise PlanOptionError("grid", grid, "give two counts N_D, N_t") from None
    if not (1 <= n_d <= MAX_GRID and 1 <= n_t <= MAX_GRID):
        raise PlanOptionError("grid", grid, f"each of N_D and N_t must be 1 to {MAX_GRID}")
    if isinstance(n_random, bool) or not isinstance(n_random, (int, np.integer)) or n_random < 0:
        raise PlanOptionError("n_random", n_random, "the number of random tubes must be a count >= 0")
    if n_d * n_t + n_random > MAX_TUBES:
        raise PlanOptionError("n_random", n_random, f"{n_d * n_t} on the grid + {n_random} random tubes: a plan "
                                                    f"holds at most {MAX_TUBES} tubes")
    _range("d_range_mm", d_range_mm, "diameter range", hi_max=MAX_DIAMETER_MM)
    _range("t_range_mm", t_range_mm, "wall thickness range", hi_max=MAX_DIAMETER_MM / 2)
    if not (isinstance(min_bore_mm, (int, float)) and math.isfinite(min_bore_mm) and min_bore_mm >= 0):
        raise PlanOptionError("min_bore_mm", min_bore_mm, "the smallest bore must be >= 0 mm")
    if not (isinstance(length_mm, (int, float)) and math.isfinite(length_mm) and 0 < length_mm <= MAX_LENGTH_MM):
        raise PlanOptionError("length_mm", length_mm, f"the tube length must be > 0 and <= {MAX_LENGTH_MM:g} mm")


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


def feasible_lattice(*, d_range_mm=(6.0, 14.0), t_range_mm=(1.0, 6.0), min_bore_mm=2.0,
                     resolution_mm=RESOLUTION_MM) -> np.ndarray:
    """Every distinct tube the random part can draw: the feasible (D, t) at ``resolution_mm``.

    Returns
    -------
    (K, 2) float, mm
        Rows (D, t), rounded as :func:`random_points` rounds its draws.

    >>> len(feasible_lattice())  # the paper's region: D 6-14 mm, t 1-6 mm, bore >= 2 mm
    2489
    """
    d_lo, d_hi = d_range_mm
    t_lo, t_hi = t_range_mm
    k = np.arange(math.floor(d_lo / resolution_mm), math.ceil(d_hi / resolution_mm) + 1)
    d = np.round(k * resolution_mm, 2)
    d = d[(d >= d_lo) & (d <= d_hi)]
    j = np.arange(math.floor(t_lo / resolution_mm), math.ceil(t_hi / resolution_mm) + 1)
    t = np.round(j * resolution_mm, 2)
    t = t[t >= t_lo]
    dd, tt = np.meshgrid(d, t, indexing="ij")
    ok = tt <= max_thickness_mm(dd, t_hi_mm=t_hi, min_bore_mm=min_bore_mm)
    return np.column_stack([dd[ok], tt[ok]])


def random_points(n: int, *, rng: np.random.Generator, d_range_mm=(6.0, 14.0), t_range_mm=(1.0, 6.0),
                  min_bore_mm=2.0, resolution_mm=RESOLUTION_MM, avoid: np.ndarray | None = None) -> np.ndarray:
    """``n`` points uniform by area over the feasible region, rounded to ``resolution_mm`` (a printer does
    not do better) and distinct from each other and from ``avoid`` (rows (D, t), mm).

    Bounded: ``n`` larger than the distinct tubes the region holds (:func:`feasible_lattice`, less
    ``avoid``) is refused at once; and should rejection sampling not have placed them all within its
    tries (``n`` close to that number: the last free points are rarely hit), the rest are drawn from the
    free lattice points with the same generator, so the result is still seeded.

    Raises
    ------
    PlanOptionError
        ``n`` is negative, or more than the region holds (the message gives how many it does).
    """
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 0:
        raise PlanOptionError("n_random", n, "the number of random tubes must be a count >= 0")
    d_lo, d_hi = d_range_mm
    t_lo, t_hi = t_range_mm
    taken = {tuple(p) for p in np.round(np.asarray(avoid if avoid is not None else np.empty((0, 2))), 2)}
    lattice = feasible_lattice(d_range_mm=d_range_mm, t_range_mm=t_range_mm, min_bore_mm=min_bore_mm,
                               resolution_mm=resolution_mm)
    free = [tuple(p) for p in lattice.tolist() if tuple(p) not in taken]
    if n > len(free):
        raise PlanOptionError("n_random", n, f"the feasible region (D {d_lo:g}-{d_hi:g} mm, t {t_lo:g}-{t_hi:g} mm, "
                              f"bore >= {min_bore_mm:g} mm) holds only {len(free)} distinct tubes at "
                              f"{resolution_mm:g} mm resolution besides the {len(taken)} on the grid; ask for at "
                              f"most {len(free)} random tubes, or widen the diameter or wall range")
    out: list[tuple[float, float]] = []
    # the first draws are the plans this sampler always made with a seed; the bound only bites near capacity
    for _ in range(20000 + 100 * n):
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
    if len(out) < n:  # what is left, uniformly among the free lattice points
        rest = [p for p in free if p not in taken]
        out.extend(rest[i] for i in rng.choice(len(rest), size=n - len(out), replace=False))
    return np.array(out, dtype=float).reshape(-1, 2)


def make_plan(*, material: str, seed: int = 1, grid: tuple[int, int] = (5, 5), n_random: int = 20,
              d_range_mm=(6.0, 14.0), t_range_mm=(1.0, 6.0), min_bore_mm: float = 2.0,
              length_mm: float = 100.0, prefix: str = "S") -> list[PlannedSample]:
    """The calibration plan: the grid (``grid`` = (n_D, n_t)) then ``n_random`` seeded random tubes.

    >>> plan = make_plan(material="tpu-a", seed=1)
    >>> len(plan), plan[0], plan[-1].notes
    (45, PlannedSample(sample_id='S01', material='tpu-a', diameter_mm=6.0, thickness_mm=1.0, length_mm=100.0, notes='grid D 1/5, t 1/5'), 'random (seed 1)')

    Raises
    ------
    ValueError
        Options that cannot make a sane plan (:func:`check_plan_options`), or more random tubes than the
        feasible region holds.
    """
    check_plan_options(material=material, grid=grid, n_random=n_random, d_range_mm=d_range_mm,
                       t_range_mm=t_range_mm, min_bore_mm=min_bore_mm, length_mm=length_mm)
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
    for n_rows, (line, row) in enumerate(rows, start=1):
        # bounded like a generated plan; reading on through a runaway file would only pile up errors
        if n_rows > MAX_TUBES:
            errors.append(RowError(line, "", f"more than {MAX_TUBES} samples: split the plan into campaigns"))
            break
        if len(errors) >= MAX_REPORTED_ERRORS:
            errors.append(RowError(line, "", f"stopped reading after {MAX_REPORTED_ERRORS} problems"))
            break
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
        else:
            try:
                check_material(row["material"])
            except ValueError as exc:
                errors.append(RowError(line, "material", str(exc)))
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
