import io
import socket
import threading
import time

import cv2
import httpx
import numpy as np
import pandas as pd
import pytest
import warnings

with warnings.catch_warnings():
    # starlette 1.x announces a move of its test client to httpx2; the httpx one it wraps works as is,
    # and httpx2 is not a project dependency
    warnings.filterwarnings("ignore", message="Using `httpx` with `starlette.testclient` is deprecated")
    from fastapi.testclient import TestClient

import dataset
from bendlab.service import ServiceSettings, build_app
from tests.dataset.synth import make_entry


def _with_px(entry):
    vision = dict(entry.vision)
    vision["centerline_px"] = np.column_stack([np.linspace(60, 100, 30), np.linspace(10, 150, 30)])
    return dataset.TestEntry(**{**entry.__dict__, "vision": vision})


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory):
    root = tmp_path_factory.mktemp("data")
    with dataset.CampaignWriter.create(root / "tpu-a.h5", material="tpu-a", simulated=True,
                                       plan=["S01", "S02", "S03"]) as w:
        w.add_test(_with_px(make_entry("S01", seed=1)))
        w.add_test(make_entry("S02", 1, status="aborted", reason="force ceiling reached", seed=2))
        w.add_test(_with_px(make_entry("S02", 2, thickness_mm=3.0, seed=3)))
    (root / "bench.csv").write_text("sample_id,diameter_mm,thickness_mm,length_mm,free_length_mm,force_n,"
                                    "deflection_mm,phi_deg\nB01,8,1.5,100,80,0.373,25,35\n")
    dataset.import_csv(root / "bench.csv", material="pla", out=root / "manual.h5")
    (root / "notes.h5").write_bytes(b"not a campaign")
    (root.parent / "secret.h5").write_bytes(b"outside the data folder")
    return root


@pytest.fixture(scope="module")
def client(data_dir):
    return TestClient(build_app(ServiceSettings(data_dir=str(data_dir))))


def test_list_campaigns_and_metadata(client):
    r = client.get("/campaigns")
    assert r.status_code == 200
    names = {c["name"]: c for c in r.json()}
    assert set(names) == {"manual", "tpu-a"}  # notes.h5 is not a campaign
    assert names["tpu-a"]["n_samples"] == 2 and names["tpu-a"]["n_ok"] == 2 and names["tpu-a"]["simulated"]
    meta = client.get("/campaigns/tpu-a").json()
    assert meta["material"] == "tpu-a" and meta["plan"] == ["S01", "S02", "S03"]
    assert meta["force_target_n"] == pytest.approx(0.373)


def test_samples_json_and_csv_match_load(client, data_dir):
    expected = dataset.load(data_dir / "tpu-a.h5")
    body = client.get("/campaigns/tpu-a/samples").json()
    assert [c["name"] for c in body["columns"]] == list(expected.columns)
    assert {c["name"]: c["unit"] for c in body["columns"]}["metric_per_mm"] == "1/mm"
    assert [r["metric_per_mm"] for r in body["rows"]] == pytest.approx(expected["metric_per_mm"].tolist())
    r = client.get("/campaigns/tpu-a/samples.csv")
    assert r.headers["content-type"].startswith("text/csv")
    got = pd.read_csv(io.StringIO(r.text), keep_default_na=False, na_values=[""])
    assert got["sample_id"].tolist() == ["S01", "S02"]
    np.testing.assert_allclose(got["phi_rad"], expected["phi_rad"])
    manual = client.get("/campaigns/manual/samples").json()["rows"][0]
    assert manual["hold_max_error_n"] is None and manual["sim_modulus_mpa"] is None  # NaN -> null


def test_tests_record_and_trace(client, data_dir):
    tests = client.get("/campaigns/tpu-a/tests").json()
    assert [(t["test_id"], t["status"]) for t in tests] == [("S01.1", "ok"), ("S02.1", "aborted"), ("S02.2", "ok")]
    rec = client.get("/campaigns/tpu-a/tests/S02.1").json()
    assert rec["status"] == "aborted" and rec["reason"] == "force ceiling reached"
    assert rec["results"]["phi_rad"] is None
    rec = client.get("/campaigns/tpu-a/tests/S02").json()  # a sample id gives its representative test
    assert rec["test_id"] == "S02.2" and rec["specimen"]["thickness_mm"] == 3.0
    assert rec["photo"]["dtype"] == "uint16" and rec["links"]["overlay"] == "/campaigns/tpu-a/tests/S02.2/overlay.png"
    assert rec["config"] == {"rig": {"force_target_n": 0.373}} and rec["sim"]["modulus_mpa"] == 26.0
    stored = dataset.load_test(data_dir / "tpu-a.h5", "S01.1")
    tr = client.get("/campaigns/tpu-a/tests/S01.1/trace").json()
    assert tr["units"]["force_n"] == "N" and tr["phase_names"] == ["approach", "hold"]
    np.testing.assert_array_equal(tr["force_n"], stored.traces["force_n"])
    csv = client.get("/campaigns/tpu-a/tests/S01.1/trace?format=csv").text.splitlines()
    assert csv[0] == "time_s,force_n,position_mm,phase" and len(csv) == 1 + len(stored.traces["time_s"])
    assert csv[-1].endswith(",hold")
    assert client.get("/campaigns/manual/tests/B01/trace").status_code == 404  # bench data has no trace


