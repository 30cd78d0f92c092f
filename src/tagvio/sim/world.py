"""The simulated scene: textured rectangles (room, boxes) and tag decals, in the world frame w.

A :class:`Plane` is a one-sided rectangle ``o + a e_u + b e_v`` with ``a in [0, width]``,
``b in [0, height]`` (metres), seen from the side its normal ``n = e_u x e_v`` points to. Its
texture is stored so that texel ``(row, col)`` has its centre at ``a = (col + 0.5) * texel``,
``b = (row + 0.5) * texel``. Tags are separate planes (decals) lying exactly on their host plane;
they win depth ties. Room planes face inwards, box faces outwards.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass, replace
from functools import cached_property, lru_cache

import numpy as np
from numpy.typing import NDArray

from tagvio.errors import ScenarioError
from tagvio.io.tagmap import TagMap, TagSpec
from tagvio.sim.spec import BoxSpec, RoomSpec, TagPlacement, WorldSpec
from tagvio.sim.texture import TAG_FAMILIES, mip_pyramid, procedural_texture, tag_bits, texture_shapes

FloatArray = NDArray[np.float64]
F32 = NDArray[np.float32]

__all__ = ["Plane", "World", "build_world"]

_TAG_TEXELS_PER_CELL = 16


@dataclass(frozen=True)
class Plane:
    """A textured one-sided rectangle in w (see the module docstring)."""

    name: str
    origin: FloatArray  # (3,)
    e_u: FloatArray  # (3,) unit
    e_v: FloatArray  # (3,) unit, orthogonal to e_u
    width: float
    height: float
    texel: float  # m per texel at mip level 0
    texture_seed: int = 0
    is_tag: bool = False
    tag_key: tuple[str, int] | None = None
    is_room: bool = False  # a face of the (convex) room: it never hides anything inside the room

    @property
    def texture_shape(self) -> tuple[int, int]:
        """(rows, cols) of the level-0 texture."""
        return (
            max(2, int(np.ceil(self.height / self.texel - 1e-9))),
            max(2, int(np.ceil(self.width / self.texel - 1e-9))),
        )

    @property
    def mips(self) -> tuple[F32, ...]:
        """The texture's mip pyramid, made on first use and cached."""
        if self.tag_key is not None:
            return _tag_mips(*self.tag_key)
        return _surface_mips(self.texture_shape, self.texture_seed, self.texel)

    @cached_property
    def normal(self) -> FloatArray:
        """Unit normal ``e_u x e_v`` (the visible side)."""
        return np.cross(self.e_u, self.e_v)

    def corners_w(self) -> FloatArray:
        """The four corners (4, 3) in w."""
        a = np.array([0.0, self.width, self.width, 0.0])
        b = np.array([0.0, 0.0, self.height, self.height])
        return self.origin + a[:, None] * self.e_u + b[:, None] * self.e_v

    def frame(self) -> FloatArray:
        """T_w_p (4, 4): origin at ``origin``, x = e_u, y = e_v, z = normal."""
        T = np.eye(4)
        T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = self.e_u, self.e_v, self.normal, self.origin
        return T


@dataclass(frozen=True)
class World:
    """All planes (surfaces first, then tag decals), the true tag poses and texture landmarks."""

    planes: tuple[Plane, ...]
    tag_map: TagMap  # T_m_t
    T_w_m: FloatArray  # (4, 4) pose of the tag map frame in w
    landmarks_w: FloatArray  # (M, 3) corners of texture rectangles

    @property
    def surfaces(self) -> tuple[Plane, ...]:
        return tuple(p for p in self.planes if not p.is_tag)

    def tag_poses_w(self) -> dict[tuple[str, int], FloatArray]:
        """T_w_t of every tag."""
        return {t.key: self.T_w_m @ t.T_m_t for t in self.tag_map.tags}

    def occluders(self) -> list[int]:
        """Indices of the planes that can hide something inside the room (box faces)."""
        return [i for i, p in enumerate(self.planes) if not p.is_tag and not p.is_room]

    def intersect(
        self, origins: FloatArray, dirs: FloatArray, indices: list[int] | None = None
    ) -> tuple[FloatArray, NDArray[np.int64]]:
        """Nearest hit of rays ``origins + s * dirs`` (N, 3) with the front of any plane (or of
        ``indices`` only).

        Returns ``s`` (N,) (inf where nothing is hit) and the plane index (N,) (-1 where none).
        Tag decals win ties with their host plane.
        """
        n = origins.shape[0]
        best = np.full(n, np.inf)
        idx = np.full(n, -1, dtype=np.int64)
        for k in range(len(self.planes)) if indices is None else indices:
            p = self.planes[k]
            nrm = p.normal
            denom = dirs @ nrm
            off = (origins - p.origin) @ nrm
            with np.errstate(divide="ignore", invalid="ignore"):
                s = -off / denom
            hit_pt = origins + s[:, None] * dirs - p.origin
            a, b = hit_pt @ p.e_u, hit_pt @ p.e_v
            ok = (denom < 0) & (off > 0) & (s > 0) & (a >= 0) & (a <= p.width) & (b >= 0) & (b <= p.height)
            closer = s < best * (1.0 + 1e-9) if p.is_tag else s < best
            upd = ok & closer
            best[upd], idx[upd] = s[upd], k
        return best, idx


