"""The vendor profiles against the simulator's models of the vendors' devices, through the wire.

Each finding of the profile review has a test here, and each test would fail with the old profile: the
simulated AZ ignores a preset held at 1, the simulated DGT4X zeroes on command 1, the simulated Mark-10
shows its peak on "?" in a peak mode and answers "*10" to what its series lacks.
"""

import time

import numpy as np
import pytest

import mechanics
from confkit import ConfigError
from rig.config import HoldConfig
from rig.drivers.registers import Register, decode
from rig.errors import CommandRefused, TravelLimitError, VerifyError
from rig.procedure import run_bend_test
from rig.launch import open_rig

from tests.rig.conftest import sim_config

AZ = "vise.profile=profiles/vise-az.toml"
DGT4X = "force.profile=profiles/force-dini-dgt4x.toml"
TLU = "force.profile=profiles/force-laumas-tlu.toml"
SERIES4 = "force.profile=profiles/gauge-mark10-series4.toml"
SERIAL = "rig-sim-serial.toml"


def _wait_alarm(vise, timeout_s=10.0):
    deadline = time.monotonic() + timeout_s
    while not vise.status().alarm and time.monotonic() < deadline:
        time.sleep(0.01)
    return vise.status()


# -- Oriental Motor AZ ----------------------------------------------------------------------------------------

def test_az_second_zero_takes_effect_and_alarm_resets_twice():
    with open_rig(sim_config(AZ, "vise.travel_mm=[-5.0, 95.0]")) as s:
        v, ax = s.vise, s.sim.axis
        v.move_to(2.0)
        v.wait_idle()
        v.zero()
        v.move_to(1.0)
        assert v.wait_idle().position_mm == pytest.approx(1.0, abs=1 / 1600)
        v.zero()  # the second preset: the drive saw the 0 of the first, so this 1 is a new edge
        assert v.position_mm() == pytest.approx(0.0, abs=1 / 1600)
        v.move_to(0.0)
        v.wait_idle()
        assert ax.motor_mm == pytest.approx(3.0, abs=1e-3)  # absolute moves use the new origin
        for _ in range(2):  # the alarm reset works every time, not only the first
            v.move_to(-4.9)  # past the drive's hard limit (-1 mm machine)
            assert _wait_alarm(v).alarm_code == 0x66
            v.clear_alarm()
            assert not v.status().alarm


def test_az_preset_written_as_1_only_is_ignored_the_second_time():
    """The old profile's zero (1 only): the simulated AZ, like the drive, ignores a 1 over a held 1."""
    with open_rig(sim_config(AZ, 'vise.profile.commands.zero=[{reg = "preset", value = 1}]')) as s:
        v = s.vise
        v.move_to(1.0)
        v.wait_idle()
        v.zero()  # first edge: taken
        v.move_to(0.5)
        v.wait_idle()
        with pytest.raises(VerifyError, match="did not take"):
            v.zero()
        assert v.position_mm() == pytest.approx(0.5, abs=1 / 1600)


def test_az_forwarding_destination_is_written_with_every_move():
    with open_rig(sim_config(AZ)) as s:
        link, dev = s.vise.link, s.vise.device_id
        link.write_registers(0x0068, [0, 1], device_id=dev)  # a 1 left behind: "to the buffer memory"
        s.vise.move_to(1.0)
        assert s.vise.wait_idle().position_mm == pytest.approx(1.0, abs=1 / 1600)
        assert link.read_holding(0x0068, 2, device_id=dev) == [0, 0]
    with open_rig(sim_config(AZ, "vise.profile.move_fixed.forwarding=1")) as s:
        s.vise.move_to(1.0)
        s.clock.sleep(0.5)
        assert s.vise.status().position_mm == 0.0  # buffered, not executed


