"""Campaign storage throughput: tests with 100 k-sample traces and a 12 MP photo.

Prints, per test: write time (our crash-safe path: HDF5 with gzip, temp file, fsync, rename, index
rebuild), read time (full record, and scalars only as the samples table needs), file size; and the same
for a baseline in the same run (the raw arrays with ``numpy.save`` + fsync, no compression, no index),
as ratios.  Usage::

    nice python benchmarks/dataset.py [--tests 3] [--photo 4000x3000] [--rgb] [--samples 100000]
"""

from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import time
from pathlib import Path

import sys

# this script is named like the package it measures: make ``import dataset`` find the package (the
# repository root), not this file
_HERE = Path(__file__).resolve().parent
sys.path[:] = [str(_HERE.parent)] + [p for p in sys.path if Path(p or ".").resolve() != _HERE]

import numpy as np  # noqa: E402

import dataset  # noqa: E402
from dataset import CampaignWriter, TestEntry  # noqa: E402


def synthetic_photo(shape, rng, rgb=False) -> np.ndarray:
    """A photo-like frame: lit background gradient, a dark bent tube, sensor noise (compresses like a photo)."""
    h, w = shape
    rows, cols = np.mgrid[0:h, 0:w].astype(np.float32)
    img = 180 + 40 * (cols / w) - 20 * (rows / h)
    centre = h * 0.3 + (cols / w) ** 2 * h * 0.4
    img = np.where(np.abs(rows - centre) < h * 0.03, 40.0, img)
    img = img + rng.normal(0, 2.0, size=img.shape).astype(np.float32)
    out = np.clip(img, 0, 255).astype(np.uint8)
    return np.repeat(out[..., None], 3, axis=2) if rgb else out


def make(sample_id: str, n: int, photo: np.ndarray, rng) -> TestEntry:
    t = np.arange(n) * 0.001
    return TestEntry(sample_id=sample_id, attempt=1, status="ok", diameter_mm=10.0, thickness_mm=2.0,
                     length_mm=100.0, free_length_mm=90.0, force_target_n=0.373, force_n=0.373,
                     hold_max_error_n=0.003, deflection_mm=22.0, phi_rad=0.5, arc_length_mm=90.0,
                     metric_per_mm=0.5 / 90.0,
                     traces={"time_s": t, "force_n": 0.373 * (1 - np.exp(-t)) + rng.normal(0, 8e-4, n),
                             "force_filtered_n": 0.373 * (1 - np.exp(-t)), "position_mm": 20 * (1 - np.exp(-t)),
                             "phase": (t > t[-1] / 2).astype(np.int8)},
                     phase_names=("load", "hold"), photo=photo,
                     photo_info={"mm_per_px": 0.05, "taken_at": "2026-01-01T00:00:00+00:00", "source": "bench"},
                     vision={"centerline_mm": np.zeros((200, 2)), "phi_rad": 0.5}, config={"k": 1}, config_hash="x")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tests", type=int, default=3)
    ap.add_argument("--samples", type=int, default=100_000)
    ap.add_argument("--photo", default="4000x3000", help="WxH")
    ap.add_argument("--rgb", action="store_true", help="RGB photo (3 bytes per pixel)")
    args = ap.parse_args()
    w, h = (int(x) for x in args.photo.split("x"))
    rng = np.random.default_rng(0)
    photo = synthetic_photo((h, w), rng, rgb=args.rgb)
    entries = [make(f"S{i + 1:02d}", args.samples, photo, rng) for i in range(args.tests)]
    raw_bytes = photo.nbytes + sum(np.asarray(v).nbytes for v in entries[0].traces.values())
    root = Path(tempfile.mkdtemp(prefix="bendlab-bench-"))
    try:
        # ours
        path = root / "bench.h5"
        writer = CampaignWriter.create(path, material="bench")
        t0 = time.perf_counter()
        for e in entries:
            writer.add_test(e)
        write_s = (time.perf_counter() - t0) / len(entries)
        writer.close()
        t0 = time.perf_counter()
        for e in entries:
            dataset.load_test(path, e.test_id)
        read_s = (time.perf_counter() - t0) / len(entries)
        t0 = time.perf_counter()
        table = dataset.load(path)
        load_s = time.perf_counter() - t0
        size = np.mean([p.stat().st_size for p in dataset.tests_dir(path).glob("S*.h5")])
        # baseline: raw arrays, np.save + fsync
        base = root / "raw"
        base.mkdir()
        t0 = time.perf_counter()
        for e in entries:
            for name, arr in [("photo", e.photo), *e.traces.items()]:
                p = base / f"{e.test_id}-{name}.npy"
                with open(p, "wb") as f:
                    np.save(f, arr)
                    f.flush()
                    os.fsync(f.fileno())
        base_write_s = (time.perf_counter() - t0) / len(entries)
        t0 = time.perf_counter()
        for e in entries:
            for name in ["photo", *e.traces]:
                np.load(base / f"{e.test_id}-{name}.npy")
        base_read_s = (time.perf_counter() - t0) / len(entries)
        base_size = sum(p.stat().st_size for p in base.glob("S01.1-*.npy"))
    finally:
        shutil.rmtree(root, ignore_errors=True)
    mb = raw_bytes / 1e6
    print(f"per test: photo {w}x{h}{'x3' if args.rgb else ''} uint8, traces {len(entries[0].traces)} x "
          f"{args.samples} samples; raw payload {mb:.1f} MB; {args.tests} tests")
    print(f"{'':28s}{'ours':>12s}{'baseline':>12s}{'ours/base':>11s}")
    print(f"{'write s/test':28s}{write_s:12.3f}{base_write_s:12.3f}{write_s / base_write_s:11.2f}")
    print(f"{'write MB/s (raw payload)':28s}{mb / write_s:12.1f}{mb / base_write_s:12.1f}{base_write_s / write_s:11.2f}")
    print(f"{'read s/test (full)':28s}{read_s:12.3f}{base_read_s:12.3f}{read_s / base_read_s:11.2f}")
    print(f"{'file size MB/test':28s}{size / 1e6:12.2f}{base_size / 1e6:12.2f}{size / base_size:11.2f}")
    print(f"samples table of {len(table)} tests (dataset.load): {load_s * 1e3:.1f} ms")
    print("baseline: numpy.save of the same arrays, uncompressed, fsync per file, no index, no crash-safe rename")


if __name__ == "__main__":
    main()
