"""The simulated rig camera: photographs the simulated world's scene through :mod:`rig.sim.render`.

Seeded: photo k of a camera built with seed S is the same every run.  The view is framed once, on the
first photo, from the tube's free length and the jaws (a camera fixed on the rig), so every photo of one
specimen has the same scale.
"""

from __future__ import annotations

import datetime as _dt

import numpy as np

from rig.camera import Photo, SimCameraConfig
from rig.sim.board import board_poses, render_board_photo
from rig.sim.render import CameraModel, RenderStyle, render_scene, scene_framing


def _style(config: SimCameraConfig) -> RenderStyle:
    return RenderStyle(background=config.background, tube=config.tube, jaws=config.jaws, platform=config.platform,
                       shading=config.shading, lighting=config.lighting, blur_px=config.blur_px, noise=config.noise)


class SimCamera:
    """A camera on the simulated rig.

    Parameters
    ----------
    world : object with ``scene() -> rig.sim.scene.TubeScene``
        The simulated rig (``rig.sim.world.SimWorld``), or anything that provides a scene.
    config : SimCameraConfig
    """

    def __init__(self, world, config: SimCameraConfig | None = None):
        self.world = world
        self.config = config or SimCameraConfig()
        self.style = _style(self.config)
        self.rng = np.random.default_rng(self.config.seed)
        self.model: CameraModel | None = None

    def _frame(self, scene) -> CameraModel:
        if self.model is None:
            c = self.config
            self.model = scene_framing(scene, width_px=c.width_px, height_px=c.height_px, focal_px=c.focal_px,
                                       dist=tuple(float(v) for v in c.dist))
        return self.model

    def capture(self) -> Photo:
        """One photo of the scene now, with its ground truth."""
        scene = self.world.scene()
        model = self._frame(scene)
        image, truth = render_scene(scene, model, rng=self.rng, style=self.style)
        return Photo(image=image, taken_at=_dt.datetime.now(_dt.timezone.utc).isoformat(timespec="milliseconds"),
                     source="sim", mm_per_px=model.mm_per_px, truth=truth)

    def board_photos(self, *, n: int = 8, board=None, seed: int = 0) -> list[np.ndarray]:
        """Photos of a ChArUco board at varied tilts (for ``bendlab camera calibrate``).

        ``board`` is a dict of ``squares`` (x, y), ``square_mm``, ``marker_mm``, ``dictionary``.
        """
        model = self._frame(self.world.scene())
        kw = _board_kw(board)
        return [render_board_photo(model.with_pose(r, t), rng=self.rng, style=self.style, **kw)
                for r, t in board_poses(model, n=n, squares=kw["squares"], square_mm=kw["square_mm"], seed=seed)]

    def plane_photo(self, *, board=None, offset_mm=(5.0, -5.0)) -> np.ndarray:
        """A photo of the board lying in the tube's plane (board origin at ``offset_mm`` in the clamp frame)."""
        model = self._frame(self.world.scene())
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
