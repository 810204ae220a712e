import json
import warnings

import numpy as np
import pytest

from design.models import METHODS, ExtrapolationWarning, ModelFileError, load_model, train
from design.models.fileformat import SCHEMA_VERSION, digest
from tests.design.models_fixtures import sim_campaign  # noqa: F401  (fixture)


@pytest.fixture(scope="module")
def trained(sim_campaign):
    campaign = {"path": "campaigns/sim.h5", "sha256": "ab" * 32}
    return {m: train(sim_campaign.frame, sim_campaign.metadata, method=m, campaign=campaign, cross_validated=False)
            for m in METHODS}


@pytest.mark.parametrize("method", list(METHODS))
def test_round_trip_keeps_every_answer(method, trained, tmp_path):
    model = trained[method]
    path = tmp_path / f"{method}.model.json"
    model.save(path)
    back = load_model(path)
    assert type(back) is type(model) and back.method == method
    rng = np.random.default_rng(1)
    d = rng.uniform(5, 15, 500)
    m = np.exp(rng.uniform(np.log(5e-4), np.log(2e-2), 500))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ExtrapolationWarning)
        np.testing.assert_array_equal(back.thickness_mm(d, m), model.thickness_mm(d, m))
        np.testing.assert_array_equal(back.thickness_mm(d[:5], m[:5]), model.thickness_mm(d[:5], m[:5]))
    assert back.force_n == model.force_n == pytest.approx(0.373)
    assert back.free_length_mm == 90.0
    assert back.envelope == model.envelope


def test_file_records_what_the_model_came_from(trained, tmp_path, sim_campaign):
    path = tmp_path / "m.json"
    trained["elastica"].save(path)
    doc = json.loads(path.read_text())
    assert doc["schema_version"] == SCHEMA_VERSION
    assert doc["method"] == "elastica"
    assert doc["parameters"]["modulus_mpa"] > 0
    assert doc["envelope"]["t_min_mm"] == 1.0 and doc["envelope"]["t_max_mm"] == 6.0
    assert doc["envelope"]["min_bore_mm"] == pytest.approx(1.0)
    camp = doc["provenance"]["campaign"]
    assert camp["path"] == "campaigns/sim.h5" and camp["sha256"] == "ab" * 32
    assert len(camp["sample_ids"]) == 45
    assert doc["load_case"] == {"force_n": 0.373, "free_length_mm": 90.0}
    assert doc["software_version"]
    assert "cv" in doc


def test_cv_figures_are_stored(sim_campaign, tmp_path):
    model = train(sim_campaign.frame, sim_campaign.metadata, method="euler-bernoulli")
    path = tmp_path / "eb.json"
    model.save(path)
    cv = load_model(path).cv
    assert cv["method"] == "euler-bernoulli" and cv["truth"] == "oracle"
    assert cv["loo_achieved_rms_pct"] > 10  # small-deflection theory is far off
    assert cv["n_samples"] == 45


def _rewrite(path, mutate, rehash=True):
    doc = json.loads(path.read_text())
    doc.pop("sha256")
    mutate(doc)
    if rehash:
        doc["sha256"] = digest(doc)
    path.write_text(json.dumps(doc))


def test_newer_schema_is_refused(trained, tmp_path):
    path = tmp_path / "new.json"
    trained["elastica"].save(path)
    _rewrite(path, lambda d: d.update(schema_version=SCHEMA_VERSION + 1))
    with pytest.raises(ModelFileError, match="newer .* upgrade bendlab"):
        load_model(path)


@pytest.mark.parametrize("damage", ["truncate", "edit", "garbage", "not-a-model", "missing-field", "method"])
def test_corrupted_files_are_refused(damage, trained, tmp_path):
    path = tmp_path / "bad.json"
    trained["elastica-gp"].save(path)
    text = path.read_text()
    if damage == "truncate":
        path.write_text(text[: len(text) // 2])
        match = "not valid JSON"
    elif damage == "edit":
        path.write_text(text.replace('"modulus_mpa": ', '"modulus_mpa": 1', 1))
        match = "checksum"
    elif damage == "garbage":
        path.write_bytes(b"\x00\xff\xfe" * 10)
        match = "cannot read|not valid JSON"
    elif damage == "not-a-model":
        path.write_text(json.dumps({"hello": 1}))
        match = "not a bendlab thickness-model"
    elif damage == "missing-field":
        _rewrite(path, lambda d: d.pop("envelope"))
        match = "missing or has a bad field"
    else:
        _rewrite(path, lambda d: d.update(method="crystal-ball"))
        match = "unknown method"
    with pytest.raises(ModelFileError, match=match):
        load_model(path)


def test_missing_file_says_how_to_make_one(tmp_path):
    with pytest.raises(ModelFileError, match="bendlab train"):
        load_model(tmp_path / "nope.json")


def test_save_is_atomic_and_leaves_no_temporary(trained, tmp_path):
    path = tmp_path / "sub" / "m.json"
    trained["paper-esn"].save(path)
    trained["paper-esn"].save(path)
    assert sorted(p.name for p in path.parent.iterdir()) == ["m.json"]
