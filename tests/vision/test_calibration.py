"""ChArUco calibration recovers a known camera and scale from rendered board photos."""

import json

import numpy as np
import pytest

from rig.sim.board import board_poses, render_board_photo
from rig.sim.render import render_scene, scene_framing
from tests.vision.conftest import bent_scene
from vision import measure_photo
from vision.calibration import (BoardSpec, Calibration, calibrate, detect_board, load_board, load_calibration,
                                save_calibration)
from vision.errors import BoardNotFoundError, CalibrationError, CalibrationQualityError

DIST = (-0.2, 0.1, 0.0, 0.0, 0.0)


@pytest.fixture(scope="module")
def rig_camera():
    scene = bent_scene(8.0, 2.0, 40.0)
    cam = scene_framing(scene, width_px=1500, height_px=1000, dist=DIST)
    rng = np.random.default_rng(5)
    boards = [render_board_photo(cam.with_pose(r, t), rng=rng) for r, t in board_poses(cam, n=6, seed=2)]
    plane = render_board_photo(cam.with_pose(cam.rvec, tuple(np.asarray(cam.tvec) + [5.0, -5.0, 0.0])), rng=rng)
    straight = render_scene(bent_scene(8.0, 2.0, 0.0), cam, rng=rng)[0]
    tube, truth = render_scene(scene, cam, rng=rng)
    return cam, boards, plane, straight, tube, truth


@pytest.fixture(scope="module")
def calibration(rig_camera):
    _, boards, plane, straight, _, _ = rig_camera
    return calibrate(boards, plane_image=plane, reference_image=straight)


def test_recovers_the_camera(rig_camera, calibration):
    cam = rig_camera[0]
    assert calibration.n_views == 6
    assert calibration.reprojection_error_px < 0.2
    assert calibration.camera_matrix[0, 0] == pytest.approx(cam.focal_px, rel=3e-3)
    assert calibration.camera_matrix[0, 2] == pytest.approx(cam.cx_px, abs=3.0)
    assert calibration.dist_coeffs[0] == pytest.approx(DIST[0], abs=0.01)
    assert calibration.mm_per_px == pytest.approx(cam.mm_per_px, rel=2e-3)
    assert calibration.plane_error_mm < 0.01


def test_plane_mapping_roundtrip(calibration):
    px = np.array([[100.0, 200.0], [500.0, 750.0], [950.0, 1400.0]])
    assert calibration.to_image(calibration.to_plane(px)) == pytest.approx(px, abs=1e-3)


def test_calibrated_lengths_beat_the_nominal_scale(rig_camera, calibration):
    _, _, _, _, tube, truth = rig_camera
    m = measure_photo(tube, calibration=calibration)
    assert abs(m.arc_length_mm / truth["arc_length_mm"] - 1) < 5e-4
    assert abs(m.phi_deg - np.rad2deg(truth["phi_rad"])) < 0.15
    assert abs(m.deflection_mm - truth["deflection_mm"]) < 0.05
    # the same photo without undistortion: lengths off by far more than the calibrated error
    nominal = measure_photo(tube, mm_per_px=truth["mm_per_px"])
    assert abs(nominal.arc_length_mm / truth["arc_length_mm"] - 1) > 3e-3


def test_reference_photo_sets_the_clamped_direction(calibration):
    ref = calibration.reference
    assert ref is not None
    # the board was placed 5 mm right and 5 mm up of the clamp: the clamp point is at (-5, 5) on the board
    assert ref["clamp_point_mm"] == pytest.approx([-5.0, 5.0], abs=0.05)
    assert abs(ref["direction_rad"]) < np.deg2rad(0.05)


def test_save_and_load(tmp_path, calibration):
    path = tmp_path / "cal.json"
    save_calibration(calibration, path)
    back = load_calibration(path)
    assert back.image_size == calibration.image_size
    assert back.camera_matrix == pytest.approx(calibration.camera_matrix)
    assert back.reference == calibration.reference  # JSON keeps doubles exactly
    assert json.loads(path.read_text())["reprojection_error_px"] == pytest.approx(calibration.reprojection_error_px)


def test_measure_takes_a_loaded_calibration_file_not_its_path(tmp_path, rig_camera, calibration):
    # files are read at the edge (the CLI, the campaign): measure_photo takes the loaded calibration
    path = tmp_path / "cal.json"
    save_calibration(calibration, path)
    tube = rig_camera[4]
    assert measure_photo(tube, calibration=load_calibration(path)).phi_rad == pytest.approx(
        measure_photo(tube, calibration=calibration).phi_rad, abs=1e-9)
    with pytest.raises(TypeError, match="load_calibration"):
        measure_photo(tube, calibration=path)


def test_bad_calibration_files(tmp_path):
    with pytest.raises(CalibrationError, match="no such calibration file"):
        load_calibration(tmp_path / "none.json")
    (tmp_path / "x.json").write_text("{not json")
    with pytest.raises(CalibrationError, match="cannot read"):
        load_calibration(tmp_path / "x.json")
    (tmp_path / "y.json").write_text(json.dumps({"schema": "something else"}))
    with pytest.raises(CalibrationError, match="not a bendlab calibration"):
        load_calibration(tmp_path / "y.json")


def test_refuses_when_the_board_is_not_found(rig_camera):
    _, boards, _, straight, tube, _ = rig_camera
    with pytest.raises(BoardNotFoundError, match="found in 2 of 4 photos"):
        calibrate([boards[0], boards[1], tube, straight])


def test_refuses_a_large_error(rig_camera):
    _, boards, plane, _, _, _ = rig_camera
    with pytest.raises(CalibrationQualityError, match="reprojection error"):
        calibrate(boards, plane_image=plane, max_error_px=0.001)


def test_board_config_and_detection(tmp_path, rig_camera):
    path = tmp_path / "board.toml"
    path.write_text("[board]\nsquares_x = 11\nsquares_y = 8\nsquare_mm = 10.0\nmarker_mm = 7.0\n"
                    "dictionary = 'DICT_5X5_100'\n")
    spec = load_board(path)
    assert spec == BoardSpec()
    corners, ids = detect_board(rig_camera[2], spec)
    assert len(ids) == 70  # all (11 - 1) x (8 - 1) inner corners of the plane photo
    wrong = BoardSpec(dictionary="DICT_4X4_50")
    assert detect_board(rig_camera[2], wrong) == (None, None)
    path.write_text("[board]\nsquares = 3\n")
    from confkit import ConfigError

    with pytest.raises(ConfigError, match="squares"):
        load_board(path)


def test_calibration_dataclass_is_frozen(calibration):
    with pytest.raises(AttributeError):
        calibration.mm_per_px = 1.0  # type: ignore[misc]
    assert isinstance(calibration, Calibration)
