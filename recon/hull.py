"""Voxel visual hulls by shape-from-silhouette (paper Sec. 5.1, "visual hull ... from 8 views").

Two backends carve the same :class:`Grid` from per-camera silhouettes:

``fast`` (:class:`Carver`, the default)
    The standard centre-projection hull. A voxel is tested in a view at the pixel that contains
    the projection of its centre (distortion included; pixel centres at integers, so the pixel
    is ``floor(u + 0.5), floor(v + 0.5)``). It *survives* when at most ``tolerance`` views see
    it as background.

    **Decision (voxels a view cannot see):** a voxel whose centre lies behind a camera
    (depth <= 0) or projects outside its image gets *no vote* from that view: it is not counted
    as background there. A subject partly outside one camera's field of view thus keeps its
    limbs; the price is that voxels outside every camera's view would survive, so the grid
    should lie inside the cameras' common field of view (the capture volume).

    Speed comes from tables built once per calibration and a conservative coarse-to-fine test
    that is *exactly* the brute-force centre hull:

    * every voxel centre is projected once per camera (``Camera.project_xyz``, the one
      projection, element-wise so that the chunked tables equal a one-shot projection bit for
      bit; :func:`voxel_pixels` is the same pixel rule for a point list); voxels are stored
      in block order (cells of 4^3 voxels inside blocks of 4^3 cells), each keeps its pixel as a
      compact uint16 offset from its cell's pixel rectangle (int32 if some cell spans more
      image rows than that can hold);
    * every cell and block keeps, per camera, the bounding rectangle of the pixels of all the
      voxel centres it contains;
    * per frame, a summed-area table of each padded mask gives the number of foreground pixels
      in a rectangle in four lookups. If it is 0, every voxel of the cell is background in that
      view; if it equals the rectangle's area, none is; otherwise the view is *mixed*. The masks
      are padded by a one-pixel foreground border onto which the pixels of unseen voxels are
      clamped, so "no vote" needs no special case and a rectangle that holds an unseen voxel
      can never read as all-background.
    * blocks with more than ``tolerance`` all-background views are empty, blocks whose
      all-background plus mixed views are at most ``tolerance`` are full; only the rest are
      refined (cells), and only in their mixed views; only the undecided cells' voxels are
      looked up one by one, again only in the mixed views.

``open3d`` (:func:`carve_open3d`)
    Open3D's own ``VoxelGrid.carve_silhouette``, one view after the other. Its hull differs:
    Open3D keeps a voxel in a view when *any of its 8 corners* projects to an image location
    where the bilinearly interpolated mask is > 0 (so a corner counts when any of the 4 pixels
    around it is set); it ignores lens distortion and does not test depth. It is a superset of
    the centre hull wherever the silhouettes are wider than a voxel's footprint (the usual case;
    checked in the tests), typically thicker by up to half a voxel all round. Two traps are
    handled here: Open3D reads masks only as float32 (a uint8 mask silently fails its
    type check and carves everything away), so masks are converted; and distorted cameras get
    their masks undistorted to the ideal pinhole first. Voxels projecting outside an image are
    kept (``keep_voxels_outside_image=True``), matching the "no vote" decision above. It has no
    tolerance: ``carve_silhouette`` removes a voxel as soon as one view rejects it and keeps no
    count of the views that did, so ``tolerance > 0`` is refused with a ValueError rather than
    ignored. Open3D projects with the full K, skew included, as ``Camera.project`` does.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy import ndimage

from hulltrack.recon.camera import Camera

__all__ = [
    "Carver",
    "Grid",
    "carve_open3d",
    "open3d_camera",
    "open3d_masks",
    "open3d_occupancy",
    "set_carver_threads",
    "surface_voxels",
    "to_open3d",
    "visual_hull",
    "volume_coverage",
    "voxel_pixels",
    "voxel_points",
]


# ---------------------------------------------------------------------------------------------
# Grid
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Grid:
    """A regular voxel grid, axis-aligned in world coordinates (metres).

    Attributes
    ----------
    origin : (3,) world position of the grid's minimum corner (the outer corner of voxel
        (0, 0, 0)); Open3D's ``VoxelGrid.origin`` convention.
    voxel : edge length of a voxel.
    shape : (nx, ny, nz) voxel counts. Voxel (i, j, k) has its centre at
        ``origin + (i + 0.5, j + 0.5, k + 0.5) * voxel``; occupancy arrays are indexed
        ``occ[i, j, k]``.
    """

    origin: np.ndarray
    voxel: float
    shape: tuple[int, int, int]

    def __post_init__(self) -> None:
        origin = np.asarray(self.origin, dtype=np.float64).reshape(3)
        shape = tuple(int(s) for s in np.asarray(self.shape).reshape(3))
        voxel = float(self.voxel)
        if not np.all(np.isfinite(origin)):
            raise ValueError(f"Grid: origin must be finite, got {origin}")
        if not (np.isfinite(voxel) and voxel > 0):
            raise ValueError(f"Grid: voxel size must be positive, got {self.voxel}")
        if min(shape) <= 0:
            raise ValueError(f"Grid: shape must be positive, got {shape}")
        object.__setattr__(self, "origin", origin)
        object.__setattr__(self, "voxel", voxel)
        object.__setattr__(self, "shape", shape)

    @classmethod
    def around(cls, bounds_min, bounds_max, voxel: float = 0.015) -> Grid:
        """The grid of ``voxel``-sized cells starting at ``bounds_min`` that covers the box.

        The shape is ``ceil((bounds_max - bounds_min) / voxel)`` per axis (a box side that is a
        whole number of voxels, up to rounding, is not given an extra voxel).
        """
        lo = np.asarray(bounds_min, dtype=np.float64).reshape(3)
        hi = np.asarray(bounds_max, dtype=np.float64).reshape(3)
        if np.any(hi <= lo):
            raise ValueError(f"Grid.around: bounds_max {hi} must exceed bounds_min {lo}")
        if not voxel > 0:
            raise ValueError(f"Grid.around: voxel size must be positive, got {voxel}")
        n = np.ceil((hi - lo) / voxel - 1e-9).astype(int)
        return cls(lo, voxel, tuple(np.maximum(n, 1)))

    @property
    def n_voxels(self) -> int:
        return int(np.prod(self.shape))

    @property
    def bounds_max(self) -> np.ndarray:
        """(3,) the grid's maximum corner."""
        return self.origin + np.asarray(self.shape) * self.voxel

    def axis_centers(self, axis: int, n: int | None = None) -> np.ndarray:
        """World coordinate of the voxel centres along one axis (``n`` may exceed the shape)."""
        n = self.shape[axis] if n is None else n
        return self.origin[axis] + (np.arange(n) + 0.5) * self.voxel

    def centers(self) -> np.ndarray:
        """(N, 3) world centres of all voxels, in C order of ``shape`` (x slowest)."""
        ax = [self.axis_centers(a) for a in range(3)]
        g = np.meshgrid(*ax, indexing="ij")
        return np.stack([c.ravel() for c in g], axis=1)


