"""Self-collision: distances between non-adjacent links, and their repulsion.

Geometry: the built-in link primitives (boxes, capsules, cylinders of
:mod:`kmovel.core.robot_model`, which enclose the real links; the tool cylinder is frame
n + 1) and a vertex model sampled evenly over them (``self_collision.n_vertices``). For a
configured pair of frames (a, b), every vertex r of a is measured against the primitives of
b (their exact distance function, the minimum over b's primitives) and every vertex of b
against a's:

.. math::  m_{ab} = \\min_{r \\in a} \\mathrm{sdf}_b(r), \\qquad
           d(a, b) = \\max(m_{ab} - ρ_a,\\; m_{ba} - ρ_b)

Every surface point of link a lies within the covering radius ρ_a of one of its vertices
(measured once per model on a dense surface sample) and sdf is 1-Lipschitz, so d(a, b) is a
LOWER bound of the true surface distance (and m_ab an upper one): the service never believes
two links farther apart than they are. With the default 6000 vertices ρ is 20-23 mm on the IRB1600.

Repulsion: a vertex r of a within ``radius`` of b feels ``(1 - l / R)² n`` with
``l = sdf_b(r)`` and ``n`` the unit direction from b's closest surface point to r (the
quadratic law of :mod:`kmovel.core.forces` against b's surface), and the same for b's
vertices against a. Link n's force is

.. math::  f_n = κ_s \frac{1}{N_n} \\sum_{r \\in n} (1 - l_r / R)^2 \\, n_r

the mean over its vertices, so a link whose every vertex touches another link gets κ_s.

Pairs: frames index ``Chain.link_frames`` (0 base, 1..n links, n + 1 the tool, rigid with
link n). :func:`default_pairs` takes every pair not joined by one joint whose surfaces are
farther apart than ``radius`` at q = 0: the IRB1600's built-in tube of link 4 encloses its
wrist fork, inside which the flange and the tool turn by design, so (4, 6) and (4, 7) drop
out there (axis 5's limits guard them on the real robot).

Work per pass: pairs whose bounding spheres are farther apart than the cut, and pairs that
the capsule reach test of :mod:`kmovel.core.self_reach` finds out of reach, report nothing
and push nothing; only the other pairs' items are launched, listed in ascending order (so
the CPU's sums run in the same order as a launch over every item, bit for bit).

Warp on ``cpu`` or ``cuda``; the numpy twin is :func:`reference_self_distances`.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
import warp as wp

from kmovel.core.kernels.sdf import BOX, CAPSULE, CYLINDER, link_sdf
from kmovel.core.launch import RecordedLaunch
from kmovel.core.self_reach import PairReach
from kmovel.core.types import VertexModel

BIG = wp.constant(1.0e30)
#: Step of the central differences that give the repulsion direction (m).
GRADIENT_STEP = 1.0e-4

wp.set_module_options({"enable_backward": False})


@wp.kernel
def place_self_vertices(
    frames: wp.array(dtype=wp.mat44),
    local: wp.array(dtype=wp.vec3),
    link: wp.array(dtype=wp.int32),
    out: wp.array(dtype=wp.vec3),
):
    """out[i] = frames[link[i]] · local[i]."""
    i = wp.tid()
    out[i] = wp.transform_point(frames[link[i]], local[i])


@wp.kernel
def self_pair_items(
    item_index: wp.array(dtype=wp.int32),
    pos: wp.array(dtype=wp.vec3),
    item_vertex: wp.array(dtype=wp.int32),
    item_pair: wp.array(dtype=wp.int32),
    pair_prim_start: wp.array(dtype=wp.int32),
    pair_prim_end: wp.array(dtype=wp.int32),
    pair_active: wp.array(dtype=wp.int32),
    kind: wp.array(dtype=wp.int32),
    pa: wp.array(dtype=wp.vec3),
    pb: wp.array(dtype=wp.vec3),
    rot: wp.array(dtype=wp.mat33),
    radius: wp.array(dtype=wp.float32),
    centre: wp.array(dtype=wp.vec3),
    bound: wp.array(dtype=wp.float32),
    cut: float,
    r_rep: float,
    h: float,
    item_rho: wp.array(dtype=wp.float32),
    item_link: wp.array(dtype=wp.int32),
    frames: wp.array(dtype=wp.mat44),
    item_d: wp.array(dtype=wp.float32),
    pair_min: wp.array(dtype=wp.float32),
    link_f: wp.array(dtype=wp.vec3),
    link_m: wp.array(dtype=wp.vec3),
):
    """One thread per listed item ``item_index[tid]`` (ordered pair a -> b, vertex r of a):
    l = sdf_b(r) (BIG when the pair's bounding spheres are apart or l >= cut), the
    direction's minimum of l - ρ_a, and the repulsion (1 - l / R)² ∇sdf_b(r) within R summed
    (force, moment) into r's link. ``pair_min`` must be BIG and ``link_f``/``link_m`` zero
    before the launch. The host lists only the items of active pairs, in ascending order:
    the others add nothing, and the CPU's sums then run in the order of a launch over all.
    """
    t = item_index[wp.tid()]
    p = item_pair[t]
    r = pos[item_vertex[t]]
    l = float(BIG)
    f = wp.vec3(0.0)
    if pair_active[p] != 0:
        s0 = pair_prim_start[p]
        s1 = pair_prim_end[p]
        d = link_sdf(r, s0, s1, kind, pa, pb, rot, radius, centre, bound, cut)
        if d < cut:
            l = d
        if d < r_rep and r_rep > 0.0:
            ex = wp.vec3(h, 0.0, 0.0)
            ey = wp.vec3(0.0, h, 0.0)
            ez = wp.vec3(0.0, 0.0, h)
            g = wp.vec3(
                link_sdf(r + ex, s0, s1, kind, pa, pb, rot, radius, centre, bound, BIG)
                - link_sdf(r - ex, s0, s1, kind, pa, pb, rot, radius, centre, bound, BIG),
                link_sdf(r + ey, s0, s1, kind, pa, pb, rot, radius, centre, bound, BIG)
                - link_sdf(r - ey, s0, s1, kind, pa, pb, rot, radius, centre, bound, BIG),
                link_sdf(r + ez, s0, s1, kind, pa, pb, rot, radius, centre, bound, BIG)
                - link_sdf(r - ez, s0, s1, kind, pa, pb, rot, radius, centre, bound, BIG),
            )
            gl = wp.length(g)
            if gl > 0.0:
                w = 1.0 - wp.max(d, 0.0) / r_rep
                f = (w * w / gl) * g
    item_d[t] = l
    if l < BIG:
        wp.atomic_min(pair_min, p, l - item_rho[t])
    if wp.dot(f, f) > 0.0:
        n = item_link[t]
        F = frames[n]
        o = wp.vec3(F[0, 3], F[1, 3], F[2, 3])
        wp.atomic_add(link_f, n, f)
        wp.atomic_add(link_m, n, wp.cross(r - o, f))


# --- the model ---------------------------------------------------------------------------


def adjacent(a: int, b: int, n_joints: int) -> bool:
    """Frames joined by one joint (or rigidly: link n and the tool n + 1 are one body)."""
    a, b = sorted((int(a), int(b)))
    body = lambda f: min(f, n_joints)  # noqa: E731  tool -> link n
    return body(b) - body(a) <= 1


@functools.lru_cache(maxsize=8)
def _self_model(chain_name: str, n: int, tool: tuple | None):
    """(model, primitives, ρ per frame) of the built-in geometry, built once per process."""
    from kmovel.config import ToolConfig
    from kmovel.core import robot_model

    t = None if tool is None else ToolConfig(length=tool[0], radius=tool[1])
    model = robot_model.vertex_model(chain_name, n, t)
    prims = robot_model.model_surface(chain_name, t)
    return model, prims, _covering_radii(model, prims)


@functools.lru_cache(maxsize=16)
def _cached_default_pairs(chain_name: str, n: int, tool: tuple | None, radius: float) -> tuple:
    """:func:`default_pairs` of the built-in model, once per process (settings swaps are cheap)."""
    from kmovel.core.kinematics import chain_by_name

    model, prims, rho = _self_model(chain_name, n, tool)
    return tuple(default_pairs(model, prims, rho, chain_by_name(chain_name), radius))


def _covering_radii(model: VertexModel, prims) -> np.ndarray:
    """(n_frames,) ρ_n: the farthest an exposed surface point of link n lies from its nearest
    vertex (dense R2 samples of each primitive); 0 for frames without vertices."""
    from scipy.spatial import cKDTree

    from kmovel.core import robot_model

    rho = np.zeros(model.n_frames)
    for f in range(model.n_frames):
        verts = model.local[model.link == f].astype(np.float64)
        mine = [p for p in prims if p.frame == f]
        if len(verts) == 0 or not mine:
            continue
        tree = cKDTree(verts)
        for k, prim in enumerate(mine):
            others = [o for j, o in enumerate(mine) if j != k]
            pts = prim.sample(*robot_model.r2_sequence(20_000))
            pts = pts[robot_model._exposed(prim, others, pts)]
            if len(pts):
                rho[f] = max(rho[f], float(tree.query(pts)[0].max()))
    return rho


def link_sdf_numpy(points: np.ndarray, prims, frame: np.ndarray) -> np.ndarray:
    """(M,) distance of base-frame ``points`` to the union of ``prims`` placed by ``frame``."""
    F = np.asarray(frame, dtype=np.float64)
    local = (np.asarray(points, dtype=np.float64) - F[:3, 3]) @ F[:3, :3]
    return np.min([p.sdf(local) for p in prims], axis=0)


def default_pairs(model: VertexModel, prims, rho: np.ndarray, chain, radius: float) -> list:
    """Non-adjacent frame pairs whose surfaces are farther than ``radius`` apart at q = 0."""
    from kmovel.core.robot_model import place_vertices

    F = chain.link_frames(np.zeros(chain.n_joints))
    P = place_vertices(F, model)
    pairs = []
    present = sorted(set(model.link.tolist()))
    for ia, a in enumerate(present):
        for b in present[ia + 1 :]:
            if adjacent(a, b, chain.n_joints):
                continue
            d = _pair_bound(P, model.link, prims, F, rho, a, b)
            if d > radius:
                pairs.append((a, b))
    return pairs


def _pair_bound(P, link, prims, F, rho, a, b) -> float:
    pa_ = [p for p in prims if p.frame == a]
    pb_ = [p for p in prims if p.frame == b]
    m_ab = link_sdf_numpy(P[link == a], pb_, F[b]).min()
    m_ba = link_sdf_numpy(P[link == b], pa_, F[a]).min()
    return float(max(m_ab - rho[a], m_ba - rho[b]))


@dataclass
class SelfCollisionResult:
    """One self-collision pass at one configuration (SI, base frame)."""

    min_distance: float  # lower bound on the closest pair's surface distance; inf if none near
    pair: tuple[int, int] | None  # the closest pair's frames (a, b)
    points: tuple[np.ndarray, np.ndarray] | None  # closest points: a vertex and its foot
    normal: np.ndarray | None  # unit, from b's surface towards a (the direction that opens)
    pair_distances: np.ndarray  # (n_pairs,) bound per configured pair (inf: beyond the cut)
    forces: np.ndarray  # (n_frames, 3) repulsion per link
    moments: np.ndarray  # (n_frames, 3) about each link's origin


class SelfCollision:
    """Self-distance and link-link repulsion on one Warp device (buffers made once)."""

    def __init__(self, settings, chain, device: str = "cpu"):
        wp.init()
        self.device = wp.get_device(device)
        self.chain = chain
        self.update_settings(settings)

    def update_settings(self, settings) -> None:
        sc, rc = settings.self_collision, settings.robot
        self.cfg = sc
        tool = None
        if rc.tool is not None and rc.tool.length > 0 and rc.tool.radius > 0:
            tool = (float(rc.tool.length), float(rc.tool.radius))
        self.model, self.prims, self.rho = _self_model(rc.model, int(sc.n_vertices), tool)
        m = self.model
        present = set(m.link.tolist())
        if sc.pairs:
            pairs = [tuple(p) for p in sc.pairs]
        else:
            pairs = _cached_default_pairs(rc.model, int(sc.n_vertices), tool, float(sc.radius))
        for a, b in pairs:
            if a >= m.n_frames or b >= m.n_frames:
                raise ValueError(f"self_collision pair ({a}, {b}): frames run 0..{m.n_frames - 1}")
        self.pairs = [(min(a, b), max(a, b)) for a, b in pairs if a in present and b in present]
        self._build()

    def _build(self) -> None:
        m, dev = self.model, self.device
        self._cmds = None  # recorded launches hold the previous buffers
        self._views = {}  # numpy views of the CPU buffers (self._host)
        starts = np.searchsorted(m.link, np.arange(m.n_frames + 1)).astype(np.int32)
        local = m.local.astype(np.float64)
        self._centre = np.zeros((m.n_frames, 3))
        self._sphere = np.zeros(m.n_frames)
        for f in range(m.n_frames):
            v = local[starts[f] : starts[f + 1]]
            if len(v):
                c = 0.5 * (v.min(axis=0) + v.max(axis=0))
                self._centre[f] = c
                self._sphere[f] = float(np.linalg.norm(v - c, axis=1).max()) + self.rho[f]
        counts = np.diff(starts).astype(np.float64)
        self._scale = np.where(counts > 0, 1.0 / np.maximum(counts, 1.0), 0.0)
        # primitives sorted by frame: [prim_start[f], prim_start[f + 1]) belong to frame f
        order = sorted(range(len(self.prims)), key=lambda k: self.prims[k].frame)
        self._prims = [self.prims[k] for k in order]
        pf = np.array([p.frame for p in self._prims])
        prim_start = np.searchsorted(pf, np.arange(m.n_frames + 1)).astype(np.int32)
        ordered = [(a, b) for a, b in self.pairs] + [(b, a) for a, b in self.pairs]
        self._ordered = ordered
        iv, ip = [], []
        for k, (a, _) in enumerate(ordered):
            idx = np.arange(starts[a], starts[a + 1], dtype=np.int32)
            iv.append(idx)
            ip.append(np.full(len(idx), k, dtype=np.int32))
        self._item_vertex = np.concatenate(iv) if iv else np.zeros(0, np.int32)
        self._item_pair = np.concatenate(ip) if ip else np.zeros(0, np.int32)
        n_items, n_ord, n_prims = len(self._item_vertex), len(ordered), len(self._prims)
        sizes = [int(starts[a + 1] - starts[a]) for a, _ in ordered]
        self._item_offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
        self._item_link = m.link[self._item_vertex].astype(np.int64)
        a_rho = np.array([self.rho[a] for a, _ in ordered]) if ordered else np.zeros(0)
        self._item_rho = a_rho[self._item_pair] if n_items else np.zeros(0)
        b_of = np.array([b for _, b in ordered], dtype=np.int64)
        arr = lambda a, dt: wp.array(a, dtype=dt, device=dev)  # noqa: E731
        self._local = arr(m.local.astype(np.float32), wp.vec3)
        self._link = arr(m.link.astype(np.int32), wp.int32)
        self._pos = wp.zeros(m.n_vertices, dtype=wp.vec3, device=dev)
        self._frames = wp.zeros(m.n_frames, dtype=wp.mat44, device=dev)
        self._iv = arr(self._item_vertex, wp.int32)
        self._ip = arr(self._item_pair, wp.int32)
        self._p_start = arr(prim_start[b_of].astype(np.int32), wp.int32)
        self._p_end = arr(prim_start[b_of + 1].astype(np.int32), wp.int32)
        self._active = wp.zeros(max(n_ord, 1), dtype=wp.int32, device=dev)
        self._kind = arr(np.array([_kind(p) for p in self._prims], np.int32), wp.int32)
        self._pa = wp.zeros(max(n_prims, 1), dtype=wp.vec3, device=dev)
        self._pb = wp.zeros(max(n_prims, 1), dtype=wp.vec3, device=dev)
        self._rot = wp.zeros(max(n_prims, 1), dtype=wp.mat33, device=dev)
        self._rad = arr(np.array([_radius(p) for p in self._prims], np.float32), wp.float32)
        # each primitive's bounding ball (radius widened by 0.1 mm for float32 rounding)
        self._pc = wp.zeros(max(n_prims, 1), dtype=wp.vec3, device=dev)
        self._is_box = np.array([_kind(p) == BOX for p in self._prims], bool)[:, None]
        bounds = np.array([_ball_radius(p) + 1.0e-4 for p in self._prims], np.float32)
        self._pbound = arr(bounds if n_prims else np.zeros(1, np.float32), wp.float32)
        self._d = wp.zeros(max(n_items, 1), dtype=wp.float32, device=dev)
        self._irho = arr(self._item_rho.astype(np.float32), wp.float32)
        self._ilink = arr(self._item_link.astype(np.int32), wp.int32)
        self._pmin = wp.zeros(max(n_ord, 1), dtype=wp.float32, device=dev)
        self._lf = wp.zeros(m.n_frames, dtype=wp.vec3, device=dev)
        self._lm = wp.zeros(m.n_frames, dtype=wp.vec3, device=dev)
        # per pass: the items of the active pairs, listed in ascending order (self_pair_items)
        self._a_of = np.array([a for a, _ in ordered], dtype=np.int64)
        self._b_of = b_of
        self._pair_items = [
            np.arange(self._item_offsets[k], self._item_offsets[k + 1], dtype=np.int32)
            for k in range(n_ord)
        ]
        self._idx = wp.zeros(max(n_items, 1), dtype=wp.int32, device=dev)
        self._idx_np = np.zeros(max(n_items, 1), np.int32)  # CUDA: staged, then assigned
        self._n_listed = 0
        # per primitive, what placing it needs, as stacked arrays (boxes: centre, half
        # extents, rotation; the others: the axis end points; see _placed_prims)
        self._prim_frame = np.array([p.frame for p in self._prims], dtype=np.int64)
        self._prim_box = np.array([_kind(p) == BOX for p in self._prims], bool)
        self._prim_u = np.array(
            [p.centre if _kind(p) == BOX else p.p0 for p in self._prims], np.float64
        ).reshape(-1, 3, 1)
        self._prim_w = np.array(
            [p.half if _kind(p) == BOX else p.p1 for p in self._prims], np.float64
        ).reshape(-1, 3)
        self._prim_r0 = np.array(
            [p.rotation if _kind(p) == BOX else np.eye(3) for p in self._prims], np.float64
        ).reshape(-1, 3, 3)
        #: beyond this sdf nothing of a pair matters (neither the stop nor the push)
        self._cut = (
            max(float(self.cfg.radius), float(self.cfg.stop_distance))
            + float(self.rho.max())
            + 0.01
        )
        # which pairs can come within the cut at all (capsule bounds, self_reach)
        self._reach = PairReach(m, self._prims, self.pairs, self._cut, dev)

    @property
    def n_pairs(self) -> int:
        return len(self.pairs)

    def _placed_prims(self, F: np.ndarray):
        """(pa, pb, rot) of every primitive placed by the link frames ``F``: boxes (centre,
        half extents, axes), the others (axis end points, identity). Stacked matmuls: the
        same products, bit for bit, as one ``R @ u + t`` per primitive."""
        R = F[self._prim_frame, :3, :3]
        t = F[self._prim_frame, :3, 3]
        box = self._prim_box
        pa = np.matmul(R, self._prim_u)[:, :, 0] + t
        w = self._prim_w
        pb = np.where(box[:, None], w, np.matmul(R, w[:, :, None])[:, :, 0] + t)
        rot = np.where(box[:, None, None], np.matmul(R, self._prim_r0), self._prim_r0)
        return pa, pb, rot

    def compute(self, frames: np.ndarray) -> SelfCollisionResult:
        """Distances and repulsion at link ``frames`` (n_frames, 4, 4) from ``link_frames(q)``."""
        m = self.model
        F = np.asarray(frames, dtype=np.float64)
        if not self._ordered:
            z = np.zeros((m.n_frames, 3))
            return SelfCollisionResult(float("inf"), None, None, None, np.zeros(0), z, z.copy())
        centres = np.einsum("fij,fj->fi", F[:, :3, :3], self._centre) + F[:, :3, 3]
        a_of, b_of = self._a_of, self._b_of
        d = centres[a_of] - centres[b_of]
        gap = np.sqrt(np.add.reduce(d * d, axis=1))  # np.linalg.norm's own sum, less its checks
        gap -= self._sphere[a_of] + self._sphere[b_of]
        active = gap < self._cut
        self._write(self._active, active.astype(np.int32))
        place, items, reach = self._commands()
        n_listed = 0
        if active.any():
            self._write(self._frames, F.astype(np.float32))
            self._fill(self._reach.reach, 0)
            reach.run(self._reach.list_pairs(active[: len(self.pairs)]))
            near = self._host(self._reach.reach)[: len(self.pairs)] != 0
            n_listed = self._list_items(active & np.concatenate([near, near]))
        if not n_listed:  # no item can report or push: what the reduction would give
            z = np.zeros((m.n_frames, 3))
            return SelfCollisionResult(
                float("inf"), None, None, None, np.full(len(self.pairs), np.inf), z, z.copy()
            )
        pa, pb, rot = self._placed_prims(F)
        self._write(self._pc, np.where(self._is_box, pa, 0.5 * (pa + pb)).astype(np.float32))
        self._write(self._pa, pa.astype(np.float32))
        self._write(self._pb, pb.astype(np.float32))
        self._write(self._rot, rot.astype(np.float32))
        self._fill(self._pmin, 1.0e30)
        self._fill(self._lf, 0.0)
        self._fill(self._lm, 0.0)
        place.run(m.n_vertices)
        items.run(n_listed)
        return self._reduce(F)

    def _list_items(self, active: np.ndarray) -> int:
        """Write the items of the ``active`` ordered pairs, ascending, into the item list;
        returns how many."""
        lists = [r for r, on in zip(self._pair_items, active, strict=True) if on]
        n = int(sum(len(r) for r in lists))
        if n:
            if self.device.is_cpu:
                np.concatenate(lists, out=self._host(self._idx)[:n])
            else:
                np.concatenate(lists, out=self._idx_np[:n])
                self._idx.assign(self._idx_np)
        self._n_listed = n
        return n

    def _fill(self, arr, value: float) -> None:
        """Every entry of a device array set to ``value`` (CPU: through the numpy view)."""
        if self.device.is_cpu:
            self._host(arr)[:] = value
        else:
            arr.fill_(value)

    def _host(self, arr) -> np.ndarray:
        """A device array's contents: on the CPU its memory, the numpy view made once (Warp
        builds a new view per ``numpy()`` call); on CUDA a copy."""
        if not self.device.is_cpu:
            return arr.numpy()
        views = self._views
        v = views.get(id(arr))
        if v is None or v[0] is not arr:
            v = views[id(arr)] = (arr, arr.numpy())
        return v[1]

    def _write(self, arr, data: np.ndarray) -> None:
        """Host data into a device array: on the CPU straight into its memory (``assign``
        makes a temporary array per call, a tenth of a millisecond for these few rows)."""
        if self.device.is_cpu:
            self._host(arr)[: len(data)] = data
        else:
            arr.assign(data)

    def _commands(self) -> list:
        """The launches of a pass (placement, items, reach test), recorded once (their
        arguments never change: the buffers are made in ``_build``; packing them costs
        ~0.1 ms a launch on the CPU), as :class:`~kmovel.core.launch.RecordedLaunch`."""
        if getattr(self, "_cmds", None) is None:
            m = self.model
            place = wp.launch(
                place_self_vertices,
                dim=m.n_vertices,
                inputs=[self._frames, self._local, self._link, self._pos],
                device=self.device,
                record_cmd=True,
            )
            items = wp.launch(
                self_pair_items,
                dim=max(len(self._item_vertex), 1),
                inputs=[
                    self._idx,
                    self._pos,
                    self._iv,
                    self._ip,
                    self._p_start,
                    self._p_end,
                    self._active,
                    self._kind,
                    self._pa,
                    self._pb,
                    self._rot,
                    self._rad,
                    self._pc,
                    self._pbound,
                    float(self._cut),
                    float(self.cfg.radius),
                    float(GRADIENT_STEP),
                    self._irho,
                    self._ilink,
                    self._frames,
                ],
                outputs=[self._d, self._pmin, self._lf, self._lm],
                device=self.device,
                record_cmd=True,
            )
            reach = self._reach.command(self._frames)
            self._cmds = [
                RecordedLaunch(place, m.n_vertices),
                RecordedLaunch(items, max(len(self._item_vertex), 1)),
                RecordedLaunch(reach, max(len(self._reach.triplets), 1)),
            ]
        return self._cmds

    def _reduce(self, F) -> SelfCollisionResult:
        n_pairs = len(self.pairs)
        mins = self._host(self._pmin)[: 2 * n_pairs].astype(np.float64)
        mins = np.where(mins < 1e29, mins, np.inf)
        fwd, bwd = mins[:n_pairs], mins[n_pairs:]
        # the bound is the larger of the two directions' minima; inf when neither saw the pair
        dist = np.where(np.isfinite(fwd) | np.isfinite(bwd), np.maximum(fwd, bwd), np.inf)
        s = float(self.cfg.gain) * self._scale[:, None]
        forces = self._host(self._lf).astype(np.float64) * s
        moments = self._host(self._lm).astype(np.float64) * s
        if not np.isfinite(dist).any():
            return SelfCollisionResult(float("inf"), None, None, None, dist, forces, moments)
        k = int(np.argmin(dist))
        o = k if fwd[k] >= bwd[k] else k + n_pairs
        lo, hi = int(self._item_offsets[o]), int(self._item_offsets[o + 1])
        t = lo + int(np.argmin(self._host(self._d)[lo:hi]))
        a, b = self.pairs[k]
        v = self._host(self._pos)[self._item_vertex[t]].astype(np.float64)
        owner, other = self._ordered[o]
        prims = [p for p in self._prims if p.frame == other]
        foot, g = _foot(v, prims, F[other])
        # g points away from `other`: from b towards a when the vertex is a's, else flip
        pts, normal = ((v, foot), g) if owner == a else ((foot, v), -g)
        return SelfCollisionResult(float(dist[k]), (a, b), pts, normal, dist, forces, moments)


def _kind(p) -> int:
    from kmovel.core.robot_model import Box, Capsule

    if isinstance(p, Box):
        return BOX
    return CAPSULE if isinstance(p, Capsule) else CYLINDER


def _radius(p) -> float:
    return 0.0 if _kind(p) == BOX else float(p.radius)


def _ball_radius(p) -> float:
    """Radius of a ball about the primitive's centre (box centre, axis midpoint) holding it."""
    if _kind(p) == BOX:
        return float(np.linalg.norm(p.half))
    half = 0.5 * float(np.linalg.norm(np.subtract(p.p1, p.p0)))
    r = float(p.radius)
    return half + r if _kind(p) == CAPSULE else float(np.hypot(half, r))


