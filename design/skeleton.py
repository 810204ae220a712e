"""Curve skeleton of a generalized-cylinder model as an ordered graph of branches (paper section 5.1).

Method: PyGEL3D's multi-scale local separators (``MSLS_skeleton``) on the mesh's vertex graph, not the
paper's ROSA.  Why: ROSA needs per-point plane optimisation and a separate linking step that breaks at
junctions; MSLS gives a connected, centred tree directly (about 6 s on the 43k Armadillo here, under 1 s on
the 5k one), and the skeleton packages tried instead (skeletor's wavefront and TEASAR) gave off-centre or
broken trees on the same meshes.  MSLS leaves short spurs at bumps (ears, knuckles, scan noise); leaf
branches shorter than ``prune_ratio`` times the local radius at their junction are removed, repeatedly.

MSLS runs multi-threaded and is not bit-reproducible: branch lengths vary by a few per cent from run to
run (the branch structure has been stable in the tests).  ``skel.json`` is therefore the record a design
refers to: compute the skeleton once, then edit and reuse the file.

Each branch is then smoothed and sampled by arc length; every sample carries the plane normal (the unit
tangent) of its virtual cross-section.  ``skel.json`` holds the rest skeleton; a target file gives, per
branch, target positions of the same samples.
"""

from __future__ import annotations

import contextlib
import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

SCHEMA = "bendlab.skeleton/1"
TARGET_SCHEMA = "bendlab.skeleton-target/1"

#: Fewest samples on a branch: its tangents (the cross-section normals) come from central differences,
#: which need a point on each side of an inner sample.
MIN_BRANCH_SAMPLES = 3
#: Graph degree of a junction: a leaf chain is a spur candidate only when it hangs from a node where at
#: least this many chains meet (a chain's end of degree 2 is no junction, and pruning there would shorten
#: the limb itself).
_JUNCTION_DEGREE = 3


class SkeletonError(ValueError):
    """A skeleton or target file is unusable (message names the file, key and what to do)."""


@dataclass(frozen=True)
class Branch:
    """One branch of the skeleton.

    Attributes
    ----------
    points_mm : (N, 3) float, mm
        Samples along the branch, from ``start_node`` to ``end_node`` (a limb runs from its junction to
        its tip).
    normals : (N, 3) float
        Unit tangents = normals of the cross-section planes.
    start_node, end_node : int
        Graph node ids of the ends (junctions or tips); shared ids connect branches.
    terminal : bool
        True when one end is a tip (a limb, finger, tail or head).
    """

    points_mm: np.ndarray
    normals: np.ndarray
    start_node: int
    end_node: int
    terminal: bool

    @property
    def length_mm(self) -> float:
        return float(np.linalg.norm(np.diff(self.points_mm, axis=0), axis=1).sum())


@dataclass(frozen=True)
class Skeleton:
    """Ordered skeleton graph: branches sorted by length (longest first), node positions (mm)."""

    branches: tuple
    nodes_mm: np.ndarray

    def points(self):
        """All samples stacked: ((M, 3) points mm, (M, 3) normals, (M,) branch index, (M,) index in branch)."""
        pts = np.vstack([b.points_mm for b in self.branches])
        nrm = np.vstack([b.normals for b in self.branches])
        bi = np.concatenate([np.full(len(b.points_mm), i) for i, b in enumerate(self.branches)])
        si = np.concatenate([np.arange(len(b.points_mm)) for b in self.branches])
        return pts, nrm, bi, si

    def to_json_dict(self) -> dict:
        return {
            "schema": SCHEMA, "units": "mm",
            "nodes_mm": self.nodes_mm.tolist(),
            "branches": [{"start_node": b.start_node, "end_node": b.end_node, "terminal": b.terminal,
                          "length_mm": b.length_mm, "points_mm": b.points_mm.tolist(),
                          "normals": b.normals.tolist()} for b in self.branches],
        }


@contextlib.contextmanager
def _quiet_stdout():
    """PyGEL3D's C++ core prints progress on file descriptor 1; keep stdout clean for --json."""
    import sys

    sys.stdout.flush()
    saved = os.dup(1)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 1)
            yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)


