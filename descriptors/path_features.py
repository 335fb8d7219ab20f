"""Features along a synthesized transition path (paper Sec. 5.2, Eq. 3-5).

The frames of a transition path have poses but no images. Their features come from the two
end frames a and b: each end's points (surface / body voxels in 3D, silhouette edge points in
the image) ride with the skeleton along the path, and the two ends are blended, the end
whose joint moved less weighing more. For corresponding points e_a, e_b and path frame i:

    J(i,q) = p(j(e_q), i) - p(j(e_q), q)                                      (Eq. 4)
    D(i,q) = p(e_q, q) + J(i,q)                                               (Eq. 5)
    p(e,i) = |J(i,b)| / (|J(i,a)| + |J(i,b)|) D(i,a)
           + |J(i,a)| / (|J(i,a)| + |J(i,b)|) D(i,b)                          (Eq. 3)

with j(e_q) the joint nearest to e_q in end frame q and p(., i) a position at frame i.

Decisions
---------
- Frames: the end points and their joints are in one world frame (3D: metres; 2D: pixels of the
  chosen camera), and ``joints_path`` (K, 17, D) is in that same frame (the caller interpolates
  the root and projects with ``Camera.project``). A path row equal to an end frame's joints
  reproduces that end frame exactly (as a set of points), whatever the options below.
- Skeleton: this module works on arrays and knows no skeleton. The bone pairs ``bones``
  ((parent, child) joint indices, a sequence of pairs or a (B, 2) array) are a required
  argument of every function that rides points on the skeleton; the pipeline passes
  ``hulltrack.motion.skeleton.BONES``.
- Riding (Eq. 4-5). ``ride="joint"`` is the paper verbatim: a point translates with its nearest
  joint. ``ride="bone"`` (the 3D default, an extension) moves a point rigidly with its nearest
  bone *segment*: the parent joint's translation plus the bone's swing rotation (the minimal
  rotation between its directions; twist cannot be read from joint positions; in 2D also the
  projected length ratio), and J(i,q) is the point's own displacement D(i,q) - e_q, which for
  a pure translation is the paper's J. A limb that swings keeps its shape instead of shearing
  into pieces that follow the two joints at its ends.
- Correspondence. ``match="nn"`` (the paper: the two sets overlaid with their centroids
  coincident) pairs every point of a with its nearest point of b and every point of b with its
  nearest point of a (``scipy.spatial.cKDTree``, both directions, duplicate pairs merged), so
  that every point of both ends takes part: at frame a the pairs give exactly the set a, at
  frame b exactly the set b. ``match="ride"`` (the 3D default) does the same after carrying
  b's points onto a's pose with the riding rule instead of the centroid overlay, so that a
  hand is matched with the hand, not with whatever lies at the same place relative to the
  centroid. ``match="joint"``: nearest neighbours within each nearest-joint group, relative to
  the joint. ``match="assignment"`` (2D default): one-to-one
  ``scipy.optimize.linear_sum_assignment`` after the centroid overlay; it keeps the N_s = 200
  edge points of a contour a bijection (a path frame's contexts are those of exactly N_s
  points) and is too costly for tens of thousands of voxels.
- 0/0 in Eq. 3 (the point has moved from neither end): the body-level weights are used
  instead, from the RMS displacement of all joints, |J(i,q)| -> rms_k |p(k,i) - p(k,q)|; if
  the whole skeleton is also identical at a, b and i, 1/2 each.
- 3D: all **body** voxels are interpolated (default), re-voxelized onto the hull's lattice, the
  one-voxel cracks that open where neighbouring voxels ride differently are sealed
  (``bridge_fill``: an empty cell between two occupied ones along an axis is filled; a
  morphological closing would also fill the body's own concavities), and the surface voxels of
  that solid (occupied voxels with an empty 6-neighbour) feed the volume descriptor, the centre
  line through the median of the solid's voxels. Interpolating only surface voxels
  (``mode="surface"``) is offered: cracks in a shell cannot be told from the inside, so the
  solid route is more robust. Measured (bench/interpolate.py, CMU 35 walk -> jog, normalized
  squared error of the descriptors of the synthesized frames against the carved hulls of the
  true poses): paper rules (joint ride, centroid nn) about 1.0 x the error of a linear blend
  of the end descriptors, bone ride + ride match + bridge fill about 0.5 x.
- Lattice: ``origin`` is the lattice corner (voxel centres at origin + (idx + 1/2) voxel); by
  default it is taken from the first end frame's points, assumed voxel centres.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy import ndimage
from scipy.optimize import linear_sum_assignment
from scipy.spatial import cKDTree

from hulltrack.descriptors.shape_context import N_POINTS, shape_contexts
from hulltrack.descriptors.volume import volume_descriptor

# defaults (see the module docstring and bench/interpolate.py for the measurements)
MATCH_3D, RIDE_3D, RIDE_2D = "ride", "bone", "joint"

_STRUCT6 = ndimage.generate_binary_structure(3, 1)


def _check(pts: np.ndarray, joints: np.ndarray, dim: int, what: str) -> tuple[np.ndarray, np.ndarray]:
    p = np.asarray(pts, dtype=np.float64)
    j = np.asarray(joints, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != dim or len(p) == 0:
        raise ValueError(f"interpolate: points of end frame {what} must be non-empty (N, {dim}), "
                         f"got {p.shape}")
    if j.ndim != 2 or j.shape[1] != dim:
        raise ValueError(f"interpolate: joints of end frame {what} must be (J, {dim}), got {j.shape}")
    if not (np.all(np.isfinite(p)) and np.all(np.isfinite(j))):
        raise ValueError(f"interpolate: non-finite points or joints in end frame {what}")
    return p, j


def bone_pairs(bones: Sequence[tuple[int, int]] | np.ndarray, n_joints: int) -> np.ndarray:
    """(B, 2) intp (parent, child) joint indices, checked against ``n_joints`` joints."""
    b = np.asarray(bones)
    if b.ndim != 2 or b.shape[1] != 2 or len(b) == 0 or not np.issubdtype(b.dtype, np.integer):
        raise ValueError(f"interpolate: bones must be a non-empty (B, 2) array of joint index "
                         f"pairs, got shape {b.shape} of {b.dtype}")
    if b.min() < 0 or b.max() >= n_joints:
        raise ValueError(f"interpolate: bones index joints beyond the {n_joints} given")
    return b.astype(np.intp)


def _snap(x: np.ndarray) -> np.ndarray:
    """Coordinates rounded to 1 nm: the discrete choices (nearest joint, bone, neighbour) made
    on them break the ties of lattice points the same way for a translated copy."""
    return np.round(x, 9)


def nearest_joint(pts: np.ndarray, joints: np.ndarray) -> np.ndarray:
    """(N,) index of the joint nearest to each point: j(e) of Sec. 5.2."""
    ref = joints[0]
    return cKDTree(_snap(joints - ref)).query(_snap(pts - ref))[1].astype(np.intp)


def nearest_bone(pts: np.ndarray, joints: np.ndarray,
                 bones: Sequence[tuple[int, int]] | np.ndarray) -> np.ndarray:
    """(N,) index into ``bones`` ((parent, child) pairs) of the bone segment nearest to each
    point."""
    b = bone_pairs(bones, len(joints))
    ref = joints[0]
    P = _snap(joints[b[:, 0]] - ref)
    C = _snap(joints[b[:, 1]] - ref)
    d = C - P
    ll = np.maximum((d * d).sum(-1), 1e-18)
    rel = _snap(pts - ref)[:, None, :] - P[None]
    t = np.clip((rel * d[None]).sum(-1) / ll, 0.0, 1.0)
    dist2 = ((rel - t[..., None] * d[None]) ** 2).sum(-1)
    return dist2.argmin(axis=1).astype(np.intp)


def _similarity_minus_identity(u: np.ndarray, w: np.ndarray) -> np.ndarray:
    """(B, D, D) s R - I for the similarity taking each bone vector u to w (D = 2 or 3).

    R is the minimal rotation between the directions (Rodrigues in 3D; no twist, which joint
    positions cannot tell), s the length ratio. Computed as a difference from the identity so
    that an unchanged bone gives exactly 0 (and its points exactly their own positions).
    """
    nu = np.linalg.norm(u, axis=-1)
    nw = np.linalg.norm(w, axis=-1)
    ok = (nu > 1e-12) & (nw > 1e-12)
    b, dim = u.shape
    out = np.zeros((b, dim, dim))
    if not ok.any():
        return out
    uu = u[ok] / nu[ok, None]
    ww = w[ok] / nw[ok, None]
    s = nw[ok] / nu[ok]
    eye = np.eye(dim)
    if dim == 2:
        ang = np.arctan2(ww[:, 1], ww[:, 0]) - np.arctan2(uu[:, 1], uu[:, 0])
        c, sn = np.cos(ang), np.sin(ang)
        rmi = np.stack([np.stack([c - 1.0, -sn], -1), np.stack([sn, c - 1.0], -1)], -2)
    else:
        v = np.cross(uu, ww)
        c = (uu * ww).sum(-1)
        K = np.zeros((len(v), 3, 3))
        K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -v[:, 2], v[:, 1], -v[:, 0]
        K[:, 1, 0], K[:, 2, 0], K[:, 2, 1] = v[:, 2], -v[:, 1], v[:, 0]
        flip = c < -1.0 + 1e-9
        denom = np.where(flip, 1.0, 1.0 + c)
        rmi = K + (K @ K) / denom[:, None, None]
        if flip.any():  # opposite directions: half a turn about an axis normal to u
            ax = np.cross(uu[flip], np.array([1.0, 0.0, 0.0]))
            weak = np.linalg.norm(ax, axis=-1) < 1e-6
            ax[weak] = np.cross(uu[flip][weak], np.array([0.0, 1.0, 0.0]))
            ax /= np.linalg.norm(ax, axis=-1, keepdims=True)
            rmi[flip] = 2.0 * ax[:, :, None] * ax[:, None, :] - 2.0 * eye
    out[ok] = s[:, None, None] * rmi + (s - 1.0)[:, None, None] * eye
    return out


class _Rider:
    """How the points of one end frame q follow the skeleton to another frame (Eq. 4-5).

    ``ride="joint"`` (the paper): a point translates with its nearest joint,
    D(i,q) - e_q = J(i,q) = p(j(e_q), i) - p(j(e_q), q).
    ``ride="bone"`` (extension): a point moves rigidly with its nearest bone segment (its
    parent joint's translation plus the bone's swing rotation, and in 2D its projected length
    ratio); J(i,q) is then the point's own displacement D(i,q) - e_q.
    """

    def __init__(self, pts: np.ndarray, joints_q: np.ndarray, ride: str,
                 bones: Sequence[tuple[int, int]] | np.ndarray):
        self.pts, self.joints_q, self.ride = pts, joints_q, ride
        if ride == "joint":
            self.k = nearest_joint(pts, joints_q)
        elif ride == "bone":
            b = bone_pairs(bones, len(joints_q))
            self.parent, self.child = b[:, 0], b[:, 1]
            self.bone = nearest_bone(pts, joints_q, b)
            self.rel = pts - joints_q[self.parent[self.bone]]
        else:
            raise ValueError(f"interpolate: unknown ride {ride!r} (joint, bone)")

    def displacement(self, joints_i: np.ndarray, sel: np.ndarray | None = None) -> np.ndarray:
        """(N, D) J(i,q) of the points (or of the points ``sel``) for target joints ``joints_i``."""
        sel = slice(None) if sel is None else sel
        if self.ride == "joint":
            return (joints_i - self.joints_q)[self.k[sel]]
        u = self.joints_q[self.child] - self.joints_q[self.parent]
        w = joints_i[self.child] - joints_i[self.parent]
        m = _similarity_minus_identity(u, w)
        b = self.bone[sel]
        shift = (joints_i - self.joints_q)[self.parent[b]]
        return shift + np.einsum("nij,nj->ni", m[b], self.rel[sel])


def correspondences(pts_a: np.ndarray, pts_b: np.ndarray, match: str = "nn",
                    joints_a: np.ndarray | None = None, joints_b: np.ndarray | None = None,
                    rider_b: _Rider | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Index pairs (ia, ib) of corresponding points of two end frames (Sec. 5.2).

    ``match`` is ``"nn"`` (the paper's overlay with centroids coincident, then nearest
    neighbours in both directions, union), ``"assignment"`` (centroid overlay, one-to-one,
    Hungarian), ``"joint"`` (nearest neighbours within each nearest-joint group, relative to
    the joint; needs the joints) or ``"ride"`` (b's points carried onto a's pose by
    ``rider_b``, then nearest neighbours both ways). See the module docstring.
    """
    if match == "ride":
        if rider_b is None or joints_a is None:
            raise ValueError("correspondences: match='ride' needs joints_a and rider_b")
        ref = joints_a[0]
        A = _snap(pts_a - ref)
        B = _snap(pts_b + rider_b.displacement(joints_a) - ref)
        return _nn_pairs(A, B, np.arange(len(A)), np.arange(len(B)))
    A = _snap(pts_a - pts_a.mean(axis=0))
    B = _snap(pts_b - pts_b.mean(axis=0))
    if match == "assignment":
        d2 = ((A[:, None, :] - B[None, :, :]) ** 2).sum(-1)
        return linear_sum_assignment(d2)
    if match == "nn":
        return _nn_pairs(A, B, np.arange(len(A)), np.arange(len(B)))
    if match == "joint":
        if joints_a is None or joints_b is None:
            raise ValueError("correspondences: match='joint' needs joints_a and joints_b")
        ja, jb = nearest_joint(pts_a, joints_a), nearest_joint(pts_b, joints_b)
        ra, rb = _snap(pts_a - joints_a[ja]), _snap(pts_b - joints_b[jb])
        ias, ibs, left_a, left_b = [], [], [], []
        for k in range(len(joints_a)):  # 17 groups; each group's matching is vectorized
            sa, sb = np.flatnonzero(ja == k), np.flatnonzero(jb == k)
            if len(sa) and len(sb):
                i, j = _nn_pairs(ra[sa], rb[sb], sa, sb)
                ias.append(i)
                ibs.append(j)
            else:
                left_a.append(sa)
                left_b.append(sb)
        la = np.concatenate(left_a) if left_a else np.zeros(0, np.intp)
        lb = np.concatenate(left_b) if left_b else np.zeros(0, np.intp)
        if len(la):
            ias.append(la)
            ibs.append(cKDTree(B).query(A[la])[1])
        if len(lb):
            ias.append(cKDTree(A).query(B[lb])[1])
            ibs.append(lb)
        return np.concatenate(ias).astype(np.intp), np.concatenate(ibs).astype(np.intp)
    raise ValueError(f"correspondences: unknown match {match!r} (nn, assignment, joint, ride)")


