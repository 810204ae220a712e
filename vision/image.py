"""Reading photos and turning them into one float gray channel, with exposure checks.

OpenCV's BGR order is converted at this boundary: arrays handed around are RGB (or gray).
"""

from __future__ import annotations

import struct
import warnings
from pathlib import Path

import cv2
import numpy as np

from vision.errors import ExposureError, ImageReadError, ImageTooLargeError

#: Photos above this many pixels are refused before decoding.  The rig's cameras and the phones people
#: use are 48 MP at most; a 50 MP 16-bit RGB photo already decodes to 300 MB and the measurement makes
#: several float copies of it, while a 20000 x 20000 PNG (a 1.2 MB file of zeros) would take 10 GB.
DEFAULT_MAX_MEGAPIXELS = 50.0

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_PNG_CHANNELS = {0: 1, 2: 3, 3: 1, 4: 2, 6: 4}  # by IHDR colour type: grey, RGB, palette, grey+alpha, RGBA


def image_header(path: str | Path) -> tuple[int, int, int] | None:
    """Height, width (px) and decoded bytes per pixel from a file's header, without decoding the pixels.

    PNG headers are read directly (the IHDR chunk); other formats through Pillow, which reads only the
    header on open.  None when the format is not recognised (the decoder then has the last word).
    """
    with open(path, "rb") as f:
        head = f.read(26)
    if head[:8] == _PNG_SIGNATURE and head[12:16] == b"IHDR":
        width, height, depth, colour = struct.unpack(">IIBB", head[16:26])
        return height, width, _PNG_CHANNELS.get(colour, 4) * (2 if depth == 16 else 1)
    try:
        from PIL import Image, UnidentifiedImageError
    except ImportError:  # Pillow comes with matplotlib; without it only PNG headers are checked
        return None
    try:
        with warnings.catch_warnings():
            # Pillow warns (an error under strict warning filters) on large images: our own limit decides
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)
            with Image.open(path) as im:
                width, height = im.size
                return height, width, len(im.getbands()) * (2 if ";16" in im.mode or im.mode == "I" else 1)
    except Image.DecompressionBombError:
        # beyond twice Pillow's own limit it will not even report the size; say what we know
        floor = 2 * (Image.MAX_IMAGE_PIXELS or 0)
        return (floor, 1, 1) if floor else None
    except (UnidentifiedImageError, OSError, ValueError, SyntaxError):
        return None


def read_image(path: str | Path, *, max_megapixels: float | None = DEFAULT_MAX_MEGAPIXELS) -> np.ndarray:
    """Read an image file as it is stored (no rescaling).

    Parameters
    ----------
    path : str or Path
        PNG, TIFF, JPEG, ... file.
    max_megapixels : float or None
        Refuse a file whose header declares more pixels than this (millions), before decoding: a small
        file can declare a huge image.  None checks nothing.  Default :data:`DEFAULT_MAX_MEGAPIXELS`.

    Returns
    -------
    (H, W) or (H, W, 3) or (H, W, 4) uint8 or uint16
        Gray, RGB or RGBA.

    Raises
    ------
    ImageReadError
        The file does not exist or OpenCV cannot decode it.
    ImageTooLargeError
        The header declares more than ``max_megapixels`` (an ImageReadError too).
    """
    p = Path(path)
    if max_megapixels is not None and not max_megapixels > 0:
        raise ValueError(f"max_megapixels must be > 0 (or None for no limit), got {max_megapixels}")
    if not p.is_file():
        raise ImageReadError(f"{p}: no such image file (check the path)")
    header = image_header(p) if max_megapixels is not None else None
    if header is not None and header[0] * header[1] > max_megapixels * 1e6:
        height, width, per_px = header
        size = (f"{width} x {height} px ({width * height / 1e6:.1f} megapixels, about "
                f"{width * height * per_px / 1e9:.1f} GB decoded)" if width > 1
                else f"more than {height / 1e6:.0f} megapixels")
        raise ImageTooLargeError(f"{p}: the image is {size}, over the limit of {max_megapixels:g} megapixels; "
                                 "refused before decoding. If the photo is real, raise the limit "
                                 "(--max-megapixels)")
    data = np.fromfile(str(p), dtype=np.uint8)
    img = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
    if img is None:
        raise ImageReadError(f"{p}: not a readable image (PNG, TIFF, JPEG, ... expected); is the file complete?")
    if img.ndim == 3 and img.shape[2] == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    elif img.ndim == 3 and img.shape[2] == 4:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2RGBA)
    return img


