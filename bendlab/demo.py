"""``bendlab demo``: the main job end to end on the simulated rig.

Plan and run a 45-tube calibration campaign (time-scaled), train the thickness model (``auto``) and compare
the methods -- the stages of ``bendlab calibrate`` (:class:`bendlab.calibrate.Calibration`), so a rerun
resumes or skips them the same way -- then design three tubes for three target bends with each design
method, hollow them, load each hollowed part (its own cross-sections) into the simulator, bend-test and
photograph it, verify the photo against the target and write a report folder: the HTML report
(``report/report.html``, :func:`bendlab.report.write_report` with the designed tubes), meshes, plots,
``summary.json`` and a short ``README.md`` that links them.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

#: The simulated rig the demo runs on, relative to the source tree.
DEFAULT_RIG = Path(__file__).resolve().parents[1] / "configs" / "rig-sim.toml"
DIAMETER_MM = 10.0
METHODS = ("paper", "load-aware")
#: The demo's material label (its plan's and campaign's).
MATERIAL = "demo-tpu"


def _console(quiet: bool):
    from rich.console import Console

    return Console(stderr=True, quiet=quiet)


def run_demo(out, *, seed: int = 1, grid: int = 256, quiet: bool = False, rig_path=None,
             overrides: tuple[str, ...] = (), n_random: int = 20, grid_plan=(5, 5)) -> dict:
    """Run the demo into the folder ``out`` and return its summary (also written as ``summary.json``).

    Parameters
    ----------
    out : path
        Report folder (created).  A campaign already in it is resumed, not redone.
    seed : int
        Seed of the campaign plan and of the simulator.
    grid : int
        Hollowing grid (cells along the longest side of the part).
    quiet : bool
        No console output (the ``--json`` mode).
    rig_path : path, optional
        The simulated rig config; default ``configs/rig-sim.toml``.
    overrides : tuple of str
        ``KEY=VALUE`` overrides of the rig config.
    n_random, grid_plan
        Campaign size (the paper's: 20 random + 5 x 5).
    """
    from bendlab.calibrate import Calibration
    from bendlab.campaign import PhotoMeasurer
    from bendlab.console import RichReporter

    con = _console(quiet)
    t_start = time.monotonic()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    timings: dict[str, float] = {}
    cfg = _simulated_rig_config(rig_path, [f"sim.seed={seed}", *overrides])
    measurer = PhotoMeasurer.from_config(cfg.camera, source=cfg.source)  # bad camera files fail before the campaign

    with Calibration(MATERIAL, out=out, rig_config=cfg, seed=seed, progress=None if quiet else con.print) as cal:
        con.rule("[bold]1/4 calibration campaign")
        t0 = time.monotonic()
        plan = cal.plan(grid=tuple(grid_plan), n_random=n_random)
        ran = cal.campaign(plan, on_failure="retry", operator="bendlab demo", printer="simulated",
                           reporter=None if quiet else RichReporter(con))
        cal.check()
        camp = cal.record["stages"]["campaign"]["outputs"]
        timings["campaign_s"] = time.monotonic() - t0
        con.print(f"campaign: {camp['n_ok']}/{camp['n_planned']} ok in {timings['campaign_s']:.0f} s -> "
                  f"{cal.campaign_path}")

        con.rule("[bold]2/4 thickness model")
        t0 = time.monotonic()
        trained = cal.model()
        rows = cal.comparison()
        model = trained.model
        (out / "models.json").write_text(json.dumps(rows, indent=1, default=float))
        if trained.results:
            import design.models

            con.print(design.models.format_table(list(trained.results)))
        con.print(f"model: {model.method} (auto, by cross-validation) -> {cal.model_path}")
        timings["learning_s"] = time.monotonic() - t0

        con.rule("[bold]3/4 designed tubes")
        t0 = time.monotonic()
        tubes = _designed_tubes(cfg, model, out, grid=grid, measurer=measurer, con=con)
        timings["designed_tubes_s"] = time.monotonic() - t0

        con.rule("[bold]4/4 report")
        plots = [{**t, "plot": _plot_of(out / "tubes" / t["tube"])} for t in tubes]
        html = cal.report(tubes=plots, title="bendlab demo: calibration, designed tubes, verification")
        cal.save(status="done")
    timings["total_s"] = time.monotonic() - t_start
    result = {
        "out": str(out),
        "campaign": {"path": str(cal.campaign_path), "n_ok": camp["n_ok"], "n_planned": camp["n_planned"],
                     "n_tests_run": 0 if ran is None else ran.n_tests_run},
        "model": {"path": str(cal.model_path), "method": model.method},
        "model_comparison": rows,
        "tubes": tubes,
        "timings_s": timings,
    }
    (out / "summary.json").write_text(json.dumps(result, indent=1, default=float))
    _write_readme(out, result, html)
    con.print(f"report: {html}  ({timings['total_s']:.0f} s in all; {out / 'README.md'})")
    return result


def _plot_of(folder: Path):
    """The tube's verification plot, or None when its bend test gave no photo to verify."""
    plot = folder / "verify.png"
    return str(plot) if plot.is_file() else None


def _simulated_rig_config(rig_path, sets):
    """The rig config the demo runs on; refuses one that is not simulated or has no camera."""
    from rig.config import load_rig_config

    rig_path = Path(rig_path) if rig_path else DEFAULT_RIG
    cfg = load_rig_config(rig_path, sets)
    if cfg.sim is None or cfg.camera is None:
        raise ValueError(f"{rig_path}: the demo needs a simulated rig with a [camera] (kind = 'sim')")
    return cfg


def _designed_tubes(cfg, model, out: Path, *, grid, measurer, con) -> list[dict]:
    """For each demo target and design method: design, hollow, bend on the simulated rig, verify.

    One row per tube (see :func:`_designed_tube`), each with its ``target`` name.
    """
    from bendlab.closed_loop import demo_targets, save_target
    from rig.launch import open_rig

    e_model = float(model.effective_modulus_mpa(DIAMETER_MM, 2.0))
    targets = demo_targets(free_length_mm=model.free_length_mm, force_n=model.force_n, diameter_mm=DIAMETER_MM,
                           modulus_mpa=e_model)
    rows = []
    with open_rig(cfg) as session:
        for name, pts in targets.items():
            save_target(out / f"target-{name}.json", pts, note=f"demo target {name!r}")
            for method in METHODS:
                tag = f"{name}-{method}"
                folder = out / "tubes" / tag
                folder.mkdir(parents=True, exist_ok=True)
                row = _designed_tube(session, model, pts, method, folder, tag, grid=grid, measurer=measurer)
                row["target"] = name
                rows.append(row)
                con.print(f"{tag:>22}: wall {row['wall_min_mm']:.2f}-{row['wall_max_mm']:.2f} mm, predicted "
                          f"{row['predicted_max_deviation_pct']:.2f} %, measured "
                          f"{_fmt(row['max_deviation_pct'])} % ({'pass' if row['pass'] else 'FAIL'})")
    return rows


def _fmt(v):
    return "n/a" if v is None else f"{v:.2f}"


def _designed_tube(session, model, pts, method, folder, tag, *, grid, measurer) -> dict:
    """One designed tube: its design and hollowed mesh, its bend test on the simulator, its verification.

    Writes ``design.json``, ``tube.stl``, ``photo.png``, ``verify.png`` and ``verify.json`` into ``folder``.
    """
    import vision
    from bendlab.closed_loop import hollow_design, tube_from_part, verify_design
    from design.tube import design_tube
    from rig.procedure import run_bend_test

    des = design_tube(model, pts, diameter_mm=DIAMETER_MM, method=method)
    mesh, hollow_report = hollow_design(des, grid=grid)
    mesh.export(folder / "tube.stl")
    doc = des.to_json_dict() | {"model": {"method": model.method}, "mesh": {"path": "tube.stl"}}
    (folder / "design.json").write_text(json.dumps(doc, indent=1, default=float))
    part = tube_from_part(mesh, length_mm=des.length_mm)
    session.specimen_loader.load_specimen(part, sample_id=tag)  # the demo's rig is simulated (checked above)
    record = run_bend_test(session, part, capture=lambda s: s.camera.capture())
    row = {
        "tube": tag, "method": method, "bend_status": record.status, "bend_reason": record.reason,
        "wall_min_mm": float(des.thickness_mm.min()), "wall_max_mm": float(des.thickness_mm.max()),
        "predicted_max_deviation_pct": des.predicted_max_deviation_pct, "reachable": not des.shortfalls,
        "hollow_watertight": hollow_report.get("watertight"),
        "max_deviation_pct": None, "rms_deviation_pct": None, "pass": False, "problems": [],
    }
    if record.status != "ok" or record.photo is None:
        row["problems"] = [f"bend test {record.status}: {record.reason}"]
        return row
    vision.write_image(folder / "photo.png", record.photo.image)
    meas = measurer.measure(record.photo, diameter_mm=DIAMETER_MM)
    ver = verify_design(doc, meas, report=folder / "verify.png")
    (folder / "verify.json").write_text(json.dumps(ver.to_json_dict(), indent=1, default=float))
    row.update(max_deviation_pct=ver.max_deviation_pct, rms_deviation_pct=ver.rms_deviation_pct,
               **{"pass": ver.passed}, problems=ver.problems,
               true_centerline_error_mm=_truth_error(record.photo.truth, meas))
    return row


def _truth_error(truth, meas):
    """Max distance (mm) between the measured centerline and the simulator's true one, for the report."""
    if not truth or "centerline_mm" not in truth:
        return None
    true = np.asarray(truth["centerline_mm"], dtype=float)
    m = np.asarray(meas.centerline_mm)
    d = np.min(np.linalg.norm(m[:, None, :] - true[None, :, :], axis=2), axis=1)
    return float(d.max())


def _write_readme(out: Path, result: dict, html: Path) -> None:
    """A short README: the summary numbers, what is where, and the link to the HTML report."""
    camp, model = result["campaign"], result["model"]
    report = html.relative_to(out).as_posix()
    lines = [
        "# bendlab demo", "",
        f"**[The report]({report})** (one self-contained HTML file: the campaign, the models compared, the "
        "designed tubes with their verification plots, the photos and the force holds).", "",
        f"Campaign: {camp['n_ok']}/{camp['n_planned']} tubes ok. Model: `{model['method']}` (picked by "
        "cross-validation).", "",
        "| tube | method | measured max dev (%) | pass |", "|---|---|---|---|",
    ]
    for r in result["tubes"]:
        lines.append(f"| {r['tube']} | {r['method']} | {_fmt(r['max_deviation_pct'])} | {'yes' if r['pass'] else 'no'} |")
    lines += ["", "What is where:", "",
              f"- `{report}`: the report",
              "- `plan.csv`, `campaign.h5` (tests in `campaign.tests/`): the calibration campaign",
              "- `model.json`: the thickness model; `comparison.json`, `comparison.csv`, `models.json`: the methods "
              "compared",
              "- `tubes/<target>-<method>/`: `design.json`, the hollowed `tube.stl`, `photo.png`, `verify.png` "
              "(designed dashed, measured solid), `verify.json`; `target-*.json`: the target curves",
              "- `summary.json`: these numbers; `calibration.json`: the calibration stages (inputs, times, versions)",
              "",
              "Timings (s): " + ", ".join(f"{k} {v:.0f}" for k, v in result["timings_s"].items()), ""]
    (out / "README.md").write_text("\n".join(lines))
