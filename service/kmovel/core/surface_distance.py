"""The minimum distance exact to the link surface: per link, from its primitives to the
occupied obstacle voxels, after the force sum (the force law itself is left as it was).

The force sum gives, per link n, the vertex distance d_n = min over its vertices r and the
obstacle voxel centres c within r_max of |r - c|. The force vertices sample the link's
surface primitives, so the distance of link n's solid S_n (the union of its primitives) to a
voxel box B(c) of half edge h can be bounded from below by its signed distance function:

.. math::  \\mathrm{dist}(S_n, B(c)) \\ge \\mathrm{sdf}_n(c) - \\sqrt{3}\\,h

(sdf is 1-Lipschitz and every point of the box is within √3 h of its centre), and is at most
sdf_n(c) - h (the box holds the ball of radius h about c), so this lower bound is within
(√3 - 1) h (3.7 mm at 10 mm voxels) of the exact surface-to-box distance, on the safe side.
The stage reports, per link,

.. math::  D_n = \\min\\big(d_n,\\; \\max(0, \\min_c \\mathrm{sdf}_n(c) - \\sqrt{3}\\,h)\\big)

and the service STOPs on min_n D_n, so STOP fires no later than on the vertex distance.

**Which voxels can be the minimum** (why a few are enough). Let ρ_n be the covering radius
of link n's vertices: every point of the boundary of S_n lies within ρ_n of one of them
(:func:`covering_radii`). Take the minimising centre c* outside S_n and its closest boundary
point y, |c* - y| = sdf_n(c*). Some vertex r_i has |r_i - y| ≤ ρ_n, so

.. math::  |r_i - c^*| \\le \\mathrm{sdf}_n(c^*) + ρ_n \\le \\mathrm{sdf}_n(c_v) + ρ_n
           \\le d_n + ρ_n =: R_n

where c_v is the voxel of the vertex distance (sdf_n(c_v) ≤ |r_v - c_v| = d_n because the
vertex r_v lies on the surface). Hence (when R_n < r_max, so the force sum saw c*) that vertex
has its own nearest-obstacle distance ≤ R_n, and c* lies within R_n of it. The kernel takes the
vertices of link n with dmin_i ≤ R_n, the box around them grown by R_n, and evaluates sdf_n on
every obstacle voxel inside that box: a superset of the candidates and a subset of all voxels,
so the minimum over it is the minimum over all voxels. ``tests/core/test_surface_distance.py``
checks it against the brute-force minimum over every voxel.

Two limits, both on the safe side of the vertex distance (D_n ≤ d_n always holds):

- R_n ≥ r_max (a link whose nearest obstacle is within ρ_n of the force range): a vertex with
  no obstacle within r_max is not a candidate, so the minimum may be missed and D_n lies
  between the exact value and d_n;
- a voxel inside S_n deeper than d_n (self-removal drops those) need not be found; voxels
  inside the solid closer to its boundary than d_n are, and give D_n = 0.

A link the force sum found no obstacle for (d_n none) stays without a distance, as before.
Robots without primitives (URDF meshes) keep the vertex distance: the pipeline builds no
stage for them. Warp on ``cpu`` and ``cuda`` (kernels :mod:`kmovel.core.kernels.surface`);
the numpy twin is :func:`surface_distances_numpy`.
"""

from __future__ import annotations

import math

import numpy as np

from kmovel.core import robot_model
from kmovel.core.kernels import surface as KS
from kmovel.core.types import VertexModel

#: CUDA threads per link of the scan (a link's query box may hold a few thousand voxels).
CUDA_SLICES = 64
#: Surface samples per primitive for the covering radius (two independent sets).
COVER_SAMPLES = 10_000
#: m added to every reach: the float32 placement of vertices and frames on the device.
REACH_EPS = 1.0e-4


def _closed(prim):
    """The primitive as its sdf sees it: a cylinder with both end discs (an open tube's sdf is
    still the closed solid's, so its discs are boundary the vertices must cover)."""
    if isinstance(prim, robot_model.Cylinder) and not (prim.cap0 and prim.cap1):
        return robot_model.Cylinder(prim.frame, prim.p0, prim.p1, prim.radius)
    return prim


def _boundary_samples(prims, frame: int, shift_seed: int) -> np.ndarray:
    """Points on the boundary of frame ``frame``'s union of (closed) primitives."""
    mine = [_closed(p) for p in prims if p.frame == frame]
    rng = np.random.default_rng(shift_seed)
    out = []
    for k, prim in enumerate(mine):
        others = [o for j, o in enumerate(mine) if j != k]
        p = prim.sample(*robot_model.r2_sequence(COVER_SAMPLES, 0, rng.random(2)))
        out.append(p[robot_model._exposed(prim, others, p)])
    return np.concatenate(out) if out else np.zeros((0, 3))


