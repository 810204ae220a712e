"""Speed of non-uniform hollowing, the thickness-field update, and the baseline, in one run.

    nice python benchmarks/hollow.py [--mesh ../shared/data/meshes/armadillo_43k.obj] [--baseline-grid 256]
                                     [--no-512] [--only process]

Cases (each in a fresh subprocess, so its peak memory is its own):
  ours-256-uniform   the Armadillo scaled to 120 mm, 1.5 mm wall, grid 256
  ours-256-field     the same with a wall varying 1.0 -> 3.0 mm over the height (a per-vertex field)
  ours-512-uniform   grid 512
  baseline-N         full-grid exact signed distance (libigl pseudonormal) + t(q) at every node + skimage
                     marching cubes (linear interpolation), grid N, the same wall as ours-N-uniform
  process-N          the whole `bendlab hollow MESH --thickness 1.5 --scale-to 120 --grid N --out ...`
                     process (interpreter, imports, loading and input checks, hollowing, output checks,
                     writing), wall clock and its peak RSS (getrusage of the child), N = 256 and 512
Times of ours-N are end to end after loading (hollowing; the output checks, which hollow(check=True) runs,
are given apart).  The field update is timed on the same mesh: skeleton once, sections and factorization
once, then a changed target.  Figures are printed as a table and one JSON line; ratios are against the
baseline measured in this run.  Targets (issue 16): process-256 <= 1/10 of baseline-256; process-512 <= 10 s
and <= 1.2 GB.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: Targets of issue 16 for the whole process: at most this fraction of the plain way's time at 256, and at
#: 512 at most these seconds and this peak memory.
TARGET_RATIO_256 = 10.0
TARGET_SECONDS_512 = 10.0
TARGET_PEAK_GB_512 = 1.2


def _load(path):
    from design.meshio import load_mesh

    mesh, _ = load_mesh(path, scale_to=120.0)
    return mesh


def _thickness(mesh, kind):
    import numpy as np

    if kind == "uniform":
        return 1.5
    y = mesh.vertices[:, 1]
    return 1.0 + 2.0 * (y - y.min()) / np.ptp(y)


def case_ours(path, grid, kind):
    import numpy as np

    from design.hollow import hollow

    mesh = _load(path)
    t = _thickness(mesh, kind)
    t0, c0 = time.perf_counter(), time.process_time()
    res = hollow(mesh, t, grid=grid, check=True, thin_wall="warn", sample_points=20000, seed=0)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    rep = res.report
    t_checks = rep["timings_s"]["checks"]  # the output checks, timed apart by hollow itself
    return {"seconds": wall - t_checks, "cpu_seconds": cpu, "checks_seconds": t_checks, "stages_s": rep["timings_s"],
            "faces_out": int(len(res.mesh.faces)), "distance_queries": rep["distance_queries"],
            "grid_nodes": int(np.prod(rep["grid_dims"])),
            "watertight": rep["watertight"], "self_intersections": rep["self_intersections"],
            "shells_touch": rep["shells_touch"], "self_intersection_test": rep["self_intersection_test"],
            "wall_error_p95_cells": rep["wall_error"]["p95_cells"],
            "wall_error_max_cells": rep["wall_error"]["max_cells"]}


def case_process(path, grid):
    """The whole `bendlab hollow` command in a child process: wall clock and the child's peak RSS."""
    import tempfile

    exe = Path(sys.executable).parent / "bendlab"
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [str(exe), "hollow", str(path), "--thickness", "1.5", "--scale-to", "120", "--grid", str(grid),
               "--out", str(Path(tmp) / "hollowed.stl"), "--json"]
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=900)
        wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"bendlab hollow failed ({proc.returncode}):\n{proc.stderr[-3000:]}")
    # this process's only child: its peak RSS (KiB on Linux) and CPU time
    use = resource.getrusage(resource.RUSAGE_CHILDREN)
    rep = json.loads(proc.stdout)
    return {"seconds": wall, "cpu_seconds": use.ru_utime + use.ru_stime, "child_peak_rss_mb": use.ru_maxrss / 1024.0,
            "stages_s": rep["timings_s"], "checks_seconds": rep["timings_s"].get("checks", float("nan")),
            "faces_out": int(rep["outer_faces"] + rep["inner_faces"]), "distance_queries": rep["distance_queries"],
            "watertight": rep["watertight"], "self_intersections": rep["self_intersections"],
            "shells_touch": rep["shells_touch"], "self_intersection_test": rep.get("self_intersection_test"),
            "wall_error_p95_cells": rep["wall_error"]["p95_cells"],
            "wall_error_max_cells": rep["wall_error"]["max_cells"]}


