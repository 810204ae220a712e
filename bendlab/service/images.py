"""PNG encoding of stored photos for the service; the functions live in :mod:`bendlab.images`, shared with
the campaign report (``bendlab report``), so both draw the same overlay."""

from bendlab.images import display_rgb8, overlay_png, overlay_rgb, png_bytes

__all__ = ["display_rgb8", "overlay_png", "overlay_rgb", "png_bytes"]
