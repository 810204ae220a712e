"""The closed loop of the paper's Fig. 8, composed from the packages: design a tube, hollow it, load the
hollowed part (its real cross-sections) into the simulated rig, bend-test and photograph it, verify."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

import mechanics


def load_target(path) -> np.ndarray:
    """Read a target curve file: ``{"points_mm": [[x, y], ...]}`` (or a bare list), clamp to tip, mm."""
    p = Path(path)
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ValueError(f"{p}: target curve file not found") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"{p}: not a JSON target curve ({exc})") from None
    pts = data.get("points_mm") if isinstance(data, dict) else data
    try:
        arr = np.asarray(pts, dtype=float)
    except (TypeError, ValueError):
        arr = np.empty(0)
    if arr.ndim != 2 or arr.shape[1] != 2 or len(arr) < 4:
        raise ValueError(f"{p}: expected 'points_mm': a list of at least 4 [x, y] pairs in mm, clamp to tip")
    return arr


def save_target(path, points_mm, *, note: str = "") -> None:
    """Write a target curve file (the format :func:`load_target` reads)."""
    Path(path).write_text(json.dumps({"points_mm": np.asarray(points_mm).tolist(), "units": "mm",
                                      "frame": "clamp: x along the clamped direction, y toward the deflection",
                                      "note": note}, indent=1))


def hollow_design(design, *, grid: int = 256, n_around: int = 96, progress=None):
    """Hollow a straight rod (along +z, clamped end at z = 0) to the designed wall.

    ``progress(stage, fraction)``, if given, is handed to ``design.hollow.hollow``.
    Returns (hollowed trimesh, hollowing report dict).
    """
    from design.hollow import capped_cylinder, hollow

    # rings every 1 mm: the thickness field is interpolated between vertices
    rings = int(np.ceil(design.length_mm)) + 1
    rod = capped_cylinder(diameter_mm=design.diameter_mm, length_mm=design.length_mm, rings=rings, segments=n_around)
    wall = design.thickness_along_part(rod.vertices[:, 2])
    result = hollow(rod, wall, grid=grid, progress=progress)
    return result.mesh, result.report


def write_tube_design(design, model, *, model_ref: dict, out, grid: int = 256, progress=None) -> dict:
    """Write a designed tube's files into ``out``: design.json, tube.stl (hollowed) and thickness.png.

    What ``bendlab design-tube`` and the studio's tube page both write (one function, the same files).

    Parameters
    ----------
    design : design.tube.TubeDesign
    model : ThicknessModel
        The model the design came from (its ``method`` is recorded).
    model_ref : dict
        How design.json names the model (``{"path": ...}`` from the CLI, ``{"id", "sha256"}`` from the
        studio); its ``method`` is added.
    out : path
        Output folder, created if missing.
    grid : int
        Hollowing grid resolution (cells along the longest side).
    progress : callable, optional
        ``progress(stage, fraction)`` of the hollowing (``design.hollow.hollow``'s), for a progress bar.

    Returns
    -------
    dict
        The design document as written to design.json.
    """
    mesh, report = hollow_design(design, grid=grid, progress=progress)
    return write_tube_files(design, model, model_ref=model_ref, out=out, mesh=mesh, hollowing=report)


def write_tube_files(design, model, *, model_ref: dict, out, mesh, hollowing: dict) -> dict:
    """Write design.json, tube.stl and thickness.png of a design already hollowed (``hollow_design``).

    The writing half of :func:`write_tube_design`, for a batch whose hollowing ran elsewhere; the files are
    the same.  Each file is written beside its final name and renamed, so none is ever half-written.
    """
    from dataset.atomic import atomic_path, write_text_atomic
    from design.meshio import write_mesh

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    with atomic_path(out / "tube.stl") as tmp:
        write_mesh(tmp, mesh.vertices, mesh.faces, file_type="stl")
    doc = design.to_json_dict()
    doc["model"] = dict(model_ref) | {"method": getattr(model, "method", "?")}
    doc["mesh"] = {"path": "tube.stl", "hollowing": hollowing}
    write_text_atomic(out / "design.json", json.dumps(doc, indent=1, default=float))
    with atomic_path(out / "thickness.png") as tmp:
        plot_tube_design(design, tmp)
    return doc


def plot_tube_design(des, path) -> None:
    """The designed wall t(s) over the asked-for one, and the target and predicted curves (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a1, a2) = plt.subplots(2, 1, figsize=(6.4, 5.6), dpi=110)
    a1.plot(des.s_mm, des.thickness_mm, "-", label="designed wall")
    a1.plot(des.s_mm, des.wanted_thickness_mm, ":", label="asked for (NaN: unreachable)")
    a1.set_xlabel("s from the clamp (mm)")
    a1.set_ylabel("wall t (mm)")
    a1.legend()
    a2.plot(des.target_mm[:, 0], des.target_mm[:, 1], "--", label="target")
    a2.plot(des.predicted_mm[:, 0], des.predicted_mm[:, 1], "-", label="predicted")
    a2.invert_yaxis()
    a2.set_aspect("equal")
    a2.set_xlabel("x (mm)")
    a2.set_ylabel("y (mm)")
    a2.legend()
    a2.set_title(f"{des.method}: predicted max deviation {des.predicted_max_deviation_pct:.2f} %")
    fig.tight_layout()
    fig.savefig(path, format="png")
    plt.close(fig)


def tube_from_part(mesh, *, length_mm: float, step_mm: float = 1.0) -> mechanics.Tube:
    """The physics of a printed straight part, from its own cross-sections (not from the intended wall).

    Stations every ``step_mm`` along +z (the part as :func:`hollow_design` makes it, clamped end at z = 0),
    from the mesh's material cross-sections (outer minus inner loops).
    The first and last half step are taken from the nearest interior station (a section exactly on an end
    cap is degenerate).
    """
    from design.sections import section_profile

    s = np.arange(step_mm / 2, length_mm, step_mm)
    d, i = section_profile(mesh, origin=np.zeros(3), direction=np.array([0.0, 0.0, 1.0]), s_mm=s)
    d, i = np.asarray(d, dtype=float), np.asarray(i, dtype=float)
    ok = np.isfinite(d) & np.isfinite(i) & (i > 0)
    if ok.sum() < 2:
        raise ValueError("the part has no usable cross-sections along +z: is it a straight tube along z?")
    s, d, i = s[ok], d[ok], i[ok]
    s = np.concatenate([[0.0], s, [length_mm]])
    d = np.concatenate([[d[0]], d, [d[-1]]])
    i = np.concatenate([[i[0]], i, [i[-1]]])
    return mechanics.Tube(float(length_mm), s, d, i)


def demo_targets(*, free_length_mm: float = 90.0, force_n: float = 0.373, diameter_mm: float = 10.0,
                 modulus_mpa: float = 10.6) -> dict:
    """Three target bends for the demo, each the shape of a wall profile under the load case.

    They are drawn as physics shapes of a material of ``modulus_mpa`` (pass the calibrated material's
    effective modulus so that they are reachable with printable walls), and they differ in where the tube
    should be soft: a taper (soft at the clamp), a hinge in the middle and a soft tip.  Only the curves are
    handed to the design; it has to find the walls from the learned model.
    """
    s = np.linspace(0.0, free_length_mm, 181)
    walls = {
        "taper": 1.2 + 1.3 * s / free_length_mm,
        "mid-hinge": 2.6 - 1.4 * np.exp(-(((s - 0.5 * free_length_mm) / (0.15 * free_length_mm)) ** 2)),
        "soft-tip": 2.4 - 1.2 / (1 + np.exp(-(s - 0.6 * free_length_mm) / 4.0)),
    }
    out = {}
    for name, wall in walls.items():
        ei = modulus_mpa * mechanics.second_moment_mm4(diameter_mm, wall)
        shape = mechanics.shape_varying_section((s, ei), length_mm=free_length_mm, force_n=force_n, n_points=91)
        out[name] = shape.points_mm()
    return out


def verify_design(design_doc: dict, measurement, *, tolerance_pct: float = 1.5, report=None):
    """Verify a vision measurement against a design.json document; optionally write the Fig. 8 plot."""
    from design.verify import plot_verification, verify_centerline

    designed = np.asarray(design_doc["target_curve_mm"], dtype=float)
    ver = verify_centerline(
        measurement.centerline_mm, designed, free_length_mm=float(design_doc["free_length_mm"]),
        diameter_mm=float(design_doc["diameter_mm"]), measured_diameter_mm=float(measurement.diameter_mm),
        tolerance_pct=tolerance_pct,
    )
    if report is not None:
        plot_verification(report, designed_mm=designed, measured_mm=measurement.centerline_mm, verification=ver,
                          title=str(design_doc.get("method", "")))
    return ver


def measure_file(photo, *, calibration=None, mm_per_px=None, clamp: str = "left", background=None,
                 diameter_mm: float | None = None):
    """Read a photo file and measure it with vision; raises ValueError (VisionError) with the reason.

    ``background`` is the path of an empty-rig photo (same view, no part); ``diameter_mm`` the part's outer
    diameter, mm (picks it among tube-like bands).
    """
    import vision

    if calibration is None and mm_per_px is None:
        raise ValueError("give the scale: --calibration cal.json (from camera calibrate) or --mm-per-px S")
    cal = None
    if calibration is not None:
        from vision.calibration import load_calibration

        cal = load_calibration(calibration)
    image = vision.read_image(photo)
    empty = vision.read_image(background) if background is not None else None
    return measure_image(image, calibration=cal, mm_per_px=mm_per_px, clamp=clamp, background=empty,
                         diameter_mm=diameter_mm)


def measure_image(image, *, calibration=None, mm_per_px=None, clamp: str = "left", background=None,
                  diameter_mm: float | None = None):
    """:func:`measure_file` on pixels already read (``calibration`` a loaded one, ``background`` pixels)."""
    import vision

    # the design's diameter picks the part among tube-like bands; a part of another diameter is for the
    # verification to report (a different tube), not for the measurement to refuse
    return vision.measure_photo(image, mm_per_px=mm_per_px, calibration=calibration, clamp=clamp,
                                background=background, diameter_mm=None if diameter_mm is None else float(diameter_mm),
                                diameter_tolerance=None)
