"""The design studio's HTTP and WebSocket API (docs/studio.md), through the real app: uploads, sessions,
field updates, jobs in child processes, downloads, and the access rules (escapes, token, origin)."""

from __future__ import annotations

import io
import json
import os
import struct

import numpy as np
import pytest
import trimesh
from starlette.websockets import WebSocketDisconnect

from bendlab.service import ServiceSettings, build_app
from tests.app.studio_fixtures import MESHES, TestClient, make_workspace, wait_job

TOKEN = "studio-token-0123456789"


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    root = tmp_path_factory.mktemp("studio-api")
    ws, models = make_workspace(root)
    app = build_app(ServiceSettings(workspace_dir=str(ws), models_dir=str(models), max_upload_bytes=4_000_000))
    with TestClient(app) as client:
        yield client, ws, models, root


@pytest.fixture(scope="module")
def opened(env):
    """The 5k Armadillo opened: the skeleton job first, then the session."""
    client = env[0]
    r = client.post("/studio/api/meshes/armadillo_5k.obj/open", json={"scale_to_mm": 120})
    assert r.status_code == 200, r.text
    first = r.json()
    assert first["job"] is not None  # no cached skeleton yet
    st = wait_job(client, first["job"])
    assert st["state"] == "done", st
    assert any(stage == "skeleton" for stage, _ in st["seen"]) and st["progress"] == 1.0
    again = client.post("/studio/api/meshes/armadillo_5k.obj/open", json={"scale_to_mm": 120}).json()
    assert again == {"session": first["session"], "job": None}  # cached by mesh hash: ready at once
    sid = again["session"]
    return sid, client.get(f"/studio/api/sessions/{sid}").json()


def _decode(data: bytes):
    n = struct.unpack_from("<I", data)[0]
    header = json.loads(data[4:4 + n])
    rest = data[4 + n:]
    nv = len(rest) // 5  # float32 thickness + uint8 flags per vertex
    t = np.frombuffer(rest[:4 * nv], "<f4")
    flags = np.frombuffer(rest[4 * nv:], "u1")
    return header, t, flags


def _tip_bent(sess, branch, *, drop_mm=25.0):
    """The branch's points with the tip swung down by about ``drop_mm``, segment lengths kept (a rotation
    about the root)."""
    from scipy.spatial.transform import Rotation

    p = np.asarray(sess["branches"][branch]["points_mm"])
    chord = p[-1] - p[0]
    axis = np.cross(chord, [0.0, 0.0, 1.0])
    axis /= np.linalg.norm(axis)
    ang = drop_mm / np.linalg.norm(chord)
    s = np.linspace(0, 1, len(p))
    out = [p[0]]
    for k in range(1, len(p)):
        out.append(out[-1] + Rotation.from_rotvec(axis * ang * s[k]).apply(p[k] - p[k - 1]))
    return np.array(out)


def _terminal_branches(sess):
    return [b["index"] for b in sess["branches"] if b["terminal"] and len(b["points_mm"]) >= 4
            and any(s["branch"] == b["index"] for s in sess["sections"])]


def test_info_models_and_meshes(env):
    client, ws, models, _ = env
    info = client.get("/studio/api/info").json()
    assert info["limits"] == {"max_upload_bytes": 4_000_000, "max_triangles": 2_000_000}
    assert info["default_grid"] in info["grids"] and ".3mf" in info["formats"]
    ms = client.get("/studio/api/models").json()
    assert [m["id"] for m in ms] == ["tpu-sim"] and ms[0]["method"] == "elastica"
    assert ms[0]["force_n"] == pytest.approx(0.373) and len(ms[0]["sha256"]) == 64
    meshes = {m["id"]: m for m in client.get("/studio/api/meshes").json()}
    assert meshes["armadillo"]["example"] and meshes["armadillo"]["scale_to_mm"] == 120
    assert "armadillo_5k.obj" in meshes and not meshes["armadillo_5k.obj"]["example"]


def test_pages_and_vendored_three_are_served(env):
    client = env[0]
    page = client.get("/studio")
    assert page.status_code == 200 and "text/html" in page.headers["content-type"]
    assert "importmap" in page.text and "/studio/static/vendor/three/" in page.text
    assert client.get("/studio/tube").status_code == 200
    assert client.head("/studio").status_code == 200
    mod = client.get("/studio/static/vendor/three/build/three.module.js")
    assert mod.status_code == 200 and mod.headers["content-type"].startswith("text/javascript")
    lic = client.get("/studio/static/vendor/three/LICENSE")
    assert lic.status_code == 200 and "MIT" in lic.text
    # a static path that climbs out of the static folder is not served
    assert client.get("/studio/static/..%2F..%2Fapp.py").status_code == 404
    assert client.get("/studio/static/../routes.py").status_code == 404


