"""Fault injection: dropped replies, a force sensor that dies mid-test."""

import numpy as np
import pytest

import mechanics
from rig.procedure import run_bend_test
from rig.launch import open_rig

from tests.rig.conftest import sim_config


def test_drop_rate_five_percent_still_completes():
    with open_rig(sim_config("sim.faults.drop_rate=0.05")) as s:
        tube = mechanics.Tube.uniform(10.0, 2.0)
        r = run_bend_test(s, tube)
    assert r.status == "ok", r.reason
    assert r.retries > 0
    assert abs(r.hold.mean_n - 0.373) <= 0.003 * 0.373


@pytest.mark.parametrize("name", ["rig-sim.toml", "rig-sim-serial.toml"])
def test_force_dead_aborts_safely_and_keeps_the_record(name):
    # 5 s (0.5 s of wall time at the default time scale): a connect slower than 2 s would meet the sensor
    # already dead, before the test starts; the test itself takes longer, so the death still comes in it
    with open_rig(sim_config("sim.faults.force_dead_after_s=5", name=name)) as s:
        tube = mechanics.Tube.uniform(10.0, 2.0)
        r = run_bend_test(s, tube)
        assert s.sim.axis.motor_mm == pytest.approx(0.0, abs=1e-3)  # retracted
        assert not s.vise.status().busy
    assert r.status == "aborted"
    assert "force not answering" in r.reason  # at the tare or, mostly, by the watchdog during the test
    assert r.sim is not None and r.sim["vise_carriage_mm"] == pytest.approx(0.0, abs=1e-3)
    assert len(r.traces["time_s"]) > 10 and np.isfinite(r.traces["force_n"]).any()
    assert any("retracted" in text for _, text in r.events)
    assert r.to_json_dict()["status"] == "aborted"
