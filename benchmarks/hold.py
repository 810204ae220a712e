"""Force-hold benchmark: settle time, hold error and control-loop rate over Modbus TCP and RTU (pty),
across the D x t range, on the simulated rig.

    python benchmarks/hold.py [--time-scale 10] [--quick]

Settle time is from first contact to the start of the accepted dwell (simulated s).  Loop rates are on
the simulated clock (the loop is paced at ``procedure.control_period_s``; it falls below that when the
wire cannot keep up).  The baseline is the wire itself: the rate of bare status + force reads on the same
link, measured in the same run; ``loop/wire`` is the share of the wire's capacity the loop gets.
"""

from __future__ import annotations

import argparse
import logging
import time
from pathlib import Path

import numpy as np

import mechanics
from rig.config import load_rig_config
from rig.procedure import run_bend_test
from rig.launch import open_rig

ROOT = Path(__file__).resolve().parents[1]


def wire_rate_hz(session, n: int = 200) -> float:
    """Bare read cycles (vise status + force) per wall second."""
    t = time.perf_counter()
    for _ in range(n):
        session.vise.status()
        session.force.read()
    return n / (time.perf_counter() - t)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--time-scale", type=float, default=10.0)
    ap.add_argument("--quick", action="store_true", help="3 tubes instead of 9")
    args = ap.parse_args()
    logging.getLogger("pymodbus").setLevel(logging.CRITICAL)
    diameters = (6.0, 10.0, 14.0)
    tubes = [(d, t) for d in diameters for t in ((1.0,) if args.quick else (1.0, (d / 2) / 2, d / 2 - 1))]
    rows, aborted = [], []
    for name, label in (("rig-sim.toml", "TCP"), ("rig-sim-serial.toml", "RTU+ASCII")):
        cfg = load_rig_config(ROOT / "configs" / name, [f"sim.time_scale={args.time_scale}"])
        with open_rig(cfg) as s:
            wire = wire_rate_hz(s)
            for d, t in tubes:
                tube = mechanics.Tube.uniform(d, t, 100.0)
                s.sim.load_specimen(tube, sample_id=f"D{d:g}-t{t:g}")
                w = time.perf_counter()
                r = run_bend_test(s, tube)
                wall = time.perf_counter() - w
                loop_wall = (r.loop_rate_hz or np.nan) * args.time_scale
                rows.append((label, d, t, r.status, r.settle_time_s, r.hold, r.loop_rate_hz, loop_wall, wire, wall,
                             r.retries, r.deflection_mm, r.sim["tip_angle_rad"]))
                if r.status != "ok":
                    aborted.append(f"{label} D {d:g} t {t:g}: {r.reason}")
    print(f"time_scale {args.time_scale:g}  target 0.373 N  band +/-1 %  dwell 3 s")
    head = ("link", "D mm", "t mm", "status", "settle s", "max err %", "mean err %", "loop Hz(sim)",
            "loop Hz(wall)", "wire Hz(wall)", "loop/wire", "test s(wall)", "tip deg")
    print(" | ".join(f"{h:>12}" for h in head))
    for label, d, t, st, settle, hold, loop, loop_wall, wire, wall, _retries, _defl, tip in rows:
        max_err = np.nan if hold is None else 100 * hold.max_abs_error_n / 0.373
        mean_err = np.nan if hold is None else 100 * (hold.mean_n - 0.373) / 0.373
        vals = (label, f"{d:g}", f"{t:g}", st, f"{settle or np.nan:.2f}", f"{max_err:.2f}", f"{mean_err:+.3f}",
                f"{loop or np.nan:.1f}", f"{loop_wall:.0f}", f"{wire:.0f}", f"{loop_wall / wire:.2f}", f"{wall:.2f}",
                f"{np.rad2deg(tip):.1f}")
        print(" | ".join(f"{v:>12}" for v in vals))
    for line in aborted:
        print("aborted:", line)
    for label in ("TCP", "RTU+ASCII"):
        sel = [r for r in rows if r[0] == label and r[5] is not None]
        if sel:
            print(f"{label}: median settle {np.median([r[4] for r in sel]):.2f} s, worst max err "
                  f"{100 * max(r[5].max_abs_error_n for r in sel) / 0.373:.2f} %, median loop "
                  f"{np.median([r[6] for r in sel]):.1f} Hz (sim), {sum(r[3] == 'ok' for r in rows if r[0] == label)}"
                  f"/{sum(r[0] == label for r in rows)} ok")


if __name__ == "__main__":
    main()
