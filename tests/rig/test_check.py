"""`bendlab rig check`: every step passes on the simulated rig, and each kind of fault fails its own step."""

import json

import pytest
from typer.testing import CliRunner

from bendlab.cli import app
from rig.check import STEPS, run_checks
from rig.launch import open_rig
from rig.sim.operator import SimOperator
from rig.sim.servers import free_tcp_port

from tests.rig.conftest import CONFIGS, sim_config

runner = CliRunner()


def check(*args):
    return runner.invoke(app, ["rig", "check", *args])


def test_all_steps_pass_on_the_simulator_one_line_each():
    res = check("--rig", str(CONFIGS / "rig-sim.toml"))
    assert res.exit_code == 0, res.output
    lines = res.stdout.strip().splitlines()
    assert [line.split()[0] for line in lines[:-1]] == ["PASS"] * len(STEPS)
    for line, title in zip(lines, STEPS.values()):
        assert title in line
    assert lines[-1] == "all checks passed"


def test_inverted_polarity_fails_its_step_and_exits_1():
    res = check("--rig", str(CONFIGS / "rig-sim.toml"), "--json", "--set", "sim.load_cell.polarity=-1")
    assert res.exit_code == 1, res.output
    out = json.loads(res.stdout)
    by = {s["step"]: s for s in out["steps"]}
    assert out["ok"] is False and list(by) == list(STEPS)
    assert not by["polarity"]["ok"] and "force.profile.polarity = -1" in by["polarity"]["detail"]
    assert by["polarity"]["press_n"] < 0
    # the ceiling holds on |F| whatever the sign: that step still passes
    assert all(by[k]["ok"] for k in STEPS if k != "polarity")
    assert by["ceiling"]["peak_n"] < 1.5 + 0.3 and by["ceiling"]["retracted_to_mm"] == pytest.approx(0.0, abs=1e-3)


def test_az_drive_and_series5_gauge_over_serial_pass():
    with open_rig(sim_config("vise.profile=profiles/vise-az.toml", name="rig-sim-serial.toml")) as s:
        assert isinstance(s.bench_operator, SimOperator)  # the simulated rig brings its own hands
        report = run_checks(s, operator=s.bench_operator)
    assert report.ok, [(st.name, st.detail) for st in report.steps if not st.ok]
    home = next(st for st in report.steps if st.name == "home")
    assert home.values["home_by"] == "move"


def test_a_gauge_left_in_peak_mode_fails_the_polarity_step():
    cfg = sim_config("force.profile=profiles/gauge-mark10-series4.toml", "sim.load_cell.gauge_mode=peak",
                     name="rig-sim-serial.toml")
    with open_rig(cfg) as s:
        report = run_checks(s, operator=s.bench_operator, release_timeout_s=2.0)
    step = next(st for st in report.steps if st.name == "polarity")
    assert not step.ok and "holds a peak" in step.detail and not report.ok


def test_an_alarm_and_a_home_outside_the_limits_fail_their_steps():
    cfg = sim_config("vise.travel_mm=[-5.0, 95.0]", "vise.profile.home_position_steps=-16000")
    with open_rig(cfg) as s:
        s.vise.move_to(-3.0)  # past the drive's hard limit: overtravel alarm
        s.vise.wait_idle()
        report = run_checks(s, operator=s.bench_operator)
    by = {st.name: st for st in report.steps}
    assert not by["status"].ok and "0x66" in by["status"].detail
    assert not by["home"].ok and "travel limits" in by["home"].detail


def test_unreachable_device_exits_3_with_the_link_step(tmp_path):
    text = (CONFIGS / "rig-sim.toml").read_text()
    text = text[: text.index("\n[sim]\n")]
    port = free_tcp_port()
    text = text.replace("port = 0                       # 0: the simulator picks a free port", f"port = {port}")
    (tmp_path / "profiles").symlink_to(CONFIGS / "profiles")
    (tmp_path / "rig-real.toml").write_text(text)
    res = check("--rig", str(tmp_path / "rig-real.toml"), "--json")
    assert res.exit_code == 3
    out = json.loads(res.stdout)
    assert out["ok"] is False and out["steps"][0]["step"] == "link" and str(port) in out["steps"][0]["detail"]
    res = check("--rig", str(CONFIGS / "rig-sim.toml"), "--set", "hold.dwel_s=1")
    assert res.exit_code == 2 and "unknown key" in res.stderr


@pytest.mark.parametrize("answer", ["skip\n", ""], ids=["skip", "end-of-input"])
def test_a_real_rig_asks_the_technician_on_stderr(tmp_path, answer):
    """No [sim] section: the simulator is someone else's (started here), the checklist asks on stderr and
    never presses for the technician; a skipped ceiling step and a missing press are failures."""
    from rig.sim.clock import ScaledClock
    from rig.sim.servers import SimServers
    from rig.sim.world import SimWorld

    cfg = sim_config()
    world = SimWorld(cfg.sim, steps_per_mm=cfg.vise.steps_per_mm, clock=ScaledClock(10.0))
    with SimServers(world, cfg) as servers:
        port = servers.endpoints["vise"].port
        text = (CONFIGS / "rig-sim.toml").read_text()
        text = text[: text.index("\n[sim]\n")].replace(
            "port = 0                       # 0: the simulator picks a free port", f"port = {port}").replace(
            "port = 0\n", f"port = {port}\n")
        (tmp_path / "profiles").symlink_to(CONFIGS / "profiles")
        (tmp_path / "bench.toml").write_text(text)
        res = runner.invoke(app, ["rig", "check", "--rig", str(tmp_path / "bench.toml"), "--press-timeout", "0.3"],
                            input=answer)
    assert res.exit_code == 1, res.output
    verdicts = [line for line in res.stdout.splitlines() if line[:4] in ("PASS", "FAIL")]
    assert len(verdicts) == len(STEPS), res.output + repr(res.exception)
    fails = {title for line, title in zip(verdicts, STEPS.values()) if line.startswith("FAIL")}
    assert fails == {"force polarity", "force ceiling stop"}, res.stdout
    assert "press the platform lightly" in res.stderr and "clamp a stiff bar" in res.stderr
    assert "no press seen" in res.stdout and "skipped" in res.stdout
    assert "Aborted" not in res.output
    if not answer:
        assert "the prompt got no answer" in res.stderr
