"""Load and check meshes for hollowing: STL, OBJ, PLY, OFF, 3MF (trimesh), without silent merging.

A mesh is used only when it is closed (every edge in exactly two faces), consistently oriented with outward
normals, free of degenerate faces and of self-intersections (exact predicates, libigl).  Otherwise it is
refused with a :class:`MeshError` that says which check failed, how often and where (a few face ids), or,
when ``repair=True``, repaired and the repair reported.  STL stores every triangle with its own corners, so
its exactly coincident corners are joined (that is the format, not a repair) and the count is reported.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import trimesh

log = logging.getLogger(__name__)

FORMATS = (".stl", ".obj", ".ply", ".off", ".3mf")


class MeshError(ValueError):
    """The mesh cannot be used; ``problems`` maps each failed check to its details."""

    def __init__(self, message, problems=None):
        super().__init__(message)
        self.problems = problems or {}


def _merge_exact(mesh):
    """Join vertices with bit-identical coordinates; returns (mesh, number merged)."""
    V = np.asarray(mesh.vertices)
    uniq, inv = np.unique(V, axis=0, return_inverse=True)
    n = len(V) - len(uniq)
    if n == 0:
        return mesh, 0
    return trimesh.Trimesh(uniq, inv.reshape(-1)[mesh.faces], process=False), n


def inspect_mesh(mesh, *, max_ids=5) -> dict:
    """Every check on a mesh, as a dict of problem -> details (empty when the mesh is fine).

    Parameters
    ----------
    mesh : trimesh.Trimesh
    max_ids : int
        How many example face ids to list per problem.

    Returns
    -------
    dict

    Examples
    --------
    >>> import trimesh
    >>> inspect_mesh(trimesh.creation.box())
    {}
    >>> open_box = trimesh.Trimesh(trimesh.creation.box().vertices, trimesh.creation.box().faces[1:])
    >>> sorted(inspect_mesh(open_box))
    ['not_watertight']
    """
    import igl.predicates

    problems = {}
    F = np.asarray(mesh.faces, dtype=np.int64)
    V = np.asarray(mesh.vertices, dtype=float)
    if len(F) == 0 or len(V) == 0:
        return {"empty": {"count": 0, "message": "the file holds no triangles"}}
    if not np.all(np.isfinite(V)):
        bad = np.flatnonzero(~np.all(np.isfinite(V), axis=1))
        return {"non_finite_vertices": {"count": int(len(bad)), "vertex_ids": bad[:max_ids].tolist()}}
    scale = float(np.ptp(V, axis=0).max()) or 1.0
    area2 = np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1)
    repeated = (F[:, 0] == F[:, 1]) | (F[:, 1] == F[:, 2]) | (F[:, 0] == F[:, 2])
    degenerate = np.flatnonzero(repeated | (area2 <= 1e-14 * scale * scale))
    if len(degenerate):
        problems["degenerate_faces"] = {"count": int(len(degenerate)), "face_ids": degenerate[:max_ids].tolist()}
    # edges: each undirected edge must be used by exactly two faces, once in each direction
    directed = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    face_of = np.tile(np.arange(len(F)), 3)
    und = np.sort(directed, axis=1)
    _, inv, counts = np.unique(und, axis=0, return_inverse=True, return_counts=True)
    inv = inv.reshape(-1)
    bad_edge = counts[inv] != 2
    if bad_edge.any():
        faces_bad = np.unique(face_of[bad_edge])
        problems["not_watertight"] = {
            "boundary_edges": int((counts == 1).sum()), "non_manifold_edges": int((counts > 2).sum()),
            "face_ids": faces_bad[:max_ids].tolist()}
    _, dcounts = np.unique(directed, axis=0, return_counts=True)
    if (dcounts > 1).any():
        # the same directed edge twice: the two faces on it disagree about orientation
        dup = {tuple(e) for e in np.unique(directed, axis=0)[dcounts > 1][:1000]}
        faces_bad = np.unique([face_of[i] for i, e in enumerate(map(tuple, directed)) if e in dup][:1000])
        problems["inconsistent_orientation"] = {"edges": int((dcounts > 1).sum()),
                                                "face_ids": faces_bad[:max_ids].tolist()}
    if "not_watertight" not in problems and "inconsistent_orientation" not in problems:
        vol = float(trimesh.Trimesh(V, F, process=False).volume)
        if vol < 0:
            problems["inside_out"] = {"volume_mm3": vol, "message": "all normals point inward"}
    _, pairs, _ = igl.predicates.find_self_intersections(np.ascontiguousarray(V), np.ascontiguousarray(F))
    if len(pairs):
        problems["self_intersections"] = {"face_pairs": int(len(pairs)), "examples": pairs[:max_ids].tolist()}
    return problems


def _describe(problems) -> str:
    parts = []
    for name, info in problems.items():
        detail = ", ".join(f"{k} {v}" for k, v in info.items())
        parts.append(f"{name.replace('_', ' ')} ({detail})")
    return "; ".join(parts)


def repair_mesh(mesh, problems, *, max_rounds=30):
    """Repair what :func:`inspect_mesh` found; returns (mesh, list of what was done).

    Degenerate and duplicate faces are removed, near-coincident vertices merged, holes filled, winding
    made consistent and outward.  Self-intersecting faces (scan folds, touching toes) are relaxed apart:
    the vertices of intersecting faces and their neighbours are moved by local Laplacian smoothing, a few
    passes at a time, until the exact test finds none; the largest vertex move is reported.
    """
    done = []
    m = mesh.copy()
    if "degenerate_faces" in problems or "not_watertight" in problems:
        n0 = len(m.vertices)
        m.merge_vertices()
        if len(m.vertices) < n0:
            done.append(f"merged {n0 - len(m.vertices)} near-coincident vertices")
        f0 = len(m.faces)
        m.update_faces(m.nondegenerate_faces())
        m.update_faces(m.unique_faces())
        m.remove_unreferenced_vertices()
        if len(m.faces) < f0:
            done.append(f"removed {f0 - len(m.faces)} degenerate or duplicate faces")
        if not m.is_watertight:
            trimesh.repair.fill_holes(m)
            done.append("filled holes")
    if not m.is_winding_consistent:
        trimesh.repair.fix_winding(m)
        done.append("made the winding consistent")
    if m.is_watertight and m.volume < 0:
        m.invert()
        done.append("turned the normals outward")
    if "self_intersections" in problems:
        m, info = _relax_self_intersections(m, max_rounds=max_rounds)
        done.append(info)
    return m, done


def _relax_self_intersections(mesh, *, max_rounds):
    import igl
    import igl.predicates

    V = np.array(mesh.vertices, dtype=float)
    F = np.ascontiguousarray(mesh.faces, dtype=np.int64)
    V0 = V.copy()
    A = igl.adjacency_matrix(F).tocsr()
    deg = np.asarray(A.sum(axis=1)).ravel()
    first = None
    for rnd in range(max_rounds):
        _, pairs, _ = igl.predicates.find_self_intersections(np.ascontiguousarray(V), F)
        if first is None:
            first = len(pairs)
        if len(pairs) == 0:
            move = np.linalg.norm(V - V0, axis=1)
            out = trimesh.Trimesh(V, F, process=False)
            dv = 100.0 * (out.volume / mesh.volume - 1.0)
            return (out, f"relaxed {first} self-intersecting face pairs apart in {rnd} rounds of local smoothing "
                         f"({int((move > 0).sum())} vertices moved, the largest by {move.max():.4g} mesh units; "
                         f"volume {dv:+.2f} %)")
        sel = np.zeros(len(V), bool)
        sel[np.unique(F[np.unique(pairs)])] = True
        sel |= np.asarray(A[sel].sum(axis=0)).ravel() > 0  # and the one-ring around them
        for _ in range(3):
            avg = (A @ V) / deg[:, None]
            V[sel] = 0.5 * V[sel] + 0.5 * avg[sel]
    raise MeshError(f"could not relax {first} self-intersecting face pairs in {max_rounds} rounds; "
                    "repair the mesh in a mesh editor (for example a remesh or a boolean self-union)",
                    {"self_intersections": {"face_pairs": int(first)}})


def load_mesh(path, *, scale_to=None, repair=False):
    """Load a mesh file, check it, optionally repair it, and rescale it.

    Parameters
    ----------
    path : str or Path
        STL, OBJ, PLY, OFF or 3MF file.
    scale_to : float, optional
        Rescale uniformly so the longest bounding-box side is this many mm (about the origin).
    repair : bool
        Repair what the checks find (and report it) instead of refusing.

    Returns
    -------
    mesh : trimesh.Trimesh
    report : dict
        ``path``, ``faces``, ``vertices``, ``problems`` found, ``repairs`` done, ``scale`` factor,
        ``extents_mm``, ``volume_mm3``, and ``stl_corners_joined`` for STL.

    Raises
    ------
    MeshError
        The file cannot be read as a mesh, or it fails a check and ``repair`` is False (or repair failed).
    """
    path = Path(path)
    if not path.is_file():
        raise MeshError(f"{path}: no such file")
    suffix = path.suffix.lower()
    if suffix not in FORMATS:
        raise MeshError(f"{path}: unsupported format {suffix!r}; use one of {', '.join(FORMATS)}")
    try:
        loaded = trimesh.load(str(path), process=False, force="mesh")
    except Exception as exc:  # trimesh raises many types on malformed files
        raise MeshError(f"{path}: cannot read it as a {suffix[1:].upper()} mesh ({type(exc).__name__}: {exc})",
                        {"unreadable": {"error": str(exc)}}) from exc
    if not isinstance(loaded, trimesh.Trimesh) or len(getattr(loaded, "faces", [])) == 0:
        raise MeshError(f"{path}: holds no triangles (empty or not a {suffix[1:].upper()} mesh)",
                        {"empty": {"count": 0}})
    mesh = trimesh.Trimesh(np.asarray(loaded.vertices, float), np.asarray(loaded.faces, np.int64), process=False)
    report = {"path": str(path), "format": suffix[1:]}
    if suffix == ".stl":
        mesh, n = _merge_exact(mesh)
        report["stl_corners_joined"] = int(n)
    problems = inspect_mesh(mesh)
    report["problems"] = problems
    report["repairs"] = []
    if problems:
        if "empty" in problems or "non_finite_vertices" in problems or not repair:
            raise MeshError(f"{path}: refused: {_describe(problems)}"
                            + ("" if repair else "; pass --repair to repair it"), problems)
        mesh, done = repair_mesh(mesh, problems)
        report["repairs"] = done
        after = inspect_mesh(mesh)
        if after:
            raise MeshError(f"{path}: still bad after repair ({'; '.join(done)}): {_describe(after)}", after)
        log.warning("%s repaired: %s", path, "; ".join(done))
    scale = 1.0
    if scale_to is not None:
        if scale_to <= 0:
            raise MeshError(f"--scale-to must be > 0 mm, got {scale_to}")
        scale = float(scale_to) / float(mesh.extents.max())
        mesh = trimesh.Trimesh(mesh.vertices * scale, mesh.faces, process=False)
    report.update(scale=scale, vertices=int(len(mesh.vertices)), faces=int(len(mesh.faces)),
                  extents_mm=mesh.extents.tolist(), volume_mm3=float(mesh.volume))
    return mesh, report
