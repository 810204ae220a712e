"""Hostile and unanswerable input to ``bendlab campaign plan|run`` and to the rig config (issue 12).

A scripted campaign on a real rig (a rig config without ``[sim]``, talking to the simulated devices served
by ``bendlab sim`` in another process) whose operator prompt meets end of input; plan and out paths that are
folders, missing or not CSV; plan options out of range; config numbers out of range.  Each case goes
through the CLI and asserts the clear message, the exit code and that nothing already recorded changed.
"""

import hashlib
import json
import math
import subprocess
import sys
import time
from pathlib import Path

import pytest
from typer.testing import CliRunner

import dataset
from bendlab.cli import app

ROOT = Path(__file__).resolve().parents[2]
CONFIGS = ROOT / "configs"
PHOTO = ROOT / "tests" / "data" / "stiff_tube_on_platform.png"  # its tube: D 13.2 mm, t 3.1 mm, 0.1022 mm/px
NO_ANSWER = "the operator prompt got no answer (stdin is not a terminal / end of input)"

runner = CliRunner()


def _run(*args, input=None):
    return runner.invoke(app, [str(a) for a in args], input=input)


def _digest(folder: Path) -> dict[str, str]:
    """SHA-256 of every file under ``folder`` (what is recorded), by relative path."""
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file() and p.suffix != ".lock"}


def _entries(out: Path) -> list:
    with dataset.CampaignWriter.open(out) as w:  # a writer holds the campaign's lock: closed at once
        return w.entries()


def _tests_of(digest: dict[str, str]) -> dict[str, str]:
    return {k: v for k, v in digest.items() if k.endswith(".h5")}


def _tests(folder: Path) -> dict[str, str]:
    """The stored test files' digests (campaign.json may be rewritten with the same content on resume)."""
    return _tests_of(_digest(folder))


@pytest.fixture(scope="module")
def real_rig(tmp_path_factory):
    """A rig config without [sim] whose vise and force sensor are `bendlab sim`'s servers in another process.

    The simulated material does not creep (relaxed = instant modulus) and runs in real time, since a real
    rig's session runs on the wall clock; the camera is a file camera returning a photo of a 13.2 x 3.1 mm
    tube, so the tests of those tubes end ok.
    """
    from tests.sim_process import sim_process_rig

    with sim_process_rig(tmp_path_factory.mktemp("rig")) as path:
        yield path


def _plan(tmp_path, n=2) -> Path:
    path = tmp_path / "plan.csv"
    rows = "".join(f"S0{i},tpu-a,13.2,3.1,100,\n" for i in range(1, n + 1))
    path.write_text("sample_id,material,diameter_mm,thickness_mm,length_mm,notes\n" + rows)
    return path


#: fast enough for a test, and the file camera's photo is not of the simulated tube: no slope check
FAST = ["--set", "hold.dwell_s=0.3", "--set", "procedure.approach_fast_mm=4.5", "--no-slope-check"]


def _campaign_run(plan, rig, out, *extra, input=None):
    return _run("campaign", "run", plan, "--rig", rig, "--out", out, "--on-failure", "retry", *FAST, *extra,
                input=input)


# -- an operator prompt that gets no answer -------------------------------------------------------------------

def test_end_of_input_at_the_insert_prompt_aborts_and_loses_nothing(real_rig, tmp_path):
    plan, out = _plan(tmp_path), tmp_path / "c.h5"
    # one Enter: S01 is inserted and tested; the prompt for S02 meets end of input
    r = _campaign_run(plan, real_rig, out, input="\n")
    assert r.exit_code == 1, r.output
    assert NO_ANSWER in r.output and "aborted by the operator at S02.1, before it reached the tube" in r.output
    assert "aborted by the operator; 1 of 2 samples ok, 0 left failed, 1 to do" in r.output
    folder = dataset.tests_dir(out)
    assert sorted(p.name for p in folder.glob("*.h5")) == ["S01.1.h5"]  # no test entry for S02
    stored = _digest(folder)
    (s01,) = _entries(out)
    assert s01.status == "ok", s01.reason

    # stdin at EOF from the start, as `< /dev/null`: nothing is tested, nothing recorded changes
    r = _campaign_run(plan, real_rig, out, "--json", input="")
    assert r.exit_code == 1
    summary = json.loads(r.stdout)
    assert summary["aborted_by_operator"] and summary["stopped"] and NO_ANSWER in summary["stop_reason"]
    assert (summary["n_ok"], summary["n_pending"], summary["n_tests_run"]) == (1, 1, 0)
    assert _tests(folder) == _tests_of(stored)

    # resume with an answer: S02 is tested, S01's record is untouched
    r = _campaign_run(plan, real_rig, out, input="\n")
    assert r.exit_code == 0, r.output
    assert "resuming: 1 of 2 samples already done" in r.output
    after = _digest(folder)
    assert after["S01.1.h5"] == stored["S01.1.h5"] and "S02.1.h5" in after
    assert [(e.test_id, e.status) for e in _entries(out)] == [("S01.1", "ok"), ("S02.1", "ok")]


