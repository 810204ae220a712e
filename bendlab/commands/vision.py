"""``bendlab camera calibrate|simulate`` and ``bendlab measure``: calibrated photos to centerline, phi, s, M."""

from __future__ import annotations

import json
from pathlib import Path
from typing import List, Optional

import typer

from bendlab.commands.common import EXIT_BAD_INPUT, fail, print_json

camera_app = typer.Typer(help="Camera calibration (ChArUco) and simulated camera photos.", no_args_is_help=True)

# None: the vision package's default (vision.image.DEFAULT_MAX_MEGAPIXELS, 50), not repeated here so the
# CLI starts without importing OpenCV
_MAX_MP = typer.Option(None, "--max-megapixels", help="Refuse photos whose header declares more pixels than "
                       "this many million, before decoding them (default 50).")


def _read(path: Path, max_megapixels: Optional[float] = None):
    from vision import VisionError, read_image

    if max_megapixels is not None and not max_megapixels > 0:
        fail(f"--max-megapixels {max_megapixels}: give a limit in millions of pixels (> 0)", EXIT_BAD_INPUT)
    try:
        return read_image(path) if max_megapixels is None else read_image(path, max_megapixels=max_megapixels)
    except VisionError as exc:
        fail(str(exc), EXIT_BAD_INPUT)


@camera_app.command("calibrate")
def calibrate_cmd(
    photos: List[Path] = typer.Argument(..., help="ChArUco board photos at several tilts (4 or more)."),
    out: Path = typer.Option(..., "--out", help="Calibration file to write (JSON)."),
    board: Optional[Path] = typer.Option(None, "--board", help="Board config (default: configs/board.toml values)."),
    plane: Optional[Path] = typer.Option(None, "--plane", help="Photo of the board lying in the tube's plane "
                                         "(default: the first photo)."),
    reference: Optional[Path] = typer.Option(None, "--reference", help="Photo of the unloaded straight tube in "
                                             "the vise: fixes the clamp point and clamped direction."),
    reference_clamp: str = typer.Option("left", "--reference-clamp", help="Clamp side in the reference photo."),
    max_error_px: float = typer.Option(1.0, "--max-error-px", help="Refuse a larger RMS reprojection error (px)."),
    max_megapixels: Optional[float] = _MAX_MP,
    json_out: bool = typer.Option(False, "--json", help="Print the calibration summary as JSON."),
):
    """Calibrate lens and plane scale from ChArUco board photos; refuses too few boards or a large error."""
    from confkit import ConfigError
    from vision import VisionError
    from vision.calibration import calibrate, load_board, save_calibration

    try:
        spec = load_board(board)
    except ConfigError as exc:
        fail(str(exc), EXIT_BAD_INPUT)
    images = [_read(p, max_megapixels) for p in photos]
    plane_img = _read(plane, max_megapixels) if plane is not None else None
    ref_img = _read(reference, max_megapixels) if reference is not None else None
    try:
        cal = calibrate(images, board=spec, plane_image=plane_img, reference_image=ref_img,
                        reference_clamp=reference_clamp, max_error_px=max_error_px, names=[str(p) for p in photos])
    except VisionError as exc:
        fail(str(exc), EXIT_BAD_INPUT)
    save_calibration(cal, out)
    summary = {"out": str(out), "n_views": cal.n_views, "reprojection_error_px": cal.reprojection_error_px,
               "plane_error_mm": cal.plane_error_mm, "mm_per_px": cal.mm_per_px,
               "focal_px": float(cal.camera_matrix[0, 0]), "dist_coeffs": [float(v) for v in cal.dist_coeffs],
               "reference": cal.reference is not None}
    if json_out:
        print_json(summary)
    else:
        typer.echo(f"calibrated from {cal.n_views} board photos: reprojection error {cal.reprojection_error_px:.3f} px, "
                   f"plane error {cal.plane_error_mm:.4f} mm, {cal.mm_per_px:.5f} mm/px at the center"
                   + (", clamp reference set" if cal.reference else "") + f" -> {out}")


