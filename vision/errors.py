"""Why a photo or a calibration could not be turned into numbers.  Every message says what to do."""

from __future__ import annotations


class VisionError(Exception):
    """Base of every vision failure: the photo or calibration cannot give trustworthy numbers."""


class ImageReadError(VisionError):
    """The file is missing, unreadable or not an image."""


class ImageTooLargeError(ImageReadError):
    """The file's header declares more pixels than allowed: refused before anything is decoded."""


class ExposureError(VisionError):
    """The photo is blown out, black, or has no usable contrast."""


class NoTubeError(VisionError):
    """No tube-like object stands out from the background."""


class MultipleObjectsError(VisionError):
    """More than one tube-sized object is in view; which one to measure is ambiguous."""


class CutOffError(VisionError):
    """The tube runs off the image border, so an end face (and the length) cannot be seen."""


class TipCutOffError(CutOffError):
    """The tube's free end runs off the image border."""


class FitError(VisionError):
    """Edges were found but the rod model does not fit them (bad segmentation, clutter, or not a tube)."""


class CalibrationError(VisionError):
    """A calibration file or a calibration run that cannot be used."""


class CalibrationMismatchError(CalibrationError):
    """The calibration was made for another image size than the photo's."""


class BoardNotFoundError(CalibrationError):
    """The ChArUco board was not detected in enough photos."""


class CalibrationQualityError(CalibrationError):
    """The calibration's reprojection error is too large to trust."""


class EndFaceError(FitError):
    """An end face (the tip's, or the jaws' at the clamp) was not found although the tube is in view."""


class QualityError(FitError):
    """The fit's quality figures (edge scatter, contrast, width constancy) say the edges were misread."""
