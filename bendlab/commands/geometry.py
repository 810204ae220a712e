"""Geometry commands: ``skeleton``, ``thickness-field``, ``hollow`` (the design pipeline of paper section 5)."""

from __future__ import annotations

import json
import logging
import time
from pathlib import Path
from typing import Optional

import typer

from bendlab.commands.batching import EXECUTOR, EXECUTOR_CONFIG, finish_batch, run_on, the_one
from bendlab.commands.common import EXIT_FAILED, fail, print_json

log = logging.getLogger(__name__)

_MESH = typer.Argument(..., help="Mesh file: STL, OBJ, PLY, OFF or 3MF.")
_SCALE = typer.Option(None, "--scale-to", help="Rescale so the longest side is this many mm.")
_REPAIR = typer.Option(False, "--repair", help="Repair a mesh that fails the checks (and report it) instead of refusing.")
_JSON = typer.Option(False, "--json", help="Print a machine-readable JSON report on stdout.")
# None: design.meshio.DEFAULT_MAX_TRIANGLES (10 million), not repeated here so the CLI starts without trimesh
_MAX_TRI = typer.Option(None, "--max-triangles", help="Refuse a mesh file with more triangles (default 10 million).")


def _load(mesh_path, scale_to, repair, max_triangles=None):
    try:
        return _load_or_raise(mesh_path, scale_to, repair, max_triangles)
    except ValueError as exc:
        fail(str(exc))


def _status(message):
    """A spinner on stderr while a long step runs (nothing is drawn when stderr is not a terminal)."""
    from rich.console import Console

    return Console(stderr=True).status(message)


