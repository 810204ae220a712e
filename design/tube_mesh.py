"""Triangle mesh of a straight solid rod (the outer surface of a tube before hollowing)."""

from __future__ import annotations

import numpy as np


def straight_rod_mesh(*, diameter_mm: float, length_mm: float, n_around: int = 96, step_mm: float = 1.0):
    """A closed, outward-oriented triangle mesh of a capped cylinder along +x, from x = 0 to ``length_mm``.

    Rings every ``step_mm`` along the axis (a hollowing thickness field is interpolated between vertices, so
    the side needs vertices along its length), capped by fans around a centre vertex.

    Parameters
    ----------
    diameter_mm, length_mm : float, mm
    n_around : int
        Vertices per ring.
    step_mm : float, mm
        Spacing of the rings.

    Returns
    -------
    trimesh.Trimesh
    """
    import trimesh

    n_along = max(2, int(np.ceil(length_mm / step_mm)) + 1)
    x = np.linspace(0.0, length_mm, n_along)
    a = np.linspace(0.0, 2 * np.pi, n_around, endpoint=False)
    r = diameter_mm / 2
    ring = np.column_stack([np.zeros(n_around), r * np.cos(a), r * np.sin(a)])
    verts = np.concatenate([ring + [xi, 0, 0] for xi in x] + [[[0.0, 0, 0], [length_mm, 0, 0]]])
    j = np.arange(n_around)
    jn = (j + 1) % n_around
    faces = []
    for i in range(n_along - 1):
        a0, b0 = i * n_around + j, (i + 1) * n_around + j
        a1, b1 = i * n_around + jn, (i + 1) * n_around + jn
        faces.append(np.column_stack([a0, b0, b1]))
        faces.append(np.column_stack([a0, b1, a1]))
    c0, c1 = len(verts) - 2, len(verts) - 1
    last = (n_along - 1) * n_around
    faces.append(np.column_stack([np.full(n_around, c0), j, jn]))
    faces.append(np.column_stack([np.full(n_around, c1), last + jn, last + j]))
    mesh = trimesh.Trimesh(verts, np.concatenate(faces), process=False)
    if mesh.volume < 0:  # keep outward normals whatever the ring winding came out as
        mesh.invert()
    return mesh