# ---------------------------------------------------------------------------------------------
# Projection of voxel centres
# ---------------------------------------------------------------------------------------------


def voxel_pixels(camera: Camera, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The pixel each point is tested at: ``(px, py, visible)``.

    ``px = floor(u + 0.5)``, ``py = floor(v + 0.5)`` (int64); ``visible`` is False for points
    behind the camera or outside the image (px, py then meaningless). This is the pixel rule of
    the centre-projection hull.
    """
    uv, z = camera.project(points)
    with np.errstate(invalid="ignore"):
        fx = np.floor(uv[:, 0] + 0.5)
        fy = np.floor(uv[:, 1] + 0.5)
        vis = (z > 0) & (fx >= 0) & (fx < camera.width) & (fy >= 0) & (fy < camera.height)
    px = np.where(vis, fx, 0).astype(np.int64)
    py = np.where(vis, fy, 0).astype(np.int64)
    return px, py, vis


def volume_coverage(camera: Camera, bounds_min, bounds_max, n: int = 9) -> tuple[float, float]:
    """How much of the box ``[bounds_min, bounds_max]`` one camera sees: ``(fraction, extent)``.

    ``fraction``: of an ``n^3`` lattice of points spanning the box (corners included), the
    share in front of the camera and inside its image (``voxel_pixels``); ``extent``: the
    larger side, in pixels, of the bounding rectangle of those seen points. A camera that sees
    the box with fraction 0 or an extent of a pixel or two carves nothing: its voxels are
    left to the other views (Sec. 2's hull is then silently the hull of fewer cameras).
    """
    axes = [np.linspace(a, b, n) for a, b in zip(np.ravel(bounds_min), np.ravel(bounds_max))]
    pts = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    px, py, vis = voxel_pixels(camera, pts)
    if not vis.any():
        return 0.0, 0.0
    extent = max(np.ptp(px[vis]), np.ptp(py[vis]))
    return float(vis.mean()), float(extent)


def _padded_pixels(cam: Camera, X, Y, Z) -> tuple[np.ndarray, np.ndarray]:
    """Pixel of each point in the mask padded by one pixel; unseen points land on the border."""
    u, v, z = cam.project_xyz(X, Y, Z)
    with np.errstate(invalid="ignore"):
        fx = np.floor(u + 0.5)
        fy = np.floor(v + 0.5)
    ok = (z > 0) & np.isfinite(fx) & np.isfinite(fy)
    # Clamping to [-1, W] x [-1, H] sends every out-of-image point onto the border ring (+1 for
    # the padding); points behind the camera go to the corner (0, 0), also border.
    qx = np.where(ok, np.clip(np.nan_to_num(fx), -1, cam.width) + 1, 0).astype(np.int32)
    qy = np.where(ok, np.clip(np.nan_to_num(fy), -1, cam.height) + 1, 0).astype(np.int32)
    return qx, qy


# ---------------------------------------------------------------------------------------------
# Masks
# ---------------------------------------------------------------------------------------------


def _mask_list(masks, cameras: Sequence[Camera]) -> list[np.ndarray]:
    """Masks in camera order, checked against each camera's image size."""
    names = [c.name for c in cameras]
    if isinstance(masks, Mapping):
        missing = [n for n in names if n not in masks]
        if missing:
            raise ValueError(f"carve: no silhouette for camera(s) {', '.join(missing)}")
        seq = [masks[n] for n in names]
    else:
        seq = list(masks)
        if len(seq) != len(cameras):
            raise ValueError(f"carve: {len(seq)} silhouettes for {len(cameras)} cameras")
    out = []
    for cam, m in zip(cameras, seq):
        m = np.asarray(m)
        if m.ndim == 3 and m.shape[2] == 1:
            m = m[:, :, 0]
        if m.shape != (cam.height, cam.width):
            raise ValueError(
                f"carve: silhouette of camera {cam.name!r} is {m.shape}, expected "
                f"({cam.height}, {cam.width})"
            )
        out.append(m)
    return out


# ---------------------------------------------------------------------------------------------
# The fast backend
# ---------------------------------------------------------------------------------------------


_POOLS: dict[int, ThreadPoolExecutor] = {}
_CARVER_THREADS = 2  # the default of Carver(workers=None); set_carver_threads changes it


def set_carver_threads(n: int) -> int:
    """Set the threads of every Carver built from now on in this process (``workers=None``);
    the count it replaces.

    A process that is one of several on the machine's cores (a batch worker,
    tools/batch/cluster.py) sets 1: the carver's threads would otherwise compete with the
    other processes for the same cores, and its results do not depend on the count.
    """
    global _CARVER_THREADS
    if int(n) < 1:
        raise ValueError(f"carver thread count must be >= 1, got {n}")
    before, _CARVER_THREADS = _CARVER_THREADS, int(n)
    return before


def _pool(n: int) -> ThreadPoolExecutor:
    if n not in _POOLS:
        _POOLS[n] = ThreadPoolExecutor(n, thread_name_prefix="carver")
    return _POOLS[n]


@dataclass
class _Level:
    """Per-camera pixel rectangles of the cells of one level (summed-area-table lookups)."""

    a: np.ndarray  # (V, N) int32: flat index of the rectangle's top-left in the integral buffer
    w: np.ndarray  # (V, N) rectangle width  (pixels)
    h: np.ndarray  # (V, N) rectangle height (pixels)

    @property
    def nbytes(self) -> int:
        return self.a.nbytes + self.w.nbytes + self.h.nbytes


@dataclass
class _Stats:
    """Work done by the last :meth:`Carver.carve` call (for benchmarks)."""

    blocks_undecided: int = 0
    cells_undecided: int = 0
    voxel_lookups: int = 0
    extra: dict = field(default_factory=dict)


class Carver:
    """Centre-projection visual hull with tables precomputed once per calibration and grid.

    Parameters
    ----------
    cameras : the calibrated cameras (their order is the order of list masks).
    grid : the voxel grid to carve.
    cell : edge, in voxels, of the cells whose voxels share one pixel rectangle (4).
    block : edge, in cells, of the top-level blocks (4, i.e. 16^3 voxels per block).
    workers : threads that project the voxels and load the masks and their summed-area
        tables (None: the process's setting, 2 unless ``set_carver_threads`` changed it).

    Notes
    -----
    The grid is padded internally to whole blocks; the padding voxels are real positions beyond
    the grid, carved like the others and cropped from the result. ``carve`` reuses per-frame
    buffers: one Carver must not be used from two threads at once.
    """

    def __init__(
        self,
        cameras: Sequence[Camera],
        grid: Grid,
        cell: int = 4,
        block: int = 4,
        workers: int | None = None,
    ) -> None:
        self.cameras = list(cameras)
        if not self.cameras:
            raise ValueError("Carver: no cameras")
        names = [c.name for c in self.cameras]
        if len(set(names)) != len(names):
            raise ValueError(f"Carver: duplicate camera names in {names}")
        if cell < 1 or block < 1:
            raise ValueError("Carver: cell and block must be >= 1")
        self.grid = grid
        self.cell, self.block = int(cell), int(block)
        self.workers = max(1, int(_CARVER_THREADS if workers is None else workers))
        self.stats = _Stats()
        self._build()

    # -- tables ---------------------------------------------------------------------------

    def _build(self) -> None:
        cams, g = self.cameras, self.grid
        V = len(cams)
        b1, b0 = self.cell, self.block
        E0 = b0 * b1
        m1, m0 = b1**3, b0**3
        n0 = tuple(-(-s // E0) for s in g.shape)
        P = tuple(n * E0 for n in n0)
        N0 = int(np.prod(n0))
        N1 = N0 * m0
        self._n0, self._P, self._N0, self._N1, self._m0, self._m1 = n0, P, N0, N1, m0, m1

        # Image buffers: masks padded by one pixel, and their integral images (one row and
        # column more).
        Ws = {c.width for c in cams}
        Hs = {c.height for c in cams}
        self._Wp, self._Hp = max(Ws) + 2, max(Hs) + 2
        self._Wi, self._Hi = self._Wp + 1, self._Hp + 1
        Wp, Wi, Hi = self._Wp, self._Wi, self._Hi
        HpWp, HiWi = self._Hp * Wp, Hi * Wi
        if V * HiWi >= 2**31:
            raise ValueError("Carver: too many / too large images for int32 tables")

        # Voxel order inside one block: cell-major, then voxel within the cell (C order).
        a, b, c, d, e, f = np.meshgrid(*(np.arange(b0),) * 3, *(np.arange(b1),) * 3, indexing="ij")
        lx = (a * b1 + d).ravel()
        ly = (b * b1 + e).ravel()
        lz = (c * b1 + f).ravel()
        i0, j0, k0 = (x.ravel() for x in np.meshgrid(*(np.arange(n) for n in n0), indexing="ij"))
        ax = [g.axis_centers(k, P[k]) for k in range(3)]

        # Output (padded C-order array) flat offsets.
        # (lx[:m1], ly[:m1], lz[:m1]) are the first cell's voxels: the offsets inside any cell.
        self._off1 = ((lx[:m1] * P[1] + ly[:m1]) * P[2] + lz[:m1]).astype(np.int32)
        self._off0 = ((lx * P[1] + ly) * P[2] + lz).astype(np.int32)
        org0 = ((i0 * E0 * P[1] + j0 * E0) * P[2] + k0 * E0).astype(np.int64)
        cell_org = (lx[::m1] * P[1] + ly[::m1]) * P[2] + lz[::m1]  # (m0,) cell origins in block
        self._out1 = (org0[:, None] + cell_org[None, :]).ravel().astype(np.int32)
        self._out0 = org0.astype(np.int32)

        wdt = np.int16 if Wp < 2**15 and self._Hp < 2**15 else np.int32
        a1 = np.empty((V, N1), np.int32)
        w1 = np.empty((V, N1), wdt)
        h1 = np.empty((V, N1), wdt)
        local = np.empty((V, N1 * m1), np.uint16)

        def project_chunk(v: int, X, Y, Z):
            qx, qy = _padded_pixels(cams[v], X, Y, Z)
            qx = qx.reshape(-1, m1)
            qy = qy.reshape(-1, m1)
            u0, u1 = qx.min(1), qx.max(1)
            v0, v1 = qy.min(1), qy.max(1)
            loc = (qy - v0[:, None]) * Wp + (qx - u0[:, None])
            return v * HiWi + v0 * Wi + u0, u1 - u0 + 1, v1 - v0 + 1, loc

        chunk = max(1, 2**18 // (m0 * m1))  # blocks per chunk (~262k voxels)
        for s in range(0, N0, chunk):
            sl = slice(s, min(N0, s + chunk))
            X = ax[0][(i0[sl, None] * E0 + lx[None, :]).ravel()]
            Y = ax[1][(j0[sl, None] * E0 + ly[None, :]).ravel()]
            Z = ax[2][(k0[sl, None] * E0 + lz[None, :]).ravel()]
            c1 = slice(sl.start * m0, sl.stop * m0)
            if self.workers > 1 and V > 1:  # numpy's element-wise loops drop the GIL
                parts = _pool(self.workers).map(
                    project_chunk, range(V), *([a] * V for a in (X, Y, Z))
                )
            else:
                parts = (project_chunk(v, X, Y, Z) for v in range(V))
            for v, (a, w, h, loc) in enumerate(parts):
                a1[v, c1], w1[v, c1], h1[v, c1] = a, w, h
                if local.dtype == np.uint16 and loc.max() >= 2**16:
                    local = local.astype(np.int32)  # a cell spans > 64 image rows somewhere
                local[v, c1.start * m1 : c1.stop * m1] = loc.ravel()
        self._L1 = _Level(a1, w1, h1)
        self._local = local.reshape(V * N1, m1)

        # Blocks: union of their cells' rectangles.
        loc1 = a1 - (np.arange(V, dtype=np.int32) * HiWi)[:, None]
        v0c = loc1 // Wi
        u0c = loc1 - v0c * Wi
        u1c = u0c + w1 - 1
        v1c = v0c + h1 - 1
        u0b = u0c.reshape(V, N0, m0).min(2)
        v0b = v0c.reshape(V, N0, m0).min(2)
        u1b = u1c.reshape(V, N0, m0).max(2)
        v1b = v1c.reshape(V, N0, m0).max(2)
        a0 = (np.arange(V)[:, None] * HiWi + v0b * Wi + u0b).astype(np.int32)
        self._L0 = _Level(a0, (u1b - u0b + 1).astype(np.int32), (v1b - v0b + 1).astype(np.int32))

        self._HpWp, self._HiWi = HpWp, HiWi
        self._fg = None  # per-frame buffers, allocated on first carve
        self._int = None

    @property
    def table_bytes(self) -> int:
        """Memory of the precomputed tables (bytes), per-frame image buffers excluded."""
        return (
            self._L0.nbytes
            + self._L1.nbytes
            + self._local.nbytes
            + self._out0.nbytes
            + self._out1.nbytes
            + self._off0.nbytes
            + self._off1.nbytes
        )

    # -- per frame ------------------------------------------------------------------------

    def _load_masks(self, masks) -> None:
        V = len(self.cameras)
        if self._fg is None:
            self._fg = np.ones((V, self._Hp, self._Wp), np.uint8)  # border = foreground
            self._int = np.empty((V, self._Hi, self._Wi), np.int32)
        seq = _mask_list(masks, self.cameras)

        def load(v: int) -> None:
            cam, m = self.cameras[v], seq[v]
            dst = self._fg[v, 1 : cam.height + 1, 1 : cam.width + 1]
            if m.dtype == np.bool_:
                np.copyto(dst, m.view(np.uint8))
            else:
                np.not_equal(m, 0, out=dst, casting="unsafe")
            cv2.integral(self._fg[v], sum=self._int[v], sdepth=cv2.CV_32S)

        if self.workers > 1 and V > 1:
            list(_pool(self.workers).map(load, range(V)))  # cv2 and numpy copies drop the GIL
        else:
            for v in range(V):
                load(v)

    def _rect_sums(self, a: np.ndarray, w: np.ndarray, h: np.ndarray) -> np.ndarray:
        I = self._int.reshape(-1)
        hw = h.astype(np.int32) * self._Wi
        w = w.astype(np.int32)
        return I[a + hw + w] - I[a + w] - I[a + hw] + I[a]

    def carve(self, masks, tolerance: int = 0) -> np.ndarray:
        """Carve one frame.

        Parameters
        ----------
        masks : silhouettes, a dict camera name -> (H, W) mask or a list in camera order;
            bool or any integer/float array (non-zero = foreground).
        tolerance : k; a voxel survives when at most k views see it as background (k = 0:
            the plain intersection of the visual cones).

        Returns
        -------
        occ : bool (nx, ny, nz), exactly the centre-projection hull described in the module
            docstring.
        """
        k = int(tolerance)
        if k < 0:
            raise ValueError(f"carve: tolerance must be >= 0, got {tolerance}")
        self._load_masks(masks)
        V, N1, m0, m1 = len(self.cameras), self._N1, self._m0, self._m1
        occ = np.zeros(self._P, dtype=bool)
        flat = occ.reshape(-1)

        # Blocks, in every view.
        L0 = self._L0
        S = self._rect_sums(L0.a, L0.w, L0.h)
        bg0 = S == 0
        mix0 = ~bg0 & (S != L0.w * L0.h)
        nbg0 = bg0.sum(0)
        nmix0 = mix0.sum(0)
        full0 = np.flatnonzero(nbg0 + nmix0 <= k)
        U0 = np.flatnonzero((nbg0 <= k) & (nbg0 + nmix0 > k))
        if full0.size:
            flat[(self._out0[full0][:, None] + self._off0[None, :]).ravel()] = True
        self.stats = _Stats(blocks_undecided=int(U0.size))
        if U0.size == 0:
            return self._crop(occ)

        # Cells of undecided blocks, only in the blocks' mixed views (the others are decided
        # for every cell inside: a cell's rectangle lies inside its block's). Pairs are made
        # view-major, so that consecutive lookups hit nearby rows of one integral image.
        sel = mix0[:, U0]  # (V, nU)
        vv, ii, jj = np.nonzero(np.broadcast_to(sel[:, :, None], (V, U0.size, m0)))
        child = ii * m0 + jj  # index into the list of children of undecided blocks
        cell = U0[ii] * m0 + jj
        fidx = vv * N1 + cell
        L1 = self._L1
        a1 = L1.a.reshape(-1)[fidx]
        w1 = L1.w.reshape(-1)[fidx]
        h1 = L1.h.reshape(-1)[fidx]
        S1 = self._rect_sums(a1, w1, h1)
        bg1 = S1 == 0
        mix1 = ~bg1 & (S1 != w1.astype(np.int32) * h1)
        nch = U0.size * m0
        nbg1 = np.repeat(nbg0[U0], m0) + np.bincount(child[bg1], minlength=nch)
        nmix1 = np.bincount(child[mix1], minlength=nch)
        children = (U0[:, None] * m0 + np.arange(m0)).ravel()
        full1 = children[nbg1 + nmix1 <= k]
        und1 = (nbg1 <= k) & (nbg1 + nmix1 > k)
        if full1.size:
            flat[(self._out1[full1][:, None] + self._off1[None, :]).ravel()] = True
        U1 = np.flatnonzero(und1)
        self.stats.cells_undecided = int(U1.size)
        if U1.size == 0:
            return self._crop(occ)

        # Voxels of undecided cells, only in the cells' mixed views.
        keep = mix1 & und1[child]
        pv, pc = vv[keep], cell[keep]
        rank = np.empty(nch, np.int64)
        rank[U1] = np.arange(U1.size)
        pr = rank[child[keep]]
        a_loc = a1[keep] - pv * self._HiWi
        r0 = a_loc // self._Wi
        base = pv * self._HpWp + r0 * self._Wp + (a_loc - r0 * self._Wi)
        idx = self._local[pv * N1 + pc].astype(np.int32)
        idx += base[:, None].astype(np.int32)
        rows, cols = np.nonzero(self._fg.reshape(-1)[idx] == 0)  # background lookups
        nbgv = np.bincount(pr[rows] * m1 + cols, minlength=U1.size * m1)
        nbgv += np.repeat(nbg1[U1], m1)
        out = (self._out1[children[U1]][:, None] + self._off1[None, :]).ravel()
        flat[out[nbgv <= k]] = True
        self.stats.voxel_lookups = int(idx.size)
        return self._crop(occ)

    def _crop(self, occ: np.ndarray) -> np.ndarray:
        nx, ny, nz = self.grid.shape
        if occ.shape == (nx, ny, nz):
            return occ
        return np.ascontiguousarray(occ[:nx, :ny, :nz])


def visual_hull(
    masks,
    cameras: Sequence[Camera],
    grid: Grid,
    backend: str = "fast",
    tolerance: int = 0,
    carver: Carver | None = None,
) -> np.ndarray:
    """One frame's hull with either backend (pass a ``carver`` to reuse its tables)."""
    if backend == "fast":
        if carver is None:
            carver = Carver(cameras, grid)
        return carver.carve(masks, tolerance)
    if backend == "open3d":
        return carve_open3d(masks, cameras, grid, tolerance)
    raise ValueError(f"visual_hull: unknown backend {backend!r} (fast | open3d)")


# ---------------------------------------------------------------------------------------------
# The open3d backend
# ---------------------------------------------------------------------------------------------


def open3d_camera(camera: Camera):
    """``o3d.camera.PinholeCameraParameters`` of a camera (distortion is not representable)."""
    import open3d as o3d

    p = o3d.camera.PinholeCameraParameters()
    p.intrinsic = o3d.camera.PinholeCameraIntrinsic(camera.width, camera.height, camera.K)
    E = np.eye(4)
    E[:3, :3] = camera.R
    E[:3, 3] = camera.t
    p.extrinsic = E
    return p


def open3d_masks(masks, cameras: Sequence[Camera]) -> list:
    """Silhouettes as the float32 ``o3d.geometry.Image`` masks ``carve_silhouette`` honours.

    A camera with lens distortion gets its mask undistorted (nearest neighbour) to the ideal
    pinhole of the same K, since Open3D projects without distortion.
    """
    import open3d as o3d

    out = []
    for cam, m in zip(cameras, _mask_list(masks, cameras)):
        f = (m != 0).astype(np.float32)
        if np.any(cam.dist != 0):
            mx, my = cv2.initUndistortRectifyMap(
                cam.K, cam.dist, None, cam.K, (cam.width, cam.height), cv2.CV_32FC1
            )
            f = cv2.remap(f, mx, my, cv2.INTER_NEAREST, borderValue=0)
        out.append(o3d.geometry.Image(np.ascontiguousarray(f)))
    return out


def carve_open3d(masks, cameras: Sequence[Camera], grid: Grid, tolerance: int = 0) -> np.ndarray:
    """Open3D's carver (``VoxelGrid.create_dense`` + ``carve_silhouette`` per view).

    See the module docstring for what this hull is (any-corner rule, no distortion, no depth
    test, voxels outside an image kept). ``tolerance`` must be 0: Open3D cannot tolerate a
    view (ValueError otherwise). Returns bool (nx, ny, nz).
    """
    import open3d as o3d

    if tolerance != 0:
        raise ValueError(
            f"carve_open3d: the open3d backend has no tolerance (got {tolerance}); "
            "use the 'fast' backend for tolerance > 0"
        )

    cameras = list(cameras)
    images = open3d_masks(masks, cameras)
    corners = grid.origin + np.array(list(np.ndindex(2, 2, 2))) * (grid.bounds_max - grid.origin)
    behind = [c.name for c in cameras if np.any(c.to_camera(corners)[:, 2] <= 0)]
    if behind:
        warnings.warn(
            f"carve_open3d: part of the grid lies behind camera(s) {', '.join(behind)}; Open3D "
            "does not test depth, so voxels there are judged by meaningless projections",
            stacklevel=2,
        )
    nx, ny, nz = grid.shape
    v = grid.voxel
    vg = o3d.geometry.VoxelGrid.create_dense(grid.origin, np.zeros(3), v, nx * v, ny * v, nz * v)
    for cam, img in zip(cameras, images):
        vg.carve_silhouette(img, open3d_camera(cam), keep_voxels_outside_image=True)
    return open3d_occupancy(vg, grid)


def open3d_occupancy(vg, grid: Grid) -> np.ndarray:
    """bool (nx, ny, nz) occupancy of an Open3D VoxelGrid laid on ``grid``."""
    occ = np.zeros(grid.shape, dtype=bool)
    voxels = vg.get_voxels()
    if voxels:
        idx = np.array([vx.grid_index for vx in voxels], dtype=np.int64).reshape(-1, 3)
        inside = np.all((idx >= 0) & (idx < np.asarray(grid.shape)), axis=1)
        occ[tuple(idx[inside].T)] = True
    return occ


# ---------------------------------------------------------------------------------------------
# Occupancy utilities
# ---------------------------------------------------------------------------------------------

_SIX = ndimage.generate_binary_structure(3, 1)


def surface_voxels(occ: np.ndarray) -> np.ndarray:
    """Occupied voxels with at least one empty 6-neighbour; outside the grid counts as empty."""
    occ = np.asarray(occ, dtype=bool)
    out = np.zeros_like(occ)
    nz = np.nonzero(occ.any(axis=(1, 2)))[0]
    if nz.size == 0:
        return out
    # Erode only the occupied bounding box (padded with empty voxels): same answer, far faster.
    lo = [nz[0], *(np.nonzero(occ.any(axis=ax))[0][0] for ax in ((0, 2), (0, 1)))]
    hi = [nz[-1], *(np.nonzero(occ.any(axis=ax))[0][-1] for ax in ((0, 2), (0, 1)))]
    sl = tuple(slice(a, b + 1) for a, b in zip(lo, hi))
    sub = np.pad(occ[sl], 1)
    inner = ndimage.binary_erosion(sub, structure=_SIX, border_value=0)[1:-1, 1:-1, 1:-1]
    out[sl] = occ[sl] & ~inner
    return out


def voxel_points(occ: np.ndarray, grid: Grid) -> np.ndarray:
    """(N, 3) world centres of the occupied voxels (C order of the grid)."""
    occ = np.asarray(occ, dtype=bool)
    if occ.shape != tuple(grid.shape):
        raise ValueError(f"voxel_points: occupancy {occ.shape} does not match grid {grid.shape}")
    idx = np.argwhere(occ)
    return grid.origin + (idx + 0.5) * grid.voxel


def to_open3d(occ: np.ndarray, grid: Grid, colors: np.ndarray | None = None):
    """An ``o3d.geometry.VoxelGrid`` (origin and voxel size of ``grid``) of the occupied voxels.

    ``colors``: optional (N, 3) RGB in [0, 1], one per occupied voxel in C order.
    """
    import open3d as o3d

    pts = voxel_points(occ, grid)
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    if colors is not None:
        colors = np.asarray(colors, dtype=np.float64).reshape(-1, 3)
        if len(colors) != len(pts):
            raise ValueError(f"to_open3d: {len(colors)} colours for {len(pts)} voxels")
        pcd.colors = o3d.utility.Vector3dVector(colors)
    return o3d.geometry.VoxelGrid.create_from_point_cloud_within_bounds(
        pcd, grid.voxel, grid.origin, grid.bounds_max
    )
