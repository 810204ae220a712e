"""The data service against a hostile data folder: links out of it, damaged files, weak tokens (issue 12)."""

import logging
import os
import warnings

import pytest

with warnings.catch_warnings():
    # starlette announces a move of its test client to httpx2; the httpx one works as is (tests/app/test_service.py)
    warnings.filterwarnings("ignore", message="Using `httpx` with `starlette.testclient` is deprecated")
    from fastapi.testclient import TestClient

import dataset
from bendlab.service import ServiceSettings, build_app
from tests.dataset.synth import make_entry

SECRET = b"root:x:0:0:secret"
OTHER_MATERIAL = "secret-pla"  # the outside campaign's: must never be served


def _campaign(path, *samples, material="tpu-a"):
    with dataset.CampaignWriter.create(path, material=material, simulated=True, plan=list(samples)) as w:
        for i, sid in enumerate(samples):
            w.add_test(make_entry(sid, seed=i + 1))


@pytest.fixture
def folders(tmp_path):
    """``data/`` with campaign ``good`` (S01, S02) and ``outside/`` beside it holding a campaign of its own."""
    data, outside = tmp_path / "data", tmp_path / "outside"
    data.mkdir()
    outside.mkdir()
    _campaign(data / "good.h5", "S01", "S02")
    _campaign(outside / "other.h5", "X01", material=OTHER_MATERIAL)
    (outside / "passwd").write_bytes(SECRET)
    return data, outside


def _client(data):
    return TestClient(build_app(ServiceSettings(data_dir=str(data))))


def _never_leaks(r):
    assert SECRET not in r.content and OTHER_MATERIAL.encode() not in r.content
    assert b'"test_id":"X01' not in r.content


def test_a_tests_folder_linked_outside_is_refused_and_not_listed(folders, caplog):
    data, outside = folders
    (data / "linked.h5").symlink_to(outside / "other.h5")
    os.symlink(outside / "other.tests", data / "linked.tests")
    c = _client(data)
    with caplog.at_level(logging.WARNING, logger="bendlab.service.app"):
        listing = c.get("/campaigns")
        assert listing.status_code == 200 and [x["name"] for x in listing.json()] == ["good"]
        for url in ("/campaigns/linked", "/campaigns/linked/samples", "/campaigns/linked/samples.csv",
                    "/campaigns/linked/tests", "/campaigns/linked/tests/X01.1", "/campaigns/linked/tests/X01/photo.png"):
            r = c.get(url)
            assert r.status_code == 403, url
            assert "links outside the data folder" in r.json()["detail"]
            _never_leaks(r)
    assert "links outside the data folder" in caplog.text
    assert str(outside) not in listing.text


def test_only_the_tests_folder_linked_outside_is_refused_too(folders):
    data, outside = folders
    (data / "half.h5").write_bytes((outside / "other.h5").read_bytes())
    os.symlink(outside / "other.tests", data / "half.tests")
    r = _client(data).get("/campaigns/half/tests")
    assert r.status_code == 403 and "half.tests links outside" in r.json()["detail"]
    _never_leaks(r)


def test_a_test_file_linked_outside_is_refused_and_the_rest_served(folders):
    data, outside = folders
    os.symlink(outside / "other.tests" / "X01.1.h5", data / "good.tests" / "X01.1.h5")
    c = _client(data)
    r = c.get("/campaigns/good/tests")
    assert r.status_code == 200 and [t["test_id"] for t in r.json()] == ["S01.1", "S02.1"]
    for url in ("/campaigns/good/tests/X01.1", "/campaigns/good/tests/X01", "/campaigns/good/tests/X01.1/trace"):
        r = c.get(url)
        assert r.status_code == 403 and "links outside the data folder" in r.json()["detail"], url
        _never_leaks(r)
    samples = c.get("/campaigns/good/samples")
    assert samples.status_code == 200 and [x["sample_id"] for x in samples.json()["rows"]] == ["S01", "S02"]
    _never_leaks(c.get("/campaigns/good/samples.csv"))
    summary = c.get("/campaigns").json()[0]
    assert {"file": "X01.1.h5", "reason": "links outside the data folder"} in summary["damaged"]
    assert summary["n_samples"] == 2
    assert c.get("/campaigns/good").json()["damaged"][0]["file"] == "X01.1.h5"
    assert c.get("/campaigns/good/tests/S01").status_code == 200


def test_a_campaign_file_linked_outside_is_refused(folders):
    data, outside = folders
    (data / "ghost.tests").mkdir()
    (data / "ghost.tests" / "campaign.json").symlink_to(outside / "other.tests" / "campaign.json")
    c = _client(data)
    (data / "ghost.h5").write_bytes(b"")
    r = c.get("/campaigns/ghost")
    assert r.status_code == 403 and "campaign.json links outside" in r.json()["detail"]
    assert [x["name"] for x in c.get("/campaigns").json()] == ["good"]


def test_a_models_folder_linked_outside_is_refused(folders):
    data, outside = folders
    (data / "models").symlink_to(outside)
    r = _client(data).get("/models")
    assert r.status_code == 403 and "links outside the data folder" in r.json()["detail"]
    assert "passwd" not in r.text


def test_a_model_file_linked_outside_is_not_listed(folders):
    data, outside = folders
    (data / "models").mkdir()
    (data / "models" / "tpu-a.json").write_text("{}")
    (data / "models" / "passwd").symlink_to(outside / "passwd")
    assert [m["name"] for m in _client(data).get("/models").json()] == ["tpu-a.json"]


