"""What the studio's jobs run in their child process (see :mod:`bendlab.service.studio.jobs`).

Each is ``fn(params, outdir, progress) -> dict`` with JSON-able params only (paths, numbers), so it can be
spawned; inputs too big for params (a thickness field) are files the server wrote into ``outdir`` first.
"""

from __future__ import annotations

import json
import struct
import time
from pathlib import Path

import numpy as np

#: Seconds per 1,000 triangles of MSLS skeletonization on one core of the lab PC (6.3 s for the 43k
#: Armadillo); the bar's estimate while the library runs, which reports nothing itself.
SKELETON_S_PER_KTRI = 0.15


def load_scaled(path, scale_to_mm, *, max_triangles):
    """The mesh as the studio uses it: checked (refused if ``bendlab hollow`` would refuse it), rescaled."""
    from design.meshio import load_mesh

    return load_mesh(path, scale_to=scale_to_mm, repair=False, max_triangles=max_triangles)


def skeleton_job(params: dict, outdir: Path, progress) -> dict:
    """Skeleton of a mesh, saved to the cache path in ``params['cache']``."""
    import threading

    from design.skeleton import save_skeleton, skeletonize

    progress("loading", 0.02, f"reading {Path(params['path']).name}")
    mesh, _ = load_scaled(params["path"], params.get("scale_to_mm"), max_triangles=params["max_triangles"])
    expect = max(1.0, SKELETON_S_PER_KTRI * len(mesh.faces) / 1000)
    done = threading.Event()
    t0 = time.monotonic()

    def estimate():
        # MSLS runs in C++ without callbacks: the bar follows the expected time, capped below the end
        while not done.wait(0.25):
            el = time.monotonic() - t0
            progress("skeleton", 0.05 + 0.85 * min(el / expect, 0.97),
                     f"curve skeleton of {len(mesh.faces)} triangles: {el:.0f} s (about {expect:.0f} s expected)")

    threading.Thread(target=estimate, daemon=True).start()
    try:
        skel = skeletonize(mesh, samples=int(params.get("samples", 60)))
    finally:
        done.set()
    progress("saving", 0.95, "saving the skeleton")
    cache = Path(params["cache"])
    cache.parent.mkdir(parents=True, exist_ok=True)
    tmp = cache.with_suffix(".tmp")
    save_skeleton(skel, tmp)
    tmp.replace(cache)
    return {"branches": len(skel.branches), "seconds": round(time.monotonic() - t0, 2)}


def write_geometry(path, vertices, faces, *, shell=None) -> None:
    """The studio's binary mesh: uint32 nV, uint32 nF, float32 positions (mm), uint32 faces[, uint8 shell]."""
    V = np.ascontiguousarray(vertices, dtype="<f4")
    F = np.ascontiguousarray(faces, dtype="<u4")
    with open(path, "wb") as fh:
        fh.write(struct.pack("<II", len(V), len(F)))
        fh.write(V.tobytes())
        fh.write(F.tobytes())
        if shell is not None:
            fh.write(np.ascontiguousarray(shell, dtype="u1").tobytes())


def geometry_bytes(vertices, faces) -> bytes:
    V = np.ascontiguousarray(vertices, dtype="<f4")
    F = np.ascontiguousarray(faces, dtype="<u4")
    return struct.pack("<II", len(V), len(F)) + V.tobytes() + F.tobytes()


def hollow_job(params: dict, outdir: Path, progress) -> dict:
    """Hollow the session's mesh to the field in ``outdir/thickness.npy``; write STL, 3MF and the viewer's bin.

    The design document (``design.json``) was written by the server before the job started.
    """
    from design.hollow import HollowError

    progress("loading", 0.01, "reading the mesh")
    mesh, _ = load_scaled(params["path"], params.get("scale_to_mm"), max_triangles=params["max_triangles"])
    t = np.load(outdir / "thickness.npy")
    if t.shape != (len(mesh.vertices),):
        raise ValueError(f"the field has {len(t)} values for {len(mesh.vertices)} vertices")
    grid = int(params["grid"])

    def tick(stage, fraction):
        progress(stage, 0.02 + 0.9 * fraction, f"hollowing on a {grid} grid: {stage.replace('_', ' ')}")

    try:
        value = _hollow_through_seam(mesh, t, grid=grid, thin_wall="warn" if params.get("allow_thin") else "refuse",
                                     executor=params.get("executor", "local"), progress=progress, tick=tick)
    except HollowError as exc:
        why = str(exc).replace("--grid", "the grid")  # the CLI's wording, said in the page's terms
        raise ValueError(f"{why}; or tick 'allow thin walls'" if "cells" in why else why) from None
    import trimesh

    res_mesh = trimesh.Trimesh(value["vertices"], value["faces"], process=False)
    res_report = value["report"]
    progress("writing", 0.93, "writing STL and 3MF")
    out = res_mesh
    out.export(outdir / "hollowed.stl")
    out.export(outdir / "hollowed.3mf")
    n_outer = int(res_report["outer_faces"])
    shell = np.zeros(len(out.faces), np.uint8)
    shell[n_outer:] = 1
    write_geometry(outdir / "hollowed.bin", out.vertices, out.faces, shell=shell)
    shells = int(out.body_count)
    rep = {k: v for k, v in res_report.items() if k not in ("timings_s",)}
    rep["shells"] = shells
    rep["timings_s"] = res_report["timings_s"]
    (outdir / "report.json").write_text(json.dumps(rep, indent=1, default=float))
    # the folder is named by the job id: the result names its download URLs (docs/studio.md)
    files = {k: f"/studio/api/jobs/{outdir.name}/files/{v}" for k, v in
             {"stl": "hollowed.stl", "3mf": "hollowed.3mf", "design": "design.json", "mesh_bin": "hollowed.bin",
              "report": "report.json"}.items()}
    return {"report": json.loads(json.dumps(rep, default=float)), "files": files}


def _hollow_through_seam(mesh, t, *, grid, thin_wall, executor, progress, tick) -> dict:
    """The hollowing itself through the batch seam (bendlab.executors): here, or on a Dask cluster.

    Here, the stages report through ``tick``; a cluster reports nothing until it is done, so the bar shows
    the time it has been running.  Cancelling the job kills this process, and the cluster drops a task
    whose client is gone.
    """
    from bendlab.executors import open_executor
    from bendlab.jobs import hollow_part

    with open_executor(executor, n_jobs=1) as seam:
        if seam.in_process:
            return hollow_part(mesh.vertices, mesh.faces, t, grid=grid, thin_wall=thin_wall, progress=tick)
        fut = seam.executor.submit(hollow_part, np.asarray(mesh.vertices), np.asarray(mesh.faces), t, grid=grid,
                                   thin_wall=thin_wall)
        t0 = time.monotonic()
        while True:
            try:
                return fut.result(timeout=0.5)
            except TimeoutError:
                el = time.monotonic() - t0
                progress("hollowing", 0.02 + 0.9 * min(el / (el + 10.0), 0.97),
                         f"hollowing on a {grid} grid on {seam.description}: {el:.0f} s")