def skeletonize(mesh, *, samples=60, prune_ratio=2.0, smooth_iterations=5) -> Skeleton:
    """Skeleton of a closed mesh, sampled into points with cross-section normals.

    Parameters
    ----------
    mesh : trimesh.Trimesh
        Closed, checked mesh (``design.meshio.load_mesh``), mm.
    samples : int
        Total number of sample points, shared among branches by length (at least ``MIN_BRANCH_SAMPLES``
        per branch).
    prune_ratio : float
        Leaf branches shorter than this times the local radius (distance from the junction to the
        surface) are spurs and removed.
    smooth_iterations : int
        Laplacian smoothing passes on each branch polyline (ends fixed) before sampling.

    Returns
    -------
    Skeleton
    """
    import igl
    from pygel3d import graph, hmesh

    V = np.asarray(mesh.vertices, dtype=float)
    F = np.asarray(mesh.faces, dtype=np.int64)
    with _quiet_stdout():
        hm = hmesh.Manifold.from_triangles(V, F)
        g = graph.MSLS_skeleton(graph.from_mesh(hm))
    nodes = list(g.nodes())
    pos = np.asarray(g.positions())[nodes].copy()
    index = {n: i for i, n in enumerate(nodes)}
    adj = [set() for _ in nodes]
    for n in nodes:
        for m in g.neighbors(n):
            if m in index and m != n:
                adj[index[n]].add(index[m])
                adj[index[m]].add(index[n])

    # local radius at every node: its distance to the surface
    radii = np.abs(igl.signed_distance(np.ascontiguousarray(pos), np.ascontiguousarray(V), np.ascontiguousarray(F),
                                       sign_type=igl.SIGNED_DISTANCE_TYPE_UNSIGNED)[0])

    # prune spurs, repeatedly: a removal can turn a junction into a chain node
    alive = np.ones(len(pos), bool)
    changed = True
    while changed:
        changed = False
        chains = _chains(adj, alive)
        for ch in chains:
            a, b = ch[0], ch[-1]
            da, db = len(adj[a]), len(adj[b])
            if not ((da == 1) ^ (db == 1)):
                continue  # prune only leaf branches hanging from a junction
            junction = b if da == 1 else a
            if len(adj[junction]) < _JUNCTION_DEGREE:
                continue
            length = np.linalg.norm(np.diff(pos[ch], axis=0), axis=1).sum()
            if length < prune_ratio * radii[junction]:
                for i in ch:
                    if i != junction:
                        alive[i] = False
                        for j in adj[i]:
                            adj[j].discard(i)
                        adj[i].clear()
                changed = True
                break
    chains = _chains(adj, alive)
    lengths = np.array([np.linalg.norm(np.diff(pos[c], axis=0), axis=1).sum() for c in chains])
    total = lengths.sum()
    branches = []
    for ci in np.argsort(-lengths):
        ch = chains[ci]
        if len(adj[ch[0]]) == 1 and len(adj[ch[-1]]) != 1:
            ch = ch[::-1]  # limbs run from the body (junction) to the tip
        p = _smooth(pos[ch], smooth_iterations)
        n = max(MIN_BRANCH_SAMPLES, int(round(samples * lengths[ci] / total)))
        pts = _resample(p, n)
        tan = np.gradient(pts, axis=0)
        tan /= np.linalg.norm(tan, axis=1, keepdims=True)
        terminal = len(adj[ch[0]]) == 1 or len(adj[ch[-1]]) == 1
        branches.append(Branch(points_mm=pts, normals=tan, start_node=int(ch[0]), end_node=int(ch[-1]),
                               terminal=bool(terminal)))
    return Skeleton(branches=tuple(branches), nodes_mm=pos)


def _chains(adj, alive):
    """Split a graph into maximal chains between nodes of degree != 2; a pure cycle is one closed chain."""
    deg = np.array([len(a) for a in adj])
    ends = {i for i in range(len(adj)) if alive[i] and deg[i] != 2}
    seen_edges = set()
    chains = []
    for s in sorted(ends):
        for nxt in sorted(adj[s]):
            if (s, nxt) in seen_edges:
                continue
            chains.append(_walk(adj, seen_edges, s, nxt, stop=lambda j: j in ends))
    # what is left are closed loops of degree-2 nodes (a ring-shaped part): one closed chain each
    for s in range(len(adj)):
        if not alive[s]:
            continue
        for nxt in sorted(adj[s]):
            if (s, nxt) in seen_edges:
                continue
            chains.append(_walk(adj, seen_edges, s, nxt, stop=lambda j, s=s: j == s))
    return chains