def sdf_gradient_numpy(points: np.ndarray, prims, frame, h: float = GRADIENT_STEP) -> np.ndarray:
    """(M, 3) central-difference gradient of :func:`link_sdf_numpy`."""
    P = np.asarray(points, dtype=np.float64)
    g = np.zeros_like(P)
    for k in range(3):
        e = np.zeros(3)
        e[k] = h
        g[:, k] = link_sdf_numpy(P + e, prims, frame) - link_sdf_numpy(P - e, prims, frame)
    return g


def _foot(v: np.ndarray, prims, frame) -> tuple[np.ndarray, np.ndarray]:
    """The primitives' surface point nearest ``v`` and the unit gradient there (pointing out)."""
    d = link_sdf_numpy(v[None], prims, frame)[0]
    g = sdf_gradient_numpy(v[None], prims, frame)[0]
    n = float(np.linalg.norm(g))
    if n == 0:
        return v.copy(), np.zeros(3)
    g = g / n
    return v - d * g, g


# --- numpy reference -----------------------------------------------------------------------


def reference_self_distances(
    points: np.ndarray, link: np.ndarray, prims, frames, pairs, rho, radius: float
) -> tuple[np.ndarray, np.ndarray]:
    """Brute force over every vertex: (n_pairs,) bounds d(a, b) and (N, 3) per-vertex
    repulsion (1 - l / R)² ∇sdf summed over the pairs each vertex belongs to."""
    P = np.asarray(points, dtype=np.float64)
    lk = np.asarray(link)
    dist = np.full(len(pairs), np.inf)
    force = np.zeros_like(P)
    for k, (a, b) in enumerate(pairs):
        mins = []
        for own, other in ((a, b), (b, a)):
            idx = np.nonzero(lk == own)[0]
            mine = [p for p in prims if p.frame == other]
            d = link_sdf_numpy(P[idx], mine, frames[other])
            mins.append(d.min() - rho[own])
            near = d < radius
            if near.any():
                g = sdf_gradient_numpy(P[idx[near]], mine, frames[other])
                w = (1.0 - np.maximum(d[near], 0.0) / radius) ** 2
                gl = np.linalg.norm(g, axis=1, keepdims=True)
                force[idx[near]] += np.where(gl > 0, w[:, None] * g / np.where(gl > 0, gl, 1), 0)
        dist[k] = max(mins)
    return dist, force
