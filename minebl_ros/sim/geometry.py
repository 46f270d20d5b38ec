"""Ray casting of the tunnel shell and of the simple solids in it, vectorised over pixels.

Rays are given in the map frame as an origin o (3 scalars) and per-pixel directions (dx, dy, dz)
scaled so that their optical-frame z component is 1: the ray parameter t of a hit is then the
optical depth z of the hit directly. The same functions test single segments (arrays of shape
(1,)) for the ground-truth occlusion checks, so render and truth use one geometry.

Every ``trace`` returns (t, mat, tex_u, tex_v, ndotd): t = inf where the ray misses, the material
id (scalar or per pixel), texture coordinates (m) and |n . d| (the cosine of incidence times |d|).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from minebl_ros.sim.scenario import TunnelSpec

INF = np.float32(np.inf)

# Material ids (uint8 G-buffer). Shell faces first: 2 * axis + (ray direction positive).
MAT_NEAR_END, MAT_FAR_END, MAT_RIGHT_WALL, MAT_LEFT_WALL, MAT_FLOOR, MAT_ROOF = range(6)
MAT_CLOTH, MAT_SKIN, MAT_HELMET, MAT_STRIP, MAT_EQUIPMENT, MAT_LAMP, MAT_BALL = range(6, 13)
MAT_PIPE0 = 16  # pipes and cables get MAT_PIPE0 + index


def _sqrt_pos(x: np.ndarray) -> np.ndarray:
    return np.sqrt(np.maximum(x, np.float32(0.0)))


def _arc(y: np.ndarray, x: np.ndarray, r: np.float32) -> np.ndarray:
    """r * atan2(y, x) for points (x, y) on a circle of radius r (texture arc length), cheaply.

    atan2(y, x) = 2 atan(q) with q = y / (x + r) in [-1, 1]; atan(q) ~ q (pi/4 + 0.273 (1 - |q|))
    (error < 0.005 rad), a tenth of the cost of np.arctan2.
    """
    with np.errstate(divide="ignore", invalid="ignore"):
        q = y / (x + r)
    np.clip(q, -1.0, 1.0, out=q)
    return (np.float32(2.0) * r) * q * (np.float32(math.pi / 4 + 0.273) - np.float32(0.273) * np.abs(q))


def cast_shell(
    tun: TunnelSpec, o: np.ndarray, dx: np.ndarray, dy: np.ndarray, dz: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Exit of every ray from the tunnel shell (box, or walls + arch roof), origin below the springing.

    Returns depth t, material (face) id uint8, tex_u, tex_v and |n . d|. The arch is cast as a box
    whose ceiling is the springing plane; the rays that reach that ceiling (a band of rows) are
    then carried on to the arch's circle, or to the end wall when that comes first.
    """
    ox, oy, oz = (np.float32(v) for v in o)
    half = np.float32(tun.width / 2.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        ix, iy, iz = np.reciprocal(dx), np.reciprocal(dy), np.reciprocal(dz)
        tx = np.maximum(ix * (-ox), ix * (np.float32(tun.length) - ox))
        ty = np.maximum(iy * (-half - oy), iy * (half - oy))
        tz = np.maximum(iz * (-oz), iz * (np.float32(tun.springing) - oz))
    depth = np.minimum(tx, ty)
    np.minimum(depth, tz, out=depth)
    isx = tx == depth
    isz = (tz == depth) & ~isx
    isy = ~(isx | isz)
    face = isy.view(np.uint8) * np.uint8(2)
    face += isz.view(np.uint8) * np.uint8(4)
    face += ((isx & (dx > 0)) | (isy & (dy > 0)) | (isz & (dz > 0))).view(np.uint8)
    hx = dx * depth
    hx += ox
    hy = dy * depth
    hy += oy
    hz = dz * depth
    hz += oz
    tex_u = np.where(isx, hy, hx)
    tex_v = np.where(isz, hy, hz)
    ndotd = np.where(isx, dx, np.where(isy, dy, dz))
    np.abs(ndotd, out=ndotd)
    if tun.rise > 0.0:
        roof = face == MAT_ROOF
        if roof.any():
            _arch(tun, ox, oy, oz, roof, dx, dy, dz, tx, depth, face, tex_u, tex_v, ndotd)
    return depth, face, tex_u, tex_v, ndotd


def _arch(tun, ox, oy, oz, roof, dx, dy, dz, tx, depth, face, tex_u, tex_v, ndotd) -> None:
    """Carry the rays (mask roof) that hit the springing plane on to the arch or the end wall, in place.

    Meant for row bands small enough to stay in cache: it computes every pixel and keeps the roof's.
    """
    r = np.float32(tun.arch_radius)
    zc = np.float32(tun.arch_centre_z)
    pz = oz - zc
    a = dy * dy
    a += dz * dz
    b = dz * pz
    b += oy * dy
    disc = b * b
    disc -= a * np.float32(oy * oy + pz * pz - r * r)
    with np.errstate(divide="ignore", invalid="ignore"):
        ta = (_sqrt_pos(disc) - b) / a  # the exit root: the camera is inside the circle
    end = tx < ta
    t = np.where(end, tx, ta)
    hy = t * dy
    hy += oy
    hzc = t * dz
    hzc += pz
    on_arch = roof & ~end
    on_end = roof & end
    np.copyto(depth, t, where=roof)
    np.copyto(face, np.uint8(MAT_ROOF), where=on_arch)
    np.copyto(face, (dx > 0).view(np.uint8), where=on_end)
    nd = np.abs(hy * dy + hzc * dz)
    nd /= r
    np.copyto(ndotd, np.where(end, np.abs(dx), nd), where=roof)
    np.copyto(tex_u, np.where(end, hy, ox + t * dx), where=roof)
    np.copyto(tex_v, np.where(end, hzc + zc, _arc(hy, hzc, r)), where=roof)


# ---------------------------------------------------------------------------------------------
# Solids


class Solid:
    """A primitive with an axis-aligned bounding box and a vectorised ray trace."""

    lo: np.ndarray
    hi: np.ndarray
    kind: str = "solid"
    obj: int = 0

    def trace(self, o, dx, dy, dz):  # pragma: no cover - interface
        raise NotImplementedError

    def pieces(self, o: np.ndarray) -> list[Solid]:
        """Parts to cast separately (each with its own, tighter screen box) as seen from o."""
        return [self]

    def hit_t(self, o: np.ndarray, d: np.ndarray) -> float:
        """Ray parameter of the first hit of the ray o + t d (d any length), inf if none."""
        arrs = [np.array([v], dtype=np.float64) for v in d]
        t = self.trace(o.astype(np.float64), *arrs)[0]
        return float(np.asarray(t).reshape(-1)[0])


@dataclass
class Sphere(Solid):
    centre: np.ndarray
    radius: float
    mat: int
    kind: str = "sphere"
    helmet_mat: int | None = None  # upper half in this material (a head under a helmet)

    def __post_init__(self) -> None:
        self.lo = self.centre - self.radius
        self.hi = self.centre + self.radius

    def trace(self, o, dx, dy, dz):
        px, py, pz = (o[i] - self.centre[i] for i in range(3))
        c = px * px + py * py + pz * pz - self.radius * self.radius
        if c <= 0.0:  # origin inside: not drawn
            inf = np.full(np.shape(dx), INF, dtype=dx.dtype)
            return inf, self.mat, inf, inf, inf
        fp = dx.dtype.type
        b = fp(px) * dx + fp(py) * dy + fp(pz) * dz
        a = dx * dx + dy * dy + dz * dz
        disc = b * b - a * fp(c)
        with np.errstate(invalid="ignore", divide="ignore"):
            s = (-b - _sqrt_pos(disc)) / a
        s = np.where((disc >= 0) & (s > 0), s, INF)
        ndotd = np.abs(b + s * a) / fp(self.radius)
        hz = fp(pz) + s * dz
        tex_u = (fp(px) + s * dx) * fp(3.0)
        tex_v = hz * fp(3.0)
        mat = self.mat
        if self.helmet_mat is not None:
            mat = np.where(hz > 0, np.uint8(self.helmet_mat), np.uint8(self.mat))
        return s, mat, tex_u, tex_v, ndotd


@dataclass
class VerticalCylinder(Solid):
    """Person's body: vertical cylinder from z0 to z1 with a top cap; optional material bands."""

    cx: float
    cy: float
    radius: float
    z0: float
    z1: float
    mat: int
    bands: tuple[tuple[float, float], ...] = ()
    band_mat: int = MAT_STRIP
    kind: str = "body"

    def __post_init__(self) -> None:
        self.lo = np.array([self.cx - self.radius, self.cy - self.radius, self.z0])
        self.hi = np.array([self.cx + self.radius, self.cy + self.radius, self.z1])

    def trace(self, o, dx, dy, dz):
        fp = dx.dtype.type
        ox, oy, oz = fp(o[0] - self.cx), fp(o[1] - self.cy), fp(o[2])
        rp = fp(self.radius)
        inf = np.full(np.shape(dx), INF, dtype=dx.dtype)
        if ox * ox + oy * oy <= rp * rp and self.z0 <= oz <= self.z1:
            return inf, self.mat, inf, inf, inf
        a = dx * dx + dy * dy
        b = ox * dx + oy * dy
        c = ox * ox + oy * oy - rp * rp
        disc = b * b - a * c
        with np.errstate(invalid="ignore", divide="ignore"):
            s = (-b - _sqrt_pos(disc)) / a
        with np.errstate(invalid="ignore"):
            hz = oz + s * dz
            side = (disc >= 0) & (s > 0) & (hz >= fp(self.z0)) & (hz <= fp(self.z1))
            s = np.where(side, s, INF)
            hx, hy = ox + s * dx, oy + s * dy
            ndotd = np.abs(hx * dx + hy * dy) / rp
        if oz > self.z1:  # top cap seen from above
            with np.errstate(divide="ignore", invalid="ignore"):
                s_cap = (fp(self.z1) - oz) / dz
            cx_, cy_ = ox + s_cap * dx, oy + s_cap * dy
            cap = (dz < 0) & (cx_ * cx_ + cy_ * cy_ <= rp * rp) & (s_cap < s)
            s = np.where(cap, s_cap, s)
            ndotd = np.where(cap, np.abs(dz), ndotd)
        with np.errstate(invalid="ignore"):
            hz = oz + s * dz
            tex_u = _arc(oy + s * dy, ox + s * dx, rp)
        mat = self.mat
        if self.bands:
            in_band = np.zeros(np.shape(dx), dtype=bool)
            for z_lo, z_hi in self.bands:
                in_band |= (hz >= fp(z_lo)) & (hz <= fp(z_hi))
            mat = np.where(in_band, np.uint8(self.band_mat), np.uint8(self.mat))
        return s, mat, tex_u, hz, ndotd


@dataclass
class AxialCylinder(Solid):
    """Cylinder parallel to the tunnel axis x (pipes, cables, tube lamps), open ends."""

    y: float
    z: float
    radius: float
    x0: float
    x1: float
    mat: int
    kind: str = "pipe"

    def __post_init__(self) -> None:
        self.lo = np.array([self.x0, self.y - self.radius, self.z - self.radius])
        self.hi = np.array([self.x1, self.y + self.radius, self.z + self.radius])

    def pieces(self, o: np.ndarray) -> list[Solid]:
        """Lengths growing geometrically away from the camera: a long pipe's screen box would be huge."""
        if self.x1 - self.x0 <= 2.0:
            return [self]
        steps = np.array([2.0, 5.0, 12.0, 48.0])
        cuts = np.concatenate([o[0] - steps[[1, 3]][::-1], [o[0]], o[0] + steps])
        cuts = np.unique(np.clip(cuts, self.x0, self.x1))
        out = []
        for a, b in zip(cuts[:-1], cuts[1:], strict=True):
            if b - a > 1e-6:
                p = AxialCylinder(self.y, self.z, self.radius, float(a), float(b), self.mat, kind=self.kind)
                p.obj = self.obj
                out.append(p)
        return out

    def trace(self, o, dx, dy, dz):
        fp = dx.dtype.type
        py, pz = fp(o[1] - self.y), fp(o[2] - self.z)
        r = fp(self.radius)
        if py * py + pz * pz <= r * r:
            inf = np.full(np.shape(dx), INF, dtype=dx.dtype)
            return inf, self.mat, inf, inf, inf
        a = dy * dy + dz * dz
        b = py * dy + pz * dz
        c = py * py + pz * pz - r * r
        disc = b * b - a * c
        with np.errstate(invalid="ignore", divide="ignore"):
            s = (-b - _sqrt_pos(disc)) / a
        hx = fp(o[0]) + s * dx
        s = np.where((disc >= 0) & (s > 0) & (hx >= fp(self.x0)) & (hx <= fp(self.x1)), s, INF)
        ndotd = np.abs(b + s * a) / r
        tex_v = _arc(py + s * dy, pz + s * dz, r)
        return s, self.mat, hx, tex_v, ndotd


@dataclass
class Box(Solid):
    """Axis-aligned box (equipment)."""

    lo: np.ndarray
    hi: np.ndarray
    mat: int
    bands: tuple[tuple[float, float], ...] = ()
    band_mat: int = MAT_STRIP
    kind: str = "box"

    def trace(self, o, dx, dy, dz):
        fp = dx.dtype.type
        ds = (dx, dy, dz)
        t_near = None
        t_far = None
        axis = None
        with np.errstate(divide="ignore", invalid="ignore"):
            for i in range(3):
                t1 = (fp(self.lo[i] - o[i])) / ds[i]
                t2 = (fp(self.hi[i] - o[i])) / ds[i]
                tmin, tmax = np.minimum(t1, t2), np.maximum(t1, t2)
                if t_near is None:
                    t_near, t_far, axis = tmin, tmax, np.zeros(np.shape(dx), np.uint8)
                else:
                    bigger = tmin > t_near
                    axis = np.where(bigger, np.uint8(i), axis)
                    t_near = np.maximum(t_near, tmin)
                    t_far = np.minimum(t_far, tmax)
        hit = (t_near <= t_far) & (t_near > 0)
        s = np.where(hit, t_near, INF)
        ndotd = np.abs(np.where(axis == 0, dx, np.where(axis == 1, dy, dz)))
        hx, hy, hz = fp(o[0]) + s * dx, fp(o[1]) + s * dy, fp(o[2]) + s * dz
        tex_u = np.where(axis == 0, hy, hx)
        tex_v = np.where(axis == 2, hy, hz)
        mat = self.mat
        if self.bands:
            in_band = np.zeros(np.shape(dx), dtype=bool)
            for z_lo, z_hi in self.bands:
                in_band |= (hz >= fp(z_lo)) & (hz <= fp(z_hi)) & (axis != 2)
            mat = np.where(in_band, np.uint8(self.band_mat), np.uint8(self.mat))
        return s, mat, tex_u, tex_v, ndotd


# ---------------------------------------------------------------------------------------------
# Screen-space boxes


_CORNER_BITS = np.array([[(k >> i) & 1 for i in range(3)] for k in range(8)], dtype=float)
_EDGES = np.array([(a, b) for a in range(8) for b in range(a + 1, 8) if bin(a ^ b).count("1") == 1])


class PixelGrid:
    """Per-pixel undistorted rays and the lookups that turn normalised-coordinate boxes into pixel boxes."""

    def __init__(self, rx: np.ndarray, ry: np.ndarray) -> None:
        self.rx, self.ry = rx, ry
        self.height, self.width = rx.shape
        self.col_lo, self.col_hi = rx.min(axis=0), rx.max(axis=0)
        self.row_lo, self.row_hi = ry.min(axis=1), ry.max(axis=1)
        # With a sane lens these grow monotonically along the image: binary search instead of a scan.
        self._sorted = all(np.all(np.diff(a) > 0) for a in (self.col_lo, self.col_hi, self.row_lo, self.row_hi))
        # Angular size of one pixel (rad) near the centre, for the padding.
        self.pix = float(np.median(np.diff(rx[rx.shape[0] // 2])))

    def norm_box(self, x0: float, x1: float, y0: float, y1: float, pad_px: float = 1.0):
        """Pixel (rows, cols) slices whose rays can fall in [x0, x1] x [y0, y1], or None."""
        pad = pad_px * self.pix
        if self._sorted:
            c0 = int(np.searchsorted(self.col_hi, x0 - pad, "left"))
            c1 = int(np.searchsorted(self.col_lo, x1 + pad, "right"))
            r0 = int(np.searchsorted(self.row_hi, y0 - pad, "left"))
            r1 = int(np.searchsorted(self.row_lo, y1 + pad, "right"))
            if c0 >= c1 or r0 >= r1:
                return None
            return slice(r0, r1), slice(c0, c1)
        cols = np.flatnonzero((self.col_hi >= x0 - pad) & (self.col_lo <= x1 + pad))
        rows = np.flatnonzero((self.row_hi >= y0 - pad) & (self.row_lo <= y1 + pad))
        if cols.size == 0 or rows.size == 0:
            return None
        return slice(int(rows[0]), int(rows[-1]) + 1), slice(int(cols[0]), int(cols[-1]) + 1)

    def sphere_box(self, c: np.ndarray, radius: float, pad_px: float = 1.0):
        """Pixel box of a sphere at optical-frame centre c, or None if not wholly in front or out of view.

        The tangent planes x = k z through the optical centre touch the sphere where
        k = tan(atan2(cx, cz) +- asin(R / hypot(cx, cz))), and likewise for y.
        """
        cx, cy, cz = float(c[0]), float(c[1]), float(c[2])
        if cz <= radius * 1.02:
            return None
        hx, hy = math.hypot(cx, cz), math.hypot(cy, cz)
        ax, ay = math.asin(min(radius / hx, 1.0)), math.asin(min(radius / hy, 1.0))
        tx, ty = math.atan2(cx, cz), math.atan2(cy, cz)
        lim = 0.5 * math.pi - 1e-6
        if abs(tx) + ax >= lim or abs(ty) + ay >= lim:
            return None
        return self.norm_box(math.tan(tx - ax), math.tan(tx + ax), math.tan(ty - ay), math.tan(ty + ay), pad_px)

    def aabb_box(self, lo: np.ndarray, hi: np.ndarray, cam_r_inv: np.ndarray, cam_t_inv: np.ndarray, near=0.02):
        """Pixel box of a map-frame axis-aligned box seen by the camera, clipped at the near plane."""
        corners = lo + (hi - lo) * _CORNER_BITS
        pc = corners @ cam_r_inv.T + cam_t_inv
        z = pc[:, 2]
        front = z >= near
        if not front.any():
            return None
        p = pc[front]
        if not front.all():
            a, b = _EDGES[:, 0], _EDGES[:, 1]
            cross = front[a] != front[b]
            a, b = a[cross], b[cross]
            lam = (near - z[a]) / (z[b] - z[a])
            p = np.concatenate([p, pc[a] + lam[:, None] * (pc[b] - pc[a])])
        x, y = p[:, 0] / p[:, 2], p[:, 1] / p[:, 2]
        return self.norm_box(float(x.min()), float(x.max()), float(y.min()), float(y.max()))


def segment_blocked(solids, a: np.ndarray, b: np.ndarray, shorten: float, skip: set[int] = frozenset()) -> bool:
    """True if a solid (not in skip) cuts the segment from a to b, the end shortened by `shorten` metres."""
    seg = b - a
    length = float(np.linalg.norm(seg))
    if length <= 1e-9 or not solids:
        return False
    lam_max = max(0.0, 1.0 - shorten / length)
    lo = np.minimum(a, a + lam_max * seg)
    hi = np.maximum(a, a + lam_max * seg)
    # Cheap reject of every solid at once: the segment's bounding box misses the solid's.
    los = np.array([s.lo for s in solids])
    his = np.array([s.hi for s in solids])
    near = np.flatnonzero(np.all(hi >= los, axis=1) & np.all(lo <= his, axis=1))
    for i in near:
        s = solids[i]
        if s.obj in skip:
            continue
        t = s.hit_t(a, seg)
        if 0.0 < t < lam_max:
            return True
    return False


def segment_hits_spheres(
    a: np.ndarray, b: np.ndarray, shorten: float, centres: np.ndarray, radius: float, skip: int = -1
) -> bool:
    """True if any sphere (centres (N, 3), common radius; not index skip) cuts segment a -> b shortened."""
    seg = b - a
    length = float(np.linalg.norm(seg))
    if length <= 1e-9 or len(centres) == 0:
        return False
    lam_max = max(0.0, 1.0 - shorten / length)
    p = a - centres  # (N, 3)
    qa = float(seg @ seg)
    qb = p @ seg
    qc = np.einsum("ij,ij->i", p, p) - radius * radius
    disc = qb * qb - qa * qc
    with np.errstate(invalid="ignore"):
        t = (-qb - np.sqrt(np.maximum(disc, 0.0))) / qa
    hit = (disc >= 0) & (t > 0) & (t < lam_max) & (qc > 0)
    if 0 <= skip < len(hit):
        hit[skip] = False
    return bool(np.any(hit))


def ellipse_of_sphere(c: np.ndarray, radius: float) -> tuple[np.ndarray, float] | None:
    """Image ellipse of a sphere at optical centre c, in normalised coords (x/z, y/z).

    Returns ((x0, x1, y0, y1) bounding box, area) or None when the sphere is not fully in front.
    """
    if c[2] <= radius * 1.02:
        return None
    d2 = float(c @ c)
    q = (d2 - radius * radius) * np.eye(3) - np.outer(c, c)
    m_det = q[0, 0] * q[1, 1] - q[0, 1] ** 2
    if m_det <= 0.0:
        return None
    area = math.pi * (-np.linalg.det(q)) / m_det**1.5
    qi = np.linalg.inv(q)
    bx = math.sqrt(max(qi[0, 2] ** 2 - qi[0, 0] * qi[2, 2], 0.0))
    by = math.sqrt(max(qi[1, 2] ** 2 - qi[1, 1] * qi[2, 2], 0.0))
    xs = sorted(((qi[0, 2] - bx) / qi[2, 2], (qi[0, 2] + bx) / qi[2, 2]))
    ys = sorted(((qi[1, 2] - by) / qi[2, 2], (qi[1, 2] + by) / qi[2, 2]))
    return np.array([xs[0], xs[1], ys[0], ys[1]]), float(area)
