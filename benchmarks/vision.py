"""Accuracy and speed of ``vision.measure_photo`` beside a pixel-skeleton baseline, on rendered photos.

Run:  nice python benchmarks/vision.py [--cases 120] [--timing 3] [--seed 0]

Cases: D uniform in 6-14 mm, wall t in 1 mm .. D/2, tip rotation 5-70 deg, free length 90 mm, rendered by
``rig.sim.render`` at 1500 x 1000 px (noise 2 counts, blur 0.8 px, uneven light, jaws and platform in view),
measured with the photo's exact ``mm_per_px``.  Errors against the render's ground truth:

- phi error (deg), |phi - phi_true|;
- M error (%), |M / M_true - 1| with M = phi / s;
- centerline error (px), RMS distance of the measured centerline to the true one, in the photo.

The baseline is the usual pixel-skeleton approach: threshold, ``skimage.morphology.skeletonize`` at full
resolution, the longest path through the skeleton, the path as centerline, tangents from line fits over
1.5 tube widths at each end after skipping the corner spur (0.75 width), s = length of the (lightly
smoothed) path.

Targets (issue 3): phi error p95 <= 0.3 deg, M error <= 1 %, centerline RMS <= 0.1 px,
<= 1.5 s per 4000 x 3000 photo on the 2-core machine.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import mechanics  # noqa: E402
from rig.sim.render import RenderStyle, render_scene, scene_framing, scene_from_shape  # noqa: E402
from vision import VisionError, measure_photo  # noqa: E402
from vision.image import to_gray  # noqa: E402
from vision.segment import segment_tube, smooth_path  # noqa: E402

FREE_LENGTH_MM = 90.0
MODULUS_MPA = 1500.0


def make_scene(d, t, tip_deg):
    ei = MODULUS_MPA * float(mechanics.second_moment_mm4(d, t))
    force = float(mechanics.alpha_for_tip_angle(np.deg2rad(tip_deg))) * ei / FREE_LENGTH_MM**2
    return scene_from_shape(mechanics.shape_for_force(force, length_mm=FREE_LENGTH_MM, ei_nmm2=ei, n_points=801),
                            diameter_mm=d)


def true_curve_px(scene, cam, n=20001):
    s = np.linspace(0, scene.s_mm[-1], n)
    pts = np.column_stack([np.interp(s, scene.s_mm, scene.centerline_mm[:, 0]),
                           np.interp(s, scene.s_mm, scene.centerline_mm[:, 1])])
    return cam.project(pts)


def centerline_rms_px(measured_px, truth_px):
    from scipy.spatial import cKDTree

    d, _ = cKDTree(truth_px).query(measured_px)
    return float(np.sqrt(np.mean(d**2)))


def skeleton_baseline(image, *, mm_per_px):
    """The pixel-skeleton baseline: (phi_rad, arc_length_mm, centerline_px (N, 2) [row, col])."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import dijkstra
    from skimage.morphology import skeletonize

    tm = segment_tube(to_gray(image))
    sk = skeletonize(tm.mask)
    rr, cc = np.nonzero(sk)
    index = -np.ones(sk.shape, np.int64)
    index[rr, cc] = np.arange(rr.size)
    i_all, j_all, w_all = [], [], []
    for dr, dc in ((0, 1), (1, -1), (1, 0), (1, 1)):
        r2, c2 = rr + dr, cc + dc
        ok = (r2 >= 0) & (r2 < sk.shape[0]) & (c2 >= 0) & (c2 < sk.shape[1])
        j = np.full(rr.size, -1)
        j[ok] = index[r2[ok], c2[ok]]
        ok = j >= 0
        i_all.append(np.flatnonzero(ok))
        j_all.append(j[ok])
        w_all.append(np.full(ok.sum(), np.hypot(dr, dc)))
    g = coo_matrix((np.concatenate(w_all), (np.concatenate(i_all), np.concatenate(j_all))),
                   shape=(rr.size, rr.size)).tocsr()
    d0 = dijkstra(g, directed=False, indices=0)
    a = int(np.argmax(np.where(np.isfinite(d0), d0, -1)))
    da, pred = dijkstra(g, directed=False, indices=a, return_predecessors=True)
    b = int(np.argmax(np.where(np.isfinite(da), da, -1)))
    path = [b]
    while path[-1] != a:
        path.append(int(pred[path[-1]]))
    pts = np.column_stack([rr[path], cc[path]]).astype(float)
    if pts[-1, 1] < pts[0, 1]:
        pts = pts[::-1]  # clamp on the left
    pts = smooth_path(pts, spacing_px=1.0, window_px=2.0)
    # a fair baseline: skip the corner spur (about half a width) at each end, then take the end tangent
    # from a quadratic fit over the next two widths, evaluated at the end of the trimmed path (a straight
    # line fit there would be biased by the curvature near the clamp)
    trim, n_end = int(0.75 * tm.width_px), max(5, int(2.0 * tm.width_px))
    core = pts[trim:len(pts) - trim]

    def tangent(seg):
        u = np.arange(len(seg), dtype=float)
        dr = np.polyval(np.polyder(np.polyfit(u, seg[:, 0], 2)), 0.0)
        dc = np.polyval(np.polyder(np.polyfit(u, seg[:, 1], 2)), 0.0)
        v = np.array([dr, dc])
        return v / np.linalg.norm(v)

    t0, t1 = tangent(core[:n_end]), -tangent(core[::-1][:n_end])
    phi = abs(np.arctan2(t0[1] * t1[0] - t0[0] * t1[1], t0 @ t1))  # angle between the end tangents
    s_px = float(np.sum(np.hypot(*np.diff(pts, axis=0).T)))
    return phi, s_px * mm_per_px, pts