def test_session_describes_mesh_skeleton_and_sections(env, opened):
    client = env[0]
    sid, sess = opened
    assert sess["mesh"]["faces"] == 5000 and len(sess["vertex_branch"]) == sess["mesh"]["vertices"]
    assert max(np.ptp(np.asarray(sess["mesh"]["bounds_mm"]), axis=0)) == pytest.approx(120, rel=1e-6)
    assert len(sess["branches"]) >= 5 and sess["sections"]
    sec = sess["sections"][0]
    loop = np.asarray(sec["loop_mm"])
    assert loop.ndim == 3 and loop.shape[1:] == (2, 3) and sec["diameter_mm"] > 0
    geo = client.get(f"/studio/api/sessions/{sid}/geometry.bin").content
    nv, nf = struct.unpack_from("<II", geo)
    assert (nv, nf) == (sess["mesh"]["vertices"], 5000) and len(geo) == 8 + 12 * nv + 12 * nf
    assert client.get("/studio/api/sessions/0123456789abcdef").status_code == 404
    assert client.get("/studio/api/sessions/..%2F..").status_code in (400, 404)


def test_field_changes_in_the_dragged_branch_only(env, opened):
    client = env[0]
    sid, sess = opened
    rest = client.post(f"/studio/api/sessions/{sid}/field", json={"seq": 1, "model": "tpu-sim"})
    assert rest.status_code == 200, rest.text
    h0, t0, f0 = _decode(rest.content)
    assert h0["seq"] == 1 and len(t0) == sess["mesh"]["vertices"] and len(f0) == len(t0)
    lo, hi = h0["legend_mm"]
    # thin limbs (D under 2 t_min + bore) get walls under t_min: the legend stays the printable range
    assert lo < hi and t0.min() > 0 and t0.max() <= hi + 1e-3
    tips = _terminal_branches(sess)
    dragged, pinned = tips[0], tips[-1]
    bent = _tip_bent(sess, dragged)
    r = client.post(f"/studio/api/sessions/{sid}/field",
                    json={"seq": 2, "model": "tpu-sim", "targets": {str(dragged): bent.tolist()}})
    h1, t1, _ = _decode(r.content)
    vb = np.asarray(sess["vertex_branch"])
    assert np.any(np.abs(t1[vb == dragged] - t0[vb == dragged]) > 0.05)  # bending thins the limb
    assert np.array_equal(t1[vb == pinned], t0[vb == pinned])
    assert h1["thickness_mm"]["min"] <= h0["thickness_mm"]["min"]


def test_field_socket_answers_and_survives_bad_messages(env, opened):
    client = env[0]
    sid, sess = opened
    with client.websocket_connect(f"/studio/ws/{sid}") as sock:
        sock.send_text(json.dumps({"seq": 7, "model": "tpu-sim"}))
        h, t, _ = _decode(sock.receive_bytes())
        assert h["seq"] == 7 and len(t) == sess["mesh"]["vertices"] and h["elapsed_ms"] >= 0
        sock.send_text("{not json")
        assert "bad update" in json.loads(sock.receive_text())["error"]
        sock.send_text(json.dumps({"seq": 8, "model": "no-such-model"}))
        err = json.loads(sock.receive_text())
        assert err["seq"] == 8 and "no model 'no-such-model'" in err["error"]
        sock.send_text(json.dumps({"seq": 9, "model": "tpu-sim", "targets": {"0": [[0, 0, 0]]}}))
        assert "branch 0" in json.loads(sock.receive_text())["error"]
        sock.send_text(json.dumps({"seq": 10, "model": "tpu-sim", "method": "sideways"}))
        assert "method" in json.loads(sock.receive_text())["error"]
        sock.send_text(json.dumps({"seq": 11, "model": "tpu-sim"}))
        assert _decode(sock.receive_bytes())[0]["seq"] == 11  # still open after the refusals
    with client.websocket_connect("/studio/ws/ffffffffffffffff") as sock:
        assert "no open session" in json.loads(sock.receive_text())["error"]