def test_az_home_checked_against_the_travel_limits_before_anything_is_written():
    with open_rig(sim_config(AZ, "vise.profile.home_position_steps=-1000")) as s:
        before = s.vise.link.requests
        with pytest.raises(TravelLimitError, match="travel limits"):
            s.vise.home()
        assert s.vise.link.requests == before
    # the drive's own homing (ZHOME) runs at the drive's speed: declared, and refused above the vise's
    with pytest.raises(ConfigError, match="home_speed_steps_s"):
        sim_config(AZ, "vise.profile.home_by='command'")
    fast = sim_config(AZ, "vise.profile.home_by='command'", "vise.profile.home_speed_steps_s=32000")
    with open_rig(fast) as s:
        before = s.vise.link.requests
        with pytest.raises(TravelLimitError, match="homes at 20.00 mm/s"):
            s.vise.home()
        assert s.vise.link.requests == before
    ok = sim_config(AZ, "vise.profile.home_by='command'", "vise.profile.home_speed_steps_s=16000")
    with open_rig(ok) as s:
        s.vise.move_to(1.0)
        s.vise.wait_idle()
        s.vise.home()  # ZHOME through the input command, on then off
        assert s.vise.wait_idle().position_mm == pytest.approx(0.0, abs=1 / 1600)


# -- weighing transmitters ------------------------------------------------------------------------------------

def test_dgt4x_tare_tares_and_does_not_zero():
    gross_spec = Register(address=0, type="uint32", table="input")  # 30001/30002
    with open_rig(sim_config(DGT4X)) as s:
        f, link, dev = s.force, s.force.link, s.force.device_id

        def gross_counts():
            return decode(link.read_input(0, 2, device_id=dev), gross_spec)

        assert f.read().value == pytest.approx(0.05, abs=0.003)  # the load cell's offset
        assert gross_counts() == pytest.approx(500, abs=30)  # 4 decimals of N
        f.tare()  # command 2
        s.clock.sleep(0.05)
        assert abs(f.read().value) < 0.003
        assert gross_counts() == pytest.approx(500, abs=30)  # the gross weight is untouched
        assert link.read_input(4, 1, device_id=dev)[0] >> 5 & 1  # 30005 bit 5: tare active
        f.zero()  # command 1: now the gross zero moves
        s.clock.sleep(0.05)
        assert gross_counts() < 30
    # the old code's "write 1 = tare" on this map zeroes it instead
    with open_rig(sim_config(DGT4X, 'force.profile.commands.tare=[{reg = "command", value = 1}]')) as s:
        s.force.tare()
        s.clock.sleep(0.05)
        assert decode(s.force.link.read_input(0, 2, device_id=s.force.device_id), gross_spec) < 30


def test_dgt4x_weights_are_magnitudes_with_a_sign_bit():
    with open_rig(sim_config(DGT4X, "sim.load_cell.polarity=-1")) as s:
        link, dev = s.force.link, s.force.device_id
        assert link.read_input(2, 2, device_id=dev)[1] > 0  # 30003/30004: a magnitude
        assert link.read_input(4, 1, device_id=dev)[0] & 1  # 30005 bit 0: net negative
        assert s.force.read().value == pytest.approx(-0.05, abs=0.003)


def test_laumas_tlu_map_as_the_manual_numbers_it():
    with open_rig(sim_config(TLU)) as s:
        link, dev = s.force.link, s.force.device_id
        net = decode(link.read_holding(9, 2, device_id=dev), Register(address=9, type="int32"))  # 40010/40011
        assert net == pytest.approx(500, abs=30)
        assert s.force.read().value == pytest.approx(net * 1e-4, abs=0.003)
        s.force.tare()  # no confirmed tare code: a software tare, the instrument untouched
        assert abs(s.force.read().value) < 0.003
        assert decode(link.read_holding(9, 2, device_id=dev), Register(address=9, type="int32")) > 400


def test_decimals_read_from_the_instrument():
    """decimals as a field of a register, its codes mapped (the simulated TLU's 40014 reads 0)."""
    from rig.session import RigConnectError

    cfg = sim_config(TLU, 'force.profile.decimals={reg = "divisions_units", mask = 0xFF, codes = {"0" = 4}}')
    with open_rig(cfg) as s:
        assert s.force.read().value == pytest.approx(0.05, abs=0.003)
    cfg = sim_config(TLU, 'force.profile.decimals={reg = "divisions_units", codes = {"9" = 4}}')
    with pytest.raises(RigConnectError, match=r"decimals code 0 .* not in the profile's codes"):
        open_rig(cfg)