@lru_cache(maxsize=64)
def _surface_mips(shape: tuple[int, int], seed: int, texel: float) -> tuple[F32, ...]:
    return mip_pyramid(procedural_texture(shape, seed, texel_m=texel))


@lru_cache(maxsize=1024)
def _tag_mips(family: str, tag_id: int) -> tuple[F32, ...]:
    bits = np.flipud(tag_bits(family, tag_id)).astype(np.float32)  # row index grows with b (up)
    tex = np.kron(bits, np.ones((_TAG_TEXELS_PER_CELL, _TAG_TEXELS_PER_CELL), dtype=np.float32))
    return mip_pyramid((tex * 0.88 + 0.05).astype(np.float32))  # printed black and white, not the extremes


def _plane(
    name: str,
    origin: FloatArray,
    e_u: FloatArray,
    e_v: FloatArray,
    w: float,
    h: float,
    texel: float,
    seed: int,
) -> tuple[Plane, FloatArray]:
    plane = Plane(name, origin, e_u, e_v, w, h, texel, seed)
    ab = texture_shapes(plane.texture_shape, seed, texel_m=texel).corner_texels(plane.texture_shape) * texel
    inside = (ab[:, 0] < w) & (ab[:, 1] < h)
    pts = origin + ab[inside, :1] * e_u + ab[inside, 1:2] * e_v
    return plane, pts


def _surface_layout(
    room: RoomSpec | None, boxes: tuple[BoxSpec, ...]
) -> list[tuple[str, FloatArray, FloatArray, FloatArray, float, float]]:
    X, Y, Z = np.eye(3)
    out: list[tuple[str, FloatArray, FloatArray, FloatArray, float, float]] = []
    if room is not None:
        x0, y0, z0 = room.origin
        lx, ly, lz = room.size
        x1, y1, z1 = x0 + lx, y0 + ly, z0 + lz
        out += [
            ("floor", np.array([x0, y0, z0]), X, Y, lx, ly),
            ("wall_north", np.array([x0, y1, z0]), X, Z, lx, lz),
            ("wall_south", np.array([x1, y0, z0]), -X, Z, lx, lz),
            ("wall_east", np.array([x1, y1, z0]), -Y, Z, ly, lz),
            ("wall_west", np.array([x0, y0, z0]), Y, Z, ly, lz),
        ]
        if room.ceiling:
            out.append(("ceiling", np.array([x0, y1, z1]), X, -Y, lx, ly))
    for b in boxes:
        c, s = np.cos(b.yaw_rad), np.sin(b.yaw_rad)
        bx, by = np.array([c, s, 0.0]), np.array([-s, c, 0.0])
        hx, hy, hz = 0.5 * np.asarray(b.size)
        ctr = np.asarray(b.center, dtype=np.float64)
        bottom = ctr - hz * Z
        out += [
            (f"{b.name}.top", ctr + hz * Z - hx * bx - hy * by, bx, by, 2 * hx, 2 * hy),
            (f"{b.name}.px", bottom + hx * bx - hy * by, by, Z, 2 * hy, 2 * hz),
            (f"{b.name}.nx", bottom - hx * bx + hy * by, -by, Z, 2 * hy, 2 * hz),
            (f"{b.name}.py", bottom + hy * by + hx * bx, -bx, Z, 2 * hx, 2 * hz),
            (f"{b.name}.ny", bottom - hy * by - hx * bx, bx, Z, 2 * hx, 2 * hz),
        ]
    return out


def _tag_plane(tag: TagPlacement, host: Plane) -> tuple[Plane, FloatArray]:
    """The decal plane of a tag and its pose T_w_t."""
    inner, total, *_ = TAG_FAMILIES[tag.family]
    cell = tag.size / inner
    c, s = np.cos(tag.angle_rad), np.sin(tag.angle_rad)
    x_t = c * host.e_u + s * host.e_v
    y_t = -s * host.e_u + c * host.e_v
    center = host.origin + tag.center[0] * host.e_u + tag.center[1] * host.e_v
    T_w_t = np.eye(4)
    T_w_t[:3, 0], T_w_t[:3, 1], T_w_t[:3, 2], T_w_t[:3, 3] = x_t, y_t, host.normal, center
    half = 0.5 * total * cell
    tag_bits(tag.family, tag.tag_id)  # fail early on a bad id
    decal = Plane(
        f"tag:{tag.family}:{tag.tag_id}",
        center - half * x_t - half * y_t,
        x_t,
        y_t,
        total * cell,
        total * cell,
        cell / _TAG_TEXELS_PER_CELL,
        0,
        True,
        (tag.family, tag.tag_id),
    )
    return decal, T_w_t