def test_the_issue_case_retry_with_stdin_at_eof_fails_no_sample(real_rig, tmp_path):
    """`campaign run plan.csv --rig real.toml --on-failure retry < /dev/null`, in its own process."""
    plan, out = _plan(tmp_path, n=4), tmp_path / "c.h5"
    t0 = time.monotonic()
    proc = subprocess.run([sys.executable, "-c", "from bendlab.cli import main; main()", "campaign", "run",
                           str(plan), "--rig", str(real_rig), "--out", str(out), "--on-failure", "retry", *FAST],
                          cwd=ROOT, stdin=subprocess.DEVNULL, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert NO_ANSWER in proc.stderr and "Traceback" not in proc.stderr
    assert "aborted by the operator; 0 of 4 samples ok, 0 left failed, 4 to do; 0 tests" in proc.stdout
    assert time.monotonic() - t0 < 60  # no retry loop
    assert list(dataset.tests_dir(out).glob("*.h5")) == []
    with dataset.CampaignWriter.open(out) as w:
        assert w.entries() == []
        assert [s.sample_id for s in _pending(plan, w)] == ["S01", "S02", "S03", "S04"]


def _pending(plan, writer):
    from bendlab.campaign import pending_samples

    return pending_samples(dataset.read_plan_csv(plan), writer.entries(),
                           skipped=writer.meta.get("skipped", {}))


def test_attempts_stored_by_an_older_campaign_for_an_unanswered_prompt_leave_the_sample_to_do(real_rig, tmp_path):
    """Before this fix an unanswered prompt was stored as a failed test "Abort: " (no free length, nothing
    moved), three of them left the sample failed for good.  They are not tests of the sample."""
    plan, out = _plan(tmp_path), tmp_path / "c.h5"
    with dataset.CampaignWriter.create(out, material="tpu-a", plan=["S01", "S02"], extra={"skipped": {}}) as w:
        for k in (1, 2, 3):
            w.add_test(dataset.TestEntry(sample_id="S01", attempt=k, status="failed", reason="Abort: ",
                                         diameter_mm=13.2, thickness_mm=3.1, length_mm=100.0,
                                         free_length_mm=math.nan))
        w.update_meta(skipped={"S01": "Abort: "})  # what "left failed" after three attempts wrote
    stored = _tests(dataset.tests_dir(out))
    r = _campaign_run(plan, real_rig, out, "--json", input="")
    assert r.exit_code == 1
    summary = json.loads(r.stdout)
    assert summary["n_pending"] == 2 and summary["n_skipped"] == 0 and summary["aborted_by_operator"]
    assert "S01.4" in summary["stop_reason"]  # S01 is asked for again, as its next attempt
    assert _tests(dataset.tests_dir(out)) == stored


def test_an_error_before_the_tube_stops_the_campaign_and_stores_nothing(real_rig, tmp_path):
    from bendlab.campaign import run_campaign
    from rig.config import load_rig_config

    plan = dataset.read_plan_csv(_plan(tmp_path))
    out = tmp_path / "c.h5"

    def insert(sample):
        raise RuntimeError("the tube feeder jammed")

    summary = run_campaign(plan, rig_config=load_rig_config(real_rig), out=out, on_failure="retry",
                           insert=insert)
    assert summary.stopped and not summary.aborted_by_operator and summary.n_tests_run == 0
    assert "S01.1, before it reached the tube: RuntimeError: the tube feeder jammed" in summary.stop_reason
    assert summary.n_pending == 2 and summary.n_skipped == 0
    assert list(dataset.tests_dir(out).glob("*.h5")) == []


# -- paths that are not what they should be -------------------------------------------------------------------

def test_run_refuses_a_folder_a_missing_file_or_not_a_csv_as_the_plan(tmp_path):
    out = tmp_path / "c.h5"
    (tmp_path / "photo.csv").write_bytes(PHOTO.read_bytes()[:4096])
    for plan, says in ((tmp_path, "is a folder, not a CSV file"), (tmp_path / "none.csv", "file not found"),
                       (tmp_path / "photo.csv", "not UTF-8 text")):
        r = _run("campaign", "run", plan, "--rig", CONFIGS / "rig-sim.toml", "--out", out, "--on-failure", "skip")
        assert r.exit_code == 2, r.output
        assert f"error: {plan}: 1 problem(s):" in r.output and says in r.output and "Traceback" not in r.output
        assert not out.exists() and not dataset.tests_dir(out).exists()


def test_run_refuses_an_out_that_cannot_be_a_campaign_file(tmp_path):
    plan = _plan(tmp_path)
    kept = tmp_path / "kept"
    kept.mkdir()
    (kept / "notes.txt").write_text("mine")
    for out, says in ((kept, "is a folder; give the campaign file in it"),
                      (tmp_path / "c.csv", "a campaign file name must end in .h5"),
                      (plan / "c.h5", "is a file, not a folder")):
        r = _run("campaign", "run", plan, "--rig", CONFIGS / "rig-sim.toml", "--out", out, "--on-failure", "skip")
        assert r.exit_code == 2, r.output
        assert f"--out {out}" in r.output and says in r.output and "Traceback" not in r.output
    assert sorted(p.name for p in kept.iterdir()) == ["notes.txt"] and not (tmp_path / "c.csv").exists()


def test_run_refuses_a_tube_the_vise_cannot_hold(tmp_path):
    plan, out = tmp_path / "plan.csv", tmp_path / "c.h5"
    plan.write_text("sample_id,material,diameter_mm,thickness_mm,length_mm\nS01,tpu-a,10,2,100\nS02,tpu-a,10,2,8\n")
    r = _run("campaign", "run", plan, "--rig", CONFIGS / "rig-sim.toml", "--out", out, "--on-failure", "skip")
    assert r.exit_code == 2, r.output
    assert "S02: a tube must be longer than the 10 mm the vise grips (vise.clamp_length_mm" in r.output
    assert not out.exists() and not dataset.tests_dir(out).exists()


# -- plan options -----------------------------------------------------------------------------------------------

@pytest.mark.parametrize("args, says", [
    (["--random", "3000"], "--random 3000: 25 on the grid + 3000 random tubes: a plan holds at most 2500 tubes"),
    (["--random", "-5"], "--random -5: the number of random tubes must be a count >= 0"),
    (["--grid", "1x1", "--random", "2490"], "holds only 2488 distinct tubes at 0.1 mm resolution"),
    (["--d-range", "6,7", "--t-range", "1,2", "--random", "200"], "ask for at most 112 random tubes"),
    (["--length", "-100"], "--length -100.0: the tube length must be > 0 and <= 1000 mm"),
    (["--length", "nan"], "the tube length must be > 0"),
    (["--material", ""], "--material '': not usable"),
    (["--material", "  "], "--material '  ': not usable"),
    (["--material", "../etc"], "not usable: use 1-64 letters"),
    (["--grid", "0x0"], "--grid '0x0': each of N_D and N_t must be 1 to 50"),
    (["--grid", "3000x3000"], "--grid '3000x3000': each of N_D and N_t must be 1 to 50"),
    (["--d-range", "0,14"], "the diameter range must be 0 < LO < HI <= 100 mm"),
    (["--t-range", "1,600"], "the wall thickness range must be 0 < LO < HI <= 50 mm"),
    (["--min-bore", "-1"], "the smallest bore must be >= 0 mm"),
])
def test_plan_refuses_options_out_of_range_quickly(tmp_path, args, says):
    out = tmp_path / "plan.csv"
    base = {"--material": "tpu-a"}
    argv = [a for k, v in base.items() if k not in args for a in (k, v)] + args
    t0 = time.monotonic()
    r = _run("campaign", "plan", "--out", out, *argv)
    assert time.monotonic() - t0 < 10  # bounded: the old sampler looped for minutes on --random 3000
    assert r.exit_code == 2, r.output
    assert says in r.output and "Traceback" not in r.output
    assert not out.exists()


def test_plan_near_the_regions_capacity_still_completes(tmp_path):
    out = tmp_path / "plan.csv"
    t0 = time.monotonic()
    r = _run("campaign", "plan", "--material", "tpu-a", "--out", out, "--d-range", "6,7", "--t-range", "1,2",
             "--random", "112")
    assert r.exit_code == 0, r.output
    assert time.monotonic() - t0 < 10
    plan = dataset.read_plan_csv(out)
    assert len(plan) == 137 and len({(s.diameter_mm, s.thickness_mm) for s in plan}) == 137


def test_plan_csv_with_an_unusable_material_is_refused_per_line(tmp_path):
    plan = tmp_path / "plan.csv"
    plan.write_text("sample_id,material,diameter_mm,thickness_mm,length_mm\nS01,tpu-a,10,2,100\nS02,'x;y,10,2,100\n")
    with pytest.raises(dataset.CsvError, match=r"line 3, column 'material': material \"'x;y\" is not usable"):
        dataset.read_plan_csv(plan)



def test_plan_csv_reading_is_bounded(tmp_path):
    from dataset.plan import MAX_REPORTED_ERRORS, MAX_TUBES

    head = "sample_id,material,diameter_mm,thickness_mm,length_mm\n"
    big = tmp_path / "big.csv"
    big.write_text(head + "".join(f"S{i},tpu-a,10,2,100\n" for i in range(MAX_TUBES + 5)))
    with pytest.raises(dataset.CsvError, match=f"more than {MAX_TUBES} samples") as info:
        dataset.read_plan_csv(big)
    assert len(info.value.errors) == 1
    junk = tmp_path / "junk.csv"
    junk.write_text(head + "x,,a,b,c\n" * 10_000)
    with pytest.raises(dataset.CsvError, match=f"stopped reading after {MAX_REPORTED_ERRORS} problems") as info:
        dataset.read_plan_csv(junk)
    assert len(info.value.errors) <= MAX_REPORTED_ERRORS + 5

# -- config numbers ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("override, says", [
    ("hold.dwell_s=-5", "key 'hold.dwell_s' = -5: must be > 0 s"),
    ("hold.dwell_s=0", "key 'hold.dwell_s' = 0: must be > 0 s"),
    ("hold.dwell_s=nan", "key 'hold.dwell_s' = nan: must be a finite number"),
    ("hold.band_frac=0", "key 'hold.band_frac' = 0: must be > 0"),
    ("procedure.control_period_s=0", "key 'procedure.control_period_s' = 0: must be > 0 s"),
    ("procedure.force_target_n=-0.373", "key 'procedure.force_target_n' = -0.373: must be > 0 N"),
    ("procedure.approach_slow_speed_mm_s=0", "key 'procedure.approach_slow_speed_mm_s' = 0: must be > 0 mm/s"),
    ("procedure.retract_to_mm=200", "procedure.retract_to_mm = 200 mm is outside vise.travel_mm [0, 95]"),
    ("vise.accel_mm_s2=-1", "key 'vise.accel_mm_s2' = -1: must be > 0 mm/s^2"),
    ("vise.microsteps=0", "key 'vise.microsteps' = 0: must be >= 1"),
    ("vise.link.port=70000", "key 'vise.link.port' = 70000: must be <= 65535"),
    ("vise.link.device_id=0", "key 'vise.link.device_id' = 0: must be >= 1"),
    ("vise.link.retries=-1", "key 'vise.link.retries' = -1: must be >= 0"),
    ("vise.profile.registers.position.address=-2", "key 'vise.profile.registers.position.address' = -2: must be >= 0"),
    ("vise.profile.status_bits.busy=40", "key 'vise.profile.status_bits.busy' = 40: must be <= 31"),
    ("vise.profile.trigger_value=70000", "trigger_value: 70000 does not fit the uint16 register"),
    ("force.profile.scale=0", "key 'force.profile.modbus.scale' = 0: must be > 0"),
    ("sim.seed=-1", "key 'sim.seed' = -1: must be >= 0"),
    ("sim.time_scale=0", "key 'sim.time_scale' = 0: must be > 0"),
    ("sim.material.tau_s=0", "key 'sim.material.tau_s' = 0: must be > 0 s"),
    ("sim.material.relaxed_modulus_mpa=20", "need relaxed_modulus_mpa <= instant_modulus_mpa"),
    ("sim.load_cell.noise_n=-0.1", "key 'sim.load_cell.noise_n' = -0.1: must be >= 0 N"),
    ("sim.faults.drop_rate=1", "key 'sim.faults.drop_rate' = 1: must be < 1"),
    ("sim.specimen_mm=[10, 6, 100]", "specimen_mm = [10, 6, 100]: need D, t, length > 0 with a bore"),
    ("camera.sim.width_px=100000", "key 'camera.sim.width_px' = 100000: must be <= 10000 px"),
    ("camera.sim.style.noise=-3", "key 'camera.sim.style.noise' = -3: must be >= 0"),
    ("camera.mm_per_px=0", "key 'camera.mm_per_px' = 0: must be > 0 mm/px"),
])
def test_config_numbers_out_of_range_are_refused_naming_key_and_range(override, says):
    from confkit import ConfigError
    from rig.config import load_rig_config

    with pytest.raises(ConfigError) as exc:
        load_rig_config(CONFIGS / "rig-sim.toml", [override])
    assert says in str(exc.value) and "rig-sim.toml" in str(exc.value)