def test_photo_is_the_raw_frame_and_overlay_draws_the_centerline(client, data_dir):
    stored = dataset.load_test(data_dir / "tpu-a.h5", "S01.1")
    r = client.get("/campaigns/tpu-a/tests/S01.1/photo.png")
    assert r.headers["content-type"] == "image/png"
    img = cv2.imdecode(np.frombuffer(r.content, np.uint8), cv2.IMREAD_UNCHANGED)
    assert img.dtype == np.uint16
    np.testing.assert_array_equal(img, stored.photo)
    r = client.get("/campaigns/tpu-a/tests/S01.1/overlay.png")
    over = cv2.imdecode(np.frombuffer(r.content, np.uint8), cv2.IMREAD_COLOR)[..., ::-1]  # to RGB
    row, col = 80, 80  # on the drawn line (row 60 -> 100 while col 10 -> 150)
    r_, g_, b_ = (int(v) for v in over[row, col])
    assert r_ > 200 and g_ < 60 and b_ < 60  # red (antialiased edges blend a little)
    assert not (over[5:15, 150:158, 0] > 200).all()  # far from the line the photo shows through
    assert client.get("/campaigns/manual/tests/B01/photo.png").status_code == 404


def test_models_listing(client, data_dir):
    assert client.get("/models").json() == []
    (data_dir / "models").mkdir()
    (data_dir / "models" / "tpu-a.json").write_text("{}")
    assert [m["name"] for m in client.get("/models").json()] == ["tpu-a.json"]


@pytest.mark.parametrize("url", ["/campaigns/nope", "/campaigns/tpu-a/tests/S09", "/campaigns/tpu-a/tests/S01.7",
                                 "/campaigns/notes", "/campaigns/nope/samples.csv"])
def test_unknown_names_are_404(client, url):
    r = client.get(url)
    assert r.status_code == 404 and "no " in r.json()["detail"]


@pytest.mark.parametrize("url", ["/campaigns/%2E%2E", "/campaigns/.hidden/samples", "/campaigns/a%5C..%5Cb",
                                 "/campaigns/tpu-a/tests/%2E%2E", "/campaigns/tpu-a/tests/S01.1.h5",
                                 "/campaigns/tpu-a/tests/%2E%2E%5Csecret/photo.png"])
def test_names_that_try_to_escape_the_folder_are_refused(client, url):
    r = client.get(url)
    assert r.status_code == 400 and "refused" in r.json()["detail"]


@pytest.mark.parametrize("url", ["/campaigns/..%2Fsecret", "/campaigns/%2E%2E%2Fsecret", "/campaigns/tpu-a/tests/..%2F..%2Fsecret"])
def test_encoded_slashes_never_reach_a_handler(client, url):
    # the router decodes %2F and finds no route: nothing is opened
    r = client.get(url)
    assert r.status_code == 404 and r.json()["detail"] == "Not Found"


def test_token_is_checked_on_every_request(data_dir):
    c = TestClient(build_app(ServiceSettings(data_dir=str(data_dir), host="0.0.0.0", token="s3cret-s3cret-s3cret")))
    for url in ("/campaigns", "/campaigns/tpu-a/samples", "/openapi.json"):
        assert c.get(url).status_code == 401
        assert c.get(url, headers={"Authorization": "Bearer wrong"}).status_code == 401
        assert c.get(url, headers={"Authorization": "Bearer s3cret-s3cret-s3cret"}).status_code == 200
    with pytest.raises(ValueError, match="without a token"):
        build_app(ServiceSettings(data_dir=str(data_dir), host="0.0.0.0"))


def test_openapi_names_every_endpoint(client):
    paths = client.get("/openapi.json").json()["paths"]
    for p in ("/campaigns", "/campaigns/{name}", "/campaigns/{name}/samples", "/campaigns/{name}/samples.csv",
              "/campaigns/{name}/tests", "/campaigns/{name}/tests/{test_id}", "/campaigns/{name}/tests/{test_id}/trace",
              "/campaigns/{name}/tests/{test_id}/photo.png", "/campaigns/{name}/tests/{test_id}/overlay.png", "/models"):
        assert p in paths


def test_over_a_real_socket_with_uvicorn(data_dir):
    import uvicorn

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    app = build_app(ServiceSettings(data_dir=str(data_dir), port=port, token="tok"))
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning", lifespan="off"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    try:
        deadline = time.monotonic() + 20
        while not server.started and time.monotonic() < deadline:
            time.sleep(0.05)
        assert server.started
        base = f"http://127.0.0.1:{port}"
        assert httpx.get(f"{base}/campaigns", timeout=10).status_code == 401
        r = httpx.get(f"{base}/campaigns/tpu-a/samples", headers={"Authorization": "Bearer tok"}, timeout=10)
        assert r.status_code == 200 and [row["sample_id"] for row in r.json()["rows"]] == ["S01", "S02"]
    finally:
        server.should_exit = True
        thread.join(timeout=10)
