"""Camera sources: the interface the bend test's capture hook talks to, and the photo it returns.

Sources (OpenCV ``VideoCapture`` devices, image files, the simulated camera in ``rig.sim``) all satisfy
:class:`Camera`.  ``open_camera(config)`` builds the one a real rig's config asks for; the simulated rig opens
its cameras with :func:`rig.sim.camera.open_rig_camera`, which adds the simulated one.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Annotated, Literal, Optional, Protocol, get_type_hints, runtime_checkable

import numpy as np
from pydantic import Field, PlainValidator, create_model, field_validator, model_validator

from confkit import Strict
from recordkit import utc_now
from rig.camera_styles import STYLES, RenderStyle, named_style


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


def _colour(value):
    """A surface colour of a style: one grey level or three (R, G, B), counts 0-255."""
    items = value if isinstance(value, list) else [value]
    if len(items) in (1, 3) and all(isinstance(v, (int, float)) and not isinstance(v, bool) and 0 <= v <= 255
                                    for v in items):
        return float(items[0]) if not isinstance(value, list) else tuple(float(v) for v in items)
    raise ValueError("a colour is one grey level or three levels [R, G, B], each 0 to 255")


#: a colour key of ``[camera.sim.style]``: ``tube = 60`` (grey) or ``tube = [190, 38, 32]`` (R, G, B)
Colour = Annotated[float | tuple[float, float, float], PlainValidator(_colour)]


def _style_keys() -> dict:
    """The keys of ``[camera.sim.style]``: ``name``, then every field of :class:`RenderStyle`, optional (a key
    left out keeps the named style's value), typed and ranged as the field declares."""
    hints = get_type_hints(RenderStyle)
    keys: dict = {"name": (str, "default")}
    for f in dataclasses.fields(RenderStyle):
        kind = Colour if f.metadata.get("colour") else hints[f.name]
        keys[f.name] = (Optional[kind], Field(None, **f.metadata.get("bounds", {})))
    return keys


class StyleConfig(create_model("StyleKeys", __base__=Strict, **_style_keys())):
    """The ``[camera.sim.style]`` table: how the simulated bench looks.

    ``name`` picks one of the named benches of :data:`rig.camera_styles.STYLES` ("default" is the scene the
    simulated camera always drew: a dark grey tube, mid-grey jaws and platform, a plain light backdrop);
    any other key overrides that field of :class:`rig.camera_styles.RenderStyle` (levels in counts 0-255, a
    colour as one grey level or [R, G, B]; the meaning, unit and range of each field are in its
    declaration).  A key left out keeps the named style's value.  The keys are built from ``RenderStyle``'s
    fields, so a new look field is declared once, there.
    """

    def overrides(self) -> dict:
        """The fields of :class:`rig.camera_styles.RenderStyle` this table sets."""
        return {k: v for k, v in self if k != "name" and v is not None}

    def render_style(self) -> RenderStyle:
        """The :class:`rig.camera_styles.RenderStyle` this table describes."""
        return named_style(self.name, **self.overrides())

    @field_validator("name")
    @classmethod
    def _known(cls, name: str) -> str:
        if name not in STYLES:
            raise ValueError(f"unknown camera style {name!r}; known styles: {', '.join(STYLES)}")
        return name

    @model_validator(mode="after")
    def _check(self):
        self.render_style()  # a value RenderStyle refuses (a texture it does not know): ValueError
        return self


#: Rig geometry the simulated camera frames when its world has no rig config (a test double that only has
#: ``scene()``): a 100 mm tube gripped 10 mm deep (90 mm free) between jaws 12 mm either side of its axis.
DEFAULT_FREE_LENGTH_MM = 90.0
DEFAULT_CLAMP_LENGTH_MM = 10.0
DEFAULT_JAW_HEIGHT_MM = 12.0


class SimCameraConfig(Strict):
    """The ``[camera.sim]`` table: the simulated camera's lens, sensor, framing and the bench's looks.

    The camera is fixed on the rig: its view is framed once, when the camera is made, from the rig's geometry
    (:func:`rig.sim.render.rig_framing`): the default specimen's free length (``sim.specimen_mm`` minus
    ``vise.clamp_length_mm``), the clamp, the jaws (``sim.jaw_height_mm``) and the largest tube the rig
    takes.  So every photo of every run of one rig config has the same scale, whichever tube came first.
    ``free_length_mm``, ``clamp_length_mm`` and ``jaw_height_mm`` override the rig's values (frame for
    longer tubes, say); without a rig config they default to ``DEFAULT_*`` above.  The default view is
    undistorted and fronto-parallel, so the photo's ``mm_per_px`` is exact and
    ``vision.measure_photo(photo.image, mm_per_px=photo.mm_per_px)`` needs no calibration.
    """

    #: frame size, px; 10000 a side is already a 300 MB render per photo
    width_px: int = Field(1500, gt=0, le=10000)
    height_px: int = Field(1000, gt=0, le=10000)
    #: focal length in px (default: twice the width, a moderate telephoto)
    focal_px: float | None = Field(None, gt=0)
    #: OpenCV distortion (k1, k2, p1, p2, k3); nonzero needs a calibration to measure lengths right
    dist: list[float] = [0.0, 0.0, 0.0, 0.0, 0.0]
    #: the largest tube diameter the rig takes, mm: the view leaves room for it
    max_diameter_mm: float = Field(14.0, gt=0)
    #: free length to frame, mm (default: the rig's default specimen)
    free_length_mm: float | None = Field(None, gt=0)
    #: length of tube in the jaws to frame, mm (default: the rig's vise.clamp_length_mm)
    clamp_length_mm: float | None = Field(None, gt=0)
    #: jaw size either side of the tube axis, mm (default: the rig's sim.jaw_height_mm)
    jaw_height_mm: float | None = Field(None, gt=0)
    #: numpy's generators take seeds >= 0
    seed: int = Field(0, ge=0)
    style: StyleConfig = Field(default_factory=StyleConfig)

    @model_validator(mode="after")
    def _check(self):
        if len(self.dist) != 5:
            raise ValueError("dist must be five numbers [k1, k2, p1, p2, k3]")
        return self


class CameraConfig(Strict):
    """The ``[camera]`` table of a rig config.  ``kind`` picks the source."""

    kind: Literal["sim", "file", "opencv"]
    #: OpenCV device index (kind = "opencv")
    device: int = Field(0, ge=0)
    #: image file to return (kind = "file"), for bench use without a camera attached; relative to the config
    path: str | None = None
    #: nominal scale to attach to photos of a real camera (mm/px); a calibration file is better
    mm_per_px: float | None = Field(None, gt=0)
    #: calibration file (from `bendlab camera calibrate`) that applies to this camera; relative to the config
    calibration: str | None = None
    #: photo of the empty rig (the same view without a tube) for the measurement, on cluttered benches;
    #: relative to the config file
    background: str | None = None
    #: image files (kind = "file", the background) declaring more pixels than this (millions) are refused
    #: before decoding: a small file can declare a huge image.  Same default as
    #: vision.image.DEFAULT_MAX_MEGAPIXELS (not imported: loading a rig config stays free of OpenCV)
    max_megapixels: float = Field(50.0, gt=0, le=1000)
    #: frame size to ask an OpenCV device for (px); None keeps the device's default
    width_px: int | None = Field(None, gt=0, le=20000)
    height_px: int | None = Field(None, gt=0, le=20000)
    sim: SimCameraConfig = Field(default_factory=SimCameraConfig)


class CameraError(RuntimeError):
    """A camera that cannot deliver a photo (no device, unreadable file); the message says what to do."""


class CameraConfigError(CameraError):
    """A ``[camera]`` table that cannot work (an unreadable file, a simulated camera without a simulated rig):
    bad input, not a device that did not answer."""


class _Closing:
    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        pass


class FileCamera(_Closing):
    """Returns the same image file on every capture (bench use, replaying a photo)."""

    def __init__(self, path: str, *, mm_per_px: float | None = None, calibration: str | None = None,
                 max_megapixels: float = 50.0):
        self.path = str(path)
        self.mm_per_px = mm_per_px
        self.calibration = calibration
        self.max_megapixels = max_megapixels
        self._read()  # fail at open, not in the middle of a test

    def _read(self) -> np.ndarray:
        # imported here so that loading a rig config stays light
        from vision import VisionError, read_image
        from vision.errors import ImageTooLargeError

        try:
            return read_image(self.path, max_megapixels=self.max_megapixels)
        except ImageTooLargeError as exc:
            raise CameraConfigError(f"camera.path = {self.path!r}: {exc} (in a rig config: "
                                    "camera.max_megapixels)") from None
        except VisionError as exc:
            raise CameraConfigError(f"camera.path = {self.path!r}: {exc}") from None

    def capture(self) -> Photo:
        return Photo(self._read(), utc_now(timespec="milliseconds"), f"file:{self.path}", self.mm_per_px, None, self.calibration)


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
        return Photo(frame, utc_now(timespec="milliseconds"), f"opencv:{self.device}", self.mm_per_px, None, self.calibration)

    def close(self) -> None:
        self._cap.release()


def open_camera(config: CameraConfig) -> Camera:
    """The camera a ``[camera]`` config asks for, on a real rig.

    The simulated camera (``kind = "sim"``) photographs the simulated rig's world, so the simulated rig opens
    it (:func:`rig.sim.camera.open_rig_camera`); here it is refused.

    Parameters
    ----------
    config : CameraConfig

    Raises
    ------
    CameraError
        A sim camera without the simulated rig, no such device, or an unreadable file.
    """
    if config.kind == "sim":
        raise CameraConfigError("camera.kind = 'sim' needs the simulated rig (a [sim] section in the rig config)")
    if config.kind == "file":
        if not config.path:
            raise CameraConfigError("camera.kind = 'file' needs camera.path = 'photo.png'")
        return FileCamera(config.path, mm_per_px=config.mm_per_px, calibration=config.calibration,
                          max_megapixels=config.max_megapixels)
    return OpenCVCamera(config.device, width_px=config.width_px, height_px=config.height_px,
                        mm_per_px=config.mm_per_px, calibration=config.calibration)