def run_cases(n, seed):
    rng = np.random.default_rng(seed)
    rows, failures = [], []
    for i in range(n):
        d = rng.uniform(6, 14)
        t = rng.uniform(1.0, d / 2)
        tip = rng.uniform(5, 70)
        scene = make_scene(d, t, tip)
        cam = scene_framing(scene, width_px=1500, height_px=1000)
        image, truth = render_scene(scene, cam, rng=np.random.default_rng(1000 + i))
        true_px = true_curve_px(scene, cam)
        try:
            m = measure_photo(image, mm_per_px=truth["mm_per_px"])
        except VisionError as exc:  # counted and reported, never hidden
            failures.append(f"case {i}: D {d:.2f} mm, t {t:.2f} mm, tip {tip:.1f} deg: {exc}")
            continue
        b_phi, b_s, b_pts = skeleton_baseline(image, mm_per_px=truth["mm_per_px"])
        m_true = truth["metric_per_mm"]
        rows.append({
            "phi": abs(m.phi_deg - tip), "M": 100 * abs(m.metric_per_mm / m_true - 1),
            "cl": centerline_rms_px(m.centerline_px, true_px),
            "s": 100 * abs(m.arc_length_mm / truth["arc_length_mm"] - 1),
            "b_phi": abs(np.rad2deg(b_phi) - tip), "b_M": 100 * abs((b_phi / b_s) / m_true - 1),
            "b_cl": centerline_rms_px(b_pts, true_px), "b_s": 100 * abs(b_s / truth["arc_length_mm"] - 1),
        })
        if (i + 1) % 20 == 0:
            print(f"  {i + 1}/{n} cases", file=sys.stderr, flush=True)
    return rows, failures


def timing(width, height, repeats, seed):
    rng = np.random.default_rng(seed)
    ours, base = [], []
    for i in range(repeats):
        scene = make_scene(rng.uniform(6, 14), 2.0, rng.uniform(5, 70))
        cam = scene_framing(scene, width_px=width, height_px=height)
        image, truth = render_scene(scene, cam, rng=np.random.default_rng(i), style=RenderStyle())
        t0 = time.perf_counter()
        measure_photo(image, mm_per_px=truth["mm_per_px"])
        ours.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        skeleton_baseline(image, mm_per_px=truth["mm_per_px"])
        base.append(time.perf_counter() - t0)
    return float(np.median(ours)), float(np.median(base))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=120)
    ap.add_argument("--timing", type=int, default=3, help="photos timed per resolution")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    rows, failures = run_cases(args.cases, args.seed)

    def stat(key):
        v = np.array([r[key] for r in rows])
        return np.median(v), np.percentile(v, 95)

    print(f"accuracy over {len(rows)} rendered photos (1500 x 1000 px, D 6-14 mm, tip 5-70 deg); "
          f"{len(failures)} refused")
    for line in failures:
        print("  refused:", line)
    print(f"{'figure':<28}{'measure_photo':>22}{'skeleton baseline':>22}{'ratio p95':>12}")
    print(f"{'':<28}{'median     p95':>22}{'median     p95':>22}")
    for key, name in (("phi", "phi error (deg)"), ("M", "M error (%)"), ("cl", "centerline RMS (px)"),
                      ("s", "arc length error (%)")):
        a, b = stat(key), stat("b_" + key)
        print(f"{name:<28}{a[0]:>11.4f}{a[1]:>11.4f}{b[0]:>11.4f}{b[1]:>11.4f}{a[1] / b[1]:>12.3f}")
    print()
    print(f"{'time per photo (s)':<28}{'measure_photo':>16}{'skeleton baseline':>20}{'ratio':>10}")
    for w, h in ((1500, 1000), (4000, 3000)):
        ours, base = timing(w, h, args.timing, args.seed)
        print(f"{f'{w} x {h}':<28}{ours:>16.3f}{base:>20.3f}{ours / base:>10.3f}")
    print("\ntargets: phi p95 <= 0.3 deg, M <= 1 %, centerline RMS <= 0.1 px, <= 1.5 s at 4000 x 3000")


if __name__ == "__main__":
    main()
