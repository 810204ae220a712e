"""Batch work on a real Dask cluster on 127.0.0.1 (a scheduler and two worker processes): the results equal
the local run's, and a worker killed mid-batch loses nothing."""

import json
import os
import subprocess
import sys
import time

import pytest
from typer.testing import CliRunner

from bendlab.batch import Job, run_batch
from bendlab.cli import app
from bendlab.executors import open_executor
from tests.app.test_batch import MESHES, ROOT, hollow_batch, outputs, square
from dataset.atomic import TEMP_PREFIX
from tests.dask_cluster import LoopbackCluster

runner = CliRunner()


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    with LoopbackCluster(2, log_dir=tmp_path_factory.mktemp("dask-logs")) as c:
        yield c


def _same_outputs(a, b):
    fa, sa = outputs(a)
    fb, sb = outputs(b)
    assert set(fa) == set(fb)
    for name in fa:
        if name.endswith(".report.json"):
            ja, jb = json.loads(fa[name]), json.loads(fb[name])
            for k in ("timings_s", "out", "field_ply"):
                ja.pop(k), jb.pop(k)
            assert ja == jb, name
        else:
            assert fa[name] == fb[name], name
    return sa, sb


def test_the_seam_runs_jobs_on_the_workers_and_reports_failures(cluster):
    with open_executor(f"dask://127.0.0.1:{cluster.port}") as seam:
        assert seam.kind == "dask" and seam.slots == 2 and "2 workers" in seam.description
        outs = run_batch([Job(f"x={x}", square, (x,)) for x in range(5)], seam, on_done=lambda j, v: v)
    assert [o.state for o in outs] == ["done", "done", "done", "failed", "failed"]
    assert [o.written for o in outs[:3]] == [0, 1, 4]
    assert outs[3].error == "x = 3 is refused" and outs[3].bad_input
    assert all(f"pid {os.getpid()}" not in o.where for o in outs[:3])  # ran in the worker processes


def test_hollow_batch_on_the_cluster_equals_the_local_run(cluster, tmp_path):
    r = hollow_batch(tmp_path / "dask", f"dask://127.0.0.1:{cluster.port}")
    assert r.exit_code == 0, r.output
    assert "running on the Dask cluster" in r.output and "3 jobs: 3 done, 0 failed" in r.output
    r = hollow_batch(tmp_path / "local", "local:2")
    assert r.exit_code == 0, r.output
    s_dask, _ = _same_outputs(tmp_path / "dask", tmp_path / "local")
    assert len({j["where"] for j in s_dask["jobs"]}) >= 1 and s_dask["executor"].startswith("the Dask cluster")


def test_a_worker_of_several_threads_gives_the_same_meshes(tmp_path):
    # docs/scale.md advises one thread per worker; a lab may start `dask worker --nthreads 2` anyway, and then
    # two hollowings run at once in one process (libigl, trimesh and numpy side by side): the same bytes
    with LoopbackCluster(1, nthreads=2, log_dir=tmp_path) as c:
        r = hollow_batch(tmp_path / "threads", f"dask://127.0.0.1:{c.port}")
    assert r.exit_code == 0, r.output
    assert "(1 worker, 2 threads)" in r.output
    r = hollow_batch(tmp_path / "serial", "local:1")
    assert r.exit_code == 0, r.output
    s_threads, _ = _same_outputs(tmp_path / "threads", tmp_path / "serial")
    assert len({j["where"] for j in s_threads["jobs"]}) == 1  # all in the one worker process


def test_workers_of_another_bendlab_version_are_refused(tmp_path):
    # a lab PC left on an old install: its results would not be this version's, so nothing is sent to it
    site = tmp_path / "site"
    site.mkdir()
    (site / "sitecustomize.py").write_text("import recordkit\nrecordkit.software_version = lambda: 'bendlab 0.0.1'\n")
    with LoopbackCluster(1, extra_path=site, log_dir=tmp_path) as c:
        r = hollow_batch(tmp_path / "out", f"dask://127.0.0.1:{c.port}")
    assert r.exit_code == 2, r.output
    assert "run other software than this process" in r.output and "bendlab 0.0.1" in r.output
    assert "Install the same bendlab on every worker" in r.output and not (tmp_path / "out" / "batch.json").exists()


def test_models_compare_through_the_cluster_equals_the_local_run(cluster, tmp_path):
    from design.models import simulate_campaign

    sim = simulate_campaign(seed=2, n_grid=9, n_random=3)
    csv = tmp_path / "campaign.csv"
    sim.frame.to_csv(csv, index=False)
    methods = "elastica,euler-bernoulli,esn-fixed"
    r_local = runner.invoke(app, ["models", "compare", str(csv), "--methods", methods, "--json",
                                  "--executor", "local:1"])
    assert r_local.exit_code == 0, r_local.output
    r_dask = runner.invoke(app, ["models", "compare", str(csv), "--methods", methods, "--json",
                                 "--executor", f"dask://127.0.0.1:{cluster.port}"])
    assert r_dask.exit_code == 0, r_dask.output

    def figures(out):
        res = json.loads(out.strip().splitlines()[-1])["results"]
        return [{k: v for k, v in r.items() if not k.endswith("_time_s") and k != "query_time_ms"} for r in res]

    assert figures(r_dask.stdout) == figures(r_local.stdout)


