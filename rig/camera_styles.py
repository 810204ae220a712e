"""How the simulated camera's benches look, as data: :class:`RenderStyle` (every field, its default and the
range a config may set it to) and the named benches of :data:`STYLES`.

The one place the look's fields are declared: the ``[camera.sim.style]`` table of a rig config
(:class:`rig.camera.StyleConfig`) is built from :class:`RenderStyle`'s fields and validated when the config
loads, and the renderer (:mod:`rig.sim.styles`, :mod:`rig.sim.render`) draws a ``RenderStyle``.  No rendering
here (no OpenCV): loading a rig config reads this module, never the simulator.

Our own camera once drew one scene only (mid-grey fixtures, a dark tube, a plain light backdrop), which is
the one scene a threshold halfway between backdrop and tube separates.  Real benches differ, and the vision
must not care: the named :data:`STYLES` cover black anodized jaws touching the tube, jaws of the tube's own
colour, colour tubes, a light tube on a dark backdrop, printed mm grids and cutting mats, a glossy tube's
highlight, bright jaws over a black sensor, a ruler in view, vignetting and light gradients.

Levels are 8-bit counts (0-255) of the surfaces under even light, before lighting, blur and noise.  A colour
is one number (grey) or three (R, G, B); a style with any colour renders an RGB photo, an all-grey style a
grey one (the default style renders exactly the photos it always has).
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, replace

import numpy as np

Colour = float | tuple[float, float, float]

TEXTURES = ("plain", "mm-grid", "cutting-mat")


def _level(default: Colour | None = None):
    """A surface colour field: one grey level or three (R, G, B), counts 0-255 (checked by the config)."""
    return field(default=default, metadata={"colour": True})


def _number(default, **bounds):
    """A number field with the range a config may set (pydantic's ``ge``/``gt``/``le`` keywords): a value
    outside would render a photo no bench gives, silently."""
    return field(default=default, metadata={"bounds": bounds})


@dataclass(frozen=True)
class RenderStyle:
    """Looks of the rendered photo.

    Attributes
    ----------
    background, tube, jaws, platform : float or (3,) float, counts
        Surface levels (grey, or R, G, B) of the backdrop, the tube's core, the vise jaws and the sensor's
        platform.
    shading : float
        Fraction by which the tube darkens toward its silhouette (diffuse cylinder, 0 = flat).
    lighting : float
        Uneven lighting: relative fall-off toward the image corners plus a left-right gradient.
    blur_px : float, px
        Gaussian optical blur (sigma).
    noise : float, counts
        Gaussian sensor noise (sigma).
    texture : {"plain", "mm-grid", "cutting-mat"}
        Backdrop print: a plain sheet, a printed millimetre grid (lines every 1 mm, bold every 10 mm), or a
        cutting mat (lines every 5 mm, bold every 10 mm).
    texture_minor, texture_major : float or (3,) float, counts, optional
        Line colours of the fine and the bold lines (default: a shade of the backdrop).
    gloss : float
        Specular highlight along the tube: fraction of the way to white at its peak (0 = matte).
    gloss_at, gloss_width : float
        Lateral position and Gaussian width of the highlight, as fractions of the tube's radius (negative
        positions lie on the side away from the deflection, toward a lamp above the bench).
    vignetting : float
        Lens vignetting: light at a distance rho (fraction of the half diagonal) from the center falls to
        1 / (1 + vignetting rho^2)^2 (the cos^4 law's shape).
    gradient, gradient_deg : float, -, deg
        A linear light gradient across the frame (relative change from the center to the edge) and its
        direction in the image (0 = brighter toward the right).
    sensor : float or (3,) float, counts, optional
        When given, the platform is a 4 mm pad on a narrower sensor body of this colour; otherwise a block
        that runs to the image edge.
    ruler : float or (3,) float, counts, optional
        When given, a steel ruler (18 mm wide, black ticks every mm) stands in view below the clamp, running
        off the bottom of the image.
    clutter : int
        Things lying on the bench behind the tube (0-3): a cable across the top of the view, a spare tube in
        the lower left corner, a screwdriver (see :func:`clutter_shapes`).  Their layout comes from
        ``clutter_seed``, so an empty-rig photo of the same style shows the same clutter.
    clutter_seed : int
    """

    background: Colour = _level(195.0)
    tube: Colour = _level(60.0)
    jaws: Colour = _level(150.0)
    platform: Colour = _level(155.0)
    shading: float = _number(0.35, ge=0, le=1)
    lighting: float = _number(0.12, ge=0, le=1)
    blur_px: float = _number(0.8, ge=0, le=50)
    noise: float = _number(2.0, ge=0, le=255)
    texture: str = "plain"
    texture_minor: Colour | None = _level()
    texture_major: Colour | None = _level()
    gloss: float = _number(0.0, ge=0, le=1)
    gloss_at: float = _number(-0.4, ge=-1, le=1)
    gloss_width: float = _number(0.12, gt=0, le=1)
    vignetting: float = _number(0.0, ge=0)
    gradient: float = _number(0.0, ge=-1, le=1)
    gradient_deg: float = _number(0.0, ge=-360, le=360)
    sensor: Colour | None = _level()
    ruler: Colour | None = _level()
    clutter: int = _number(0, ge=0, le=3)
    clutter_seed: int = _number(7, ge=0)

    def __post_init__(self):
        if self.texture not in TEXTURES:
            raise ValueError(f"texture must be one of {', '.join(TEXTURES)}, got {self.texture!r}")
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, (list, tuple)):
                if len(v) != 3:
                    raise ValueError(f"{f.name}: a colour is one grey level or three (R, G, B), got {v!r}")
                object.__setattr__(self, f.name, tuple(float(c) for c in v))

    @property
    def is_colour(self) -> bool:
        """True when any surface has an RGB colour: the photo is then RGB, otherwise grey."""
        return any(isinstance(getattr(self, f.name), tuple) for f in fields(self))

    def level(self, name: str) -> np.ndarray:
        """A surface's colour as (C,) float32 counts: C = 3 for a colour style, 1 for a grey one."""
        v = getattr(self, name)
        c = np.atleast_1d(np.asarray(v, np.float32))
        if self.is_colour and c.size == 1:
            c = np.repeat(c, 3)
        return c


#: The named benches (``[camera.sim.style] name = ...``, ``bendlab camera simulate --style NAME``).  Each
#: entry overrides the default's fields; "default" is the scene the simulated camera always drew.
STYLES: dict[str, dict] = {
    "default": {},
    # the common black anodized vise: jaws darker than the dark tube they grip, touching it
    "black-vise": {"jaws": (24.0, 24.0, 27.0), "tube": (72.0, 72.0, 76.0), "background": (205.0, 205.0, 200.0)},
    # jaws of the tube's own colour: only the geometry (the band widens into the jaws) shows the face
    "dark-jaws-dark-tube": {"jaws": (42.0, 42.0, 45.0), "tube": (42.0, 42.0, 45.0),
                            "background": (200.0, 200.0, 196.0), "platform": (150.0, 150.0, 150.0)},
    # a red TPU tube: in grey it sits among the fixtures' levels, in colour it stands apart
    "red-tube": {"tube": (190.0, 38.0, 32.0), "background": (228.0, 228.0, 222.0), "jaws": (120.0, 120.0, 124.0),
                 "platform": (135.0, 135.0, 135.0), "shading": 0.25},
    # a natural (white) tube on a black backdrop
    "white-on-black": {"tube": (232.0, 230.0, 222.0), "background": (22.0, 22.0, 26.0),
                       "jaws": (110.0, 110.0, 112.0), "platform": (95.0, 95.0, 98.0), "shading": 0.2},
    # a printed millimetre grid under a blue tube
    "mm-grid": {"texture": "mm-grid", "background": (240.0, 241.0, 236.0), "texture_minor": (178.0, 214.0, 186.0),
                "texture_major": (92.0, 166.0, 118.0), "tube": (38.0, 78.0, 168.0), "jaws": (150.0, 150.0, 150.0),
                "platform": (160.0, 160.0, 158.0)},
    # a glossy black tube with a bright highlight line along it
    "glossy": {"tube": (35.0, 35.0, 38.0), "gloss": 0.85, "gloss_at": -0.35, "gloss_width": 0.1,
               "background": (196.0, 196.0, 192.0), "jaws": (140.0, 140.0, 140.0), "platform": (150.0, 150.0, 150.0)},
    # bright aluminium jaws (lighter than the backdrop) over a black sensor platform touching the tube's tip
    "alu-jaws-black-platform": {"jaws": (236.0, 238.0, 240.0), "platform": (20.0, 20.0, 22.0),
                                "sensor": (60.0, 62.0, 66.0), "tube": (70.0, 66.0, 60.0),
                                "background": (178.0, 178.0, 174.0)},
    # strong vignetting and a light gradient across the frame
    "vignetting": {"vignetting": 0.8, "gradient": 0.3, "gradient_deg": 35.0, "lighting": 0.0},
    # a cluttered bench: cables and a screwdriver lying behind the tube (the empty-rig photo's case)
    "cluttered-bench": {"clutter": 3, "background": (186.0, 182.0, 172.0), "tube": (58.0, 58.0, 62.0),
                        "jaws": (120.0, 122.0, 126.0), "platform": (140.0, 140.0, 140.0)},
    # a green cutting mat under a yellow tube, a steel ruler in view
    "cutting-mat": {"texture": "cutting-mat", "background": (38.0, 108.0, 74.0), "texture_minor": (70.0, 140.0, 104.0),
                    "texture_major": (170.0, 215.0, 190.0), "tube": (232.0, 196.0, 40.0), "jaws": (90.0, 92.0, 96.0),
                    "platform": (120.0, 120.0, 124.0), "ruler": (200.0, 202.0, 205.0), "shading": 0.2},
}


def named_style(name: str, **overrides) -> RenderStyle:
    """The named bench look, with some fields overridden.

    Raises
    ------
    ValueError
        An unknown name (the message lists the known ones) or a bad field value.
    """
    if name not in STYLES:
        raise ValueError(f"unknown camera style {name!r}; known styles: {', '.join(STYLES)}")
    return replace(RenderStyle(**STYLES[name]), **overrides)
