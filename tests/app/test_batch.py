"""The batch seam on this machine: bendlab.executors, bendlab.batch, and ``bendlab hollow`` as a batch."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from bendlab.batch import Job, run_batch
from bendlab.cli import app
from bendlab.executors import ExecutorConfig, open_executor, parse_address, resolve_config
from confkit import ConfigError
from dataset.atomic import TEMP_PREFIX
from tests.dask_cluster import free_port

ROOT = Path(__file__).resolve().parents[2]
MESHES = ROOT / "tests" / "data" / "meshes"
runner = CliRunner()


def square(x):
    if x == 3:
        raise ValueError("x = 3 is refused")
    if x == 4:
        raise RuntimeError("something broke")
    return x * x


@pytest.mark.parametrize("address", ["local:1", "local:2"])
def test_a_failed_job_is_reported_with_its_input_and_the_others_go_on(address):
    written, lines = {}, []

    def on_done(job, value):
        if job.name == "x=5":
            raise OSError("disk full")
        written[job.name] = value
        return value

    with open_executor(address, n_jobs=6) as seam:
        assert seam.kind == ("thread" if address == "local:1" else "process")
        outs = run_batch([Job(f"x={x}", square, (x,)) for x in range(6)], seam, on_done=on_done,
                         report=lambda oc, k, n: lines.append((oc.name, k, n)))
    assert [o.name for o in outs] == [f"x={x}" for x in range(6)]
    assert [o.state for o in outs] == ["done", "done", "done", "failed", "failed", "failed"]
    assert written == {"x=0": 0, "x=1": 1, "x=2": 4}  # written here, by the coordinator
    assert outs[3].error == "x = 3 is refused" and outs[3].bad_input
    assert outs[4].error == "RuntimeError: something broke" and not outs[4].bad_input
    assert "could not be written" in outs[5].error and "disk full" in outs[5].error
    assert sorted(k for _, k, _ in lines) == list(range(1, 7)) and all(n == 6 for *_, n in lines)
    assert all(o.seconds is not None and "pid" in o.where for o in outs[:3])
    if address == "local:2":
        assert {o.where for o in outs[:3]} != {f"pid {os.getpid()}"}


def test_local_sizes_to_the_cores_and_the_batch():
    with open_executor("local", n_jobs=1) as seam:
        assert seam.kind == "thread" and seam.in_process
    with open_executor(ExecutorConfig(address="local", local_workers=2), n_jobs=8) as seam:
        assert seam.kind == "process" and seam.slots == 2
    with open_executor("local:4", n_jobs=3) as seam:
        assert seam.slots == 3  # never a pool larger than the batch


def test_addresses_and_where_they_come_from(tmp_path, monkeypatch):
    assert parse_address("dask://10.0.0.5:8786") == ("dask", "tcp://10.0.0.5:8786")
    assert parse_address("tls://h:8786") == ("dask", "tls://h:8786")
    assert parse_address("local:3") == ("local", 3)
    for bad in ("dask://nohost", "local:0", "local:x", "ssh://h:1", "", "8786"):
        with pytest.raises(ConfigError, match="executor"):
            parse_address(bad)
    cfg = tmp_path / "cluster.toml"
    cfg.write_text('[executor]\naddress = "dask://lab-server:8786"\nconnect_timeout_s = 3\n')
    monkeypatch.delenv("BENDLAB_EXECUTOR", raising=False)
    assert resolve_config(None, cfg).address == "dask://lab-server:8786"
    monkeypatch.setenv("BENDLAB_EXECUTOR", "local:2")
    assert resolve_config(None, cfg).address == "local:2"  # the environment over the file
    assert resolve_config("local", cfg).address == "local"  # the option over both
    assert resolve_config("local", cfg).connect_timeout_s == 3
    cfg.write_text('[executor]\naddres = "local"\n')
    with pytest.raises(ConfigError, match="addres"):
        resolve_config(None, cfg)


def test_an_unreachable_or_unsafe_cluster_is_refused_with_the_reason(tmp_path):
    port = free_port()  # nothing listens there
    t0 = time.monotonic()
    with pytest.raises(ConfigError, match=f"cannot reach the Dask scheduler at tcp://127.0.0.1:{port}"):
        with open_executor(ExecutorConfig(address=f"dask://127.0.0.1:{port}", connect_timeout_s=1.0)):
            pass
    assert time.monotonic() - t0 < 20
    with pytest.raises(ConfigError, match=r"\[executor.tls\]"):
        with open_executor("tls://127.0.0.1:8786"):
            pass
    r = runner.invoke(app, ["hollow", str(MESHES / "armadillo_5k.obj"), "--thickness", "3", "--out-dir",
                            str(tmp_path), "--executor", f"dask://127.0.0.1:{port}", "--executor-config",
                            str(_config(tmp_path, connect_timeout_s=1.0))])
    assert r.exit_code == 2 and "cannot reach the Dask scheduler" in r.output and "docs/scale.md" in r.output


def _config(tmp_path, **keys):
    path = tmp_path / "executor.toml"
    path.write_text("[executor]\n" + "".join(f"{k} = {v!r}\n" for k, v in keys.items()))
    return path


BATCH = [str(MESHES / "armadillo_5k.obj"), str(MESHES / "hand_10k.obj"), str(MESHES / "armadillo_5k.obj")]
WALLS = ["3", "3", "3.5"]


def hollow_batch(out_dir, executor, *extra):
    args = ["hollow", *BATCH, *[a for w in WALLS for a in ("--thickness", w)], "--scale-to", "120", "--grid", "96",
            "--out-dir", str(out_dir), "--executor", executor, *extra]
    return runner.invoke(app, args)


def outputs(out_dir):
    """The files a batch wrote, by name (bytes), and its batch.json."""
    files = {p.name: p.read_bytes() for p in sorted(Path(out_dir).iterdir()) if p.name != "batch.json"}
    return files, json.loads((Path(out_dir) / "batch.json").read_text())


def test_hollow_batch_in_a_pool_equals_one_job_at_a_time(tmp_path):
    r1 = hollow_batch(tmp_path / "serial", "local:1")
    assert r1.exit_code == 0, r1.output
    r2 = hollow_batch(tmp_path / "pool", "local:2", "--format", "stl")
    assert r2.exit_code == 0, r2.output
    serial, s_sum = outputs(tmp_path / "serial")
    pool, p_sum = outputs(tmp_path / "pool")
    names = {"armadillo_5k-t3mm", "armadillo_5k-t3.5mm", "hand_10k"}
    assert set(serial) == {n + s for n in names for s in (".stl", ".field.ply", ".report.json")}
    for name in serial:
        if name.endswith(".report.json"):  # timings differ; everything else is the same
            a, b = json.loads(serial[name]), json.loads(pool[name])
            a.pop("timings_s"), b.pop("timings_s")
            a.pop("out"), b.pop("out"), a.pop("field_ply"), b.pop("field_ply")
            assert a == b
        else:
            assert serial[name] == pool[name], name
    assert [j["state"] for j in p_sum["jobs"]] == ["done"] * 3 and p_sum["executor"] == "a local pool of 2 processes"
    assert "[3/3] done" in r2.output and "3 jobs: 3 done, 0 failed" in r2.output
    rep = json.loads(serial["hand_10k.report.json"])
    assert rep["watertight"] and rep["self_intersections"] == 0


def test_a_bad_mesh_in_a_batch_is_reported_and_the_others_are_written(tmp_path):
    bad = tmp_path / "broken.stl"
    bad.write_text("solid nothing\nendsolid\n")
    r = runner.invoke(app, ["hollow", str(MESHES / "hand_10k.obj"), str(bad), str(MESHES / "armadillo_5k.obj"),
                            "--thickness", "3", "--thickness", "3", "--thickness", "0.5", "--scale-to", "120",
                            "--grid", "96", "--out-dir", str(tmp_path / "out")])
    assert r.exit_code == 1, r.output
    files, summary = outputs(tmp_path / "out")
    assert set(files) == {"hand_10k.stl", "hand_10k.field.ply", "hand_10k.report.json"}
    states = {j["name"]: (j["state"], j["error"]) for j in summary["jobs"]}
    assert states[f"{bad} (3 mm)"][0] == "failed" and "broken.stl" in states[f"{bad} (3 mm)"][1]
    arm = states[f"{MESHES / 'armadillo_5k.obj'} (0.5 mm)"]
    assert arm[0] == "failed" and "under 2 grid cells" in arm[1]
    assert f"FAILED {bad} (3 mm)" in r.output and "1 done, 2 failed" in r.output
    # every input refused: no executor is opened, so an unreachable cluster is not even contacted
    bad2 = tmp_path / "empty.stl"
    bad2.write_bytes(b"")
    r = runner.invoke(app, ["hollow", str(bad), str(bad2), "--thickness", "3", "--out-dir", str(tmp_path / "none"),
                            "--executor", f"dask://127.0.0.1:{free_port()}"])
    assert r.exit_code == 1 and "2 jobs: 0 done, 2 failed" in r.output and "running on" not in r.output, r.output


def test_batch_arguments_are_checked_before_anything_runs(tmp_path):
    a = str(MESHES / "hand_10k.obj")
    for args, why in [([a, a, "--thickness", "1", "--thickness", "2", "--thickness", "3", "--out-dir", "o"],
                       "given 3 times for 2 meshes"),
                      ([a, a, "--thickness", "3", "--out", "x.stl"], "use --out-dir"),
                      ([a, "--thickness", "3"], "--out FILE for one mesh or --out-dir"),
                      ([a, a, "--thickness", "3", "--out-dir", "o"], "write the same file"),
                      ([a, "--thickness", "3", "--out-dir", "o", "--format", "dwg"], "--format"),
                      ([a, "--thickness", "3", "--out-dir", "o", "--executor", "spark://x"], "not one of")]:
        r = runner.invoke(app, ["hollow", *args])
        assert r.exit_code == 2 and why in r.output, (args, r.output)


def test_ctrl_c_cancels_what_has_not_started_and_keeps_what_finished(tmp_path):
    out = tmp_path / "out"
    meshes = [str(MESHES / "hand_10k.obj")] * 5
    walls = [a for w in ("3", "3.1", "3.2", "3.3", "3.4") for a in ("--thickness", w)]
    proc = subprocess.Popen([sys.executable, "-c", "from bendlab.cli import main; main()", "hollow", *meshes, *walls, "--scale-to", "120",
                             "--grid", "112", "--out-dir", str(out), "--executor", "local:1"],
                            cwd=ROOT, stderr=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    seen = []
    for line in proc.stderr:
        seen.append(line)
        if line.startswith("[1/5] done"):
            proc.send_signal(signal.SIGINT)
            break
    rest, _ = proc.communicate(timeout=120)[1], None
    err = "".join(seen) + (rest or "")
    assert proc.returncode == 130, err
    assert "Ctrl-C: cancelled the jobs not started" in err and "stopped by Ctrl-C" in err
    files, summary = outputs(out)
    states = [j["state"] for j in summary["jobs"]]
    assert states.count("done") >= 1 and states.count("cancelled") >= 1 and set(states) <= {"done", "cancelled"}
    for j in summary["jobs"]:  # what finished is whole; what was cancelled left nothing
        stem = f"hand_10k-t{float(j['name'].split('(')[1].split()[0]):g}mm"
        have = {n for n in files if n.startswith(stem + ".")}
        assert have == ({stem + s for s in (".stl", ".field.ply", ".report.json")} if j["state"] == "done" else set())
    assert not [n for n in os.listdir(out) if n.startswith(TEMP_PREFIX)]


def test_the_studio_hollow_job_goes_through_the_seam(tmp_path):
    # the studio's job function, as its child process runs it, with the local seam in that process
    import trimesh

    from bendlab.service.studio.work import _hollow_through_seam

    mesh = trimesh.load(MESHES / "hand_10k.obj", process=False)
    mesh.apply_scale(120.0 / mesh.extents.max())
    ticks = []
    value = _hollow_through_seam(mesh, 3.0, grid=96, thin_wall="refuse", executor="local",
                                 progress=lambda *a: ticks.append(a), tick=lambda s, f: ticks.append((s, f)))
    assert value["report"]["watertight"] and len(value["faces"]) > len(mesh.faces)
    assert ticks  # the stages reported in the process
    assert np.isfinite(value["vertices"]).all()
