"""Point location: drop ``[x, y]`` points vertically onto a terrain mesh.

A uniform bucket grid over the faces' xy bounding boxes answers which face
holds each point; barycentric coordinates give its height.  Building is one
counting pass over the faces (numba); querying is vectorised.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numba import njit
from numpy.typing import NDArray

__all__ = ["FaceLocator", "Located"]

_OUTSIDE = -1
_FACES_PER_CELL = 8.0  # faces per cell of the bucket grid, about
_CHUNK = 32768  # points located at once (bounded temporaries: ~30 candidates a point)


@dataclass(frozen=True)
class Located:
    """Points dropped onto the surface.

    Attributes
    ----------
    face : (K,) int64, face holding each point (a passable one when the point is
        on a rim shared with an impassable face); -1 when outside the map
    passable : (K,) bool, whether that face is passable
    bary : (K, 3) float64, barycentric coordinates in ``face``
    xyz : (K, 3) float64, the surface point (nan where outside)
    """

    face: NDArray[np.int64]
    passable: NDArray[np.bool_]
    bary: NDArray[np.float64]
    xyz: NDArray[np.float64]


class FaceLocator:
    """Bucket grid over the faces of a mesh, in the xy plane.

    Parameters
    ----------
    vertices : (N, 3) float64
    faces : (M, 3) int64
    passable : (M,) bool
    tol : float
        Relative tolerance (to the map's extent) for points on a rim.
    """

    def __init__(self, vertices: NDArray[np.float64], faces: NDArray[np.int64],
                 passable: NDArray[np.bool_], tol: float = 1e-9) -> None:
        self.vertices = vertices
        self.faces = faces
        self.passable = passable
        xy = np.ascontiguousarray(vertices[:, :2])
        tri = (xy[faces[:, 0]], xy[faces[:, 1]], xy[faces[:, 2]])  # 3 x (M, 2)
        lo = np.minimum(np.minimum(tri[0], tri[1]), tri[2])
        hi = np.maximum(np.maximum(tri[0], tri[1]), tri[2])
        del tri
        self._lo = lo.min(axis=0)
        span = np.maximum(hi.max(axis=0) - self._lo, 1e-300)
        self._eps = tol * float(span.max())
        # about _FACES_PER_CELL faces a cell: on a grid a cell is 2 x 2 grid cells, and a
        # face (its box widened by the rim tolerance) lies in 2-3 cells, not in the 9 of
        # cells as small as the grid's
        cells_per_axis = np.clip(np.sqrt(len(faces) / _FACES_PER_CELL) * span / span.max(),
                                 1, 4096)
        self._shape = np.maximum(cells_per_axis.astype(np.int64), 1)
        self._cell = span / self._shape
        i0 = self._cell_index(lo - self._eps)
        i1 = self._cell_index(hi + self._eps)
        del lo, hi
        ptr, cell_faces = _buckets(i0, i1, int(self._shape[0]), int(self._shape.prod()))
        self._cell_ptr = ptr
        # face indices as int32 below 2**31 faces: half the memory of the largest array
        self._cell_faces = cell_faces.astype(np.int32) if len(faces) < 2**31 else cell_faces

    _STATE = ("_lo", "_eps", "_shape", "_cell", "_cell_faces", "_cell_ptr")

    def arrays(self) -> dict[str, NDArray[Any]]:
        """The prepared state, to store and give back to :meth:`from_arrays`."""
        return {name: np.asarray(getattr(self, name)) for name in self._STATE}

    @classmethod
    def from_arrays(cls, vertices: NDArray[np.float64], faces: NDArray[np.int64],
                    passable: NDArray[np.bool_], arrays: dict[str, NDArray[Any]]
                    ) -> FaceLocator:
        """A locator from :meth:`arrays` of the same mesh (no bucket grid is rebuilt).

        Raises KeyError or ValueError when ``arrays`` do not fit the mesh.
        """
        self = cls.__new__(cls)
        self.vertices, self.faces, self.passable = vertices, faces, passable
        for name in cls._STATE:
            setattr(self, name, arrays[name])
        self._eps = float(self._eps)
        m = len(faces)
        if (self._cell_ptr.shape != (int(np.prod(self._shape)) + 1,) or
                self._cell_faces.dtype.kind != "i" or
                (len(self._cell_faces) and int(self._cell_faces.max()) >= m)):
            raise ValueError("the prepared locator does not fit the mesh")
        return self

    @property
    def nbytes(self) -> int:
        return int(self._cell_faces.nbytes + self._cell_ptr.nbytes)

    def _cell_index(self, xy: NDArray[np.float64]) -> NDArray[np.int64]:
        idx = np.floor((xy - self._lo) / self._cell).astype(np.int64)
        return np.clip(idx, 0, self._shape - 1)

    def locate(self, xy: NDArray[np.float64]) -> Located:
        """Find the face under each point.

        Parameters
        ----------
        xy : (K, 2) float64

        Returns
        -------
        Located
        """
        if len(xy) <= _CHUNK:
            return self._locate(xy)
        parts = [self._locate(xy[c:c + _CHUNK]) for c in range(0, len(xy), _CHUNK)]
        return Located(face=np.concatenate([p.face for p in parts]),
                       passable=np.concatenate([p.passable for p in parts]),
                       bary=np.concatenate([p.bary for p in parts]),
                       xyz=np.concatenate([p.xyz for p in parts]))

    def _locate(self, xy: NDArray[np.float64]) -> Located:
        """:meth:`locate` of at most ``_CHUNK`` points."""
        k = len(xy)
        face = np.full(k, _OUTSIDE, dtype=np.int64)
        bary = np.full((k, 3), np.nan)
        if k == 0:
            return Located(face, np.zeros(0, bool), bary, np.zeros((0, 3)))
        cidx = self._cell_index(xy)
        cell = cidx[:, 1] * self._shape[0] + cidx[:, 0]
        inside_box = np.all((xy >= self._lo - self._eps) &
                            (xy <= self._lo + self._cell * self._shape + self._eps), axis=1)
        start = self._cell_ptr[cell]
        counts = np.where(inside_box, self._cell_ptr[cell + 1] - start, 0)
        qi = np.repeat(np.arange(k), counts)
        local = np.arange(len(qi)) - np.repeat(np.cumsum(counts) - counts, counts)
        cand = self._cell_faces[np.repeat(start, counts) + local].astype(np.int64)
        # each candidate's affine map xy -> barycentric (u, v), from its corners (a few
        # dozen candidates a point: cheaper to compute than to keep for every face)
        corner = self.vertices[self.faces[cand], :2]  # (C, 3, 2)
        a = corner[:, 0]
        e1 = corner[:, 1] - a
        e2 = corner[:, 2] - a
        det = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
        det = np.where(np.abs(det) > 0, det, np.nan)
        d = xy[qi] - a
        u = (d[:, 0] * e2[:, 1] - d[:, 1] * e2[:, 0]) / det
        v = (e1[:, 0] * d[:, 1] - e1[:, 1] * d[:, 0]) / det
        w = 1.0 - u - v
        slack = np.minimum(np.minimum(u, v), w)
        tol = self._eps * np.sqrt(np.abs(det)) / np.maximum(np.abs(det), 1e-300) * 4.0
        hit = slack >= -tol
        qi, cand, u, v, w, slack = qi[hit], cand[hit], u[hit], v[hit], w[hit], slack[hit]
        # best candidate per point: passable first, then the most interior
        score = np.where(self.passable[cand], 1.0, 0.0) * 4.0 + np.clip(slack, -1.0, 1.0)
        order = np.lexsort((-score, qi))
        qi, cand, u, v, w = qi[order], cand[order], u[order], v[order], w[order]
        first = np.ones(len(qi), dtype=bool)
        first[1:] = qi[1:] != qi[:-1]
        sel = np.flatnonzero(first)
        face[qi[sel]] = cand[sel]
        b = np.clip(np.column_stack([w[sel], u[sel], v[sel]]), 0.0, None)
        b /= b.sum(axis=1, keepdims=True)
        bary[qi[sel]] = b
        found = face >= 0
        xyz = np.full((k, 3), np.nan)
        corners = self.vertices[self.faces[face[found]]]  # (F, 3, 3)
        xyz[found] = np.einsum("fk,fkd->fd", bary[found], corners)
        passable = np.zeros(k, dtype=bool)
        passable[found] = self.passable[face[found]]
        return Located(face=face, passable=passable, bary=bary, xyz=xyz)


@njit(cache=True, nogil=True)
def _buckets(i0: NDArray[np.int64], i1: NDArray[np.int64], width: int, n_cells: int
             ) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """CSR of the faces whose cell range ``i0..i1`` (inclusive, (M, 2) cell x, y)
    covers each cell of a grid ``width`` cells wide, in face order (a counting sort:
    the stable argsort it replaces cost 2 s at 2M faces)."""
    m = i0.shape[0]
    ptr = np.zeros(n_cells + 1, dtype=np.int64)
    for f in range(m):
        for cy in range(i0[f, 1], i1[f, 1] + 1):
            for cx in range(i0[f, 0], i1[f, 0] + 1):
                ptr[cy * width + cx + 1] += 1
    for c in range(n_cells):
        ptr[c + 1] += ptr[c]
    fill = ptr[:-1].copy()
    out = np.empty(ptr[n_cells], dtype=np.int64)
    for f in range(m):
        for cy in range(i0[f, 1], i1[f, 1] + 1):
            for cx in range(i0[f, 0], i1[f, 0] + 1):
                c = cy * width + cx
                out[fill[c]] = f
                fill[c] += 1
    return ptr, out
