"""Compare a printed part's measured centerline with its designed curve (the paper's Fig. 8 figure).

The measured centerline (from vision, clamp frame) is aligned with the designed one at the clamp: both
start at the clamp point and leave along the clamped direction, which the vision frame already gives; a
residual rotation of the clamp (a part not seated square in the vise) is removed by rotating the measured
curve so its first 5 % leave along the designed curve's direction.  The figure is the maximal deviation in
y as a percentage of the free length (the paper quotes 1.08 %, 1.52 %, 1.34 %).  A photo of a different tube
(wrong diameter or length) is flagged, never passed.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from design.curves import arc_length_mm, y_deviation_mm


@dataclass(frozen=True)
class Verification:
    """Outcome of comparing a measured centerline with the design.

    Attributes
    ----------
    max_deviation_pct, rms_deviation_pct : float, % of the free length
    max_deviation_mm : float, mm
    tolerance_pct : float, %
    passed : bool
        Within tolerance and the photo shows the designed tube.
    problems : list of str
        Why it did not pass (deviation, diameter or length mismatch).
    x_mm, dy_mm : (K,) float, mm
        Where the deviation was evaluated and its value.
    clamp_rotation_deg : float, deg
        Rotation applied to align the clamped direction.
    """

    max_deviation_pct: float
    rms_deviation_pct: float
    max_deviation_mm: float
    tolerance_pct: float
    passed: bool
    problems: list = field(default_factory=list)
    x_mm: np.ndarray = field(default=None, repr=False)
    dy_mm: np.ndarray = field(default=None, repr=False)
    clamp_rotation_deg: float = 0.0
    measured_diameter_mm: float | None = None
    measured_length_mm: float | None = None

    def to_json_dict(self) -> dict:
        return {
            "max_deviation_pct": self.max_deviation_pct,
            "rms_deviation_pct": self.rms_deviation_pct,
            "max_deviation_mm": self.max_deviation_mm,
            "tolerance_pct": self.tolerance_pct,
            "pass": self.passed,
            "problems": list(self.problems),
            "clamp_rotation_deg": self.clamp_rotation_deg,
            "measured_diameter_mm": self.measured_diameter_mm,
            "measured_length_mm": self.measured_length_mm,
        }


def _initial_direction(points, frac=0.05):
    s = arc_length_mm(points)
    k = max(2, int(np.searchsorted(s, frac * s[-1])) + 1)
    p = points[:k]
    # least-squares line through the clamp point
    d = p - p[0]
    _, _, vt = np.linalg.svd(d, full_matrices=False)
    v = vt[0] if vt[0] @ (p[-1] - p[0]) > 0 else -vt[0]
    return np.arctan2(v[1], v[0])


def verify_centerline(
    measured_mm,
    designed_mm,
    *,
    free_length_mm: float,
    diameter_mm: float | None = None,
    measured_diameter_mm: float | None = None,
    tolerance_pct: float = 1.5,
    diameter_tolerance: float = 0.05,
    length_tolerance: float = 0.03,
    align_clamp: bool = True,
) -> Verification:
    """Deviation of a measured centerline from the designed one, with pass/fail.

    Parameters
    ----------
    measured_mm : (N, 2) float, mm
        Measured centerline, clamp to tip, clamp frame.
    designed_mm : (M, 2) float, mm
        Designed (target) centerline, clamp to tip, clamp frame.
    free_length_mm : float, mm
        The design's free length; the deviation is given in % of it.
    diameter_mm, measured_diameter_mm : float, optional, mm
        Designed and measured outer diameter; a mismatch beyond ``diameter_tolerance`` (relative) fails.
    tolerance_pct : float, %
        Largest allowed max deviation.
    length_tolerance : float
        Allowed relative mismatch of the measured arc length and the free length.
    align_clamp : bool
        Rotate the measured curve so that its clamped direction matches the design's.

    Returns
    -------
    Verification
    """
    m = np.asarray(measured_mm, dtype=float)
    d = np.asarray(designed_mm, dtype=float)
    for name, c in (("measured", m), ("designed", d)):
        if c.ndim != 2 or c.shape[1] != 2 or len(c) < 4:
            raise ValueError(f"the {name} centerline must be an (N, 2) array of at least 4 points, mm")
    problems: list[str] = []
    m = m - m[0]
    d = d - d[0]
    rot = 0.0
    if align_clamp:
        rot = _initial_direction(d) - _initial_direction(m)
        c, s = np.cos(rot), np.sin(rot)
        m = m @ np.array([[c, s], [-s, c]])
    length = float(arc_length_mm(m)[-1])
    if abs(length - free_length_mm) > length_tolerance * free_length_mm:
        problems.append(
            f"the measured tube is {length:.1f} mm long (clamp to tip) but the design's free length is "
            f"{free_length_mm:.1f} mm: is this the designed part, clamped at the designed point?"
        )
    if diameter_mm is not None and measured_diameter_mm is not None:
        if abs(measured_diameter_mm - diameter_mm) > diameter_tolerance * diameter_mm:
            problems.append(
                f"the measured diameter is {measured_diameter_mm:.2f} mm but the design's is {diameter_mm:.2f} mm:"
                " this photo shows a different tube"
            )
    x, dy = y_deviation_mm(m, d)
    if x.size < 4 or (x[-1] - x[0]) < 0.8 * min(m[-1, 0], d[-1, 0]):
        problems.append("the measured and designed curves overlap over less than 80 % of their x range")
    max_mm = float(np.max(np.abs(dy))) if dy.size else float("inf")
    rms_mm = float(np.sqrt(np.mean(dy**2))) if dy.size else float("inf")
    max_pct = max_mm / free_length_mm * 100.0
    if max_pct > tolerance_pct:
        problems.append(f"max deviation {max_pct:.2f} % of the length exceeds the tolerance {tolerance_pct:.2f} %")
    return Verification(
        max_deviation_pct=max_pct, rms_deviation_pct=rms_mm / free_length_mm * 100.0, max_deviation_mm=max_mm,
        tolerance_pct=tolerance_pct, passed=not problems, problems=problems, x_mm=x, dy_mm=dy,
        clamp_rotation_deg=float(np.rad2deg(rot)), measured_diameter_mm=measured_diameter_mm,
        measured_length_mm=length,
    )


def plot_verification(path, *, designed_mm, measured_mm, verification: Verification, title: str = "") -> None:
    """Write a Fig. 8-style plot: designed dashed, measured solid, with the deviation figures."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    d = np.asarray(designed_mm)
    m = np.asarray(measured_mm)
    fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=120)
    ax.plot(d[:, 0], d[:, 1], "--", color="tab:blue", lw=2, label="designed")
    ax.plot(m[:, 0], m[:, 1], "-", color="tab:red", lw=1.5, label="measured")
    ax.invert_yaxis()  # y points toward the deflection (down on the rig)
    ax.set_aspect("equal")
    ax.set_xlabel("x along the clamped direction (mm)")
    ax.set_ylabel("y, deflection (mm)")
    v = verification
    verdict = "PASS" if v.passed else "FAIL"
    ax.set_title(f"{title}  max dev {v.max_deviation_pct:.2f} %  rms {v.rms_deviation_pct:.2f} %  {verdict}".strip())
    ax.legend(loc="lower left")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