# -- Mark-10 gauges -------------------------------------------------------------------------------------------

def test_peak_mode_does_not_feed_the_loop():
    cfg = sim_config("sim.load_cell.gauge_mode=peak", name=SERIAL)
    with open_rig(cfg) as s:
        tube = mechanics.Tube.uniform(12.0, 3.0)
        r = run_bend_test(s, tube, hold=HoldConfig(dwell_s=1.0))
    assert r.status == "ok", r.reason
    unload = r.traces["force_n"][np.asarray(r.traces["phase"]) == r.phase_names.index("unload")]
    assert unload[-1] < 0.1 * 0.373  # the reading fell with the load: current values, not a held peak


def test_displayed_reading_in_peak_mode_holds_the_peak():
    """What the loop would have been fed: "?" without CUR returns the peak after the press is gone."""
    cfg = sim_config("sim.load_cell.gauge_mode=peak", "force.profile.read='?'", "force.profile.connect=[]",
                     name=SERIAL)
    with open_rig(cfg) as s:
        s.force.tare()
        s.sim.press(0.2, duration_s=0.2)
        s.clock.sleep(0.5)
        assert s.sim.truth()["force_n"] == 0.0 and s.force.read().value == pytest.approx(0.2, abs=0.005)


def test_series4_has_no_zero_and_replies_are_consumed():
    with open_rig(sim_config(SERIES4, name=SERIAL)) as s:
        s.force.tare()  # software: a Series 4 has no zero command
        assert abs(s.force.read().value) < 0.003
    with open_rig(sim_config(SERIES4, "force.profile.zero='Z'", name=SERIAL)) as s:
        retries = s.force.link.retries
        with pytest.raises(CommandRefused, match=r"'Z' with \*10 \(illegal command\)"):
            s.force.tare()
        r = s.force.read()  # the *10 was read by the command, not by this query
        assert r.value == pytest.approx(0.05, abs=0.003) and s.force.link.retries == retries


def test_a_stale_reply_is_not_taken_for_the_next_reading():
    with open_rig(sim_config(name=SERIAL)) as s:
        link = s.force.link
        link._port.write(b"NOPE\r")  # someone else's command: its "*10" waits on the line
        s.clock.sleep(0.2)
        retries = link.retries
        assert s.force.read().value == pytest.approx(0.05, abs=0.003)
        assert link.retries == retries  # dropped before the query, not retried over


# -- polarity -------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("name", ["rig-sim.toml", SERIAL])
def test_inverted_polarity_aborts_safely_at_contact(name):
    with open_rig(sim_config("sim.load_cell.polarity=-1", name=name)) as s:
        tube = mechanics.Tube.uniform(10.0, 2.0)
        r = run_bend_test(s, tube)
        assert s.sim.axis.motor_mm == pytest.approx(0.0, abs=1e-3)  # retracted
    assert r.status == "aborted" and r.abort_kind == "polarity"
    assert "force.profile.polarity = -1" in r.reason
    pos = np.asarray(r.traces["position_mm"])
    assert np.nanmax(pos) < s.config.sim.gap_mm + 1.0  # stopped at contact, not at approach_max_mm
    tared = np.asarray(r.traces["phase"]) >= r.phase_names.index("approach_fast")
    assert np.nanmax(np.abs(r.traces["force_n"][tared])) < 0.05


def test_polarity_key_and_ceiling_on_abs_force():
    with open_rig(sim_config("sim.load_cell.polarity=-1", "force.profile.polarity=-1")) as s:
        r = run_bend_test(s, mechanics.Tube.uniform(12.0, 3.0), hold=HoldConfig(dwell_s=1.0))
    assert r.status == "ok", r.reason
    # no contact is ever declared (threshold above the ceiling); the inverted force still trips the ceiling
    with open_rig(sim_config("sim.load_cell.polarity=-1", "procedure.force_ceiling_n=0.45",
                             "procedure.contact_threshold_n=0.6")) as s:
        r = run_bend_test(s, mechanics.Tube.uniform(14.0, 6.0))
    assert r.abort_kind == "ceiling" and "force ceiling exceeded" in r.reason
    assert 0.45 < np.nanmax(np.abs(r.traces["force_n"])) < 0.47
