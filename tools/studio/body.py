"""A subject's body for the synthetic studio: tapered capsules on the canonical skeleton.

Every bone of ``motion.skeleton.BONES`` carries a tapered (and, for the torso, elliptical)
capsule; the head, hands and feet carry their own small volumes. The radii are sized from the
skeleton itself (its height, hip and shoulder widths and each bone's length), so every subject
has its own body; ``BodyShape`` scales the girth.

Skinning is rigid: each part hangs on one joint frame. A part built in the rest pose between
joint p and its child c, attached to p's global frame, lands exactly on the posed bone, because
forward kinematics places c at ``pos[p] + G[p] @ offset[c]``. The meshes of neighbouring parts
overlap at the joints (a union for ray casting, not a watertight surface).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from hulltrack.motion.skeleton import (
    JOINT_INDEX,
    POSE_DIM,
    Skeleton,
    forward_kinematics,
    global_rotations,
)

# nominal ankle-to-head height (m) of the proportions below; radii scale with height / this
_NOMINAL_HEIGHT = 1.60

# clothing / skin albedos (linear RGB, 0..1)
DEFAULT_COLORS: dict[str, tuple[float, float, float]] = {
    "shirt": (0.62, 0.10, 0.08),    # red short-sleeved shirt
    "trousers": (0.08, 0.13, 0.32),  # denim
    "skin": (0.78, 0.52, 0.38),
    "shoes": (0.14, 0.08, 0.05),
    "hair": (0.16, 0.10, 0.06),
}


@dataclass(frozen=True)
class BodyShape:
    """Girth parameters of the body (multipliers of the skeleton-derived radii).

    Attributes
    ----------
    girth : overall radius scale
    torso_girth : extra scale of the pelvis, abdomen, chest
    limb_girth : extra scale of arms and legs
    colors : albedo per material ("shirt", "trousers", "skin", "shoes", "hair")
    """

    girth: float = 1.0
    torso_girth: float = 1.0
    limb_girth: float = 1.0
    colors: dict[str, tuple[float, float, float]] = field(default_factory=lambda: dict(DEFAULT_COLORS))

    def __post_init__(self) -> None:
        for name in ("girth", "torso_girth", "limb_girth"):
            v = getattr(self, name)
            if not (np.isfinite(v) and 0.2 <= v <= 5.0):
                raise ValueError(f"BodyShape.{name} must lie in [0.2, 5], got {v}")
        missing = set(DEFAULT_COLORS) - set(self.colors)
        if missing:
            raise ValueError(f"BodyShape.colors lacks {sorted(missing)}")


@dataclass(frozen=True)
class Part:
    """One rigid body part: a mesh slice hanging on one joint frame."""

    name: str
    joint: int          # the joint whose global frame carries the part
    material: str       # key of BodyShape.colors
    vertices: slice     # rows of BodyModel.rest_vertices
    triangles: slice    # rows of BodyModel.triangles


def _capsule(a: np.ndarray, b: np.ndarray, r0: float, r1: float, *, side: np.ndarray | None = None,
             ex: float = 1.0, ey: float = 1.0, cap0: float | None = None,
             cap1: float | None = None, rings: int = 5, segments: int = 20,
             body_rings: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """Tapered capsule from a to b (surface of revolution, elliptical cross-section).

    Radius r0 at a and r1 at b; the cross-section is scaled by ex along ``side`` x axis and ey
    along the third axis; the end caps extend ``cap0`` / ``cap1`` beyond the ends (default the
    radius). Returns (V, 3) vertices and (F, 3) triangles, outward oriented.
    """
    a, b = np.asarray(a, float), np.asarray(b, float)
    axis = b - a
    length = float(np.linalg.norm(axis))
    z = axis / length if length > 1e-9 else np.array([0.0, 0.0, 1.0])
    ref = np.array([1.0, 0.0, 0.0]) if side is None else np.asarray(side, float)
    if abs(ref @ z) > 0.95:
        ref = np.array([0.0, 1.0, 0.0]) if abs(z[1]) < 0.9 else np.array([0.0, 0.0, 1.0])
    x = ref - (ref @ z) * z
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    cap0 = r0 if cap0 is None else cap0
    cap1 = r1 if cap1 is None else cap1
    # profile (height along the axis, radius): south pole, lower cap, body, upper cap, north pole
    phi = np.linspace(0.0, np.pi / 2, rings + 1)[1:]
    prof = [(-cap0 * np.cos(p), r0 * np.sin(p)) for p in phi]
    for s in np.linspace(0.0, 1.0, body_rings + 2)[1:-1]:
        prof.append((s * length, (1 - s) * r0 + s * r1))
    prof += [(length + cap1 * np.sin(p), r1 * np.cos(p)) for p in phi[::-1][1:]]
    prof = np.array(prof)
    th = np.linspace(0.0, 2 * np.pi, segments, endpoint=False)
    ring = np.stack([np.cos(th) * ex, np.sin(th) * ey], axis=1)  # (S, 2)
    local = np.concatenate([
        [[0.0, 0.0, -cap0]],
        np.column_stack([
            (prof[:, 1:2] * ring[None, :, 0]).ravel(),
            (prof[:, 1:2] * ring[None, :, 1]).ravel(),
            np.repeat(prof[:, 0], segments),
        ]),
        [[0.0, 0.0, length + cap1]],
    ])
    verts = a + local @ np.stack([x, y, z])
    n_rings, s = len(prof), segments
    tris = []
    j = np.arange(s)
    jn = (j + 1) % s
    tris.append(np.column_stack([np.zeros(s, int), 1 + jn, 1 + j]))
    for r in range(n_rings - 1):
        lo, hi = 1 + r * s, 1 + (r + 1) * s
        tris.append(np.column_stack([lo + j, lo + jn, hi + jn]))
        tris.append(np.column_stack([lo + j, hi + jn, hi + j]))
    top = 1 + n_rings * s
    last = 1 + (n_rings - 1) * s
    tris.append(np.column_stack([np.full(s, top), last + j, last + jn]))
    return verts, np.concatenate(tris).astype(np.int64)


def _ellipsoid(c: np.ndarray, axes: tuple[float, float, float], frame: np.ndarray,
               rings: int = 8, segments: int = 20) -> tuple[np.ndarray, np.ndarray]:
    """Ellipsoid with semi-axes ``axes`` along the rows of ``frame`` (3x3), centred at c."""
    ax, ay, az = axes
    h = az
    # a capsule of zero length with caps az and radius 1, scaled: reuse the capsule mesher
    v, f = _capsule(np.zeros(3), np.zeros(3), 1.0, 1.0, ex=ax, ey=ay, cap0=h,
                    cap1=h, rings=rings // 2 + 1, segments=segments, body_rings=0,
                    side=np.array([1.0, 0.0, 0.0]))
    return np.asarray(c, float) + v @ frame, f


def _vertex_normals(verts: np.ndarray, tris: np.ndarray) -> np.ndarray:
    """Area-weighted vertex normals (degenerate pole triangles contribute nothing)."""
    fn = np.cross(verts[tris[:, 1]] - verts[tris[:, 0]], verts[tris[:, 2]] - verts[tris[:, 0]])
    vn = np.zeros_like(verts)
    for k in range(3):
        np.add.at(vn, tris[:, k], fn)
    n = np.linalg.norm(vn, axis=1, keepdims=True)
    return vn / np.maximum(n, 1e-12)


class BodyModel:
    """The posable body of one subject.

    Parameters
    ----------
    skeleton : Skeleton
        The canonical skeleton; radii are fractions of its ankle-to-head height (scaled by
        ``height / 1.60 m``), bounded by each bone's length, and the pelvis / chest widths
        follow its hip and shoulder joints.
    shape : BodyShape
        Girth multipliers and clothing colours.

    Attributes
    ----------
    parts : list of Part
    rest_vertices : (V, 3) vertices in the rest pose (pelvis at the origin)
    rest_normals : (V, 3)
    triangles : (F, 3) int
    vertex_joint : (V,) the joint carrying each vertex
    triangle_part : (F,) part index of each triangle
    triangle_albedo : (F, 3) linear RGB albedo of each triangle
    """

    def __init__(self, skeleton: Skeleton, shape: BodyShape = BodyShape()) -> None:
        self.skeleton = skeleton
        self.shape = shape
        rest = skeleton.rest_positions()
        self._rest_joints = rest
        height = skeleton.height()
        if height < 0.3:
            raise ValueError(f"skeleton {skeleton.name!r}: height {height:.3f} m is not a person's")
        s = height / _NOMINAL_HEIGHT * shape.girth
        tg, lg = s * shape.torso_girth, s * shape.limb_girth
        J = JOINT_INDEX
        length = skeleton.bone_lengths()
        hip_w = float(np.linalg.norm(rest[J["lhip"]] - rest[J["rhip"]]))
        sh_w = float(np.linalg.norm(rest[J["lshoulder"]] - rest[J["rshoulder"]]))
        fwd = np.array([1.0, 0.0, 0.0])  # rest pose faces +x

        def limb_r(r: float, bone_child: int) -> float:
            # never fatter than ~40 % of the bone, so short or odd skeletons stay limb-like
            return min(r * lg, 0.4 * max(length[bone_child], 0.05))

        specs: list[tuple[str, int, str, tuple[np.ndarray, np.ndarray]]] = []

        def add(name: str, joint: int, material: str, mesh: tuple[np.ndarray, np.ndarray]) -> None:
            specs.append((name, joint, material, mesh))

        P = rest
        # torso: pelvis block across the hips, abdomen, chest, upper chest, neck
        hw = max(0.5 * hip_w, 0.05 * s)
        add("pelvis", J["pelvis"], "trousers",
            _capsule(P[J["rhip"]], P[J["lhip"]], 0.095 * tg, 0.095 * tg, side=fwd, ex=1.0, ey=1.0,
                     cap0=0.06 * tg + 0.2 * hw, cap1=0.06 * tg + 0.2 * hw))
        torso_y = max(0.5 * sh_w * 0.78 * shape.torso_girth, 0.1 * tg)  # chest half-width
        add("abdomen", J["pelvis"], "shirt",
            _capsule(P[J["pelvis"]], P[J["spine"]], 0.10 * tg, 0.10 * tg, side=fwd, ex=1.0,
                     ey=max(hw + 0.05 * tg, 0.13 * tg) / (0.10 * tg), cap0=0.04 * tg,
                     cap1=0.05 * tg))
        add("chest", J["spine"], "shirt",
            _capsule(P[J["spine"]], P[J["thorax"]], 0.10 * tg, 0.11 * tg, side=fwd, ex=1.0,
                     ey=torso_y / (0.105 * tg), cap0=0.05 * tg, cap1=0.06 * tg))
        add("upper_chest", J["thorax"], "shirt",
            _capsule(P[J["thorax"]], P[J["thorax"]] + 0.6 * (P[J["neck"]] - P[J["thorax"]]),
                     0.10 * tg, 0.07 * tg, side=fwd, ex=1.0, ey=torso_y / (0.10 * tg),
                     cap0=0.05 * tg, cap1=0.04 * tg))
        add("neck", J["neck"], "skin",
            _capsule(P[J["neck"]] - 0.3 * (P[J["neck"]] - P[J["thorax"]]),
                     P[J["neck"]] + 0.5 * (P[J["head"]] - P[J["neck"]]),
                     0.05 * s, 0.048 * s))
        # head: an ellipsoid on the head joint's frame, slightly forward and up
        up = P[J["head"]] - P[J["neck"]]
        up = up / max(np.linalg.norm(up), 1e-9)
        side_l = np.cross(up, fwd)
        side_l /= np.linalg.norm(side_l)
        head_frame = np.stack([np.cross(side_l, up), side_l, up])
        hc = P[J["head"]] + 0.02 * s * head_frame[0] + 0.02 * s * up
        add("head", J["head"], "skin",
            _ellipsoid(hc, (0.10 * s, 0.08 * s, 0.115 * s), head_frame))
        # arms and legs along their bones, and the clavicles
        for side in ("l", "r"):
            sh, el, wr = J[f"{side}shoulder"], J[f"{side}elbow"], J[f"{side}wrist"]
            hp, kn, an = J[f"{side}hip"], J[f"{side}knee"], J[f"{side}ankle"]
            add(f"{side}clavicle", J["thorax"], "shirt",
                _capsule(P[J["thorax"]] + 0.3 * (P[sh] - P[J["thorax"]]), P[sh],
                         0.06 * tg, 0.058 * tg))
            add(f"{side}upper_arm", sh, "shirt",
                _capsule(P[sh], P[el], limb_r(0.052, el), limb_r(0.042, el)))
            add(f"{side}forearm", el, "skin",
                _capsule(P[el], P[wr], limb_r(0.038, wr), limb_r(0.030, wr)))
            arm = P[wr] - P[el]
            arm = arm / max(np.linalg.norm(arm), 1e-9)
            add(f"{side}hand", wr, "skin",
                _capsule(P[wr] + 0.015 * s * arm, P[wr] + 0.12 * s * arm, 0.032 * lg, 0.026 * lg,
                         ex=1.0, ey=0.65))
            add(f"{side}thigh", hp, "trousers",
                _capsule(P[hp], P[kn], limb_r(0.082, kn), limb_r(0.055, kn)))
            add(f"{side}shin", kn, "trousers",
                _capsule(P[kn], P[an], limb_r(0.052, an), limb_r(0.040, an)))
            # foot on the ankle frame: heel under the ankle, toes forward (+x at rest)
            foot_h = 0.068 * s / shape.girth  # the sole lies this far below the ankle joint
            add(f"{side}foot", an, "shoes",
                _capsule(P[an] + np.array([-0.03 * s, 0, -foot_h + 0.03 * lg]),
                         P[an] + np.array([0.15 * s, 0, -foot_h + 0.026 * lg]),
                         0.042 * lg, 0.036 * lg, side=np.array([0.0, 0.0, 1.0]), ex=0.72,
                         ey=1.0))
        self._build(specs)

    def _build(self, specs: list) -> None:
        verts, tris, vjoint, tpart, albedo, parts = [], [], [], [], [], []
        nv = nt = 0
        colors = {k: np.asarray(v, float) for k, v in self.shape.colors.items()}
        for k, (name, joint, material, (v, f)) in enumerate(specs):
            parts.append(Part(name, joint, material, slice(nv, nv + len(v)), slice(nt, nt + len(f))))
            verts.append(v)
            tris.append(f + nv)
            vjoint.append(np.full(len(v), joint))
            tpart.append(np.full(len(f), k))
            alb = np.tile(colors[material], (len(f), 1))
            if name == "head":  # hair on the top and back of the head
                cen = v[f].mean(axis=1)
                rel = cen - v.mean(axis=0)
                up = v[-1] - v[0]
                up /= np.linalg.norm(up)
                fwd = v[1 + 0] - v[0]  # first ring vertex lies along the head's forward axis
                fwd = fwd - (fwd @ up) * up
                fwd /= max(np.linalg.norm(fwd), 1e-9)
                hair = (rel @ up > 0.25 * np.linalg.norm(rel, axis=1)) | (rel @ fwd < -0.03)
                alb[hair] = colors["hair"]
            albedo.append(alb)
            nv += len(v)
            nt += len(f)
        self.parts: list[Part] = parts
        self.rest_vertices = np.concatenate(verts)
        self.triangles = np.concatenate(tris).astype(np.int32)
        self.vertex_joint = np.concatenate(vjoint)
        self.triangle_part = np.concatenate(tpart)
        self.triangle_albedo = np.concatenate(albedo).astype(np.float32)
        self.rest_normals = _vertex_normals(self.rest_vertices, self.triangles)
        self._local = self.rest_vertices - self._rest_joints[self.vertex_joint]

    @property
    def part_names(self) -> list[str]:
        return [p.name for p in self.parts]

    def pose(self, pose: np.ndarray, root: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Posed vertices and vertex normals of one frame.

        Parameters
        ----------
        pose : (51,) local rotation vectors
        root : (3,) world root translation (zero when omitted)

        Returns
        -------
        vertices (V, 3), normals (V, 3), world coordinates.
        """
        pose = np.asarray(pose, dtype=np.float64)
        if pose.shape != (POSE_DIM,):
            raise ValueError(f"pose must be (51,), got {pose.shape}")
        G = global_rotations(pose)
        pos = forward_kinematics(self.skeleton, pose, None if root is None else np.asarray(root))
        Gv = G[self.vertex_joint]  # each vertex follows its joint's frame (rigid skinning)
        verts = np.einsum("vij,vj->vi", Gv, self._local) + pos[self.vertex_joint]
        norms = np.einsum("vij,vj->vi", Gv, self.rest_normals)
        return verts, norms

    def part_convex_slices(self) -> list[slice]:
        """Vertex slices of the convex parts (each part's projection is its vertices' hull)."""
        return [p.vertices for p in self.parts]

    def legacy_mesh(self, pose: np.ndarray, root: np.ndarray | None = None):
        """The posed body as an ``open3d.geometry.TriangleMesh`` with per-vertex colours."""
        import open3d as o3d

        v, n = self.pose(pose, root)
        m = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(v),
                                      o3d.utility.Vector3iVector(self.triangles.astype(np.int32)))
        m.vertex_normals = o3d.utility.Vector3dVector(n)
        vc = np.zeros_like(v)
        vc[self.triangles[:, 0]] = self.triangle_albedo
        m.vertex_colors = o3d.utility.Vector3dVector(vc)
        return m

    def tensor_mesh(self, pose: np.ndarray, root: np.ndarray | None = None):
        """The posed body as an ``open3d.t.geometry.TriangleMesh`` (float32 / int32)."""
        import open3d as o3d

        v, n = self.pose(pose, root)
        m = o3d.t.geometry.TriangleMesh()
        m.vertex.positions = o3d.core.Tensor(v.astype(np.float32))
        m.vertex.normals = o3d.core.Tensor(n.astype(np.float32))
        m.triangle.indices = o3d.core.Tensor(self.triangles.astype(np.int32))
        m.triangle.colors = o3d.core.Tensor(self.triangle_albedo)
        return m