def test_links_inside_the_folder_are_still_served(folders):
    data, _ = folders
    (data / "models").mkdir()
    (data / "models" / "tpu-a.json").write_text("{}")
    (data / "models" / "latest.json").symlink_to(data / "models" / "tpu-a.json")
    assert [m["name"] for m in _client(data).get("/models").json()] == ["latest.json", "tpu-a.json"]


def _truncate(path, n_bytes=2000):
    path.write_bytes(path.read_bytes()[:n_bytes])  # what `head -c 2000 file > file` leaves


def test_a_truncated_test_file_is_reported_and_the_rest_served(folders):
    data, _ = folders
    _truncate(data / "good.tests" / "S01.1.h5")
    c = _client(data)
    r = c.get("/campaigns/good/tests")
    assert r.status_code == 200 and [t["test_id"] for t in r.json()] == ["S02.1"]
    assert c.get("/campaigns/good/tests/S02").status_code == 200
    assert c.get("/campaigns/good/tests/S02.1/photo.png").status_code == 200
    for url in ("/campaigns/good/tests/S01.1", "/campaigns/good/tests/S01", "/campaigns/good/tests/S01.1/trace"):
        r = c.get(url)
        assert r.status_code == 409, url
        detail = r.json()["detail"]
        assert "S01.1.h5" in detail and ("damaged" in detail or "cannot be served" in detail), detail
        assert str(data) not in detail  # the reason says what failed, never where the folder lies
    listing = c.get("/campaigns")
    assert listing.status_code == 200
    good = listing.json()[0]
    assert good["error"] is None and "S01.1.h5" in [d["file"] for d in good["damaged"]]
    assert c.get("/campaigns/good/samples").status_code == 200


def test_a_truncated_campaign_json_does_not_hide_the_other_campaigns(folders):
    data, _ = folders
    _campaign(data / "broken.h5", "B01")
    _truncate(data / "broken.tests" / "campaign.json", 30)
    (data / "broken.tests" / "B01.1.h5").unlink()  # the index lags: the metadata must come from campaign.json
    c = _client(data)
    r = c.get("/campaigns")
    assert r.status_code == 200
    by_name = {x["name"]: x for x in r.json()}
    assert set(by_name) == {"broken", "good"} and by_name["good"]["n_samples"] == 2
    broken = by_name["broken"]
    # the metadata comes from the copy the index keeps, and the summary says campaign.json is damaged
    assert broken["error"] is None and broken["material"] == "tpu-a"
    assert "campaign.json" in [d["file"] for d in broken["damaged"]]
    r = c.get("/campaigns/broken")
    assert r.status_code == 200 and r.json()["plan"] == ["B01"]
    assert "campaign.json" in [d["file"] for d in r.json()["damaged"]]
    # with the index damaged too, the campaign is still listed, with its error, and the others are served
    _truncate(data / "broken.h5")
    r = c.get("/campaigns")
    assert r.status_code == 200
    by_name = {x["name"]: x for x in r.json()}
    assert by_name["good"]["n_samples"] == 2 and not by_name["good"]["damaged"]
    assert "campaign.json" in by_name["broken"]["error"] and by_name["broken"]["n_samples"] is None
    assert c.get("/campaigns/broken").status_code == 409


@pytest.mark.parametrize("token", ["", " ", "\t\n "])
def test_a_blank_token_is_refused_at_build_time(tmp_path, token):
    for host in ("0.0.0.0", "127.0.0.1"):
        with pytest.raises(ValueError, match="empty or only whitespace"):
            build_app(ServiceSettings(data_dir=str(tmp_path), host=host, token=token))


def test_a_short_token_is_refused_for_a_public_bind_only(tmp_path):
    with pytest.raises(ValueError, match="at least 16 characters"):
        build_app(ServiceSettings(data_dir=str(tmp_path), host="0.0.0.0", token="  s3cret  "))
    build_app(ServiceSettings(data_dir=str(tmp_path), host="127.0.0.1", token="s3cret"))


def test_a_token_is_stripped_and_checked(tmp_path):
    c = TestClient(build_app(ServiceSettings(data_dir=str(tmp_path), host="0.0.0.0",
                                             token=" 0123456789abcdef\n")))
    assert c.get("/campaigns", headers={"Authorization": "Bearer 0123456789abcdef"}).status_code == 200
    assert c.get("/campaigns", headers={"Authorization": "Bearer  "}).status_code == 401
    with pytest.raises(ValueError, match="whitespace, control or non-ASCII"):
        build_app(ServiceSettings(data_dir=str(tmp_path), host="0.0.0.0", token="0123456789 abcdef"))


def test_the_schema_declares_errors_and_name_patterns(tmp_path):
    schema = TestClient(build_app(ServiceSettings(data_dir=str(tmp_path)))).get("/openapi.json").json()
    for path, item in schema["paths"].items():
        op = item["get"]
        assert "422" not in op["responses"], path  # validation is answered 400
        if "{name}" in path:
            assert {"400", "403", "404", "409"} <= set(op["responses"]), path
            assert op["responses"]["404"]["content"]["application/json"]["schema"] == {"$ref": "#/components/schemas/Error"}
            patterns = {p["name"]: p["schema"].get("pattern") for p in op["parameters"] if p["in"] == "path"}
            assert patterns["name"] and ("test_id" not in patterns or patterns["test_id"]), path


def test_a_bad_name_is_400_with_a_sentence(tmp_path):
    c = TestClient(build_app(ServiceSettings(data_dir=str(tmp_path))))
    r = c.get("/campaigns/.hidden")
    assert r.status_code == 400 and r.json() == {"detail": "campaign name '.hidden' refused: use letters, digits, "
                                                            "'_' and '-'"}
    r = c.get("/campaigns/x/tests/S01/trace?format=xml")
    assert r.status_code == 400 and "format 'xml' refused" in r.json()["detail"]