def _picture(path, mesh, t_mm, title):
    """Two views of the mesh coloured by the field (blue thin, red thick)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    from design.field import colour_map

    tf = np.asarray(t_mm)[mesh.faces].mean(axis=1)
    colours = colour_map(tf, lo=float(np.min(t_mm)), hi=float(np.max(t_mm))) / 255.0
    fig = plt.figure(figsize=(10, 5))
    lo, hi = mesh.bounds
    up = "xyz"[int(np.argmax(hi - lo))]  # models stand along their longest side (the Armadillo's is y)
    for k, azim in enumerate((-60, 120)):  # front and back
        ax = fig.add_subplot(1, 2, k + 1, projection="3d")
        ax.add_collection3d(Poly3DCollection(mesh.triangles, facecolors=colours, linewidths=0))
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        ax.set_zlim(lo[2], hi[2])
        ax.set_box_aspect(hi - lo)
        ax.view_init(elev=15, azim=azim, vertical_axis=up)
        ax.set_axis_off()
    sm = plt.cm.ScalarMappable(cmap="jet", norm=plt.Normalize(float(np.min(t_mm)), float(np.max(t_mm))))
    fig.colorbar(sm, ax=fig.axes, label="wall thickness (mm)", shrink=0.7)
    fig.suptitle(title)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def skeleton(
    mesh: Path = _MESH,
    out: Path = typer.Option(..., "--out", help="Skeleton JSON to write (skel.json)."),
    scale_to: Optional[float] = _SCALE,
    samples: int = typer.Option(60, "--samples", help="Sample points along the skeleton, shared by branch length."),
    repair: bool = _REPAIR,
    max_triangles: Optional[int] = _MAX_TRI,
    as_json: bool = _JSON,
):
    """Curve skeleton (branches for limbs, fingers, tails) sampled into points with section normals."""
    from design.skeleton import save_skeleton, skeletonize

    m, mrep = _load(mesh, scale_to, repair, max_triangles)
    t0 = time.perf_counter()
    with _status(f"skeleton of {len(m.faces)} faces"):
        skel = skeletonize(m, samples=samples)
    save_skeleton(skel, out)
    rep = {"mesh": mrep, "out": str(out), "branches": len(skel.branches),
           "terminal_branches": sum(b.terminal for b in skel.branches),
           "lengths_mm": [b.length_mm for b in skel.branches], "seconds": time.perf_counter() - t0}
    if as_json:
        print_json(rep)
    else:
        typer.echo(f"{out}: {rep['branches']} branches ({rep['terminal_branches']} ending in a tip), "
                   f"{sum(len(b.points_mm) for b in skel.branches)} samples")


def thickness_field(
    mesh: Path = _MESH,
    skeleton_path: Path = typer.Option(..., "--skeleton", help="Rest skeleton (from `bendlab skeleton`)."),
    target: Path = typer.Option(..., "--target", help="Target positions of skeleton samples (target.json)."),
    model: Path = typer.Option(..., "--model", help="Thickness model file (from `bendlab train`)."),
    out: Path = typer.Option(..., "--out", help="Field PLY to write (colours + thickness_mm per vertex)."),
    scale_to: Optional[float] = _SCALE,
    repair: bool = _REPAIR,
    report: Optional[Path] = typer.Option(None, "--report", help="Also write a picture of the field (PNG)."),
    max_triangles: Optional[int] = _MAX_TRI,
    as_json: bool = _JSON,
):
    """Wall-thickness field from a target skeleton shape and a thickness model (Eq. 13-14 + diffusion)."""
    import numpy as np

    from design.field import ThicknessField, section_thickness, skeleton_sections, write_field_ply
    from design.skeleton import SkeletonError, load_skeleton, load_target

    try:
        from design.models import load_model
    except ImportError as exc:
        fail(f"the thickness models (design.models) are not available: {exc}")
    m, mrep = _load(mesh, scale_to, repair, max_triangles)
    try:
        skel = load_skeleton(skeleton_path)
        targets = load_target(target, skel)
    except SkeletonError as exc:
        fail(str(exc))
    try:
        mdl = load_model(model)
    except Exception as exc:  # the model loader's own errors name the file and key
        fail(f"{model}: cannot load the thickness model ({exc})")
    timings = {}
    t0 = time.perf_counter()
    with _status(f"{sum(len(b.points_mm) for b in skel.branches)} cross-sections"):
        secs = skeleton_sections(m, skel)
    timings["sections"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    fld = ThicknessField(m, secs)
    timings["factorize"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    try:
        D, M, ts, notes = section_thickness(mdl, secs, skel, targets)
    except ValueError as exc:
        fail(str(exc))
    t = fld.solve(ts)
    timings["update"] = time.perf_counter() - t0
    write_field_ply(out, m, t)
    if report is not None:
        _picture(report, m, t, f"wall thickness, {Path(mesh).name}")
    rep = {"mesh": mrep, "out": str(out), "sections": len(D), "diameter_mm": [float(D.min()), float(D.max())],
           "metric_per_mm": [float(M.min()), float(M.max())],
           "thickness_mm": {"min": float(t.min()), "max": float(t.max()), "median": float(np.median(t))},
           "model_warnings": notes, "fixed_vertices": int(len(fld.fixed)), "unconstrained_components_vertices": int(len(fld.orphans)),
           "timings_s": timings}
    for note in notes:
        log.warning("thickness model: %s", note)
    if as_json:
        print_json(rep)
    else:
        typer.echo(f"{out}: wall {t.min():.2f}-{t.max():.2f} mm over {len(t)} vertices "
                   f"(update {1e3 * timings['update']:.0f} ms)")


def _thickness_of(spec: str, m):
    """A wall from ``--thickness``: a number (mm) or a field PLY of the same mesh and scale; ValueError why not."""
    import numpy as np

    from design.field import read_field_ply

    try:
        return float(spec)
    except ValueError:
        pass
    path = Path(spec)
    if not path.is_file():
        raise ValueError(f"--thickness {spec!r} is neither a number (mm) nor an existing field PLY")
    fm, t = read_field_ply(path)
    if len(fm.vertices) != len(m.vertices) or np.abs(fm.vertices - m.vertices).max() > 1e-6 * m.extents.max():
        raise ValueError(f"{path}: the field belongs to another mesh or scale ({len(fm.vertices)} vertices vs "
                         f"{len(m.vertices)}); use the same MESH, --scale-to and --repair as for thickness-field")
    return t


def _output_names(meshes, thicknesses, suffix):
    """One output file name per job: the mesh's stem, with the wall added where stems repeat."""
    stems = [Path(m).stem for m in meshes]
    names = []
    for stem, t in zip(stems, thicknesses):
        if stems.count(stem) > 1:
            tag = Path(t).stem if not _is_number(t) else f"t{float(t):g}mm"
            stem = f"{stem}-{tag}"
        names.append(stem + suffix)
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        fail(f"two jobs would write the same file ({', '.join(dup)}): give each mesh and wall its own name")
    return names


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def hollow(
    meshes: list[Path] = typer.Argument(..., help="Mesh file(s): STL, OBJ, PLY, OFF or 3MF."),
    thickness: list[str] = typer.Option(..., "--thickness", help="Uniform wall in mm (e.g. 1.5) or a field PLY; "
                                        "once for every mesh, or once per mesh in the same order."),
    out: Optional[Path] = typer.Option(None, "--out", help="Hollowed mesh to write (one MESH): STL, OBJ, PLY, OFF, 3MF."),
    out_dir: Optional[Path] = typer.Option(None, "--out-dir", help="Folder for a batch: NAME.stl (--format), "
                                           "NAME.field.ply and NAME.report.json per mesh, and batch.json."),
    out_format: str = typer.Option("stl", "--format", help="File type of the hollowed meshes in --out-dir: "
                                   "stl, 3mf, obj, ply or off."),
    grid: int = typer.Option(256, "--grid", help="Grid nodes along the longest side."),
    scale_to: Optional[float] = _SCALE,
    repair: bool = _REPAIR,
    allow_thin: bool = typer.Option(False, "--allow-thin", help="Hollow even where walls are under two cells (warn)."),
    report: Optional[Path] = typer.Option(None, "--report", help="Also write a picture of the field (PNG; one MESH)."),
    max_triangles: Optional[int] = _MAX_TRI,
    executor: Optional[str] = EXECUTOR,
    executor_config: Optional[Path] = EXECUTOR_CONFIG,
    as_json: bool = _JSON,
):
    """Non-uniform hollowing: outer surface plus an inner shell at the field's depth, one closed mesh per input.

    Meshes are read and checked here; the hollowing (with its output checks) runs on the executor, and the
    files are written here as each result comes back (a failed mesh is reported and the others go on).
    """
    from bendlab.batch import Job
    from bendlab.jobs import hollow_part

    if (out is None) == (out_dir is None):
        fail("give --out FILE for one mesh or --out-dir DIR for a batch")
    if out is not None and len(meshes) > 1:
        fail(f"--out names one file but {len(meshes)} meshes were given: use --out-dir")
    if report is not None and len(meshes) > 1:
        fail("--report draws one mesh's field: give it with one MESH")
    if len(thickness) not in (1, len(meshes)):
        fail(f"--thickness was given {len(thickness)} times for {len(meshes)} meshes: once for all, or once per mesh")
    if out_format not in ("stl", "3mf", "obj", "ply", "off"):
        fail(f"--format must be stl, 3mf, obj, ply or off, not {out_format!r}")
    walls = list(thickness) * len(meshes) if len(thickness) == 1 else list(thickness)
    if out_dir is not None:
        names = _output_names(meshes, walls, f".{out_format}")
        out_dir.mkdir(parents=True, exist_ok=True)
        targets = [out_dir / n for n in names]
    else:
        targets = [out]
    jobs, early = [], []
    for mesh_path, wall, target in zip(meshes, walls, targets):
        name = f"{mesh_path} ({wall} mm)" if _is_number(wall) else f"{mesh_path} ({Path(wall).name})"
        try:
            m, mrep = _load_or_raise(mesh_path, scale_to, repair, max_triangles)
            t = _thickness_of(wall, m)
        except ValueError as exc:
            if out is not None:
                fail(str(exc))
            early.append((name, str(exc)))
            continue
        jobs.append(Job(name, hollow_part, (m.vertices, m.faces, t),
                        {"grid": grid, "thin_wall": "warn" if allow_thin else "refuse"},
                        context={"mesh": m, "mesh_report": mrep, "thickness": t, "out": target,
                                 "source": mesh_path, "batch": out_dir is not None}))

    def write(job, value):
        return _write_hollowed(job.context, value, report=report)

    single = out is not None
    from bendlab.batch import Outcome

    early = [Outcome(n, "failed", error=e, bad_input=True) for n, e in early]
    outcomes = run_on(executor, executor_config, jobs, on_done=write, early=early, quiet=as_json,
                      spinner=f"hollowing on a {grid} grid" if single else None)
    if single:
        oc = the_one(outcomes)
        rep = oc.written
        _say_hollowed(rep, as_json)
        if not _hollow_ok(rep):
            typer.echo(f"error: the hollowed mesh failed its checks: {json.dumps({k: rep.get(k) for k in ('watertight', 'self_intersections', 'shells_touch')})}", err=True)
            raise typer.Exit(EXIT_FAILED)
        return
    bad_checks = [oc for oc in outcomes if oc.state == "done" and not _hollow_ok(oc.written)]
    for oc in bad_checks:
        oc.state, oc.error = "failed", "the hollowed mesh failed its checks (kept for inspection): " + json.dumps(
            {k: oc.written.get(k) for k in ("watertight", "self_intersections", "shells_touch")})
    summary = {"out_dir": str(out_dir), "grid": grid, "executor": outcomes.executor,
               "jobs": [oc.to_json_dict() | {"files": {k: oc.written[k] for k in ("out", "field_ply", "report_json")}
                                             if oc.written else None} for oc in outcomes]}
    _write_json_atomic(out_dir / "batch.json", summary)
    if as_json:
        print_json(summary)
    finish_batch(outcomes, quiet=as_json)


