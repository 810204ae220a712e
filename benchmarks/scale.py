"""A batch of hollowing jobs through the executor seam: one at a time, a local pool, a 2-worker loopback cluster.

    nice python benchmarks/scale.py [--mesh ../shared/data/meshes/armadillo_43k.obj] [--jobs 8] [--grid 256]
    nice python benchmarks/scale.py --memory      # one job's peak memory at grids 128-512 (docs/scale.md)

The batch: the mesh scaled to 120 mm, hollowed ``--jobs`` times with walls 1.5, 1.6, ... mm (variants of one
part, as a designer makes them), each with its output checks.  Three ways, in this one run:

  serial    ``local:1``: one thread of this process, one job after the other (the baseline)
  pool      ``local``: a spawned process per core
  cluster   ``dask scheduler`` + 2 ``dask worker`` processes (1 thread each) on 127.0.0.1, started here

Per way: wall time of the whole batch (from submitting the first job to collecting the last, the seam's
start-up apart), its ratio to serial, the sum of the jobs' own times, and the peak RSS of each process
that ran jobs (what one job at that grid needs, plus the interpreter).  On a machine of N cores a pool or
cluster of N workers can at best divide the time by N.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def job(vertices, faces, wall, grid):
    """One hollowing (bendlab.jobs.hollow_part) and the peak RSS of the process that ran it, MB."""
    from bendlab.jobs import hollow_part

    out = hollow_part(vertices, faces, wall, grid=grid)
    # VmHWM, not ru_maxrss: a spawned process inherits its parent's ru_maxrss across exec
    peak = next(int(line.split()[1]) for line in Path("/proc/self/status").read_text().splitlines()
                if line.startswith("VmHWM:")) / 1024
    return {"faces": len(out["faces"]), "watertight": out["report"]["watertight"], "peak_mb": peak,
            "pid": os.getpid()}


def _status_mb(key):
    return next(int(line.split()[1]) for line in Path("/proc/self/status").read_text().splitlines()
                if line.startswith(key + ":")) / 1024


def one_job_memory(mesh_path, grid, wall):
    """In a fresh process: RSS after loading (MB), the high-water mark after one job (MB), and its time (s)."""
    from bendlab.jobs import hollow_part
    from design.meshio import load_mesh

    mesh, _ = load_mesh(mesh_path, scale_to=120.0)
    before = _status_mb("VmRSS")
    t0 = time.perf_counter()
    hollow_part(mesh.vertices, mesh.faces, wall, grid=grid, thin_wall="warn")  # 128 cannot resolve 1.5 mm
    print(json.dumps({"grid": grid, "rss_before_mb": before, "peak_mb": _status_mb("VmHWM"),
                      "seconds": time.perf_counter() - t0}))


def memory_table(mesh_path, grids):
    import subprocess

    print(f"memory of one hollowing job ({Path(mesh_path).name} at 120 mm, 1.5 mm wall; each in a fresh process):")
    print(f"{'grid':>5s} {'peak MB':>8s} {'job adds MB':>12s} {'job s':>7s}")
    rows = []
    for g in grids:
        out = subprocess.run([sys.executable, __file__, "--mesh", str(mesh_path), "--one-job", str(g)],
                             capture_output=True, text=True, check=True).stdout
        r = json.loads(out.strip().splitlines()[-1])
        rows.append(r)
        print(f"{g:5d} {r['peak_mb']:8.0f} {r['peak_mb'] - r['rss_before_mb']:12.0f} {r['seconds']:7.1f}", flush=True)
    print(json.dumps({"memory": rows}))


def run_way(address, jobs, *, cluster=None):
    from bendlab.batch import Job, run_batch
    from bendlab.executors import open_executor

    t0 = time.perf_counter()
    with open_executor(address, n_jobs=len(jobs)) as seam:
        t_open = time.perf_counter() - t0
        if seam.kind == "process":  # start the pool's processes before the clock, as the cluster's are
            list(seam.executor.map(abs, range(seam.slots)))
        t1 = time.perf_counter()
        outs = run_batch([Job(f"wall {w} mm", job, (v, f, w, g)) for v, f, w, g in jobs], seam,
                         on_done=lambda j, value: value)
        wall = time.perf_counter() - t1
    bad = [o for o in outs if o.state != "done" or not o.written["watertight"]]
    if bad:
        raise SystemExit(f"{address}: {[(o.name, o.error) for o in bad]}")
    peaks = {}
    for o in outs:
        peaks[o.where] = max(peaks.get(o.where, 0.0), o.written["peak_mb"])
    return {"way": address, "description": seam.description, "open_s": t_open, "wall_s": wall,
            "jobs_s": sum(o.seconds for o in outs), "peak_mb_per_worker": sorted(peaks.values(), reverse=True),
            "faces": [o.written["faces"] for o in outs]}


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--mesh", default=str(ROOT.parent / "shared" / "data" / "meshes" / "armadillo_43k.obj"))
    ap.add_argument("--jobs", type=int, default=8)
    ap.add_argument("--grid", type=int, default=256)
    ap.add_argument("--memory", action="store_true", help="instead: one job's memory at grids 128-512")
    ap.add_argument("--one-job", type=int, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.one_job:
        return one_job_memory(args.mesh, args.one_job, 1.5)
    if args.memory:
        return memory_table(args.mesh, [128, 192, 256, 384, 512])

    from design.meshio import load_mesh
    from tests.dask_cluster import LoopbackCluster

    mesh, _ = load_mesh(args.mesh, scale_to=120.0)
    jobs = [(mesh.vertices, mesh.faces, round(1.5 + 0.1 * k, 2), args.grid) for k in range(args.jobs)]
    print(f"{args.jobs} hollowing jobs: {Path(args.mesh).name} ({len(mesh.faces)} triangles) at 120 mm, grid "
          f"{args.grid}, walls {jobs[0][2]}-{jobs[-1][2]} mm; {os.cpu_count()} cores", flush=True)
    rows = [run_way("local:1", jobs)]
    rows.append(run_way("local", jobs))
    with LoopbackCluster(2) as c:
        rows.append(run_way(f"dask://127.0.0.1:{c.port}", jobs, cluster=c))
    base = rows[0]["wall_s"]
    for r in rows[1:]:
        if r["faces"] != rows[0]["faces"]:
            raise SystemExit(f"{r['way']} made other meshes than serial")
    print(f"{'way':32s} {'batch s':>8s} {'vs serial':>9s} {'jobs s':>8s} {'peak MB per worker':>22s}  start-up s")
    for r in rows:
        peaks = ", ".join(f"{p:.0f}" for p in r["peak_mb_per_worker"])
        print(f"{r['description'][:32]:32s} {r['wall_s']:8.1f} {r['wall_s'] / base:9.2f} {r['jobs_s']:8.1f} "
              f"{peaks:>22s}  {r['open_s']:.1f}")
    print("(same meshes from all three ways; ratios < 1 are faster than one job at a time)")
    print(json.dumps({"grid": args.grid, "jobs": args.jobs, "rows": [{k: v for k, v in r.items() if k != "faces"}
                                                                     for r in rows]}))


if __name__ == "__main__":
    main()
