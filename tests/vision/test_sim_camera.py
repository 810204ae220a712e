"""The simulated camera and the camera sources (rig.camera, rig.sim.camera)."""

from types import SimpleNamespace

import numpy as np
import pytest

from rig.camera import Camera, CameraConfig, CameraError, FileCamera, Photo, SimCameraConfig, open_camera
from rig.sim.camera import SimCamera, open_rig_camera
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
    cam = open_rig_camera(CameraConfig(kind="sim"), world=SceneHolder(bent_scene(12.0, 3.0, 45.0)))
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


class RigDouble(SceneHolder):
    """A world with a rig's geometry, as ``rig.sim.world.SimWorld`` has it (``config``, ``clamp_length_mm``)."""

    def __init__(self, scene, *, specimen_mm=(10.0, 2.0, 100.0), jaw_height_mm=12.0, clamp_length_mm=10.0):
        super().__init__(scene)
        self.config = SimpleNamespace(specimen_mm=specimen_mm, jaw_height_mm=jaw_height_mm)
        self.clamp_length_mm = clamp_length_mm


def test_sim_camera_is_framed_from_the_rig_not_from_the_first_tube():
    """A camera on the rig: whichever tube is photographed first, the view is the rig's (issue 10: a resumed
    campaign photographed the same tube at another scale, because its first tube framed the view)."""
    from rig.camera import DEFAULT_CLAMP_LENGTH_MM, DEFAULT_FREE_LENGTH_MM, DEFAULT_JAW_HEIGHT_MM
    from rig.sim.render import rig_framing

    thin, thick = bent_scene(6.0, 1.0, 50.0), bent_scene(14.0, 5.0, 8.0)
    views = []
    for first in (thin, thick):
        world = RigDouble(first, specimen_mm=(10.0, 2.0, 120.0), jaw_height_mm=15.0, clamp_length_mm=12.0)
        cam = SimCamera(world)
        photo = cam.capture()
        world._scene = thin if first is thick else thick
        assert cam.capture().mm_per_px == photo.mm_per_px
        views.append(photo.truth["camera"])
    assert views[0] == views[1]
    # from the rig's geometry: the default specimen's free length, its clamp and jaws, the largest tube
    expect = rig_framing(free_length_mm=108.0, clamp_length_mm=12.0, jaw_height_mm=15.0, max_diameter_mm=14.0,
                         width_px=1500, height_px=1000)
    assert views[0] == expect.to_dict()
    # a camera key wins over the rig's value; a world without a rig config gets the documented defaults
    wide = SimCamera(RigDouble(thin), SimCameraConfig(free_length_mm=140.0, max_diameter_mm=20.0)).model
    assert wide == rig_framing(free_length_mm=140.0, clamp_length_mm=10.0, jaw_height_mm=12.0, max_diameter_mm=20.0,
                               width_px=1500, height_px=1000)
    assert SimCamera(SceneHolder(thick)).model == rig_framing(
        free_length_mm=DEFAULT_FREE_LENGTH_MM, clamp_length_mm=DEFAULT_CLAMP_LENGTH_MM,
        jaw_height_mm=DEFAULT_JAW_HEIGHT_MM, width_px=1500, height_px=1000)


def test_default_style_renders_as_the_camera_always_did():
    """The default style is the old fixed look (RenderStyle()), grey, from the same seeded noise."""
    from rig.sim.render import RenderStyle, render_scene

    scene = bent_scene(10.0, 2.0, 30.0)
    cam = SimCamera(SceneHolder(scene), SimCameraConfig(seed=3))
    assert cam.style == RenderStyle()
    image, _ = render_scene(scene, cam.model, rng=np.random.default_rng(3), style=RenderStyle())
    assert np.array_equal(cam.capture().image, image) and image.ndim == 2


def test_named_style_and_overrides_from_the_config():
    import confkit
    from rig.sim.styles import named_style

    cfg = confkit.load_dict(CameraConfig, {"kind": "sim", "sim": {"style": {
        "name": "black-vise", "tube": [190, 38, 32], "gloss": 0.5, "platform": 90}}})
    assert cfg.sim.style.render_style() == named_style("black-vise", tube=(190.0, 38.0, 32.0), gloss=0.5,
                                                       platform=90.0)
    cam = SimCamera(SceneHolder(bent_scene(10.0, 2.0, 30.0)), cfg.sim)
    photo = cam.capture()
    assert photo.image.shape == (1000, 1500, 3) and photo.image.dtype == np.uint8  # a colour style: RGB
    r, c = np.round(cam.model.project([[-3.0, -8.0]])[0]).astype(int)  # on a jaw, beside the tube
    assert np.all(photo.image[r, c] < 60)  # black anodized jaws