def _nn_pairs(A, B, ids_a, ids_b):
    """Union of a->b and b->a nearest-neighbour pairs, as global indices, duplicates merged."""
    nb = cKDTree(B).query(A)[1]
    na = cKDTree(A).query(B)[1]
    ia = np.concatenate([ids_a, ids_a[na]])
    ib = np.concatenate([ids_b[nb], ids_b])
    base = int(ids_b.max()) + 1
    code = np.unique(ia.astype(np.int64) * base + ib)
    return (code // base).astype(np.intp), (code % base).astype(np.intp)


def _interpolate(pts_a, joints_a, pts_b, joints_b, joints_path, dim, match, ride, bones):
    pa, ja_pos = _check(pts_a, joints_a, dim, "a")
    pb, jb_pos = _check(pts_b, joints_b, dim, "b")
    path = np.asarray(joints_path, dtype=np.float64)
    if path.ndim != 3 or path.shape[1:] != ja_pos.shape or jb_pos.shape != ja_pos.shape:
        raise ValueError(f"interpolate: joints_path must be (K, {len(ja_pos)}, {dim}) like the end "
                         f"frames' joints {ja_pos.shape} / {jb_pos.shape}, got {path.shape}")
    if not np.all(np.isfinite(path)):
        bad = np.unique(np.nonzero(~np.isfinite(path))[0])
        raise ValueError(f"interpolate: non-finite joints in path rows {bad.tolist()}")
    bones = bone_pairs(bones, len(ja_pos))
    rider_a = _Rider(pa, ja_pos, ride, bones)
    rider_b = _Rider(pb, jb_pos, ride, bones)
    ia, ib = correspondences(pa, pb, match, ja_pos, jb_pos, rider_b)
    ea, eb = pa[ia], pb[ib]
    # body-level weights for the 0/0 case of Eq. 3
    rms_a = np.sqrt(((path - ja_pos) ** 2).sum(-1).mean(-1))
    rms_b = np.sqrt(((path - jb_pos) ** 2).sum(-1).mean(-1))
    out = []
    for i in range(len(path)):  # K path frames; each frame vectorized over all pairs
        Jia = rider_a.displacement(path[i], ia)   # Eq. 4, q = a
        Jib = rider_b.displacement(path[i], ib)   # Eq. 4, q = b
        na = np.linalg.norm(Jia, axis=1)
        nb = np.linalg.norm(Jib, axis=1)
        s = na + nb
        tot = rms_a[i] + rms_b[i]
        fa = rms_b[i] / tot if tot > 0 else 0.5
        wa = np.full(len(s), fa)
        wb = np.full(len(s), 1.0 - fa)
        live = s > 0
        wa[live] = nb[live] / s[live]
        wb[live] = na[live] / s[live]
        # Eq. 5 inside Eq. 3
        out.append(wa[:, None] * (ea + Jia) + wb[:, None] * (eb + Jib))
    return out


def interpolate_points(pts_a: np.ndarray, joints_a: np.ndarray, pts_b: np.ndarray,
                       joints_b: np.ndarray, joints_path: np.ndarray, match: str = MATCH_3D,
                       ride: str = RIDE_3D, *, bones: Sequence[tuple[int, int]] | np.ndarray,
                       ) -> list[np.ndarray]:
    """Voxel-level interpolation along a path (Sec. 5.2, Eq. 3-5), in 3D.

    Parameters
    ----------
    pts_a, pts_b : (Na, 3), (Nb, 3) voxel centres of end frames a and b (world, metres).
    joints_a, joints_b : (17, 3) world joint positions of the end frames.
    joints_path : (K, 17, 3) world joint positions of the path frames (same world frame).
    match : correspondence rule (``correspondences``).
    ride : how a point follows the skeleton, ``"joint"`` (Eq. 5) or ``"bone"``.
    bones : (parent, child) joint index pairs of the skeleton (required; ``ride="bone"``
        rides on them, ``ride="joint"`` ignores them).

    Returns
    -------
    list of K (P, 3) arrays: the interpolated point of every corresponding pair (P pairs, the
    same for every frame; duplicates possible, ``revoxelize`` merges them).
    """
    return _interpolate(pts_a, joints_a, pts_b, joints_b, joints_path, 3, match, ride, bones)


def interpolate_points_2d(edge_a: np.ndarray, joints2d_a: np.ndarray, edge_b: np.ndarray,
                          joints2d_b: np.ndarray, joints2d_path: np.ndarray,
                          match: str = "assignment", ride: str = RIDE_2D, *,
                          bones: Sequence[tuple[int, int]] | np.ndarray) -> list[np.ndarray]:
    """Edge-point interpolation along a path in one camera's image (Sec. 5.2, Eq. 3-5).

    The same equations as ``interpolate_points`` with pixels: edge points (N, 2), joints
    projected into the image (17, 2) and (K, 17, 2), the skeleton's ``bones``. One-to-one
    matching by default.
    """
    return _interpolate(edge_a, joints2d_a, edge_b, joints2d_b, joints2d_path, 2, match, ride,
                        bones)


def _lattice(pts: np.ndarray, voxel: float, origin: np.ndarray | None) -> np.ndarray:
    if not voxel > 0:
        raise ValueError(f"revoxelize: voxel size must be positive, got {voxel}")
    if origin is None:
        return np.zeros(3)
    return np.asarray(origin, dtype=np.float64).reshape(3)


def revoxelize(pts: np.ndarray, voxel: float, origin: np.ndarray | None = None) -> np.ndarray:
    """(N, 3) unique voxel centres of the cells the points fall in.

    ``origin`` is the lattice corner (default 0): a point goes to the cell
    floor((p - origin) / voxel) and comes back as that cell's centre.
    """
    p = np.asarray(pts, dtype=np.float64).reshape(-1, 3)
    o = _lattice(p, voxel, origin)
    idx = np.unique(np.floor((p - o) / voxel).astype(np.int64), axis=0)
    return o + (idx + 0.5) * voxel


def lattice_origin(pts: np.ndarray, voxel: float) -> np.ndarray:
    """The lattice corner that makes ``pts`` (voxel centres) sit at cell centres."""
    p = np.asarray(pts, dtype=np.float64).reshape(-1, 3)
    return p[0] - 0.5 * voxel - voxel * np.round((p[0] - 0.5 * voxel) / voxel)


def bridge_fill(occ: np.ndarray, iterations: int = 1) -> np.ndarray:
    """Fill every empty cell whose two opposite 6-neighbours along some axis are occupied.

    This seals the one-voxel cracks that open inside a re-voxelized solid where neighbouring
    voxels ride with different bones, while leaving the concavities of the body (between the
    legs, under the arms) alone, which a morphological closing fills. ``occ`` must have an
    empty border (``np.roll`` wraps around).
    """
    m = np.asarray(occ, dtype=bool)
    for _ in range(int(iterations)):
        f = m.copy()
        for ax in range(3):
            f |= np.roll(m, 1, ax) & np.roll(m, -1, ax)
        m = f
    return m


def solid_surface(pts: np.ndarray, voxel: float, origin: np.ndarray | None = None,
                  fill: str = "bridge", iterations: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Re-voxelize interpolated body points as a solid; return (surface_pts, body_pts).

    The cells the points fall in, with cracks filled by ``iterations`` passes of ``fill``
    (``"bridge"``: ``bridge_fill``; ``"close"``: 6-connected morphological closing;
    ``"none"``), form the solid; its surface voxels are the occupied cells with at least one
    empty 6-neighbour (the grid is padded, so the bounding box never clips the surface).
    """
    if fill not in ("bridge", "close", "none"):
        raise ValueError(f"solid_surface: unknown fill {fill!r} (bridge, close, none)")
    p = np.asarray(pts, dtype=np.float64).reshape(-1, 3)
    o = _lattice(p, voxel, origin)
    if len(p) == 0:
        return np.zeros((0, 3)), np.zeros((0, 3))
    idx = np.floor((p - o) / voxel).astype(np.int64)
    pad = max(int(iterations), 0) + 1
    lo = idx.min(axis=0) - pad
    loc = idx - lo
    occ = np.zeros(tuple(loc.max(axis=0) + pad + 1), dtype=bool)
    occ[loc[:, 0], loc[:, 1], loc[:, 2]] = True
    if iterations > 0 and fill == "close":
        occ = ndimage.binary_closing(occ, _STRUCT6, iterations=int(iterations))
    elif iterations > 0 and fill == "bridge":
        occ = bridge_fill(occ, iterations)
    surf = occ & ~ndimage.binary_erosion(occ, _STRUCT6, border_value=0)
    centre = lambda m: o + (np.argwhere(m) + lo + 0.5) * voxel
    return centre(surf), centre(occ)


def path_volume_descriptors(pts_a: np.ndarray, joints_a: np.ndarray, pts_b: np.ndarray,
                            joints_b: np.ndarray, joints_path: np.ndarray, voxel: float,
                            origin: np.ndarray | None = None, mode: str = "body",
                            fill: str = "bridge", iterations: int = 1, match: str = MATCH_3D,
                            ride: str = RIDE_3D, body_a: np.ndarray | None = None,
                            body_b: np.ndarray | None = None,
                            surfaces_out: list | None = None, *,
                            bones: Sequence[tuple[int, int]] | np.ndarray,
                            **descriptor_kwargs) -> np.ndarray:
    """(K, 1152) volume descriptors of the path frames by voxel-level interpolation (Sec. 5.2).

    Parameters
    ----------
    pts_a, pts_b : voxel centres of the end frames: all body voxels (``mode="body"``, the
        default) or surface voxels (``mode="surface"``).
    joints_a, joints_b, joints_path : as in ``interpolate_points``.
    voxel : the hulls' voxel size (metres).
    origin : lattice corner; default: the lattice of ``pts_a``.
    fill, iterations : crack filling of the re-voxelized solid (``solid_surface``;
        ``mode="body"``).
    match, ride : correspondence and riding rules (``interpolate_points``).
    bones : (parent, child) joint index pairs of the skeleton (required; ``interpolate_points``).
    body_a, body_b : in ``mode="surface"``, the end frames' body voxels, interpolated too for
        the centre line (else the interpolated surface stands in).
    surfaces_out : list, optional
        When given (``mode="body"``), the re-voxelized surface points of every row are
        appended to it (for logging the interpolated voxels).
    **descriptor_kwargs : passed to ``volume_descriptor``.
    """
    o = lattice_origin(pts_a, voxel) if origin is None else origin
    if mode == "body":
        rows = []
        for q in interpolate_points(pts_a, joints_a, pts_b, joints_b, joints_path, match, ride,
                                    bones=bones):
            surf, body = solid_surface(q, voxel, o, fill, iterations)
            rows.append(volume_descriptor(surf, body, **descriptor_kwargs))
            if surfaces_out is not None:
                surfaces_out.append(surf)
        return np.vstack(rows)
    if mode == "surface":
        surfs = interpolate_points(pts_a, joints_a, pts_b, joints_b, joints_path, match, ride,
                                   bones=bones)
        if body_a is not None and body_b is not None:
            bodies = interpolate_points(body_a, joints_a, body_b, joints_b, joints_path, match,
                                        ride, bones=bones)
        else:
            bodies = surfs
        return np.vstack([volume_descriptor(revoxelize(s, voxel, o), revoxelize(b, voxel, o),
                                            **descriptor_kwargs) for s, b in zip(surfs, bodies)])
    raise ValueError(f"path_volume_descriptors: unknown mode {mode!r} (body, surface)")


def path_shape_context_features(edge_a: np.ndarray, joints2d_a: np.ndarray, edge_b: np.ndarray,
                                joints2d_b: np.ndarray, joints2d_path: np.ndarray, codebook,
                                n: int = N_POINTS, match: str = "assignment",
                                ride: str = RIDE_2D, *,
                                bones: Sequence[tuple[int, int]] | np.ndarray) -> np.ndarray:
    """(K, k) bag-of-features of the path frames by edge-point interpolation (Sec. 5.2).

    The interpolated edge points of each frame (``interpolate_points_2d``; with equal-size
    contours and one-to-one matching exactly n of them) give the frame's shape contexts, voted
    on ``codebook``. With more than n pairs, n of them evenly spaced along the order of a's
    points are kept, so that the contexts count like those of a real frame. ``bones``: the
    skeleton's (parent, child) joint index pairs (required; ``interpolate_points``).
    """
    frames = interpolate_points_2d(edge_a, joints2d_a, edge_b, joints2d_b, joints2d_path, match,
                                   ride, bones=bones)
    rows = []
    for q in frames:
        if len(q) > n:
            q = q[np.linspace(0, len(q) - 1, n).round().astype(np.intp)]
        ctx = shape_contexts(q, codebook.n_orient, codebook.n_radius, codebook.r_inner,
                             codebook.r_outer)
        rows.append(codebook.feature(ctx))
    return np.vstack(rows)
