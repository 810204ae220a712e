"""Speed of non-uniform hollowing, the thickness-field update, and the baseline, in one run.

    nice python benchmarks/hollow.py [--mesh ../shared/data/meshes/armadillo_43k.obj] [--baseline-grid 256]

Cases (each in a fresh subprocess, so its peak memory is its own):
  ours-256-uniform   the Armadillo scaled to 120 mm, 1.5 mm wall, grid 256
  ours-256-field     the same with a wall varying 1.0 -> 3.0 mm over the height (a per-vertex field)
  ours-512-uniform   grid 512
  baseline-N         full-grid exact signed distance (libigl pseudonormal) + t(q) at every node + skimage
                     marching cubes (linear interpolation), grid N, the same wall as ours-N-uniform
Times are end to end after loading (hollowing; the output checks are timed apart).  The field update is
timed on the same mesh: skeleton once, sections and factorization once, then a changed target.
Figures are printed as a table and one JSON line; ratios are against the baseline measured in this run.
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

    from design.hollow import check_hollow, hollow, wall_surface

    mesh = _load(path)
    t = _thickness(mesh, kind)
    t0, c0 = time.perf_counter(), time.process_time()
    res = hollow(mesh, t, grid=grid, check=False, thin_wall="warn")
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    # the checks hollow(check=True) runs, timed apart
    t0 = time.perf_counter()
    checks = check_hollow(res, wall_surface(mesh, t), sample_points=20000, seed=0)
    t_checks = time.perf_counter() - t0
    return {"seconds": wall, "cpu_seconds": cpu, "checks_seconds": t_checks, "stages_s": res.report["timings_s"],
            "faces_out": int(len(res.mesh.faces)), "distance_queries": res.report["distance_queries"],
            "grid_nodes": int(np.prod(res.report["grid_dims"])),
            "watertight": checks["watertight"], "self_intersections": checks["self_intersections"],
            "wall_error_p95_cells": checks["wall_error"]["p95_cells"],
            "wall_error_max_cells": checks["wall_error"]["max_cells"]}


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
    elif name == "baseline":
        out = case_baseline(path, int(argv[2]), argv[3])
    else:
        out = case_field(path)
    out["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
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
    ap.add_argument("--no-512", action="store_true", help="skip the 512 case")
    ap.add_argument("--child", nargs="+", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        sys.path.insert(0, str(ROOT))
        _child(args.child)
        return
    results = {}
    results["ours-256-uniform"] = _run("ours", args.mesh, 256, "uniform")
    results["ours-256-field"] = _run("ours", args.mesh, 256, "field")
    if not args.no_512:
        results["ours-512-uniform"] = _run("ours", args.mesh, 512, "uniform")
    if args.baseline_grid:
        g = args.baseline_grid
        results[f"baseline-{g}"] = _run("baseline", args.mesh, g, "uniform")
        if g != 256:
            results[f"ours-{g}-uniform"] = _run("ours", args.mesh, g, "uniform")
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
        if base is not None and name.startswith("ours-") and name.split("-")[1] == str(args.baseline_grid) \
                and name.endswith("uniform"):
            ratio = f"{base['seconds'] / r['seconds']:.1f}x faster"  # wall over wall, same run
        err = f"{r['wall_error_p95_cells']:.3f}/{r['wall_error_max_cells']:.3f}" if "wall_error_p95_cells" in r else ""
        print(f"{name:20s} {r['seconds']:8.2f} {r['cpu_seconds']:8.2f} {r.get('checks_seconds', float('nan')):8.2f} {r['peak_rss_mb']:8.0f} "
              f"{r['distance_queries']:10d} {r['faces_out']:9d} {err:>18s} {ratio:>11s}")
    f = results["field-update"]
    print(f"field on {f['faces']} faces: skeleton {f['skeleton_seconds']:.1f} s, sections {f['sections_seconds']:.2f} s, "
          f"factorize {f['factorize_seconds']:.2f} s, update {f['update_ms_median']:.1f} ms "
          f"(solve {f['solve_ms_median']:.1f} ms; target <= 50 ms)")
    print("JSON " + json.dumps(results))


if __name__ == "__main__":
    main()