def covering_radii(model: VertexModel, prims) -> np.ndarray:
    """(n_frames,) m: per frame, a bound of the distance from any boundary point of the
    frame's solid to its nearest vertex (0 for a frame without vertices or primitives).

    Measured on a dense boundary sample S (max nearest-vertex distance ρ_S), plus the
    sample's own gap δ, the largest distance from a second, independently shifted sample to
    its nearest point of S: nearest-vertex distance is 1-Lipschitz, so a boundary point within
    δ of S is within ρ_S + δ of a vertex.
    """
    from scipy.spatial import cKDTree

    rho = np.zeros(model.n_frames)
    local = model.local.astype(np.float64)
    for f in range(model.n_frames):
        verts = local[model.link == f]
        if len(verts) == 0 or not any(p.frame == f for p in prims):
            continue
        a = _boundary_samples(prims, f, 2 * f + 1)
        b = _boundary_samples(prims, f, 2 * f + 2)
        rho_s = float(cKDTree(verts).query(a)[0].max())
        gap = float(cKDTree(a).query(b)[0].max())
        rho[f] = rho_s + gap
    return rho


def _ball_radius(prim) -> tuple[np.ndarray, float]:
    """A ball (centre, radius) in the link frame that holds the primitive."""
    if isinstance(prim, robot_model.Box):
        return np.asarray(prim.centre, float), float(np.linalg.norm(prim.half))
    a, b = np.asarray(prim.p0, float), np.asarray(prim.p1, float)
    half = 0.5 * float(np.linalg.norm(b - a))
    r = float(prim.radius)
    if isinstance(prim, robot_model.Capsule):
        return 0.5 * (a + b), half + r
    return 0.5 * (a + b), float(np.hypot(half, r))


def primitive_table(prims, n_frames: int) -> dict[str, np.ndarray]:
    """The primitives sorted by frame, as the kernel's arrays (link frames, float32)."""
    order = sorted(range(len(prims)), key=lambda k: prims[k].frame)
    ps = [_closed(prims[k]) for k in order]
    frames = np.array([p.frame for p in ps], dtype=np.int64)
    t = {
        "prim_start": np.searchsorted(frames, np.arange(n_frames + 1)).astype(np.int32),
        "kind": np.zeros(len(ps), np.int32),
        "pa": np.zeros((len(ps), 3), np.float32),
        "pb": np.zeros((len(ps), 3), np.float32),
        "rot": np.tile(np.eye(3, dtype=np.float32), (len(ps), 1, 1)),
        "radius": np.zeros(len(ps), np.float32),
        "centre": np.zeros((len(ps), 3), np.float32),
        "bound": np.zeros(len(ps), np.float32),
    }
    for k, p in enumerate(ps):
        if isinstance(p, robot_model.Box):
            t["kind"][k] = KS.BOX
            t["pa"][k], t["pb"][k], t["rot"][k] = p.centre, p.half, p.rotation
        else:
            t["kind"][k] = KS.CAPSULE if isinstance(p, robot_model.Capsule) else KS.CYLINDER
            t["pa"][k], t["pb"][k], t["radius"][k] = p.p0, p.p1, p.radius
        c, r = _ball_radius(p)
        # the ball bound is only a shortcut: grown a little so float32 never prunes the minimum
        t["centre"][k], t["bound"][k] = c, r + 1e-4
    return t


_RADII: dict[tuple, tuple] = {}  # (id(model), prims) -> (model, rho): models are cached


def _cached_radii(model: VertexModel, prims: tuple) -> np.ndarray:
    key = (id(model), prims)
    hit = _RADII.get(key)
    if hit is None or hit[0] is not model:
        if len(_RADII) >= 16:
            _RADII.pop(next(iter(_RADII)))
        hit = (model, covering_radii(model, prims))
        _RADII[key] = hit
    return hit[1]