def _load_or_raise(mesh_path, scale_to, repair, max_triangles):
    from design.meshio import MeshError, load_mesh

    try:
        if max_triangles is None:
            return load_mesh(mesh_path, scale_to=scale_to, repair=repair)
        return load_mesh(mesh_path, scale_to=scale_to, repair=repair, max_triangles=max_triangles)
    except MeshError as exc:
        raise ValueError(str(exc)) from None


def _hollow_ok(rep: dict) -> bool:
    return bool(rep.get("watertight", True) and rep.get("self_intersections", 0) == 0 and not rep.get("shells_touch"))


def _write_json_atomic(path: Path, obj) -> None:
    from dataset.atomic import write_text_atomic

    write_text_atomic(path, json.dumps(obj, indent=1, default=_json_default))


def _json_default(o):
    return o.tolist() if hasattr(o, "tolist") else str(o)


def _write_hollowed(ctx: dict, value: dict, *, report) -> dict:
    """Write one hollowed mesh, its field PLY and report (each beside its name, then renamed)."""
    import numpy as np

    from dataset.atomic import atomic_path
    from design.field import write_field_ply
    from design.meshio import write_mesh

    m, t, out = ctx["mesh"], ctx["thickness"], Path(ctx["out"])
    with atomic_path(out) as tmp:
        write_mesh(tmp, value["vertices"], value["faces"], file_type=out.suffix.lstrip(".").lower() or "stl")
    t_vert = np.full(len(m.vertices), t) if np.ndim(t) == 0 else np.asarray(t)
    field_path = out.with_suffix(".field.ply")
    with atomic_path(field_path) as tmp:
        write_field_ply(tmp, m, t_vert)
    if report is not None:
        _picture(report, m, t_vert, f"wall thickness, {Path(ctx['source']).name}")
    rep = {"mesh": ctx["mesh_report"], "out": str(out), "field_ply": str(field_path), **value["report"]}
    rep_path = out.with_suffix(".report.json")
    if ctx["batch"]:
        _write_json_atomic(rep_path, rep)
        rep["report_json"] = str(rep_path)
    return rep


def _say_hollowed(rep: dict, as_json: bool) -> None:
    if as_json:
        print_json(rep)
        return
    we = rep.get("wall_error", {})
    typer.echo(f"{rep['out']}: {rep['inner_faces']} inner faces, material {rep['volume_material_mm3']:.0f} mm^3, "
               f"watertight {rep.get('watertight')}, self-intersections {rep.get('self_intersections')}, "
               f"wall error p95 {we.get('p95_mm', float('nan')):.3f} mm, "
               f"{rep['timings_s']['total_hollow']:.2f} s")


def register(app: typer.Typer) -> None:
    app.command("skeleton")(skeleton)
    app.command("thickness-field")(thickness_field)
    app.command("hollow")(hollow)
