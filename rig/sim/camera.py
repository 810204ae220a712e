"""The simulated rig camera: photographs the simulated world's scene through :mod:`rig.sim.render`.

Seeded: photo k of a camera built with seed S is the same every run.  The camera is fixed on the rig: the
view is framed once, when the camera is made, from the rig's geometry (never from a tube), so every photo of
every run of one rig config has the same scale, and a resumed campaign photographs its tubes as the first run
did.  How the bench looks (backdrop, tube, fixtures, light) is the ``[camera.sim.style]`` table.
"""

from __future__ import annotations


import numpy as np

from recordkit import utc_now

from rig.camera import (DEFAULT_CLAMP_LENGTH_MM, DEFAULT_FREE_LENGTH_MM, DEFAULT_JAW_HEIGHT_MM, Camera,
                        CameraConfig, Photo, SimCameraConfig, open_camera)
from rig.sim.board import board_poses, render_board_photo
from rig.sim.render import CameraModel, render_scene, rig_framing


def rig_view(world, config: SimCameraConfig) -> CameraModel:
    """The camera's fixed view of ``world``'s rig: :func:`rig.sim.render.rig_framing` of its geometry.

    The free length is the default specimen's (``world.config.specimen_mm[2]`` minus
    ``world.clamp_length_mm``), the jaws ``world.config.jaw_height_mm``, room for a tube of
    ``config.max_diameter_mm``; a key set in ``config`` wins over the rig's value, and a world without a
    rig config (a test double with only ``scene()``) gets ``rig.camera.DEFAULT_*``.
    """
    sim = getattr(world, "config", None)
    rig_clamp = float(getattr(world, "clamp_length_mm", DEFAULT_CLAMP_LENGTH_MM))
    rig_free = float(sim.specimen_mm[2]) - rig_clamp if sim is not None else DEFAULT_FREE_LENGTH_MM
    rig_jaw = float(sim.jaw_height_mm) if sim is not None else DEFAULT_JAW_HEIGHT_MM

    def pick(key, rig_value):
        value = getattr(config, key)
        return float(value) if value is not None else rig_value

    return rig_framing(free_length_mm=pick("free_length_mm", rig_free),
                       clamp_length_mm=pick("clamp_length_mm", rig_clamp),
                       jaw_height_mm=pick("jaw_height_mm", rig_jaw), max_diameter_mm=config.max_diameter_mm,
                       width_px=config.width_px, height_px=config.height_px, focal_px=config.focal_px,
                       dist=tuple(float(v) for v in config.dist))


class SimCamera:
    """A camera on the simulated rig.

    Parameters
    ----------
    world : object with ``scene() -> rig.sim.scene.TubeScene``
        The simulated rig (``rig.sim.world.SimWorld``, whose ``config`` and ``clamp_length_mm`` frame the
        view), or anything that provides a scene (framed from the config's keys and defaults).
    config : SimCameraConfig

    Attributes
    ----------
    model : rig.sim.render.CameraModel
        The fixed view, framed at construction (:func:`rig_view`).
    style : rig.sim.styles.RenderStyle
        The bench's looks (``config.style``).
    """

    def __init__(self, world, config: SimCameraConfig | None = None):
        self.world = world
        self.config = config or SimCameraConfig()
        self.style = self.config.style.render_style()
        self.rng = np.random.default_rng(self.config.seed)
        self.model: CameraModel = rig_view(world, self.config)

    def capture(self) -> Photo:
        """One photo of the scene now, with its ground truth."""
        image, truth = render_scene(self.world.scene(), self.model, rng=self.rng, style=self.style)
        return Photo(image=image, taken_at=utc_now(timespec="milliseconds"),
                     source="sim", mm_per_px=self.model.mm_per_px, truth=truth)

    def empty_photo(self) -> np.ndarray:
        """The empty rig as the camera sees it now: jaws, platform and backdrop, no tube.

        The optional background photo of ``vision.measure_photo`` (``[camera] background``).  The platform is
        where the scene has it now (the camera rides on the vise carriage, so the platform moves in the
        image as the vise travels).

        Returns
        -------
        (H, W) uint8, or (H, W, 3) uint8 RGB for a colour style
        """
        image, _ = render_scene(self.world.scene(), self.model, rng=self.rng, style=self.style, draw_tube=False)
        return image

    def board_photos(self, *, n: int = 8, board=None, seed: int = 0) -> list[np.ndarray]:
        """Photos of a ChArUco board at varied tilts (for ``bendlab camera calibrate``).

        ``board`` is a dict of ``squares`` (x, y), ``square_mm``, ``marker_mm``, ``dictionary``.
        """
        model = self.model
        kw = _board_kw(board)
        return [render_board_photo(model.with_pose(r, t), rng=self.rng, style=self.style, **kw)
                for r, t in board_poses(model, n=n, squares=kw["squares"], square_mm=kw["square_mm"], seed=seed)]

    def plane_photo(self, *, board=None, offset_mm=(5.0, -5.0)) -> np.ndarray:
        """A photo of the board lying in the tube's plane (board origin at ``offset_mm`` in the clamp frame)."""
        model = self.model
        rot = np.eye(3)  # the plane's pose is fronto-parallel in the default framing
        t = np.asarray(model.tvec, float) + rot @ np.array([offset_mm[0], offset_mm[1], 0.0])
        return render_board_photo(model.with_pose(model.rvec, tuple(t)), rng=self.rng, style=self.style,
                                  **_board_kw(board))

    def close(self) -> None:
        pass

    def __enter__(self) -> "SimCamera":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _board_kw(board) -> dict:
    b = dict(board or {})
    return {"squares": tuple(b.get("squares", (11, 8))), "square_mm": float(b.get("square_mm", 10.0)),
            "marker_mm": float(b.get("marker_mm", 7.0)), "dictionary": str(b.get("dictionary", "DICT_5X5_100")),
            "legacy_pattern": bool(b.get("legacy_pattern", False))}


def open_rig_camera(config: CameraConfig, *, world) -> Camera:
    """The camera a ``[camera]`` config asks for on the simulated rig: a :class:`SimCamera` of ``world`` for
    ``kind = "sim"``, any other kind as on a real rig (:func:`rig.camera.open_camera`).

    Parameters
    ----------
    config : CameraConfig
    world : object with ``scene() -> rig.sim.scene.TubeScene``
        The simulated rig (``rig.sim.world.SimWorld``); see :class:`SimCamera`.
    """
    if config.kind == "sim":
        return SimCamera(world, config.sim)
    return open_camera(config)