@pytest.mark.parametrize("style, message", [
    ({"name": "chrome"}, "key 'sim.style.name': .*unknown camera style 'chrome'; known styles: default, black-vise"),
    ({"tube": [10, 20]}, "key 'sim.style.tube': .*one grey level or three levels"),
    ({"jaws": 300}, "key 'sim.style.jaws': .*each 0 to 255"),
    ({"texture": "felt"}, "key 'sim.style': .*texture must be one of plain, mm-grid, cutting-mat"),
    ({"shine": 0.3}, "key 'sim.style.shine': unknown key"),
    ({"gloss": "high"}, "key 'sim.style.gloss'"),
])
def test_style_table_refusals_name_the_key(style, message):
    import confkit

    with pytest.raises(confkit.ConfigError, match=message):
        confkit.load_dict(CameraConfig, {"kind": "sim", "sim": {"style": style}}, source="rig.toml")


def test_the_look_keys_left_camera_sim_for_the_style_table():
    import confkit

    with pytest.raises(confkit.ConfigError, match="key 'sim.tube': unknown key"):
        confkit.load_dict(CameraConfig, {"kind": "sim", "sim": {"tube": 60.0}})


def test_empty_photo_is_the_rig_without_the_tube():
    from rig.sim.render import render_scene

    scene = bent_scene(10.0, 2.0, 30.0)
    cam = SimCamera(SceneHolder(scene), SimCameraConfig(seed=5))
    empty = cam.empty_photo()
    image, truth = render_scene(scene, cam.model, rng=np.random.default_rng(5), draw_tube=False)
    assert np.array_equal(empty, image)
    photo = cam.capture()
    assert empty.shape == photo.image.shape
    r, c = np.round(truth["centerline_px"][len(truth["centerline_px"]) // 2]).astype(int)
    assert photo.image[r, c] < 100 < empty[r, c]  # the dark tube is in the photo, the backdrop in the empty one
    jr, jc = np.round(cam.model.project([[-3.0, -8.0]])[0]).astype(int)
    assert abs(int(photo.image[jr, jc]) - int(empty[jr, jc])) < 15  # the jaws are in both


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
    with pytest.raises(CameraError, match="camera.path.*no such image file"):
        FileCamera(str(tmp_path / "missing.png"))
    (tmp_path / "text.png").write_text("not a photo")
    with pytest.raises(CameraError, match="camera.path.*not a readable image"):
        FileCamera(str(tmp_path / "text.png"))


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
    from rig.launch import open_rig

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
    with pytest.raises(confkit.ConfigError, match="sim.seeed"):
        confkit.load(CameraConfig, "configs/camera-sim.toml", ["sim.seeed=1"])


def test_camera_config_files_style_keys_are_the_styles_fields(tmp_path):
    """configs/camera-sim.toml lists every style key, commented, at the default style's values: uncommented,
    the file still loads, and each value is the default's (or, for keys without a default, a valid one)."""
    import dataclasses
    import re

    import confkit
    from rig.camera import StyleConfig
    from rig.sim.render import RenderStyle

    text = open("configs/camera-sim.toml", encoding="utf-8").read()
    style_part = text[text.index("[sim.style]"):]
    keys = re.findall(r"^# (\w+) = ", style_part, flags=re.M)
    fields = {f.name for f in dataclasses.fields(RenderStyle)}
    assert set(keys) == fields == set(StyleConfig.model_fields) - {"name"}
    path = tmp_path / "camera.toml"
    path.write_text(text[:text.index("[sim.style]")] + re.sub(r"^# (\w+ = )", r"\1", style_part, flags=re.M))
    style = confkit.load(CameraConfig, path).sim.style
    no_default = {f.name for f in dataclasses.fields(RenderStyle) if f.default is None}
    for key in fields - no_default:
        assert getattr(style, key) == getattr(RenderStyle(), key), key
    assert style.render_style().sensor is not None


def test_every_named_style_is_listed_where_users_look():
    """The config file's comment and docs/vision.md's table name every style of rig.sim.styles.STYLES."""
    import re

    from rig.sim.styles import STYLES

    config = open("configs/camera-sim.toml", encoding="utf-8").read()
    table = re.findall(r"^\| `([\w-]+)` \|", open("docs/vision.md", encoding="utf-8").read(), flags=re.M)
    assert sorted(table) == sorted(STYLES)
    assert [n for n in STYLES if not re.search(rf"[ ,]{re.escape(n)}[,\n]", config)] == []