def _walk(adj, seen_edges, start, nxt, *, stop):
    """Follow unused edges from ``start`` through ``nxt`` until ``stop(node)`` or a dead end; marks the edges."""
    ch = [start, nxt]
    seen_edges.update({(start, nxt), (nxt, start)})
    while not stop(ch[-1]):
        cur = ch[-1]
        step = [j for j in adj[cur] if (cur, j) not in seen_edges]
        if not step:
            break
        seen_edges.update({(cur, step[0]), (step[0], cur)})
        ch.append(step[0])
    return ch


def _smooth(p, iterations):
    p = p.copy()
    for _ in range(iterations):
        if len(p) > 2:
            p[1:-1] = 0.5 * p[1:-1] + 0.25 * (p[:-2] + p[2:])
    return p


def _resample(p, n):
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
    u = np.linspace(0.0, s[-1], n)
    return np.stack([np.interp(u, s, p[:, k]) for k in range(3)], axis=1)


def save_skeleton(skel: Skeleton, path) -> None:
    """Write ``skel.json`` (schema ``bendlab.skeleton/1``, mm)."""
    Path(path).write_text(json.dumps(skel.to_json_dict(), indent=1))


def load_skeleton(path) -> Skeleton:
    """Read ``skel.json``; raises :class:`SkeletonError` naming what is wrong."""
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise SkeletonError(f"{path}: cannot read a skeleton JSON ({exc})") from exc
    return skeleton_from_dict(data, where=str(path), advice="; rewrite it with `bendlab skeleton`")


def skeleton_from_dict(data, *, where: str, advice: str = "") -> Skeleton:
    """A :class:`Skeleton` from its JSON dict (:meth:`Skeleton.to_json_dict`); raises :class:`SkeletonError`
    starting with ``where`` (a file, or the document holding it) and ending with ``advice``."""
    if not isinstance(data, dict) or data.get("schema") != SCHEMA:
        got = data.get("schema") if isinstance(data, dict) else type(data).__name__
        raise SkeletonError(f"{where}: schema must be {SCHEMA!r}, got {got!r}")
    try:
        branches = tuple(Branch(points_mm=np.asarray(b["points_mm"], float), normals=np.asarray(b["normals"], float),
                                start_node=int(b["start_node"]), end_node=int(b["end_node"]),
                                terminal=bool(b["terminal"])) for b in data["branches"])
        nodes = np.asarray(data["nodes_mm"], float)
    except (KeyError, TypeError, ValueError) as exc:
        raise SkeletonError(f"{where}: bad branch entry ({exc}){advice}") from exc
    for i, b in enumerate(branches):
        if b.points_mm.ndim != 2 or b.points_mm.shape[1] != 3 or b.normals.shape != b.points_mm.shape:
            raise SkeletonError(f"{where}: branches[{i}] points_mm and normals must both be (N, 3)")
    return Skeleton(branches=branches, nodes_mm=nodes)


def load_target(path, skel: Skeleton) -> list:
    """Target positions per branch from ``target.json``.

    The file is ``{"schema": "bendlab.skeleton-target/1", "branches": {"<index>": [[x, y, z], ...]}}``
    with, for each listed branch, either one target point per sample (same count and order as in
    ``skel.json``) or any polyline (a target curve), resampled by arc length onto the branch's samples.
    Branches not listed keep their rest shape.

    Returns
    -------
    list of (N_b, 3) float arrays, mm, one per branch of ``skel``.
    """
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise SkeletonError(f"{path}: cannot read a target JSON ({exc})") from exc
    if data.get("schema") != TARGET_SCHEMA:
        raise SkeletonError(f"{path}: schema must be {TARGET_SCHEMA!r}, got {data.get('schema')!r}")
    out = [b.points_mm.copy() for b in skel.branches]
    for key, pts in dict(data.get("branches", {})).items():
        try:
            i = int(key)
            pts = np.asarray(pts, float)
        except (TypeError, ValueError) as exc:
            raise SkeletonError(f"{path}: branches key {key!r} must be a branch index with (N, 3) points") from exc
        if not 0 <= i < len(out):
            raise SkeletonError(f"{path}: branch {i} does not exist (the skeleton has {len(out)} branches)")
        if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) < 2:
            raise SkeletonError(f"{path}: branches[{key}] must be at least two [x, y, z] points (mm)")
        out[i] = pts if len(pts) == len(out[i]) else _resample(pts, len(out[i]))
    return out