def test_design_document_round_trip(env, opened):
    client = env[0]
    sid, sess = opened
    b = _terminal_branches(sess)[0]
    bent = _tip_bent(sess, b)
    state = {"model": "tpu-sim", "method": "load-aware", "targets": {str(b): bent.tolist()},
             "loads": [{"branch": b, "force_n": [0.0, -0.373, 0.0]}]}
    doc = client.post(f"/studio/api/sessions/{sid}/design", json=state)
    assert doc.status_code == 200, doc.text
    d = doc.json()
    assert d["schema"] == "bendlab.studio-design/1" and d["mesh"]["sha256"].startswith(sid)
    assert d["model"]["id"] == "tpu-sim" and d["method"] == "load-aware"
    back = client.post("/studio/api/designs", json=d)
    assert back.status_code == 200, back.text
    got = back.json()
    assert got["session"] == sid and got["method"] == "load-aware" and list(got["targets"]) == [str(b)]
    assert np.allclose(got["targets"][str(b)], bent, atol=1e-6) and got["loads"][0]["branch"] == b
    # a document for another mesh is refused with the reason
    other = json.loads(json.dumps(d))
    other["mesh"]["sha256"] = "0" * 64
    r = client.post("/studio/api/designs", json=other)
    assert r.status_code == 409 and "sha256" in r.json()["detail"]
    assert client.post("/studio/api/designs", json={"hello": 1}).status_code == 400


def test_hollow_job_gives_a_watertight_two_shell_mesh(env, opened):
    client = env[0]
    sid, sess = opened
    b = _terminal_branches(sess)[0]
    body = {"model": "tpu-sim", "grid": 96, "allow_thin": True, "targets": {str(b): _tip_bent(sess, b).tolist()}}
    r = client.post(f"/studio/api/sessions/{sid}/hollow", json=body)
    assert r.status_code == 202, r.text
    job = r.json()["job"]
    busy = client.post(f"/studio/api/sessions/{sid}/hollow", json=body)
    assert busy.status_code == 409 and job in busy.json()["detail"]
    st = wait_job(client, job)
    assert st["state"] == "done", st
    assert {"setup", "band", "checks"} <= {stage for stage, _ in st["seen"]} or st["seen"][-1][1] == 1.0
    files = st["result"]["files"]
    assert files["stl"] == f"/studio/api/jobs/{job}/files/hollowed.stl"
    stl = client.get(files["stl"])
    assert stl.status_code == 200 and "attachment" in stl.headers["content-disposition"]
    mesh = trimesh.load(io.BytesIO(stl.content), file_type="stl", force="mesh")
    mesh.merge_vertices()
    # two shells: the outer surface and an inner one facing the void (which limbs filled solid may split
    # into several closed pieces: one per void)
    assert mesh.is_watertight and mesh.body_count >= 2
    rep = st["result"]["report"]
    # the inner shells face the void: the file's signed volume is the material's, well under the outer's
    assert mesh.volume == pytest.approx(rep["volume_material_mm3"], rel=1e-3)
    assert mesh.volume < 0.9 * rep["volume_outer_mm3"]
    three = client.get(files["3mf"])
    assert len(trimesh.load(io.BytesIO(three.content), file_type="3mf", force="mesh").faces) == len(mesh.faces)
    binary = client.get(f"/studio/api/jobs/{job}/files/hollowed.bin").content
    nv, nf = struct.unpack_from("<II", binary)
    shell = np.frombuffer(binary[8 + 12 * nv + 12 * nf:], "u1")
    assert len(shell) == nf and shell[0] == 0 and shell[-1] == 1 and np.sum(shell == 0) == 5000
    design = client.get(f"/studio/api/jobs/{job}/files/design.json").json()
    assert design["hollow"]["grid"] == 96 and design["mesh"]["sha256"].startswith(sid)
    assert rep["watertight"] and rep["shells"] == 1 + rep["inner_components"] and rep["self_intersections"] == 0
    assert client.get(f"/studio/api/jobs/{job}/files/../../x").status_code == 404
    assert client.get(f"/studio/api/jobs/{job}/files/secret.txt").status_code == 404