def case_baseline(path, grid, kind):
    import igl
    import numpy as np
    from skimage.measure import marching_cubes

    from design.hollow import WallSurface

    mesh = _load(path)
    t = _thickness(mesh, kind)
    t_v = np.full(len(mesh.vertices), t) if np.ndim(t) == 0 else t
    t0, c0 = time.perf_counter(), time.process_time()
    lo = mesh.vertices.min(axis=0)
    ext = mesh.vertices.max(axis=0) - lo
    h = ext.max() / (grid - 1)
    dims = np.ceil(ext / h).astype(int) + 1
    axes = [lo[k] + h * np.arange(dims[k]) for k in range(3)]
    pts = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    d, i, c, _ = igl.signed_distance(pts, np.asarray(mesh.vertices), np.asarray(mesh.faces, dtype=np.int64),
                                     sign_type=igl.SIGNED_DISTANCE_TYPE_PSEUDONORMAL)
    t_sd = time.perf_counter() - t0
    surf = WallSurface(mesh.vertices, mesh.faces, t_v)
    ds = (d + surf.thickness_at(i, c)).reshape(tuple(dims)).astype(np.float32)
    verts, faces, _, _ = marching_cubes(ds, level=0.0, spacing=(h, h, h))
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    return {"seconds": wall, "cpu_seconds": cpu, "signed_distance_seconds": t_sd, "faces_out": int(len(faces)),
            "grid_nodes": int(np.prod(dims)), "distance_queries": int(len(pts))}


def case_field(path):
    import numpy as np

    from design.field import ThicknessField, section_thickness, skeleton_sections
    from design.skeleton import skeletonize
    from tests.design.geometry_fixtures import ElasticaThickness, bent

    mesh = _load(path)
    t0 = time.perf_counter()
    skel = skeletonize(mesh, samples=60)
    t_skel = time.perf_counter() - t0
    t0 = time.perf_counter()
    secs = skeleton_sections(mesh, skel)
    t_sec = time.perf_counter() - t0
    t0 = time.perf_counter()
    fld = ThicknessField(mesh, secs)
    t_fac = time.perf_counter() - t0
    model = ElasticaThickness(modulus_mpa=5.0)
    rest = [b.points_mm for b in skel.branches]
    limb = next(i for i, b in enumerate(skel.branches) if not b.terminal and b.length_mm > 50)
    updates, solves = [], []
    for kappa in (0.002, 0.004, 0.006, 0.008, 0.010):
        targets = [p.copy() for p in rest]
        targets[limb] = bent(rest[limb], kappa)
        t0 = time.perf_counter()
        _, _, ts, _ = section_thickness(model, secs, skel, targets)
        t1 = time.perf_counter()
        fld.solve(ts)
        t2 = time.perf_counter()
        updates.append(t2 - t0)
        solves.append(t2 - t1)
    return {"faces": int(len(mesh.faces)), "skeleton_seconds": t_skel, "sections_seconds": t_sec,
            "factorize_seconds": t_fac, "update_ms_median": 1e3 * float(np.median(updates)),
            "solve_ms_median": 1e3 * float(np.median(solves)), "fixed_vertices": int(len(fld.fixed))}


def _child(argv):
    """Run one case in this process and print its figures with this process's peak memory."""
    name, path = argv[0], argv[1]
    if name == "ours":
        out = case_ours(path, int(argv[2]), argv[3])
    elif name == "process":
        out = case_process(path, int(argv[2]))
    elif name == "baseline":
        out = case_baseline(path, int(argv[2]), argv[3])
    else:
        out = case_field(path)
    # the peak of the process that did the work: this one, or for `process` the bendlab child
    out["peak_rss_mb"] = out.pop("child_peak_rss_mb", resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0)
    print("RESULT " + json.dumps(out))