def _rect_overlap(p: Plane, q: Plane) -> bool:
    """Whether two coplanar rectangles overlap (separating-axis test on their 2-D footprints)."""
    pc, qc = p.corners_w(), q.corners_w()
    for axis in (p.e_u, p.e_v, q.e_u, q.e_v):
        a, b = pc @ axis, qc @ axis
        if a.max() <= b.min() + 1e-9 or b.max() <= a.min() + 1e-9:
            return False
    return True


def build_world(spec: WorldSpec, source: str = "<memory>") -> World:
    """Build planes, textures and tag decals; raises :class:`ScenarioError` for an impossible layout."""
    planes: list[Plane] = []
    landmarks: list[FloatArray] = []
    for name, o, eu, ev, w, h in _surface_layout(spec.room, spec.boxes):
        if w <= 0 or h <= 0:
            raise ScenarioError(f"{source}: world: plane {name!r} has a non-positive size")
        seed = zlib.crc32(f"{spec.seed}:{name}".encode())
        plane, pts = _plane(name, o, eu, ev, w, h, spec.texel_size, seed)
        if "." not in name:  # floor, ceiling, wall_*: the room
            plane = replace(plane, is_room=True)
        planes.append(plane)
        landmarks.append(pts)
    by_name = {p.name: p for p in planes}
    decals: list[Plane] = []
    tag_specs: list[TagSpec] = []
    T_w_ts: list[FloatArray] = []
    placed: list[TagPlacement] = []
    seen: set[tuple[str, int]] = set()
    for tag in spec.all_tags():
        if tag.family not in TAG_FAMILIES:
            raise ScenarioError(
                f"{source}: world.tags: unknown family {tag.family!r}; use one of {sorted(TAG_FAMILIES)}"
            )
        if tag.plane not in by_name:
            raise ScenarioError(
                f"{source}: world.tags: tag {tag.family}:{tag.tag_id} is on plane {tag.plane!r}, "
                f"which does not exist; planes: {sorted(by_name)}"
            )
        if (tag.family, tag.tag_id) in seen:
            raise ScenarioError(f"{source}: world.tags: tag {tag.family}:{tag.tag_id} appears twice")
        if tag.size <= 0:
            raise ScenarioError(f"{source}: world.tags: tag {tag.family}:{tag.tag_id} has size {tag.size}")
        seen.add((tag.family, tag.tag_id))
        host = by_name[tag.plane]
        try:
            decal, T_w_t = _tag_plane(tag, host)
        except ScenarioError as exc:
            raise ScenarioError(f"{source}: world.tags: {exc}") from exc
        ab = (decal.corners_w() - host.origin) @ np.stack([host.e_u, host.e_v], axis=1)
        if ab.min() < -1e-9 or ab[:, 0].max() > host.width + 1e-9 or ab[:, 1].max() > host.height + 1e-9:
            raise ScenarioError(
                f"{source}: world.tags: tag {tag.family}:{tag.tag_id} (with its white border) "
                f"does not fit on plane {tag.plane!r} ({host.width:g} x {host.height:g} m)"
            )
        for other in decals:
            same_plane = (
                abs(float(other.normal @ decal.normal) - 1.0) < 1e-9
                and abs(float((other.origin - decal.origin) @ decal.normal)) < 1e-9
            )
            if same_plane and _rect_overlap(decal, other):
                raise ScenarioError(
                    f"{source}: world.tags: tag {tag.family}:{tag.tag_id} overlaps "
                    f"{other.name[4:]} on plane {tag.plane!r}; move one of them"
                )
        decals.append(decal)
        T_w_ts.append(T_w_t)
        placed.append(tag)
    if spec.tag_map_frame == "world":
        T_w_m = np.eye(4)
    elif spec.tag_map_frame in by_name:
        T_w_m = by_name[spec.tag_map_frame].frame()
    else:
        raise ScenarioError(
            f"{source}: world.tag_map_frame: {spec.tag_map_frame!r} is neither 'world' nor a "
            f"plane; planes: {sorted(by_name)}"
        )
    T_m_w = np.linalg.inv(T_w_m)
    for tag, T_w_t in zip(placed, T_w_ts):
        tag_specs.append(TagSpec(tag.family, tag.tag_id, float(tag.size), T_m_w @ T_w_t))
    lm = np.vstack(landmarks) if landmarks else np.zeros((0, 3))
    for d in decals:  # texture corners under a tag are not visible
        rel = lm - d.origin
        a, b, off = rel @ d.e_u, rel @ d.e_v, rel @ d.normal
        m = 0.01
        under = (np.abs(off) < 1e-6) & (a > -m) & (a < d.width + m) & (b > -m) & (b < d.height + m)
        lm = lm[~under]
    return World(tuple(planes + decals), TagMap(tuple(tag_specs)), T_w_m, lm)
