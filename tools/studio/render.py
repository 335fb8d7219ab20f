"""Ray-cast rendering of the synthetic studio with Open3D's RaycastingScene.

The studio is a cyclorama: a tiled floor, a cylindrical curtain wall around the rig and a dark
ceiling, lit by one large overhead soft box (an area light) plus ambient and fill light. The
renderer produces, per camera and frame,

- the RGB frame: the studio, the shaded subject (diffuse shading, a colour per body part),
  the subject's soft shadow on the floor (the area light sampled on a grid) and seeded sensor
  noise;
- the background plate: the same studio without the subject (with its own, weaker noise, as
  a plate averaged over several frames would have);
- the exact silhouette: the pixels whose centre ray hits the body before the studio.

Speed: the static studio is ray cast once per camera; per frame only the pixels inside the
projected convex hulls of the body parts (each part is convex) are tested against the body,
and the shadow is computed once per frame in a floor-aligned map around the body's footprint,
which every camera then samples. Radiance is linear; frames are encoded with a pure power-law
gamma (2.2), so that a shadow scales all three channels by one factor and keeps the chroma
(what the silhouette extractor relies on).
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Self

import cv2
import numpy as np
import open3d as o3d

from hulltrack.recon.camera import Camera
from hulltrack.tools.studio.body import BodyModel

_FLOOR, _WALL, _CEILING = 0, 1, 2
_FAR = -1.0e6  # floor coordinate of pixels that do not see the floor (outside any shadow map)


@dataclass(frozen=True)
class StudioConfig:
    """The static studio, its lights and the sensor.

    Attributes
    ----------
    wall_radius, wall_height : the cyclorama (m); the radius grows to enclose the rig
    tile : floor tile size (m)
    floor_albedo, wall_albedo : mean linear albedos (textures modulate them)
    light_center, light_size : the overhead soft box (m), sampled on a light_grid^2 grid
    ambient : share of the floor's light at the centre that does not come from the soft box
        (what remains in the darkest shadow)
    body_ambient, body_key, body_fill : the subject's light: ambient, soft box (Lambert) and
        four fill lamps around the ring (Lambert)
    gamma : power-law encoding of the frames
    noise_sigma : std of the sensor noise of frames (8-bit levels)
    plate_noise_sigma : std of the noise of the background plates
    blur_sigma : optical blur of the lens (pixels; 0 = none)
    shadow_resolution : cell of the floor shadow map (m)
    texture_seed : seed of the studio textures (the same studio for every capture)
    """

    wall_radius: float = 7.0
    wall_height: float = 4.5
    tile: float = 0.5
    floor_albedo: tuple[float, float, float] = (0.40, 0.42, 0.45)
    wall_albedo: tuple[float, float, float] = (0.52, 0.55, 0.50)
    light_center: tuple[float, float, float] = (0.0, 0.0, 4.0)
    light_size: tuple[float, float] = (2.4, 2.4)
    light_grid: int = 4
    ambient: float = 0.3
    body_ambient: float = 0.28
    body_key: float = 0.55
    body_fill: float = 0.22
    gamma: float = 2.2
    noise_sigma: float = 2.5
    plate_noise_sigma: float = 0.8
    blur_sigma: float = 0.0
    shadow_resolution: float = 0.03
    texture_seed: int = 0


@dataclass
class RenderedFrame:
    """One frame of every camera: ``images[cam]`` (H, W, 3) uint8 RGB, ``silhouettes[cam]``
    (H, W) bool (the exact silhouettes)."""

    images: dict[str, np.ndarray]
    silhouettes: dict[str, np.ndarray]


@dataclass
class _View:
    """The static studio as one camera sees it."""

    camera: Camera
    plate: np.ndarray       # (H, W, 3) uint8, clean (no noise), blurred when blur_sigma > 0
    sharp: np.ndarray | None  # the plate before the lens blur (None without blur)
    floor_xy: np.ndarray    # (H, W, 2) float32 floor point of each pixel (_FAR if none)
    depth: np.ndarray       # (H, W) float32 distance to the studio along the pixel ray
    center: np.ndarray      # (3,)
    rays: np.ndarray        # (H*W, 6) float32 pixel-centre rays (origin, unit direction)


def _value_noise(rng: np.random.Generator, shape: tuple[int, int], cells: tuple[int, int]) -> np.ndarray:
    """Smooth noise of about [-1, 1] of ``shape``: a random ``cells`` grid, cubic upsampled."""
    g = rng.uniform(-1, 1, size=cells).astype(np.float32)
    return cv2.resize(g, (shape[1], shape[0]), interpolation=cv2.INTER_CUBIC)


def _pixel_dirs(cam: Camera, flat: np.ndarray) -> np.ndarray:
    """(N, 3) float32 unit world ray directions of the flat pixel indices (pixel centres)."""
    v, u = np.divmod(np.asarray(flat, np.int64), cam.width)
    if np.any(cam.dist != 0):
        return cam.pixel_rays(np.column_stack([u, v]).astype(np.float64)).astype(np.float32)
    K = cam.K
    y = ((v - K[1, 2]) / K[1, 1]).astype(np.float32)
    x = ((u - K[0, 2] - K[0, 1] * y) / K[0, 0]).astype(np.float32)
    R = cam.R.astype(np.float32)
    d = x[:, None] * R[0] + y[:, None] * R[1] + R[2]  # R^T (x, y, 1)
    d /= np.sqrt(np.einsum("ij,ij->i", d, d))[:, None]
    return d


class StudioRenderer:
    """Renders a posed body in the studio from every camera of a rig.

    Parameters
    ----------
    cameras : the rig
    config : StudioConfig
    seed : seed of the sensor noise; frame f of camera k uses noise drawn from
        ``(seed, f, k)``, so any frame renders identically alone or in a sequence.
    threads : worker threads for the per-camera work (1: none)
    """

    def __init__(self, cameras: list[Camera], config: StudioConfig = StudioConfig(),
                 seed: int = 0, threads: int = 2) -> None:
        if not cameras:
            raise ValueError("StudioRenderer needs at least one camera")
        names = [c.name for c in cameras]
        if len(set(names)) != len(names):
            raise ValueError(f"camera names must be unique, got {names}")
        self.cameras = list(cameras)
        self.config = config
        self.seed = int(seed)
        cfg = config
        ring = max(np.hypot(*c.center[:2]) for c in cameras)
        self.wall_radius = max(cfg.wall_radius, 1.3 * ring + 0.5)
        self.wall_height = max(cfg.wall_height, 1.3 * max(c.center[2] for c in cameras) + 0.5)
        trng = np.random.default_rng(cfg.texture_seed)
        self._tex = self._textures(trng)
        self._lights = self._light_samples(trng)
        self._scene = self._studio_scene()
        self._light_map = self._floor_light_map()
        el, az = np.radians(30.0), np.radians([45.0, 135.0, 225.0, 315.0])
        self._fills = np.stack([np.cos(az) * np.cos(el), np.sin(az) * np.cos(el),
                                np.full(4, np.sin(el))]).astype(np.float32)  # (3, 4)
        self._views = [self._static_view(c) for c in cameras]
        self._noise_banks: dict[tuple[int, int, float], tuple[np.ndarray, np.ndarray]] = {}
        for c in cameras:  # build the noise banks now, not racing in the threads
            if cfg.noise_sigma > 0:
                self._noise_bank(c.width, c.height, cfg.noise_sigma)
        self._pool = ThreadPoolExecutor(threads, thread_name_prefix="studio") if threads > 1 else None

    # ------------------------------------------------------------------ static studio
    def _textures(self, rng: np.random.Generator) -> dict[str, np.ndarray]:
        fine = rng.normal(0, 1, size=(256, 256)).astype(np.float32)
        fine = cv2.GaussianBlur(np.tile(fine, (3, 3)), (0, 0), 1.0)[256:512, 256:512]  # periodic
        fine /= fine.std()
        return {
            "tile_jitter": rng.uniform(-1, 1, size=(64, 64, 2)).astype(np.float32),
            "fine": fine,                                     # 1 m period on the floor
            "floor_mottle": _value_noise(rng, (512, 512), (12, 12)),  # over [-8, 8]^2 m
            "wall_mottle": _value_noise(rng, (256, 1024), (4, 24)),  # height x azimuth
        }

    def _light_samples(self, rng: np.random.Generator) -> np.ndarray:
        cfg = self.config
        n = cfg.light_grid
        g = (np.arange(n) + 0.5) / n - 0.5
        jit = rng.uniform(-0.3, 0.3, size=(n, n, 2)) / n
        gx, gy = np.meshgrid(g, g, indexing="ij")
        xy = np.stack([gx, gy], -1) + jit
        pts = np.zeros((n * n, 3))
        pts[:, 0] = cfg.light_center[0] + xy[..., 0].ravel() * cfg.light_size[0]
        pts[:, 1] = cfg.light_center[1] + xy[..., 1].ravel() * cfg.light_size[1]
        pts[:, 2] = cfg.light_center[2]
        return pts

    def _studio_scene(self) -> o3d.t.geometry.RaycastingScene:
        R, H = self.wall_radius, self.wall_height
        scene = o3d.t.geometry.RaycastingScene()
        quad = np.array([[0, 1, 2], [0, 2, 3]], dtype=np.uint32)
        s = 1.2 * R
        floor = np.array([[-s, -s, 0], [s, -s, 0], [s, s, 0], [-s, s, 0]], dtype=np.float32)
        ceil = floor.copy()
        ceil[:, 2] = H
        # the open curtain cylinder (no caps: they would coincide with floor and ceiling)
        n = 720
        az = 2 * np.pi * np.arange(n) / n
        ring = np.column_stack([R * np.cos(az), R * np.sin(az)])
        wv = np.concatenate([np.column_stack([ring, np.zeros(n)]),
                             np.column_stack([ring, np.full(n, H)])]).astype(np.float32)
        i, j = np.arange(n), (np.arange(n) + 1) % n
        wt = np.concatenate([np.column_stack([i, j, n + j]), np.column_stack([i, n + j, n + i])])
        ids = [
            scene.add_triangles(o3d.core.Tensor(floor), o3d.core.Tensor(quad)),
            scene.add_triangles(o3d.core.Tensor(wv), o3d.core.Tensor(wt.astype(np.uint32))),
            scene.add_triangles(o3d.core.Tensor(ceil), o3d.core.Tensor(quad[:, ::-1].copy())),
        ]
        self._geometry_kind = {gid: k for k, gid in enumerate(ids)}
        return scene

    def _floor_light_map(self, res: float = 0.05) -> tuple[np.ndarray, float]:
        """The soft box's irradiance on the floor, relative to the light's foot, on a grid.

        Mean over the light samples of cos(floor) cos(light) / d^2 = h^2 / d^4; smooth, so a
        5 cm grid sampled bilinearly is exact to well below one grey level.
        """
        L = self._lights
        lim = self.wall_radius + 2 * res
        g = np.arange(-lim, lim + res, res)
        X, Y = np.meshgrid(g, g)  # rows: y, cols: x

        def irr(x, y):
            d2 = (x[..., None] - L[:, 0]) ** 2 + (y[..., None] - L[:, 1]) ** 2 + L[:, 2] ** 2
            return (L[:, 2] ** 2 / d2 ** 2).mean(axis=-1)

        c = np.asarray(self.config.light_center[:2], float)
        e = irr(X, Y) / irr(c[:1], c[1:])[0]
        return e.astype(np.float32), -lim

    def _floor_light(self, xy: np.ndarray) -> np.ndarray:
        """(N,) share of the soft box's irradiance at floor points, 1 at the light's foot."""
        e, lo = self._light_map
        res = 0.05
        n = len(xy)
        m = np.zeros((-(-n // 1024) * 1024, 2), np.float32)  # remap wants a 2-D map < 32k rows
        m[:n] = (xy - lo) / res
        m = m.reshape(-1, 1024, 2)
        out = cv2.remap(e, m[..., 0], m[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        return out.ravel()[:n].astype(np.float64)

    def _floor_albedo(self, xy: np.ndarray, foot: np.ndarray) -> np.ndarray:
        """Floor albedo at points ``xy`` seen with a pixel footprint ``foot`` (m).

        The texture is box-filtered over the footprint (grout lines and the tape by their
        covered share, fine grain faded out) so that the distant floor does not alias.
        """
        cfg, tex = self.config, self._tex
        x, y = xy[:, 0], xy[:, 1]
        ti = np.floor(x / cfg.tile).astype(np.int64) % 64
        tj = np.floor(y / cfg.tile).astype(np.int64) % 64
        jit = tex["tile_jitter"][ti, tj]

        def line_cover(e: np.ndarray, width: float) -> np.ndarray:
            # share of a footprint centred at distance e from a line of the given width
            lo = np.maximum(e - foot / 2, -width / 2)
            hi = np.minimum(e + foot / 2, width / 2)
            return np.clip(hi - lo, 0, None) / np.maximum(foot, 1e-9)

        ex = np.abs(np.mod(x + cfg.tile / 2, cfg.tile) - cfg.tile / 2)
        ey = np.abs(np.mod(y + cfg.tile / 2, cfg.tile) - cfg.tile / 2)
        grout = 1.0 - 0.3 * np.maximum(line_cover(ex, 0.008), line_cover(ey, 0.008))
        fine = tex["fine"]
        u = (np.mod(x, 1.0) * 256).astype(np.int64) % 256
        v = (np.mod(y, 1.0) * 256).astype(np.int64) % 256
        grain = 0.04 * fine[u, v] * np.clip(0.006 / np.maximum(foot, 1e-9), 0, 1)
        m = tex["floor_mottle"]
        mu = np.clip((x + 8.0) * 32, 0, 511).astype(np.int64)
        mv = np.clip((y + 8.0) * 32, 0, 511).astype(np.int64)
        bright = (1 + 0.06 * jit[:, 0] + grain + 0.06 * m[mu, mv]) * grout
        alb = np.asarray(cfg.floor_albedo, float)[None] * bright[:, None]
        alb[:, 2] *= 1 + 0.03 * jit[:, 1]
        alb[:, 0] *= 1 - 0.03 * jit[:, 1]
        # a yellow tape ring (radius 1.5 m, 5 cm wide) marks the capture volume
        tape = line_cover(np.abs(np.hypot(x, y) - 1.5), 0.05)[:, None]
        return (1 - tape) * alb + tape * np.array([0.62, 0.50, 0.08])[None]

    def _wall_radiance(self, p: np.ndarray) -> np.ndarray:
        cfg, tex = self.config, self._tex
        az = np.mod(np.arctan2(p[:, 1], p[:, 0]), 2 * np.pi)
        hz = np.clip(p[:, 2] / self.wall_height, 0, 0.999)
        m = tex["wall_mottle"][(hz * 256).astype(np.int64), (az / (2 * np.pi) * 1024).astype(np.int64) % 1024]
        folds = np.sin(az * self.wall_radius / 0.12)  # curtain folds every ~75 cm
        bright = 1 + 0.05 * m + 0.04 * folds
        light = 0.95 - 0.35 * hz  # wall lamps low on the ring
        return np.asarray(cfg.wall_albedo, float)[None] * (bright * light)[:, None]

    def _encode_u8(self, radiance: np.ndarray) -> np.ndarray:
        """``_encode`` through a 65536-entry lookup table, rounded to uint8 (the hot path)."""
        if not hasattr(self, "_lut"):
            self._lut = np.clip(np.rint(self._encode(np.linspace(0, 1, 65536))), 0, 255).astype(np.uint8)
        q = (np.clip(radiance, 0, 1) * 65535 + 0.5).astype(np.int32)
        return self._lut[q]

    def _encode(self, radiance: np.ndarray) -> np.ndarray:
        return 255.0 * np.clip(radiance, 0, 1) ** (1.0 / self.config.gamma)

    def _static_view(self, cam: Camera) -> _View:
        w, h = cam.width, cam.height
        dirs = _pixel_dirs(cam, np.arange(w * h))
        c = cam.center
        rays = np.concatenate([np.broadcast_to(c, dirs.shape), dirs], axis=1).astype(np.float32)
        ans = self._scene.cast_rays(o3d.core.Tensor(rays))
        t = ans["t_hit"].numpy().astype(np.float64)
        gid = ans["geometry_ids"].numpy()
        kind = np.full(len(t), _CEILING)
        for g, k in self._geometry_kind.items():
            kind[gid == g] = k
        t = np.where(np.isfinite(t), t, 1e3)
        p = c + t[:, None] * dirs
        rad = np.zeros((len(t), 3))
        fl = kind == _FLOOR
        amb = self.config.ambient
        if fl.any():
            e = self._floor_light(p[fl, :2])
            light = amb + (1 - amb) * e
            # pixel footprint on the floor: distance / focal, stretched by the grazing angle
            foot = t[fl] / cam.K[0, 0] / np.maximum(np.abs(dirs[fl, 2]), 0.05)
            rad[fl] = self._floor_albedo(p[fl, :2], foot) * light[:, None]
        wl = kind == _WALL
        if wl.any():
            rad[wl] = self._wall_radiance(p[wl])
        rad[kind == _CEILING] = 0.06
        plate = self._encode(rad).reshape(h, w, 3)
        sharp = None
        if self.config.blur_sigma > 0:
            sharp = np.clip(np.rint(plate), 0, 255).astype(np.uint8)
            plate = cv2.GaussianBlur(plate, (0, 0), self.config.blur_sigma)
        floor_xy = np.full((len(t), 2), _FAR)
        floor_xy[fl] = p[fl, :2]
        return _View(
            camera=cam,
            plate=np.clip(np.rint(plate), 0, 255).astype(np.uint8),
            sharp=sharp,
            floor_xy=floor_xy.reshape(h, w, 2).astype(np.float32),
            depth=t.reshape(h, w).astype(np.float32),
            center=c,
            rays=rays,
        )

    # ------------------------------------------------------------------ noise
    def _noise_bank(self, w: int, h: int, sigma: float) -> tuple[np.ndarray, np.ndarray]:
        """Positive and negative parts of a seeded Gaussian noise field larger than the image;
        each frame takes a window at a seeded offset (cheap, and seeded per frame)."""
        key = (w, h, sigma)
        if key not in self._noise_banks:
            rng = np.random.default_rng([self.seed, 7919, w, h])
            n = np.rint(rng.normal(0, sigma, size=(h + 64, w + 64, 3))).astype(np.int16)
            self._noise_banks[key] = (np.clip(n, 0, 255).astype(np.uint8),
                                      np.clip(-n, 0, 255).astype(np.uint8))
        return self._noise_banks[key]

    def _add_noise(self, img: np.ndarray, frame: int, k: int) -> np.ndarray:
        sigma = self.config.noise_sigma
        if sigma <= 0:
            return img
        h, w = img.shape[:2]
        pos, neg = self._noise_bank(w, h, sigma)
        rng = np.random.default_rng([self.seed, frame, k])
        oy, ox = rng.integers(0, 64, size=2)
        out = cv2.add(img, pos[oy:oy + h, ox:ox + w])  # saturating uint8 arithmetic
        return cv2.subtract(out, neg[oy:oy + h, ox:ox + w], dst=out)

    def background(self, camera: str | int) -> np.ndarray:
        """The background plate of one camera: (H, W, 3) uint8 RGB, studio without subject."""
        k = self._index(camera)
        view = self._views[k]
        sigma = self.config.plate_noise_sigma
        if sigma <= 0:
            return view.plate.copy()
        rng = np.random.default_rng([self.seed, 104729, k])
        noise = rng.normal(0, sigma, size=view.plate.shape)
        return np.clip(np.rint(view.plate + noise), 0, 255).astype(np.uint8)

    def _index(self, camera: str | int) -> int:
        if isinstance(camera, (int, np.integer)):
            return int(camera)
        for k, c in enumerate(self.cameras):
            if c.name == camera:
                return k
        raise ValueError(f"unknown camera {camera!r}; the rig has {[c.name for c in self.cameras]}")

    # ------------------------------------------------------------------ per frame
    def _shadow_map(self, scene, verts: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """Visibility of the soft box over the floor around the body's shadow.

        Returns (vis (ny, nx) float32 in [0, 1], origin (2,)) or None when no shadow falls.
        """
        L = self._lights
        res = self.config.shadow_resolution
        v = verts[verts[:, 2] < L[:, 2].min() - 1e-3]
        if len(v) == 0:
            return None
        # shadow of each vertex from each light sample, on z = 0
        lam = L[None, :, 2] / (L[None, :, 2] - v[:, None, 2])
        xy = L[None, :, :2] + lam[..., None] * (v[:, None, :2] - L[None, :, :2])
        lo = xy.reshape(-1, 2).min(axis=0) - 4 * res
        hi = xy.reshape(-1, 2).max(axis=0) + 4 * res
        lim = self.wall_radius
        lo, hi = np.maximum(lo, -lim), np.minimum(hi, lim)
        if np.any(hi <= lo):
            return None
        nx, ny = (np.ceil((hi - lo) / res).astype(int) + 1)
        gx = lo[0] + res * np.arange(nx)
        gy = lo[1] + res * np.arange(ny)
        X, Y = np.meshgrid(gx, gy)
        pts = np.column_stack([X.ravel(), Y.ravel(), np.zeros(X.size)])
        d = L[None, :, :] - pts[:, None, :]
        rays = np.concatenate([np.broadcast_to(pts[:, None, :], d.shape), d], axis=2)
        occ = scene.test_occlusions(o3d.core.Tensor(rays.reshape(-1, 6).astype(np.float32)),
                                    tnear=1e-4, tfar=1.0).numpy()
        vis = 1.0 - occ.reshape(len(pts), len(L)).mean(axis=1)
        vis = vis.reshape(ny, nx).astype(np.float32)
        # smooth the light_grid^2 discrete levels of the penumbra
        vis = cv2.GaussianBlur(vis, (0, 0), 0.8, borderType=cv2.BORDER_REPLICATE)
        # keep only the cells in shadow (plus a margin), so cameras touch few pixels
        rows = np.flatnonzero((vis < 0.999).any(axis=1))
        cols = np.flatnonzero((vis < 0.999).any(axis=0))
        if len(rows) == 0:
            return None
        r0, r1 = max(rows[0] - 2, 0), min(rows[-1] + 3, ny)
        c0, c1 = max(cols[0] - 2, 0), min(cols[-1] + 3, nx)
        vis = vis[r0:r1, c0:c1]
        lo = lo + res * np.array([c0, r0])
        # the 8-bit factor of the shadowed floor: linear light amb + direct * vis over
        # amb + direct, encoded by the power-law gamma; the direct share depends on the floor
        # point only, so the factor map serves every camera
        gy, gx = np.mgrid[0:r1 - r0, 0:c1 - c0]
        xy = np.column_stack([lo[0] + res * gx.ravel(), lo[1] + res * gy.ravel()])
        e = self._floor_light(xy).reshape(vis.shape)
        amb = self.config.ambient
        direct = (1 - amb) * e / (amb + (1 - amb) * e)
        factor = (1.0 - direct * (1.0 - vis)) ** (1.0 / self.config.gamma)
        return factor.astype(np.float32), lo

    def _candidates(self, view: _View, verts: np.ndarray, slices: list[slice]):
        """Pixels that may see the body: the union of the parts' projected convex hulls.

        Returns (flat pixel indices, (x0, y0, x1, y1) bounding rectangle) or None.
        """
        cam = view.camera
        uv, depth = cam.project(verts)
        w, h = cam.width, cam.height
        if np.any(depth <= 0.05):  # body at or behind the camera: test every pixel
            return np.arange(w * h), (0, 0, w, h)
        x0 = int(max(np.floor(uv[:, 0].min()) - 3, 0))
        y0 = int(max(np.floor(uv[:, 1].min()) - 3, 0))
        x1 = int(min(np.ceil(uv[:, 0].max()) + 4, w))
        y1 = int(min(np.ceil(uv[:, 1].max()) + 4, h))
        if x1 <= x0 or y1 <= y0:
            return None
        mask = np.zeros((y1 - y0, x1 - x0), np.uint8)
        shift = 4
        pts = np.rint((uv - [x0, y0]) * (1 << shift)).astype(np.int32)
        for s in slices:
            hull = cv2.convexHull(pts[s])
            cv2.fillConvexPoly(mask, hull, 1, lineType=cv2.LINE_8, shift=shift)
        # hull rasterization is at pixel centres; one pixel of margin keeps it conservative
        mask = cv2.dilate(mask, np.ones((3, 3), np.uint8))
        yy, xx = np.nonzero(mask)
        return (yy + y0) * w + (xx + x0), (x0, y0, x1, y1)

    def _shade_body(self, P: np.ndarray, n: np.ndarray, albedo: np.ndarray) -> np.ndarray:
        """Linear radiance of body points: ambient + Lambert from the soft box (its centre)
        and from four fill lamps around the ring, 30 degrees up."""
        cfg = self.config
        lk = np.asarray(cfg.light_center, np.float32) - P
        cos_k = np.einsum("ij,ij->i", n, lk) / np.sqrt(np.einsum("ij,ij->i", lk, lk))
        light = cfg.body_ambient + cfg.body_key * np.clip(cos_k, 0, None)
        light += cfg.body_fill * np.clip(np.einsum("ij,jk->ik", n, self._fills), 0, None).sum(axis=1)
        return albedo * light[:, None]

    def render(self, body: BodyModel, pose: np.ndarray, root: np.ndarray, frame: int = 0) -> RenderedFrame:
        """Render one frame of the posed body from every camera.

        Parameters
        ----------
        body : BodyModel
        pose : (51,) pose; root : (3,) root translation (world)
        frame : frame index, which seeds the sensor noise

        Returns
        -------
        RenderedFrame with images and exact silhouettes per camera name.
        """
        verts, normals = body.pose(pose, root)
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(o3d.core.Tensor(verts.astype(np.float32)),
                            o3d.core.Tensor(body.triangles.astype(np.uint32)))
        shadow = self._shadow_map(scene, verts)
        slices = body.part_convex_slices()
        cands = self._map(lambda v: self._candidates(v, verts, slices), self._views)
        # one cast for the rays of all cameras (Embree spreads it over the cores)
        owners = [(k, c[0]) for k, c in enumerate(cands) if c is not None]
        chunks = [self._views[k].rays[idx] for k, idx in owners]
        studio_depth = [self._views[k].depth.ravel()[idx] for k, idx in owners]
        hits: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        if chunks:
            rays = np.concatenate(chunks)
            ans = scene.cast_rays(o3d.core.Tensor(rays))
            t_all = ans["t_hit"].numpy()
            # the studio (the floor, for a foot dipping below z = 0) occludes the body
            hi = np.flatnonzero(t_all < np.concatenate(studio_depth))
            prim = ans["primitive_ids"].numpy()[hi].astype(np.int64)
            bary = ans["primitive_uvs"].numpy()[hi]
            tri = body.triangles[prim]
            nrm = normals.astype(np.float32)
            bu, bv = bary[:, 0:1], bary[:, 1:2]
            n = (1 - bu - bv) * nrm[tri[:, 0]] + bu * nrm[tri[:, 1]] + bv * nrm[tri[:, 2]]
            n /= np.maximum(np.sqrt(np.einsum("ij,ij->i", n, n)), 1e-12)[:, None]
            P = rays[hi, :3] + t_all[hi, None] * rays[hi, 3:]
            rgb = self._encode_u8(self._shade_body(P, n, body.triangle_albedo[prim]))
            bounds = np.cumsum([0] + [len(idx) for _, idx in owners])
            cut = np.searchsorted(hi, bounds)
            for j, (k, idx) in enumerate(owners):
                a_, b_ = cut[j], cut[j + 1]
                if b_ > a_:
                    hits[k] = (idx[hi[a_:b_] - bounds[j]], rgb[a_:b_])
        composed = self._map(lambda k: self._compose(k, shadow, hits.get(k), frame),
                             range(len(self._views)))
        names = [v.camera.name for v in self._views]
        return RenderedFrame({n: c[0] for n, c in zip(names, composed)},
                             {n: c[1] for n, c in zip(names, composed)})

    def _compose(self, k: int, shadow, hit, frame: int) -> tuple[np.ndarray, np.ndarray]:
        """One camera's frame: plate, floor shadow, body pixels, lens blur, sensor noise."""
        view = self._views[k]
        w, h = view.camera.width, view.camera.height
        img = (view.plate if view.sharp is None else view.sharp).copy()
        rect = None if shadow is None else self._apply_shadow(view, img, *shadow)
        sil = np.zeros(h * w, bool)
        if hit is not None:
            pix, rgb = hit
            sil[pix] = True
            img.reshape(-1, 3)[pix] = rgb
            if view.sharp is not None:
                ys, xs = np.divmod(pix, w)
                box = (int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1)
                rect = box if rect is None else (min(rect[0], box[0]), min(rect[1], box[1]),
                                                 max(rect[2], box[2]), max(rect[3], box[3]))
        if view.sharp is not None and rect is not None:
            img = self._blur_into(view, img, rect)
        return self._add_noise(img, frame, k), sil.reshape(h, w)

    def close(self) -> None:
        """Stop the worker threads."""
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _map(self, fn, items) -> list:
        """``map`` over the cameras, on the renderer's threads (numpy and OpenCV release the
        GIL on whole-image operations)."""
        if self._pool is None:
            return [fn(x) for x in items]
        return list(self._pool.map(fn, items))

    def _apply_shadow(self, view: _View, img: np.ndarray, factor: np.ndarray, lo: np.ndarray):
        """Darken the floor pixels under the shadow-factor map (in place); returns the
        changed rectangle (x0, y0, x1, y1) or None."""
        cam = view.camera
        res = self.config.shadow_resolution
        ny, nx = factor.shape
        corners = np.array([[lo[0], lo[1], 0], [lo[0] + nx * res, lo[1], 0],
                            [lo[0], lo[1] + ny * res, 0], [lo[0] + nx * res, lo[1] + ny * res, 0]])
        uv, depth = cam.project(corners)
        if np.any(depth <= 0):
            x0, y0, x1, y1 = 0, 0, cam.width, cam.height
        else:
            x0 = int(max(np.floor(uv[:, 0].min()) - 2, 0))
            y0 = int(max(np.floor(uv[:, 1].min()) - 2, 0))
            x1 = int(min(np.ceil(uv[:, 0].max()) + 3, cam.width))
            y1 = int(min(np.ceil(uv[:, 1].max()) + 3, cam.height))
        if x1 <= x0 or y1 <= y0:
            return None
        xy = view.floor_xy[y0:y1, x0:x1]
        lo32, inv = lo.astype(np.float32), np.float32(1.0 / res)
        mx = (xy[..., 0] - lo32[0]) * inv
        my = (xy[..., 1] - lo32[1]) * inv
        # pixels off the floor carry a far-away floor point: border value 1, unchanged
        f = cv2.remap(factor, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                      borderValue=1.0)
        crop = img[y0:y1, x0:x1]
        crop[:] = cv2.multiply(crop, cv2.merge([f, f, f]), dtype=cv2.CV_8U)  # rounds, saturates
        return x0, y0, x1, y1

    def _blur_into(self, view: _View, sharp: np.ndarray, rect) -> np.ndarray:
        """The lens blur of the changed rectangle, pasted into the (blurred) clean plate.

        The changes in ``rect`` spread r = 3 sigma by the blur; the blur of rect + r is exact
        when computed on rect + 2r of the sharp composite.
        """
        w, h = view.camera.width, view.camera.height
        x0, y0, x1, y1 = rect
        r = int(np.ceil(3 * self.config.blur_sigma))
        X0, Y0, X1, Y1 = max(x0 - 2 * r, 0), max(y0 - 2 * r, 0), min(x1 + 2 * r, w), min(y1 + 2 * r, h)
        crop = cv2.GaussianBlur(sharp[Y0:Y1, X0:X1], (0, 0), self.config.blur_sigma)
        px0, py0, px1, py1 = max(x0 - r, 0), max(y0 - r, 0), min(x1 + r, w), min(y1 + r, h)
        out = view.plate.copy()
        out[py0:py1, px0:px1] = crop[py0 - Y0:py1 - Y0, px0 - X0:px1 - X0]
        return out