def test_a_running_job_can_be_cancelled(env, opened):
    client = env[0]
    sid, _ = opened
    job = client.post(f"/studio/api/sessions/{sid}/hollow", json={"model": "tpu-sim", "grid": 256}).json()["job"]
    st = client.delete(f"/studio/api/jobs/{job}").json()
    assert st["state"] == "cancelled"
    assert client.get(f"/studio/api/jobs/{job}").json()["state"] == "cancelled"
    assert client.get(f"/studio/api/jobs/{job}/files/hollowed.stl").status_code == 409
    # the workspace is free again
    again = client.post(f"/studio/api/sessions/{sid}/hollow", json={"model": "tpu-sim", "grid": 256})
    assert again.status_code == 202
    client.delete(f"/studio/api/jobs/{again.json()['job']}")


def test_uploads_are_checked_and_bounded(env):
    client, ws, _, _ = env
    good = trimesh.load(MESHES / "armadillo_5k.obj", force="mesh").export(file_type="stl")
    r = client.post("/studio/api/meshes?filename=part.stl", content=good,
                    headers={"content-type": "application/octet-stream"})
    assert r.status_code == 201, r.text
    assert r.json()["faces"] == 5000 and (ws / r.json()["id"]).is_file()
    second = client.post("/studio/api/meshes?filename=part.stl", content=good).json()["id"]
    assert second == "part-2.stl"  # an upload never overwrites
    big = client.post("/studio/api/meshes?filename=big.stl", content=b"\0" * 4_000_001)
    assert big.status_code == 413 and "limit" in big.json()["detail"] and not (ws / "big.stl").exists()
    for name, why in (("../escape.stl", "refused"), ("notes.txt", "unsupported format"), (".hidden.stl", "refused")):
        r = client.post(f"/studio/api/meshes?filename={name}", content=good)
        assert r.status_code == 400 and why in r.json()["detail"], (name, r.text)
    assert not (ws.parent / "escape.stl").exists()
    empty = client.post("/studio/api/meshes?filename=empty.stl", content=b"")
    assert empty.status_code == 400 and "empty" in empty.json()["detail"]
    junk = client.post("/studio/api/meshes?filename=junk.obj", content=b"this is no mesh\n" * 10)
    assert junk.status_code == 422 and not (ws / "junk.obj").exists()


def test_an_open_mesh_is_refused_then_repaired(env):
    client, ws, _, _ = env
    box = trimesh.creation.box(extents=(30.0, 20.0, 10.0)).subdivide()
    holed = trimesh.Trimesh(box.vertices, box.faces[1:], process=False)
    r = client.post("/studio/api/meshes?filename=holed.stl", content=holed.export(file_type="stl"))
    assert r.status_code == 422
    body = r.json()
    assert "not_watertight" in body["problems"] and body["repairable"] and body["id"] == "holed.stl"
    assert "watertight" in body["detail"] and "use Repair" in body["detail"]
    assert str(ws) not in body["detail"] and "--repair" not in body["detail"]  # no server paths, no CLI flags
    opened = client.post("/studio/api/meshes/holed.stl/open", json={})
    assert opened.status_code == 422 and opened.json()["problems"] == body["problems"]  # the same flat answer
    fix = client.post("/studio/api/meshes/holed.stl/repair")
    assert fix.status_code == 201, fix.text
    rep = fix.json()
    assert rep["repairs"] and rep["moved_mm"]["max"] < 1e-6  # filling a hole moves no vertex
    assert client.post(f"/studio/api/meshes/{rep['id']}/open", json={}).status_code == 200
    lizard = (MESHES / "lizard_12k.obj").read_bytes()
    r = client.post("/studio/api/meshes?filename=lizard.obj", content=lizard)
    assert r.status_code == 422 and "self_intersections" in r.json()["problems"]


def test_workspace_escapes_are_refused(env, tmp_path):
    client, ws, _, _ = env
    outside = tmp_path / "secret.obj"
    outside.write_bytes((MESHES / "armadillo_5k.obj").read_bytes())
    os.symlink(outside, ws / "linked.obj")
    try:
        ids = [m["id"] for m in client.get("/studio/api/meshes").json()]
        assert "linked.obj" not in ids
        assert client.post("/studio/api/meshes/linked.obj/open", json={}).status_code == 403
        for bad in ("..%2Fsecret.obj", "%2Fetc%2Fpasswd", ".studio"):
            assert client.post(f"/studio/api/meshes/{bad}/open", json={}).status_code in (400, 404), bad
        assert client.get("/studio/api/jobs/..%2F..%2Fcache").status_code in (400, 404)
    finally:
        (ws / "linked.obj").unlink()


