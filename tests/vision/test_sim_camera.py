"""The simulated camera and the camera sources (rig.camera, rig.sim.camera)."""

import numpy as np
import pytest

from rig.camera import Camera, CameraConfig, CameraError, FileCamera, Photo, SimCameraConfig, open_camera
from rig.sim.camera import SimCamera
from tests.vision.conftest import bent_scene
from vision import measure_photo
from vision.image import write_image


class SceneHolder:
    """Anything with ``scene()`` can be photographed (the simulated rig's world is one)."""

    def __init__(self, scene):
        self._scene = scene

    def scene(self):
        return self._scene


def test_sim_camera_photo_measures_out_of_the_box():
    cam = open_camera(CameraConfig(kind="sim"), world=SceneHolder(bent_scene(12.0, 3.0, 45.0)))
    assert isinstance(cam, Camera)
    with cam:
        photo = cam.capture()
    assert isinstance(photo, Photo)
    assert photo.image.shape == (1000, 1500) and photo.image.dtype == np.uint8
    m = measure_photo(photo.image, mm_per_px=photo.mm_per_px)
    t = photo.truth
    assert m.phi_rad == pytest.approx(t["phi_rad"], abs=np.deg2rad(0.15))
    assert m.arc_length_mm == pytest.approx(t["arc_length_mm"], rel=2e-3)
    assert set(t) >= {"centerline_mm", "phi_rad", "deflection_mm", "arc_length_mm", "diameter_mm"}


def test_sim_camera_is_seeded_and_keeps_its_framing():
    holder = SceneHolder(bent_scene(8.0, 2.0, 20.0))
    a, b = SimCamera(holder, SimCameraConfig(seed=4)), SimCamera(holder, SimCameraConfig(seed=4))
    pa, pb = a.capture(), b.capture()
    assert np.array_equal(pa.image, pb.image)
    holder._scene = bent_scene(8.0, 2.0, 60.0)  # a later photo of the same specimen: same camera, same scale
    assert a.capture().mm_per_px == pa.mm_per_px
    assert not np.array_equal(a.capture().image, pa.image)


def test_sim_camera_board_photos_calibrate():
    from vision.calibration import calibrate

    cam = SimCamera(SceneHolder(bent_scene(10.0, 2.0, 30.0)), SimCameraConfig(dist=[-0.1, 0.0, 0.0, 0.0, 0.0]))
    cal = calibrate(cam.board_photos(n=5), plane_image=cam.plane_photo())
    photo = cam.capture()
    m = measure_photo(photo.image, calibration=cal)
    assert cal.dist_coeffs[0] == pytest.approx(-0.1, abs=0.02)
    assert m.arc_length_mm == pytest.approx(photo.truth["arc_length_mm"], rel=1e-3)


def test_file_camera(tmp_path):
    img = np.full((50, 80, 3), 7, np.uint8)
    img[..., 0] = 200  # red channel: checks the BGR -> RGB boundary
    path = tmp_path / "p.png"
    write_image(path, img)
    cam = open_camera(CameraConfig(kind="file", path=str(path), mm_per_px=0.1))
    photo = cam.capture()
    assert np.array_equal(photo.image, img) and photo.mm_per_px == 0.1
    with pytest.raises(CameraError, match="not a readable image"):
        FileCamera(str(tmp_path / "missing.png"))


def test_open_camera_refusals():
    with pytest.raises(CameraError, match="needs the simulated rig"):
        open_camera(CameraConfig(kind="sim"))
    with pytest.raises(CameraError, match="camera.path"):
        open_camera(CameraConfig(kind="file"))
    with pytest.raises(CameraError, match="no camera answers"):
        open_camera(CameraConfig(kind="opencv", device=97))


def test_bend_test_on_the_simulated_rig_captures_a_measurable_photo():
    import mechanics
    from rig.config import load_rig_config
    from rig.procedure import run_bend_test
    from rig.session import open_rig

    # a slow simulated clock keeps the control loop's deadlines loose on a busy machine
    cfg = load_rig_config("configs/rig-sim.toml", ['camera.kind="sim"', "hold.dwell_s=1", "sim.time_scale=4"])
    tube = mechanics.Tube.uniform(10.0, 2.0, 100.0)
    with open_rig(cfg) as session:
        session.sim.load_specimen(tube)
        record = run_bend_test(session, tube, capture=lambda s: s.camera.capture())
    assert record.status == "ok", record.reason
    photo = record.photo
    m = measure_photo(photo.image, mm_per_px=photo.mm_per_px)
    assert m.phi_rad == pytest.approx(photo.truth["phi_rad"], abs=np.deg2rad(0.15))
    assert m.deflection_mm == pytest.approx(photo.truth["deflection_mm"], abs=2 * photo.mm_per_px)


def test_a_glitched_scene_sample_is_rendered_from_theta(caplog):
    import dataclasses

    from rig.sim.render import consistent_centerline

    scene = bent_scene(10.0, 2.0, 30.0)
    cl = scene.centerline_mm.copy()
    cl[200, 1] -= 12.0  # what scipy's ellipeinc did to one elastica point (see consistent_centerline)
    bad = dataclasses.replace(scene, centerline_mm=cl)
    with caplog.at_level("WARNING"):
        fixed = consistent_centerline(bad)
    assert "disagree with the tangent angle" in caplog.text
    assert fixed[200] == pytest.approx(scene.centerline_mm[200], abs=1e-4)
    assert fixed[199] == pytest.approx(scene.centerline_mm[199], abs=1e-12)  # good samples stay as given
    photo = SimCamera(SceneHolder(bad)).capture()
    m = measure_photo(photo.image, mm_per_px=photo.mm_per_px)
    assert m.phi_deg == pytest.approx(30.0, abs=0.15)


def test_camera_config_file_matches_the_defaults():
    import confkit

    cfg = confkit.load(CameraConfig, "configs/camera-sim.toml")
    assert cfg == CameraConfig(kind="sim")
    with pytest.raises(confkit.ConfigError, match="blur"):
        confkit.load(CameraConfig, "configs/camera-sim.toml", ["sim.blurr_px=1.0"])