@camera_app.command("simulate")
def simulate_cmd(
    out_dir: Path = typer.Argument(..., help="Folder to write the photos into."),
    boards: int = typer.Option(8, "--boards", help="Number of tilted board photos."),
    diameter_mm: float = typer.Option(10.0, "--diameter", help="Tube outer diameter (mm)."),
    thickness_mm: float = typer.Option(2.0, "--thickness", help="Tube wall (mm)."),
    length_mm: float = typer.Option(90.0, "--free-length", help="Free length (mm)."),
    tip_deg: float = typer.Option(30.0, "--tip-deg", help="Tip rotation of the bent tube (deg)."),
    dist: str = typer.Option("-0.15,0.08,0,0,0", "--dist", help="Lens distortion k1,k2,p1,p2,k3."),
    style_name: str = typer.Option("default", "--style", help="How the bench looks: one of the named styles "
                                   "(docs/vision.md), e.g. black-vise, mm-grid, glossy."),
    seed: int = typer.Option(0, "--seed", help="Noise seed."),
):
    """Write simulated photos: board_*.png, plane.png, reference.png (straight), tube.png, empty.png (the rig
    without the tube, for --background) and tube_truth.json."""
    import numpy as np

    import mechanics
    from rig.sim.board import board_poses, render_board_photo
    from rig.sim.render import render_scene, scene_framing, scene_from_shape
    from rig.sim.styles import STYLES, named_style
    from vision.image import write_image

    try:
        k = tuple(float(v) for v in dist.split(","))
        if len(k) != 5:
            raise ValueError
    except ValueError:
        fail(f"--dist {dist!r}: give five numbers k1,k2,p1,p2,k3", EXIT_BAD_INPUT)
    if not 0 <= tip_deg <= 80:
        fail(f"--tip-deg {tip_deg}: give a tip rotation between 0 and 80 deg", EXIT_BAD_INPUT)
    if style_name not in STYLES:
        fail(f"--style {style_name!r}: unknown style; known styles: {', '.join(STYLES)}", EXIT_BAD_INPUT)
    style = named_style(style_name)
    out_dir.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    ei = 1000.0 * float(mechanics.second_moment_mm4(diameter_mm, thickness_mm))
    force = float(mechanics.alpha_for_tip_angle(np.deg2rad(tip_deg))) * ei / length_mm**2
    bent = scene_from_shape(mechanics.shape_for_force(force, length_mm=length_mm, ei_nmm2=ei), diameter_mm=diameter_mm)
    straight = scene_from_shape(mechanics.shape_for_force(0.0, length_mm=length_mm, ei_nmm2=ei),
                                diameter_mm=diameter_mm)
    cam = scene_framing(bent, width_px=1500, height_px=1000, dist=k)
    for i, (r, t) in enumerate(board_poses(cam, n=boards, seed=seed)):
        write_image(out_dir / f"board_{i:02d}.png", render_board_photo(cam.with_pose(r, t), rng=rng, style=style))
    t_plane = np.asarray(cam.tvec) + np.array([5.0, -5.0, 0.0])
    write_image(out_dir / "plane.png", render_board_photo(cam.with_pose(cam.rvec, tuple(t_plane)), rng=rng,
                                                          style=style))
    img, _ = render_scene(straight, cam, rng=rng, style=style)
    write_image(out_dir / "reference.png", img)
    img, truth = render_scene(bent, cam, rng=rng, style=style)
    write_image(out_dir / "tube.png", img)
    img, _ = render_scene(bent, cam, rng=rng, style=style, draw_tube=False)
    write_image(out_dir / "empty.png", img)
    keep = {key: truth[key] for key in ("phi_rad", "deflection_mm", "arc_length_mm", "diameter_mm", "metric_per_mm",
                                        "mm_per_px")}
    keep["phi_deg"] = float(np.rad2deg(truth["phi_rad"]))
    keep["camera"] = truth["camera"]
    keep["style"] = style_name
    (out_dir / "tube_truth.json").write_text(json.dumps(keep, indent=2) + "\n", encoding="utf-8")
    typer.echo(f"wrote {boards} board photos, plane.png, reference.png, tube.png, empty.png and tube_truth.json "
               f"({style_name} style) to {out_dir}")