def test_a_worker_killed_mid_batch_loses_nothing(tmp_path):
    out = tmp_path / "out"
    meshes = [str(MESHES / "hand_10k.obj")] * 4
    walls = [a for w in ("2.0", "2.1", "2.2", "2.3") for a in ("--thickness", w)]
    # no nanny: a killed worker stays dead, as a switched-off machine does
    with LoopbackCluster(2, nanny=False, log_dir=tmp_path) as c:
        proc = subprocess.Popen([sys.executable, "-c", "from bendlab.cli import main; main()", "hollow", *meshes,
                                 *walls, "--scale-to", "120", "--grid", "192", "--out-dir", str(out), "--executor",
                                 f"dask://127.0.0.1:{c.port}"],
                                cwd=ROOT, stderr=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        killed = None
        with c.client() as client:
            t_end = time.monotonic() + 120
            while killed is None and time.monotonic() < t_end and proc.poll() is None:
                busy = [a for a, keys in client.processing().items() if keys]
                if busy:
                    name = client.scheduler_info()["workers"][busy[0]]["name"]
                    time.sleep(0.3)  # into the job
                    c.kill(name)
                    killed = name
                time.sleep(0.05)
        _, err = proc.communicate(timeout=300)
    assert killed is not None, err
    assert proc.returncode == 0, err  # its job was run again on the other worker
    files, summary = outputs(out)
    assert [j["state"] for j in summary["jobs"]] == ["done"] * 4
    assert len({j["where"] for j in summary["jobs"]}) == 1  # all four, the killed one's too, by the survivor
    assert len(files) == 12 and not [n for n in os.listdir(out) if n.startswith(TEMP_PREFIX)]
    # and what the rerun wrote is what one process writes
    r = runner.invoke(app, ["hollow", meshes[0], "--thickness", "2.0", "--scale-to", "120", "--grid", "192",
                            "--out", str(tmp_path / "one.stl")])
    assert r.exit_code == 0, r.output
    assert (tmp_path / "one.stl").read_bytes() == (out / "hand_10k-t2mm.stl").read_bytes()


def test_the_studio_hollows_on_the_cluster(cluster):
    import trimesh

    from bendlab.service.studio.work import _hollow_through_seam
    from bendlab.jobs import hollow_part

    mesh = trimesh.load(MESHES / "hand_10k.obj", process=False)
    mesh.apply_scale(120.0 / mesh.extents.max())
    msgs = []
    value = _hollow_through_seam(mesh, 3.0, grid=96, thin_wall="refuse", executor=f"dask://127.0.0.1:{cluster.port}",
                                 progress=lambda *a: msgs.append(a), tick=None)
    here = hollow_part(mesh.vertices, mesh.faces, 3.0, grid=96)
    assert (value["faces"] == here["faces"]).all() and (value["vertices"] == here["vertices"]).all()


def test_a_tls_cluster_is_used_with_the_config_files_and_refused_without(tmp_path):
    import trustme

    ca = trustme.CA()
    node = ca.issue_cert("127.0.0.1", "localhost")
    ca_file, cert_file, key_file = tmp_path / "ca.pem", tmp_path / "node.pem", tmp_path / "node.key"
    ca.cert_pem.write_to_path(str(ca_file))
    node.cert_chain_pems[0].write_to_path(str(cert_file))
    node.private_key_pem.write_to_path(str(key_file))
    with LoopbackCluster(1, tls=(ca_file, cert_file, key_file), log_dir=tmp_path) as c:
        cfg = tmp_path / "cluster.toml"
        cfg.write_text(f'[executor]\naddress = "{c.address}"\nconnect_timeout_s = 20\n[executor.tls]\n'
                       f'ca_file = "{ca_file}"\ncert_file = "{cert_file}"\nkey_file = "{key_file}"\n')
        r = runner.invoke(app, ["hollow", str(MESHES / "hand_10k.obj"), "--thickness", "3", "--scale-to", "120",
                                "--grid", "96", "--out-dir", str(tmp_path / "out"), "--executor-config", str(cfg)])
        assert r.exit_code == 0, r.output
        assert f"the Dask cluster at {c.address}" in r.output and (tmp_path / "out" / "hand_10k.stl").is_file()
        # the same address without the files is refused before anything is sent
        r = runner.invoke(app, ["hollow", str(MESHES / "hand_10k.obj"), "--thickness", "3", "--out-dir",
                                str(tmp_path / "no"), "--executor", c.address])
        assert r.exit_code == 2 and "[executor.tls]" in r.output
