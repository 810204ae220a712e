"""The jobs that travel to workers (a pool process or a Dask worker): module-level, arrays in, arrays out.

Each takes what the coordinator read (mesh arrays, a per-vertex field, a model object, pixels) and returns
what the coordinator writes; none opens or writes a file, so a worker needs no shared disk and one that dies
leaves nothing behind (docs/scale.md).
"""

from __future__ import annotations

import numpy as np


def hollow_part(vertices, faces, thickness, *, grid: int, thin_wall: str = "refuse", progress=None) -> dict:
    """Hollow one mesh (``design.hollow.hollow`` with its output checks).

    Parameters
    ----------
    vertices : (n, 3) float, mm
    faces : (m, 3) int
    thickness : float or (n,) float, mm
        The wall, uniform or per vertex.
    grid : int
        Grid nodes along the longest side.
    thin_wall : {"refuse", "warn"}
    progress : callable(stage, fraction), optional
        Only where the job runs in the caller's process.

    Returns
    -------
    dict
        ``vertices`` (k, 3) float64 mm and ``faces`` (l, 3) int64 of the hollowed mesh (outer surface
        first), and ``report`` (``HollowResult.report``).

    Raises
    ------
    design.hollow.HollowError
        Walls too thin for the grid (with ``thin_wall="refuse"``), and other reasons it says.
    """
    import trimesh

    from design.hollow import hollow

    mesh = trimesh.Trimesh(np.asarray(vertices, dtype=float), np.asarray(faces), process=False)
    t = thickness if np.ndim(thickness) == 0 else np.asarray(thickness, dtype=float)
    res = hollow(mesh, t, grid=int(grid), thin_wall=thin_wall, progress=progress)
    return {"vertices": np.asarray(res.mesh.vertices), "faces": np.asarray(res.mesh.faces), "report": res.report}


def design_tube_part(model, points_mm, *, diameter_mm: float, length_mm: float, method: str, grid: int) -> dict:
    """Design one tube's wall for a target curve and hollow it.

    Returns
    -------
    dict
        ``design`` (design.tube.TubeDesign), ``vertices``/``faces`` of the hollowed tube (mm) and
        ``hollowing`` (the hollowing report).
    """
    from bendlab.closed_loop import hollow_design
    from design.tube import design_tube

    des = design_tube(model, np.asarray(points_mm, dtype=float), diameter_mm=float(diameter_mm),
                      length_mm=float(length_mm), method=method)
    mesh, report = hollow_design(des, grid=int(grid))
    return {"design": des, "vertices": np.asarray(mesh.vertices), "faces": np.asarray(mesh.faces),
            "hollowing": report}


def verify_photo(image, design_doc: dict, *, calibration=None, mm_per_px=None, clamp: str = "left",
                 background=None, tolerance_pct: float = 1.5) -> dict:
    """Measure one photo's centerline and compare it with its design.

    Parameters
    ----------
    image : (h, w, 3) uint8 array
        The photo's pixels.
    design_doc : dict
        The design.json document.
    calibration : vision.calibration.Calibration, optional
    mm_per_px : float, optional, mm/px
    background : (h, w, 3) uint8 array, optional
        The empty rig, same view.

    Returns
    -------
    dict
        ``measurement`` (vision.Measurement) and ``verification`` (design.verify.Verification).
    """
    from bendlab.closed_loop import measure_image, verify_design

    meas = measure_image(image, calibration=calibration, mm_per_px=mm_per_px, clamp=clamp, background=background,
                         diameter_mm=design_doc.get("diameter_mm"))
    return {"measurement": meas, "verification": verify_design(design_doc, meas, tolerance_pct=tolerance_pct)}
