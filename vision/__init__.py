"""Calibrated photos of a bent tube to a sub-pixel centerline, slope angle, deflection and M = phi/s.

Functions over arrays; this package never imports the rig.  Entry points:

- :func:`vision.measure_photo` (one photo -> :class:`vision.Measurement`);
- :mod:`vision.calibration` (ChArUco calibration: lens, image-to-plane mapping, clamped direction);
- :func:`vision.overlay.draw_overlay` (the technician's check image).

Every failure is a :class:`vision.VisionError` subclass whose message says what to do.
"""

from vision.errors import (
    BoardNotFoundError,
    CalibrationError,
    CalibrationMismatchError,
    CalibrationQualityError,
    CutOffError,
    EndFaceError,
    ExposureError,
    FitError,
    ImageReadError,
    ImageTooLargeError,
    MultipleObjectsError,
    NoTubeError,
    QualityError,
    TipCutOffError,
    VisionError,
)
from vision.image import read_image, to_float, to_gray, write_image
from vision.measure import Measurement, measure_photo

__all__ = [
    "BoardNotFoundError",
    "CalibrationError",
    "CalibrationMismatchError",
    "CalibrationQualityError",
    "CutOffError",
    "EndFaceError",
    "ExposureError",
    "FitError",
    "ImageReadError",
    "ImageTooLargeError",
    "Measurement",
    "MultipleObjectsError",
    "NoTubeError",
    "QualityError",
    "TipCutOffError",
    "VisionError",
    "measure_photo",
    "read_image",
    "to_float",
    "to_gray",
    "write_image",
]
