"""Camera sources: the interface the bend test's capture hook talks to, and the photo it returns.

Sources (OpenCV ``VideoCapture`` devices, image files, the simulated camera in ``rig.sim``) all satisfy
:class:`Camera`.  ``open_camera(config, *, world=None)`` builds the one a rig config asks for.
"""

from __future__ import annotations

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
    """

    image: np.ndarray
    taken_at: str
    source: str
    mm_per_px: float | None = None
    truth: dict | None = field(default=None, compare=False)


@runtime_checkable
class Camera(Protocol):
    """A source of photos.  Context manager; ``capture()`` returns one :class:`Photo`."""

    def capture(self) -> Photo: ...

    def close(self) -> None: ...

    def __enter__(self) -> "Camera": ...

    def __exit__(self, *exc) -> None: ...


class CameraConfig(Strict):
    """The ``[camera]`` table of a rig config.  ``kind`` picks the source."""

    kind: Literal["sim", "file", "opencv"]
    #: OpenCV device index (kind = "opencv")
    device: int = 0
    #: image file to return (kind = "file"), for bench use without a camera attached
    path: str | None = None
