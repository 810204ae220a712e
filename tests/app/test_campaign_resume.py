"""Campaign bookkeeping without the rig: opening for resume, what is pending, what to do after a failure."""

import pytest

import dataset
from bendlab.campaign import decide, open_campaign, pending_samples
from dataset import PlannedSample
from tests.dataset.synth import make_entry


def _plan(material="tpu-a"):
    return [PlannedSample(f"S0{i}", material, 10.0, 1.0 + i, 100.0) for i in range(1, 4)]


def test_resume_picks_up_where_it_stopped_and_grows_the_plan(tmp_path):
    out = tmp_path / "c.h5"
    with open_campaign(out, _plan(), simulated=True, operator="ana") as w:
        w.add_test(make_entry("S01", thickness_mm=2.0))
        w.add_test(make_entry("S02", 1, thickness_mm=3.0, status="aborted", reason="stopped", interrupted=True))
    plan = _plan() + [PlannedSample("S04", "tpu-a", 12.0, 2.0, 100.0)]
    with open_campaign(out, plan, simulated=True) as w:
        todo = pending_samples(plan, w.entries(), skipped=w.meta["skipped"])
        assert [s.sample_id for s in todo] == ["S02", "S03", "S04"]  # the interrupted one is redone
        assert w.next_attempt("S02") == 2
    assert dataset.load_metadata(out)["plan"] == ["S01", "S02", "S03", "S04"]
    assert dataset.load_metadata(out)["operator"] == "ana"


def test_resume_refuses_a_contradicting_plan(tmp_path):
    out = tmp_path / "c.h5"
    with open_campaign(out, _plan(), simulated=True) as w:
        w.add_test(make_entry("S01", thickness_mm=2.0))
    with pytest.raises(dataset.CampaignError, match="campaign of 'tpu-a', the plan is of 'pla'"):
        open_campaign(out, _plan("pla"), simulated=True)
    changed = [PlannedSample("S01", "tpu-a", 10.0, 2.5, 100.0)]
    with pytest.raises(dataset.CampaignError, match="S01 was tested as D 10 mm, t 2 mm"):
        open_campaign(out, changed, simulated=True)
    with pytest.raises(dataset.CampaignError, match="one material"):
        open_campaign(tmp_path / "d.h5", _plan() + _plan("pla"), simulated=True)
    # the refused opens released the lock
    open_campaign(out, _plan(), simulated=True).close()


def test_failure_policy():
    bad = make_entry("S01", status="failed", reason="vision: no tube found")
    assert decide(bad, failures=1, on_failure="retry", max_attempts=2) == "retry"
    assert decide(bad, failures=2, on_failure="retry", max_attempts=2) == "skip"
    asked = []
    assert decide(bad, failures=1, on_failure="ask", max_attempts=2, ask=lambda e: asked.append(e) or "skip") == "skip"
    assert asked == [bad]
    with pytest.raises(ValueError, match="retry, skip or stop"):
        decide(bad, failures=1, on_failure="ask", max_attempts=2, ask=lambda e: "maybe")
    with pytest.raises(ValueError, match="retry, skip or ask"):
        decide(bad, failures=1, on_failure="never", max_attempts=2)


def test_slope_check_against_the_vise_deflection():
    from bendlab.campaign import slope_mismatch

    # (photo slope rad, vise deflection mm) seen on the simulated rig, 90 mm free length
    good = [(1.2241, 64.450), (0.5931, 34.478), (0.1311, 7.747), (0.0726, 4.608), (0.0647, 3.893)]
    misread = [(0.0830, 7.323), (-0.0337, 5.062), (-0.0643, 6.149), (0.0812, 5.508)]
    assert all(slope_mismatch(phi, d, 90.0) == "" for phi, d in good)
    for phi, d in misread:
        assert "the photo measurement is suspect" in slope_mismatch(phi, d, 90.0)
    assert slope_mismatch(1.0, 89.0, 90.0) == ""  # beyond what the elastica table covers: no verdict