def test_writes_from_another_site_are_refused(env):
    client = env[0]
    r = client.post("/studio/api/meshes?filename=x.stl", content=b"solid x\nendsolid x\n",
                    headers={"origin": "http://evil.example"})
    assert r.status_code == 403 and "another site" in r.json()["detail"]
    with pytest.raises(WebSocketDisconnect):
        with client.websocket_connect("/studio/ws/0123456789abcdef", headers={"origin": "http://evil.example"}) as s:
            s.receive_text()


def test_without_a_models_folder_the_page_is_told(tmp_path):
    ws = tmp_path / "ws"
    ws.mkdir()
    c = TestClient(build_app(ServiceSettings(workspace_dir=str(ws))))
    assert c.get("/studio/api/models").json() == []
    assert c.get("/studio/api/meshes").json()[0]["id"] == "armadillo"
    with pytest.raises(ValueError, match="models folder"):
        build_app(ServiceSettings(workspace_dir=str(ws), models_dir=str(tmp_path / "nope")))
    with pytest.raises(ValueError, match="workspace folder"):
        build_app(ServiceSettings(workspace_dir=str(tmp_path / "nope")))
    with pytest.raises(ValueError, match="nothing to serve"):
        build_app(ServiceSettings())


def test_token_on_every_route_page_and_socket(tmp_path):
    ws, models = make_workspace(tmp_path)
    app = build_app(ServiceSettings(workspace_dir=str(ws), models_dir=str(models), host="0.0.0.0", token=TOKEN))
    c = TestClient(app)
    for url in ("/studio", "/studio/tube", "/studio/api/info", "/studio/api/meshes", "/studio/api/models",
                "/studio/static/studio.js", "/studio/api/jobs/abc"):
        assert c.get(url).status_code == 401, url
    assert c.post("/studio/api/meshes?filename=a.stl", content=b"x").status_code == 401
    assert c.get("/studio/api/info", headers={"Authorization": f"Bearer {TOKEN}"}).status_code == 200
    assert c.get("/studio/api/info?token=wrong-wrong-wrong-wrong").status_code == 401
    with pytest.raises(WebSocketDisconnect):
        with c.websocket_connect("/studio/ws/0123456789abcdef") as s:
            s.receive_text()
    # the page link with ?token= sets the cookie and drops the token from the address
    r = c.get(f"/studio?token={TOKEN}", follow_redirects=False)
    assert r.status_code == 303 and r.headers["location"] == "/studio"
    cookie = r.headers["set-cookie"].lower()
    assert "httponly" in cookie and "samesite=strict" in cookie
    assert c.get("/studio/static/studio.js").status_code == 200  # the client keeps the cookie
    with c.websocket_connect("/studio/ws/0123456789abcdef") as s:
        assert "no open session" in json.loads(s.receive_text())["error"]
    fresh = TestClient(app)
    with fresh.websocket_connect(f"/studio/ws/0123456789abcdef?token={TOKEN}") as s:
        assert "no open session" in json.loads(s.receive_text())["error"]


def test_bendlab_serve_workspace_serves_the_studio(tmp_path):
    """The command a designer types: `bendlab serve --workspace DIR --models DIR`, as its own process."""
    import subprocess
    import sys
    import time

    import httpx

    from tests.app.studio_fixtures import free_port

    ws, models = make_workspace(tmp_path)
    bad = subprocess.run([sys.executable, "-c", "from bendlab.cli import main; main()", "serve", "--models", str(models)],
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "--workspace" in bad.stderr
    none = subprocess.run([sys.executable, "-c", "from bendlab.cli import main; main()", "serve"], capture_output=True, text=True, timeout=60)
    assert none.returncode == 2 and "nothing to serve" in none.stderr
    port = free_port()
    proc = subprocess.Popen([sys.executable, "-c", "from bendlab.cli import main; main()", "serve", "--workspace", str(ws), "--models",
                             str(models), "--port", str(port)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    try:
        deadline, info = time.monotonic() + 60, None
        while time.monotonic() < deadline and info is None:
            try:
                info = httpx.get(f"http://127.0.0.1:{port}/studio/api/models", timeout=2).json()
            except httpx.HTTPError:
                time.sleep(0.2)
        assert info and info[0]["id"] == "tpu-sim"
        assert "importmap" in httpx.get(f"http://127.0.0.1:{port}/studio").text
    finally:
        proc.terminate()
        _, err = proc.communicate(timeout=30)
    assert f"design studio: http://127.0.0.1:{port}/studio" in err