def test_a_hold_of_no_time_is_refused_by_run_and_bend_and_nothing_recorded_changes(tmp_path):
    plan, out = _plan(tmp_path), tmp_path / "c.h5"
    dataset.CampaignWriter.create(out, material="tpu-a", plan=["S01", "S02"]).close()
    before = _digest(dataset.tests_dir(out))
    for value in ("-5", "0"):
        r = _run("campaign", "run", plan, "--rig", CONFIGS / "rig-sim.toml", "--out", out, "--on-failure", "skip",
                 "--set", f"hold.dwell_s={value}")
        assert r.exit_code == 2, r.output
        assert f"key 'hold.dwell_s' = {value}: must be > 0 s" in r.output
        r = _run("bend", "--rig", CONFIGS / "rig-sim.toml", "--diameter", 10, "--thickness", 2,
                 "--set", f"hold.dwell_s={value}")
        assert r.exit_code == 2 and f"key 'hold.dwell_s' = {value}: must be > 0 s" in r.output
    assert _digest(dataset.tests_dir(out)) == before


def test_every_shipped_config_and_the_defaults_validate():
    import confkit
    from rig.camera import CameraConfig, SimCameraConfig, StyleConfig
    from rig.config import (FaultConfig, HoldConfig, LoadCellConfig, MaterialConfig, ProcedureConfig,
                            RecordConfig, SimAxisConfig, SimConfig, load_rig_config)
    from vision.calibration import BoardSpec, load_board

    rigs = sorted(CONFIGS.glob("rig-*.toml"))
    assert len(rigs) >= 3
    for path in rigs:
        load_rig_config(path)
    for profile in sorted((CONFIGS / "profiles").glob("*.toml")):
        ref = f"profiles/{profile.name}"
        if profile.name.startswith("vise-"):
            load_rig_config(CONFIGS / "rig-sim.toml", [f"vise.profile='{ref}'"])
        elif profile.name.startswith("gauge-"):
            load_rig_config(CONFIGS / "rig-sim-serial.toml", [f"force.profile='{ref}'"])
        else:
            load_rig_config(CONFIGS / "rig-sim.toml", [f"force.profile='{ref}'"])
    confkit.load_dict(CameraConfig, confkit.read_toml(CONFIGS / "camera-sim.toml"), source="camera-sim.toml")
    load_board(CONFIGS / "board.toml")
    for model in (ProcedureConfig, HoldConfig, MaterialConfig, SimAxisConfig, LoadCellConfig, FaultConfig,
                  SimConfig, RecordConfig, SimCameraConfig, StyleConfig, BoardSpec):
        model.model_validate(model().model_dump())  # the defaults are inside their own ranges
    CameraConfig.model_validate(CameraConfig(kind="sim").model_dump())


def test_no_answer_at_the_after_failure_prompt_keeps_the_test_and_aborts(tmp_path):
    """`--on-failure ask`: the failed test is stored, then its question gets no answer."""
    from bendlab.campaign import OperatorAbort, run_campaign
    from rig.config import load_rig_config

    config = load_rig_config(CONFIGS / "rig-sim.toml", ["sim.time_scale=20", "hold.dwell_s=0.5"])
    config = config.model_copy(update={"camera": None})  # no photo: the test fails, and the operator is asked
    plan = dataset.read_plan_csv(_plan(tmp_path))
    out = tmp_path / "c.h5"

    def ask(sample, entry):
        raise OperatorAbort(NO_ANSWER)

    summary = run_campaign(plan, rig_config=config, out=out, on_failure="ask", ask=ask)
    assert summary.stopped and summary.aborted_by_operator and summary.n_tests_run == 1
    assert summary.stop_reason.startswith(f"aborted by the operator after S01.1: {NO_ANSWER}. The test is stored")
    (entry,) = _entries(out)
    assert entry.test_id == "S01.1" and entry.status == "failed" and "no photo" in entry.reason
    assert summary.n_pending == 2  # one failure of three: S01 is still to do