def _run(*args, timeout=900):
    proc = subprocess.run([sys.executable, __file__, "--child", *map(str, args)], capture_output=True, text=True,
                          cwd=ROOT, timeout=timeout)
    for line in proc.stdout.splitlines():
        if line.startswith("RESULT "):
            return json.loads(line[7:])
    raise RuntimeError(f"case {args} failed:\n{proc.stderr[-3000:]}")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--mesh", default=str(ROOT.parent / "shared" / "data" / "meshes" / "armadillo_43k.obj"))
    ap.add_argument("--baseline-grid", type=int, default=256, help="grid of the full-grid baseline (0: skip)")
    ap.add_argument("--no-512", action="store_true", help="skip the 512 cases")
    ap.add_argument("--only", choices=["process"], help="only the whole-process cases (and the baseline)")
    ap.add_argument("--child", nargs="+", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        sys.path.insert(0, str(ROOT))
        _child(args.child)
        return
    results = {}
    grids = (256,) if args.no_512 else (256, 512)
    if args.only != "process":
        results["ours-256-uniform"] = _run("ours", args.mesh, 256, "uniform")
        results["ours-256-field"] = _run("ours", args.mesh, 256, "field")
        if not args.no_512:
            results["ours-512-uniform"] = _run("ours", args.mesh, 512, "uniform")
    for g in grids:
        results[f"process-{g}"] = _run("process", args.mesh, g)
    if args.baseline_grid:
        g = args.baseline_grid
        results[f"baseline-{g}"] = _run("baseline", args.mesh, g, "uniform")
        if g != 256 and args.only != "process":
            results[f"ours-{g}-uniform"] = _run("ours", args.mesh, g, "uniform")
    if args.only != "process":
        results["field-update"] = _run("field", args.mesh)
    base = results.get(f"baseline-{args.baseline_grid}")
    import os

    print(f"mesh {args.mesh}; {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f} at the end "
          "(wall times on a shared machine scale with its load; cpu s is the process's CPU time)")
    print(f"{'case':20s} {'seconds':>8s} {'cpu s':>8s} {'checks s':>8s} {'peak MB':>8s} {'queries':>10s} {'faces':>9s} "
          f"{'wall p95/max cells':>18s} {'vs baseline':>11s}")
    for name, r in results.items():
        if name == "field-update":
            continue
        ratio = ""
        if base is not None and name.split("-")[0] in ("ours", "process") \
                and name.split("-")[1] == str(args.baseline_grid) and not name.endswith("field"):
            ratio = f"{base['seconds'] / r['seconds']:.1f}x faster"  # wall over wall, same run
        err = f"{r['wall_error_p95_cells']:.3f}/{r['wall_error_max_cells']:.3f}" if "wall_error_p95_cells" in r else ""
        print(f"{name:20s} {r['seconds']:8.2f} {r['cpu_seconds']:8.2f} {r.get('checks_seconds', float('nan')):8.2f} {r['peak_rss_mb']:8.0f} "
              f"{r['distance_queries']:10d} {r['faces_out']:9d} {err:>18s} {ratio:>11s}")
    for g in grids:
        r = results[f"process-{g}"]
        stages = ", ".join(f"{k} {v:.2f}" for k, v in r["stages_s"].items() if not k.startswith("checks_"))
        print(f"process-{g}: {r['seconds']:.2f} s wall, {r['cpu_seconds']:.2f} s CPU, peak {r['peak_rss_mb'] / 1024:.2f} GB;"
              f" in-process stages (s): {stages}; self-intersections by {r['self_intersection_test']}")
    if base is not None and args.baseline_grid == 256:
        r = results["process-256"]
        ratio = base["seconds"] / r["seconds"]
        print(f"target process-256 <= 1/{TARGET_RATIO_256:g} of baseline-256: {r['seconds']:.2f} s vs "
              f"{base['seconds']:.2f} s = 1/{ratio:.1f} ({'met' if ratio >= TARGET_RATIO_256 else 'NOT met'})")
    if "process-512" in results:
        r = results["process-512"]
        gb = r["peak_rss_mb"] / 1024
        ok = r["seconds"] <= TARGET_SECONDS_512 and gb <= TARGET_PEAK_GB_512
        print(f"target process-512 <= {TARGET_SECONDS_512:g} s and <= {TARGET_PEAK_GB_512:g} GB: {r['seconds']:.2f} s, "
              f"{gb:.2f} GB ({'met' if ok else 'NOT met'}; wall times scale with the machine's load)")
    if "field-update" in results:
        f = results["field-update"]
        print(f"field on {f['faces']} faces: skeleton {f['skeleton_seconds']:.1f} s, sections {f['sections_seconds']:.2f} s, "
              f"factorize {f['factorize_seconds']:.2f} s, update {f['update_ms_median']:.1f} ms "
              f"(solve {f['solve_ms_median']:.1f} ms; target <= 50 ms)")
    print("JSON " + json.dumps(results))


if __name__ == "__main__":
    main()