def register(app: typer.Typer) -> None:
    app.add_typer(camera_app, name="camera")

    @app.command("measure")
    def measure_cmd(
        photo: Path = typer.Argument(..., help="Photo of the bent tube."),
        calibration: Optional[Path] = typer.Option(None, "--calibration", help="Calibration file (from "
                                                   "`bendlab camera calibrate`)."),
        mm_per_px: Optional[float] = typer.Option(None, "--mm-per-px", help="Plain scale instead of a calibration."),
        clamp: str = typer.Option("left", "--clamp", help="Image side of the clamp: left, right, top or bottom."),
        background: Optional[Path] = typer.Option(None, "--background", help="Photo of the empty rig (the same "
                                                  "view without the tube): isolates the tube on a cluttered bench."),
        encoding: str = typer.Option("linear", "--encoding", help="How the photo's values relate to light: "
                                     "linear (machine-vision cameras, the simulated camera) or srgb (phones, "
                                     "webcams, most JPEGs)."),
        diameter_mm: Optional[float] = typer.Option(None, "--diameter", help="The tube's outer diameter (mm): "
                                                    "picks it among tube-like bands (a ruler, a second tube)."),
        json_out: bool = typer.Option(False, "--json", help="Print one JSON object."),
        overlay: Optional[Path] = typer.Option(None, "--overlay", help="Write the check image here (PNG)."),
        max_megapixels: Optional[float] = _MAX_MP,
    ):
        """Measure the centerline, tip slope angle phi, deflection, arc length s and M = phi / s of one photo."""
        from vision import VisionError, measure_photo
        from vision.calibration import load_calibration

        if clamp not in ("left", "right", "top", "bottom"):
            fail(f"--clamp {clamp!r}: give left, right, top or bottom", EXIT_BAD_INPUT)
        if calibration is None and mm_per_px is None:
            fail("no scale: give --calibration cal.json or --mm-per-px S", EXIT_BAD_INPUT)
        if calibration is not None and mm_per_px is not None:
            fail("give either --calibration or --mm-per-px, not both", EXIT_BAD_INPUT)
        if encoding not in ("linear", "srgb"):
            fail(f"--encoding {encoding!r}: give linear or srgb", EXIT_BAD_INPUT)
        if diameter_mm is not None and not diameter_mm > 0:
            fail(f"--diameter {diameter_mm}: give the tube's outer diameter in mm (> 0)", EXIT_BAD_INPUT)
        image = _read(photo, max_megapixels)
        empty = _read(background, max_megapixels) if background is not None else None
        try:
            cal = load_calibration(calibration) if calibration is not None else None
            m = measure_photo(image, mm_per_px=mm_per_px, calibration=cal, clamp=clamp, background=empty,
                              diameter_mm=diameter_mm, encoding=encoding)
        except VisionError as exc:
            fail(f"{photo}: {exc}", EXIT_BAD_INPUT)
        if overlay is not None:
            from vision.image import write_image
            from vision.overlay import draw_overlay

            write_image(overlay, draw_overlay(image, m))
        if json_out:
            print_json(m.to_json_dict())
        else:
            typer.echo(f"phi        {m.phi_deg:10.4f} deg\n"
                       f"deflection {m.deflection_mm:10.4f} mm\n"
                       f"arc length {m.arc_length_mm:10.4f} mm\n"
                       f"M = phi/s  {m.metric_per_mm:10.6f} rad/mm\n"
                       f"diameter   {m.diameter_mm:10.4f} mm (median)\n"
                       f"residual   {m.residual_px:10.4f} px, edge contrast {m.edge_contrast:.3f}")
