"""Small synthetic test records for storage tests (plain numbers; no rig, no vision)."""

from __future__ import annotations

import math

import numpy as np

from dataset import TestEntry


def make_entry(sample_id: str, attempt: int = 1, *, status: str = "ok", diameter_mm: float = 10.0,
               thickness_mm: float = 2.0, n_trace: int = 500, photo_shape=(120, 160), seed: int = 0,
               reason: str = "", interrupted: bool = False, sim: bool = True) -> TestEntry:
    """A plausible test: traces of ``n_trace`` samples, a uint16 photo, a centerline, a config."""
    rng = np.random.default_rng(seed)
    t = np.arange(n_trace) * 0.01
    ok = status == "ok"
    phi = 0.4 + 0.1 * rng.random() if ok else math.nan
    s = 80.0 if ok else math.nan
    return TestEntry(
        sample_id=sample_id, attempt=attempt, status=status, reason=reason, interrupted=interrupted,
        diameter_mm=diameter_mm, thickness_mm=thickness_mm, length_mm=100.0, free_length_mm=80.0,
        force_target_n=0.373, force_n=0.373 + 0.001 * rng.standard_normal() if ok else math.nan,
        hold_max_error_n=0.004 if ok else math.nan, hold_duration_s=5.0 if ok else math.nan,
        deflection_mm=20.0 + rng.random() if ok else math.nan, phi_rad=phi, arc_length_mm=s,
        metric_per_mm=phi / s if ok else math.nan,
        started_at="2026-01-01T00:00:00+00:00", finished_at=f"2026-01-01T00:{attempt:02d}:00+00:00",
        traces={"time_s": t, "force_n": 0.373 * (1 - np.exp(-t)), "position_mm": -t,
                "phase": (t > t[-1] / 2).astype(np.int8)},
        phase_names=("approach", "hold"),
        photo=rng.integers(0, 4096, photo_shape, dtype=np.uint16),
        photo_info={"mm_per_px": 0.1, "taken_at": "2026-01-01T00:00:30+00:00", "source": "synthetic"},
        vision={"centerline_mm": np.column_stack([np.linspace(0, 70, 20), np.linspace(0, -20, 20)]),
                "phi_rad": phi, "residual_px": 0.2},
        config={"rig": {"force_target_n": 0.373}}, config_hash="0" * 64,
        sim={"modulus_mpa": 26.0, "relaxed_modulus_mpa": 18.0, "tau_s": 4.0} if sim else None,
    )
