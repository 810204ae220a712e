"""Camera sources: the interface the bend test's capture hook talks to, and the photo it returns.

Sources (OpenCV ``VideoCapture`` devices, image files, the simulated camera in ``rig.sim``) all satisfy
:class:`Camera`.  ``open_camera(config, *, world=None)`` builds the one a rig config asks for.
"""

from __future__ import annotations

import datetime as _dt
import os
from dataclasses import dataclass, field
from typing import Literal, Protocol, runtime_checkable

import numpy as np

from confkit import Strict


@dataclass(frozen=True)
class Photo:
    """One photo as taken, raw.

    Attributes
    ----------
    image : (H, W) or (H, W, 3) uint8 or uint16
        Pixels as the camera delivered them (RGB order for colour), never rescaled.
    taken_at : str
        ISO 8601 UTC time stamp.
    source : str
        Which camera took it (for provenance).
    mm_per_px : float or None
        Nominal scale, when the source knows it (the simulated camera does; a real one needs a calibration).
    truth : dict or None
        Ground truth from the simulated camera: ``centerline_mm`` (N, 2), ``phi_rad``, ``deflection_mm``,
        ``arc_length_mm``, ``diameter_mm``, plus the camera model used; None for a real camera.
    calibration : str or None
        Path of the calibration file that applies to this camera (from the config), if any.
    """

    image: np.ndarray
    taken_at: str
    source: str
    mm_per_px: float | None = None
    truth: dict | None = field(default=None, compare=False)
    calibration: str | None = None


@runtime_checkable
class Camera(Protocol):
    """A source of photos.  Context manager; ``capture()`` returns one :class:`Photo`."""

    def capture(self) -> Photo: ...

    def close(self) -> None: ...

    def __enter__(self) -> "Camera": ...

    def __exit__(self, *exc) -> None: ...


class SimCameraConfig(Strict):
    """The ``[camera.sim]`` table: the simulated camera's lens, sensor and looks.

    The view is framed once, on the first photo, from the tube's free length and the jaws (not the load),
    like a camera fixed on the rig; the default is undistorted and fronto-parallel, so the photo's
    ``mm_per_px`` is exact and ``vision.measure_photo(photo.image, mm_per_px=photo.mm_per_px)`` needs no
    calibration.
    """

    width_px: int = 1500
    height_px: int = 1000
    #: focal length in px (default: twice the width, a moderate telephoto)
    focal_px: float | None = None
    #: OpenCV distortion (k1, k2, p1, p2, k3); nonzero needs a calibration to measure lengths right
    dist: list[float] = [0.0, 0.0, 0.0, 0.0, 0.0]
    blur_px: float = 0.8
    noise: float = 2.0
    lighting: float = 0.12
    background: float = 195.0
    tube: float = 60.0
    jaws: float = 150.0
    platform: float = 155.0
    shading: float = 0.35
    seed: int = 0


class CameraConfig(Strict):
    """The ``[camera]`` table of a rig config.  ``kind`` picks the source."""

    kind: Literal["sim", "file", "opencv"]
    #: OpenCV device index (kind = "opencv")
    device: int = 0
    #: image file to return (kind = "file"), for bench use without a camera attached
    path: str | None = None
    #: nominal scale to attach to photos of a real camera (mm/px); a calibration file is better
    mm_per_px: float | None = None
    #: calibration file (from `bendlab camera calibrate`) that applies to this camera
    calibration: str | None = None
    #: frame size to ask an OpenCV device for (px); None keeps the device's default
    width_px: int | None = None
    height_px: int | None = None
    sim: SimCameraConfig = SimCameraConfig()


class CameraError(RuntimeError):
    """A camera that cannot deliver a photo (no device, unreadable file); the message says what to do."""


def _now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="milliseconds")


class _Closing:
    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        pass


class FileCamera(_Closing):
    """Returns the same image file on every capture (bench use, replaying a photo)."""

    def __init__(self, path: str, *, mm_per_px: float | None = None, calibration: str | None = None):
        self.path = str(path)
        self.mm_per_px = mm_per_px
        self.calibration = calibration
        self._read()  # fail at open, not in the middle of a test

    def _read(self) -> np.ndarray:
        import cv2  # imported here so that loading a rig config stays light

        data = np.fromfile(self.path, dtype=np.uint8) if os.path.isfile(self.path) else None
        img = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data is not None and data.size else None
        if img is None:
            raise CameraError(f"camera.path = {self.path!r}: not a readable image file; check the path")
        if img.ndim == 3 and img.shape[2] == 3:
            img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
        elif img.ndim == 3 and img.shape[2] == 4:
            img = cv2.cvtColor(img, cv2.COLOR_BGRA2RGBA)
        return img

    def capture(self) -> Photo:
        return Photo(self._read(), _now(), f"file:{self.path}", self.mm_per_px, None, self.calibration)


class OpenCVCamera(_Closing):
    """An OpenCV ``VideoCapture`` device (USB or built-in camera)."""

    def __init__(self, device: int = 0, *, width_px: int | None = None, height_px: int | None = None,
                 mm_per_px: float | None = None, calibration: str | None = None):
        import cv2

        self._cv2 = cv2
        self.device = int(device)
        self.mm_per_px = mm_per_px
        self.calibration = calibration
        self._cap = cv2.VideoCapture(self.device)
        if not self._cap.isOpened():
            self._cap.release()
            raise CameraError(f"camera.device = {self.device}: no camera answers at this index; check the cable "
                              "and the index (0 is usually the first camera)")
        if width_px:
            self._cap.set(cv2.CAP_PROP_FRAME_WIDTH, int(width_px))
        if height_px:
            self._cap.set(cv2.CAP_PROP_FRAME_HEIGHT, int(height_px))

    def capture(self) -> Photo:
        for _ in range(3):  # drop a stale buffered frame or two
            self._cap.grab()
        ok, frame = self._cap.read()
        if not ok or frame is None:
            raise CameraError(f"camera {self.device} returned no frame; is another program using it?")
        if frame.ndim == 3:
            frame = self._cv2.cvtColor(frame, self._cv2.COLOR_BGR2RGB)
        return Photo(frame, _now(), f"opencv:{self.device}", self.mm_per_px, None, self.calibration)

    def close(self) -> None:
        self._cap.release()


def open_camera(config: CameraConfig, *, world=None) -> Camera:
    """The camera a ``[camera]`` config asks for.

    Parameters
    ----------
    config : CameraConfig
    world : rig.sim.world.SimWorld, optional
        The simulated rig (needed for ``kind = "sim"``): the camera photographs ``world.scene()``.

    Raises
    ------
    CameraError
        No simulated world for a sim camera, no such device, or an unreadable file.
    """
    if config.kind == "sim":
        if world is None:
            raise CameraError("camera.kind = 'sim' needs the simulated rig (a [sim] section in the rig config)")
        from rig.sim.camera import SimCamera

        return SimCamera(world, config.sim)
    if config.kind == "file":
        if not config.path:
            raise CameraError("camera.kind = 'file' needs camera.path = 'photo.png'")
        return FileCamera(config.path, mm_per_px=config.mm_per_px, calibration=config.calibration)
    return OpenCVCamera(config.device, width_px=config.width_px, height_px=config.height_px,
                        mm_per_px=config.mm_per_px, calibration=config.calibration)
