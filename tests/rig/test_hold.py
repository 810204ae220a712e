"""The force hold across the tube range, against the physics of the simulated specimen."""

import numpy as np
import pytest

import mechanics
from rig.procedure import run_bend_test
from rig.record import PHASE_NAMES
from rig.launch import open_rig

from tests.rig.conftest import sim_config

#: D x t over the campaign range: 6..14 mm, thin wall to nearly solid
TUBES = [(d, t) for d in (6.0, 10.0, 14.0) for t in (1.0, (1.0 + d / 2 - 1) / 2, d / 2 - 1)]


def elastica_bounds(d, t, *, length_mm=90.0, force_n=0.373, e0=15.0, e_inf=10.5):
    i = mechanics.second_moment_mm4(d, t)
    lo = float(mechanics.deflection_for_force(force_n, length_mm=length_mm, ei_nmm2=e0 * i))
    hi = float(mechanics.deflection_for_force(force_n, length_mm=length_mm, ei_nmm2=e_inf * i))
    return lo, hi


@pytest.fixture(scope="module")
def records():
    out = {}
    with open_rig(sim_config()) as s:
        for d, t in TUBES:
            tube = mechanics.Tube.uniform(d, t, 100.0)
            s.sim.load_specimen(tube, sample_id=f"D{d}-t{t}")
            out[(d, t)] = run_bend_test(s, tube)
    return out


@pytest.mark.parametrize("d, t", TUBES)
def test_hold_meets_the_band_and_the_elastica(records, d, t):
    r = records[(d, t)]
    assert r.status == "ok", (r.reason, r.events[-5:])
    target = 0.373
    assert r.hold.duration_s >= 3.0 - 1e-6
    assert r.hold.max_abs_error_n <= 0.01 * target
    assert abs(r.hold.mean_n - target) <= 0.003 * target
    lo, hi = elastica_bounds(d, t)
    assert lo < r.deflection_mm < hi, (lo, r.deflection_mm, hi)
    # measured (backlash-corrected, contact extrapolated) against the simulator's truth
    assert r.deflection_mm == pytest.approx(r.sim["deflection_mm"], abs=max(0.05, 0.01 * r.deflection_mm))
    assert r.sim["modulus_mpa"] == 15.0 and r.sim["free_length_mm"] == 90.0


def test_the_range_spans_the_rotations_and_stiffnesses(records):
    phis = [np.rad2deg(r.sim["tip_angle_rad"]) for r in records.values()]
    assert min(phis) < 6.0 and max(phis) > 65.0
    k = [0.373 / r.deflection_mm for r in records.values()]
    assert max(k) / min(k) > 10  # secant; the elastic EI spans > 100x


def test_record_traces_and_phases(records):
    r = records[(10.0, 2.5)]
    tr = r.traces
    n = len(tr["time_s"])
    assert n > 50 and all(len(v) == n for v in tr.values())
    assert np.all(np.diff(tr["time_s"]) > 0)
    seen = {r.phase_names[c] for c in np.unique(tr["phase"])}
    assert {"tare", "approach_fast", "approach_slow", "load", "hold", "unload", "retract"} <= seen
    assert r.phase_names == PHASE_NAMES
    assert abs(tr["position_mm"][-1]) < 1e-3  # retracted
    assert r.config["hold"]["dwell_s"] == 3.0 and len(r.config_hash) == 64
    assert r.started_at.endswith("+00:00") and r.finished_at >= r.started_at
    assert set(r.to_json_dict()) == {"status", "reason", "force_target_n", "hold", "deflection_mm", "specimen",
                                     "retries", "sim"}


def test_varying_section_and_capture_hook():
    # a tapered wall: I(s) from D = 12 mm with the wall thinning from 3 to 1 mm
    s_mm = np.linspace(0, 100, 21)
    wall = np.interp(s_mm, [0, 100], [3.0, 1.0])
    tube = mechanics.Tube(100.0, s_mm, np.full_like(s_mm, 12.0), mechanics.second_moment_mm4(12.0, wall), wall)
    shots = []

    def capture(session):
        scene = session.sim.scene()
        shots.append(scene)
        return None

    with open_rig(sim_config()) as s:
        s.sim.load_specimen(tube, sample_id="tapered")
        r = run_bend_test(s, tube, capture=capture)
    assert r.status == "ok", r.reason
    assert len(shots) == 1 and r.photo is None
    scene = shots[0]
    assert scene.force_n == pytest.approx(0.373, rel=0.02)
    assert scene.deflection_mm == pytest.approx(r.deflection_mm, abs=0.1)
    free = tube.free_part(10.0)
    ei = (free.s_mm, free.second_moment_mm4)
    lo = mechanics.shape_varying_section((ei[0], 15.0 * ei[1]), length_mm=90.0, force_n=0.373).deflection_mm
    hi = mechanics.shape_varying_section((ei[0], 10.5 * ei[1]), length_mm=90.0, force_n=0.373).deflection_mm
    assert lo < r.deflection_mm < hi
    assert r.sim["uniform"] is False
    assert r.specimen["thickness_mm"] == pytest.approx(float(np.median(free.thickness_mm)))


def test_stop_event_retracts():
    import threading

    stop = threading.Event()

    def progress(phase, force_n, position_mm):
        if phase == "load":
            stop.set()

    with open_rig(sim_config()) as s:
        tube = mechanics.Tube.uniform(10.0, 2.0)
        r = run_bend_test(s, tube, progress=progress, stop=stop)
        assert s.sim.axis.motor_mm == pytest.approx(0.0, abs=1e-3)
    assert r.status == "aborted" and "operator" in r.reason and r.hold is None


def test_force_ceiling_stops_and_retracts():
    # a contact threshold above the ceiling: the approach never sees contact, so only the ceiling stops it
    with open_rig(sim_config("procedure.force_ceiling_n=0.45", "procedure.contact_threshold_n=0.6")) as s:
        tube = mechanics.Tube.uniform(14.0, 6.0)
        r = run_bend_test(s, tube)
        assert s.sim.axis.motor_mm == pytest.approx(0.0, abs=1e-3)
    assert r.status == "aborted" and "force ceiling exceeded" in r.reason
    assert any(text == "emergency stop" for _, text in r.events)
    peak = np.nanmax(r.traces["force_n"])
    assert 0.45 < peak < 0.45 + 0.02  # stopped at once: one sample past the ceiling


def test_a_left_over_alarm_is_cleared_and_a_shorter_dwell_honoured():
    import time

    from rig.config import HoldConfig

    with open_rig(sim_config("vise.travel_mm=[-5.0, 95.0]")) as s:
        s.vise.move_to(-3.0)  # past the drive's hard limit at -1 mm (away from the tube): overtravel alarm
        deadline = time.monotonic() + 10
        while not s.vise.status().alarm and time.monotonic() < deadline:
            time.sleep(0.01)
        assert s.vise.status().alarm
        tube = mechanics.Tube.uniform(12.0, 3.0)
        r = run_bend_test(s, tube, hold=HoldConfig(dwell_s=1.0))
    assert r.status == "ok", r.reason
    assert any(text.startswith("cleared a drive alarm (code 0x66)") for _, text in r.events)
    assert 1.0 <= r.hold.duration_s < 1.5