class SurfaceDistanceStage:
    """Per-link surface distances of one pipeline, written over the force stage's vertex
    distances (``forces.out[:, 6]``) on the device; nothing else of the force result moves.

    Parameters
    ----------
    forces : the pipeline's :class:`~kmovel.core.force_stage.ForceStage`
    prims : the primitives ``forces.model`` was sampled on (link frames, m)
    voxel_size : m, the map's voxel edge
    all_links : make every link's distance exact, not only those that can be the minimum
    """

    def __init__(self, forces, prims, voxel_size: float, all_links: bool = False):
        L = forces.ctx.launcher
        wp = L.wp
        self.forces = forces
        self.prims = tuple(prims)
        model = forces.model
        nf = model.n_frames
        #: every link exact (False: those that can hold the overall minimum; the others keep
        #: their vertex distance, within reach + half diagonal of exact, as before)
        self.all_links = bool(all_links)
        self.slices = CUDA_SLICES if L.is_cuda else 1
        self.half_diagonal = 0.5 * math.sqrt(3.0) * float(voxel_size)
        self.rho = _cached_radii(model, self.prims)
        self._reach = L.array((self.rho + REACH_EPS).astype(np.float32), wp.float32)
        t = primitive_table(self.prims, nf)
        self._prim_start = L.array(t["prim_start"], wp.int32)
        self._kind = L.array(t["kind"], wp.int32)
        self._pa = L.array(t["pa"], wp.vec3)
        self._pb = L.array(t["pb"], wp.vec3)
        self._rot = L.array(t["rot"], wp.mat33)
        self._radius = L.array(t["radius"], wp.float32)
        self._centre = L.array(t["centre"], wp.vec3)
        self._bound = L.array(t["bound"], wp.float32)
        self._part = L.zeros(nf * self.slices, wp.float32)

    def ops(self, frames) -> None:
        """Device half, after the force stage's per-link reduction and before its download."""
        fs = self.forces
        L = fs.ctx.launcher
        ob = fs.obstacles.bins
        nf = fs.model.n_frames
        L.launch(
            KS.surface_scan,
            nf * self.slices,
            [
                fs.vertices.pos,
                fs._dmin2,
                fs._link_start,
                fs.out,
                self._reach,
                frames,
                self._prim_start,
                self._kind,
                self._pa,
                self._pb,
                self._rot,
                self._radius,
                self._centre,
                self._bound,
                ob,
                ob.count,
                ob.start,
                ob.lo,
                ob.hi,
                ob.pts,
                self.slices,
                float(self.half_diagonal),
                int(self.all_links),
                self._part,
            ],
        )
        L.launch(
            KS.surface_finish, nf, [self._part, self.slices, float(self.half_diagonal), fs.out]
        )


def surface_prims(robot, meshes, force_model) -> tuple | None:
    """The primitives a pipeline's force model was sampled on, or None (vertex distance).

    Built-in robots: :func:`~kmovel.core.robot_model.model_surface` of ``robot.model`` and
    the tool. A robot from meshes, or a force model handed in without its primitives: None.
    """
    if meshes is not None or force_model is not None or robot.urdf is not None:
        return None
    return robot_model.model_surface(robot.model, robot.tool)


def surface_distances_numpy(
    frames: np.ndarray,
    model: VertexModel,
    prims,
    obstacles: np.ndarray,
    voxel_size: float,
    r_max: float,
    rho: np.ndarray | None = None,
) -> np.ndarray:
    """(n_frames,) the stage's per-link distances by brute force over every obstacle voxel
    (-1 where the link has no obstacle within r_max of a vertex), float64.

    d_n from every vertex to every voxel centre within r_max, then
    min(d_n, max(0, min over all voxels of sdf_n(c) - √3 h)). With the covering radii
    ``rho`` (a stage that is not ``all_links``): a link whose d_n - rho_n - √3 h exceeds the
    least d_n keeps d_n, as the stage does.
    """
    from scipy.spatial import cKDTree

    P = robot_model.place_vertices(frames, model)
    C = np.asarray(obstacles, dtype=np.float64).reshape(-1, 3)
    out = np.full(model.n_frames, -1.0)
    if len(C) == 0:
        return out
    dist, _ = cKDTree(C).query(P)
    hd = 0.5 * math.sqrt(3.0) * voxel_size
    for n in range(model.n_frames):
        dn = dist[model.link == n]
        dn = dn[dn < r_max]
        if len(dn):
            out[n] = float(dn.min())
    has = out >= 0
    least = out[has].min() if has.any() else np.inf
    for n in np.flatnonzero(has):
        d = out[n]
        if rho is not None and d - (rho[n] + REACH_EPS) - hd > least:
            continue
        link_prims = [_closed(p) for p in prims if p.frame == n]
        if link_prims:
            F = np.asarray(frames[n], dtype=np.float64)
            local = (C - F[:3, 3]) @ F[:3, :3]
            sdf = np.min([p.sdf(local) for p in link_prims], axis=0).min()
            d = min(d, max(sdf - hd, 0.0))
        out[n] = d
    return out