def write_image(path: str | Path, image: np.ndarray) -> None:
    """Write a gray or RGB(A) array to an image file (format from the suffix)."""
    img = np.asarray(image)
    if img.ndim == 3 and img.shape[2] == 3:
        img = cv2.cvtColor(img, cv2.COLOR_RGB2BGR)
    elif img.ndim == 3 and img.shape[2] == 4:
        img = cv2.cvtColor(img, cv2.COLOR_RGBA2BGRA)
    ok, buf = cv2.imencode(Path(path).suffix or ".png", img)
    if not ok:
        raise ImageReadError(f"{path}: cannot encode an image with this suffix (use .png or .tif)")
    buf.tofile(str(path))


def to_gray(image: np.ndarray) -> np.ndarray:
    """One gray channel in [0, 1] (fraction of full scale of the integer type).

    Parameters
    ----------
    image : (H, W), (H, W, 3) RGB or (H, W, 4) RGBA; uint8, uint16, or float in [0, 1]
        RGBA is composited over white (transparent = background).

    Returns
    -------
    (H, W) float32
    """
    return luminance(to_float(image))


def luminance(image: np.ndarray) -> np.ndarray:
    """(H, W) float32 luminance (Rec. 601 weights) of an (H, W, C) float image from :func:`to_float`."""
    if image.shape[2] == 1:
        return np.ascontiguousarray(image[..., 0])
    return (0.299 * image[..., 0] + 0.587 * image[..., 1] + 0.114 * image[..., 2]).astype(np.float32)


def to_float(image: np.ndarray) -> np.ndarray:
    """All channels as float32 fractions of full scale: (H, W, 1) for grey, (H, W, 3) RGB for colour.

    Parameters
    ----------
    image : (H, W), (H, W, 3) RGB or (H, W, 4) RGBA; uint8, uint16, or float in [0, 1]
        RGBA is composited over white (transparent = background).  A colour photo whose three channels
        are equal is kept as grey (it carries no colour).

    Returns
    -------
    (H, W, C) float32, C = 1 or 3
    """
    img = np.asarray(image)
    if img.ndim not in (2, 3) or (img.ndim == 3 and img.shape[2] not in (3, 4)) or min(img.shape[:2]) < 16:
        raise ImageReadError(f"expected an (H, W), (H, W, 3) or (H, W, 4) image of at least 16 x 16 px, "
                             f"got shape {img.shape}")
    if img.dtype == np.uint8:
        f = img.astype(np.float32) / 255.0
    elif img.dtype == np.uint16:
        f = img.astype(np.float32) / 65535.0
    elif np.issubdtype(img.dtype, np.floating):
        f = img.astype(np.float32)
        if np.nanmin(f) < 0 or np.nanmax(f) > 1:
            raise ImageReadError("a float image must hold values in [0, 1]; convert counts first")
    else:
        raise ImageReadError(f"unsupported pixel type {img.dtype}; use uint8, uint16 or float")
    if f.ndim == 2:
        return f[..., None]
    if f.shape[2] == 4:
        a = f[..., 3:4]
        f = f[..., :3] * a + (1.0 - a)
    if np.array_equal(f[..., 0], f[..., 1]) and np.array_equal(f[..., 0], f[..., 2]):
        return np.ascontiguousarray(f[..., :1])
    return np.ascontiguousarray(f)


def srgb_to_linear(image: np.ndarray) -> np.ndarray:
    """Undo the sRGB curve of a float image in [0, 1] (IEC 61966-2-1): light, linear in the scene.

    Cameras that write JPEG or PNG for people to look at encode their values this way; blur mixes light, so a
    silhouette located on encoded values sits about half a pixel inside the true one on each side.
    """
    f = np.asarray(image, np.float32)
    return np.where(f <= 0.04045, f / 12.92, ((f + 0.055) / 1.055) ** 2.4).astype(np.float32)


def check_exposure(gray: np.ndarray) -> None:
    """Refuse blown-out, black and featureless photos.

    Raises
    ------
    ExposureError
    """
    lo, med, hi = np.percentile(gray[::4, ::4], [0.5, 50, 99.5])
    clipped_hi = float(np.mean(gray[::4, ::4] >= 0.995))
    clipped_lo = float(np.mean(gray[::4, ::4] <= 0.005))
    if clipped_hi > 0.98 or (med >= 0.99 and hi - lo < 0.05):
        raise ExposureError(f"the photo is blown out ({100 * clipped_hi:.0f} % of pixels at full scale); "
                            "reduce exposure or light and take it again")
    if clipped_lo > 0.98 or med < 0.02:
        raise ExposureError(f"the photo is black (median level {100 * med:.1f} % of full scale); "
                            "check the lens cap, the light and the exposure")
    if hi - lo < 0.05:
        raise ExposureError(f"the photo has almost no contrast ({100 * (hi - lo):.1f} % of full scale between "
                            "the darkest and brightest pixels); check focus, light and that the tube is in view")
