"""Which link pairs of the self-collision pass can be within its cut at all.

The pass (:mod:`kmovel.core.self_collision`) measures every vertex of link a against the
primitives of link b; a vertex farther than the cut from all of them reports nothing and
pushes nothing. This module finds, per pair, whether ANY vertex of either link can be that
near, from capsules that enclose the geometry:

- every primitive lies in a capsule (segment, radius): a capsule is its own, a cylinder lies
  in the capsule of its axis and radius, a box in the capsule along its longest axis with
  radius the hypotenuse of the two other half extents; a primitive's distance function is
  at least its capsule's (X ⊂ C gives sdf_X ≥ sdf_C), i.e. ``|p - segment| - radius``;
- every vertex of link a lies within R_i of the segment of one capsule i of a (each vertex
  is given to the capsule it lies nearest, R_i the farthest it holds; a link with vertices
  but no primitive gets one point "segment" at their centre);

so ``sdf_b(v) >= dist(segment_i, segment_k) - R_i - r_k`` for every vertex v of a held by i
and every primitive k of b. A pair none of whose (i, k) comes within the cut (plus a 1 mm
margin for the kernel's float32) need not be launched: its items would report BIG and add
nothing, bit for bit. Warp kernel :func:`pair_reach` (``cpu``/``cuda``); the numpy twin is
:func:`reachable_numpy`.
"""

from __future__ import annotations

import numpy as np
import warp as wp

#: m beyond the cut that a pair is still launched: far more than float32 rounding.
REACH_MARGIN = 1.0e-3

wp.set_module_options({"enable_backward": False})


@wp.func
def segment_distance(p1: wp.vec3, q1: wp.vec3, p2: wp.vec3, q2: wp.vec3) -> float:
    """Distance between segments p1-q1 and p2-q2 (Ericson, Real-Time Collision Detection
    5.1.9; degenerate segments are points)."""
    d1 = q1 - p1
    d2 = q2 - p2
    r = p1 - p2
    a = wp.dot(d1, d1)
    e = wp.dot(d2, d2)
    f = wp.dot(d2, r)
    eps = 1.0e-12
    s = wp.float32(0.0)
    t = wp.float32(0.0)
    if a <= eps and e <= eps:
        s = 0.0
        t = 0.0
    elif a <= eps:
        s = 0.0
        t = wp.clamp(f / e, 0.0, 1.0)
    else:
        c = wp.dot(d1, r)
        if e <= eps:
            t = 0.0
            s = wp.clamp(-c / a, 0.0, 1.0)
        else:
            b = wp.dot(d1, d2)
            denom = a * e - b * b
            if denom > eps:
                s = wp.clamp((b * f - c * e) / denom, 0.0, 1.0)
            t = (b * s + f) / e
            if t < 0.0:
                t = 0.0
                s = wp.clamp(-c / a, 0.0, 1.0)
            elif t > 1.0:
                t = 1.0
                s = wp.clamp((b - c) / a, 0.0, 1.0)
    return wp.length((p1 + s * d1) - (p2 + t * d2))


@wp.kernel
def pair_reach(
    listed: wp.array(dtype=wp.int32),
    frames: wp.array(dtype=wp.mat44),
    src_frame: wp.array(dtype=wp.int32),
    src_p0: wp.array(dtype=wp.vec3),
    src_p1: wp.array(dtype=wp.vec3),
    src_r: wp.array(dtype=wp.float32),
    tgt_frame: wp.array(dtype=wp.int32),
    tgt_p0: wp.array(dtype=wp.vec3),
    tgt_p1: wp.array(dtype=wp.vec3),
    tgt_r: wp.array(dtype=wp.float32),
    trip_src: wp.array(dtype=wp.int32),
    trip_tgt: wp.array(dtype=wp.int32),
    trip_pair: wp.array(dtype=wp.int32),
    limit: float,
    reach: wp.array(dtype=wp.int32),
):
    """One thread per listed triplet ``listed[tid]`` (source capsule, target capsule, pair):
    ``reach[pair] = 1`` when the placed segments are nearer than ``limit + R_src + r_tgt``
    (``reach`` zero before)."""
    t = listed[wp.tid()]
    i = trip_src[t]
    k = trip_tgt[t]
    A = frames[src_frame[i]]
    B = frames[tgt_frame[k]]
    d = segment_distance(
        wp.transform_point(A, src_p0[i]),
        wp.transform_point(A, src_p1[i]),
        wp.transform_point(B, tgt_p0[k]),
        wp.transform_point(B, tgt_p1[k]),
    )
    if d - src_r[i] - tgt_r[k] < limit:
        reach[trip_pair[t]] = 1


#: A box is held by BOX_SPLIT x BOX_SPLIT capsules along its longest axis (one per cell of
#: its cross-section): a radius 1 / BOX_SPLIT of the one capsule around it.
BOX_SPLIT = 3


def primitive_capsules(prim) -> list[tuple[np.ndarray, np.ndarray, float]]:
    """[(p0, p1, radius)] in the primitive's frame of capsules whose union holds it."""
    from kmovel.core.robot_model import Box

    if not isinstance(prim, Box):
        return [
            (np.asarray(prim.p0, np.float64), np.asarray(prim.p1, np.float64), float(prim.radius))
        ]
    half = np.asarray(prim.half, dtype=np.float64)
    i, j, k = np.argsort(half)[::-1]
    R = np.asarray(prim.rotation, dtype=np.float64)
    c = np.asarray(prim.centre, dtype=np.float64)
    axis = R[:, i] * half[i]
    n = BOX_SPLIT
    hj, hk = half[j] / n, half[k] / n  # the cells' half extents
    out = []
    for a in range(n):
        for b in range(n):
            m = c + R[:, j] * (hj * (2 * a + 1) - half[j]) + R[:, k] * (hk * (2 * b + 1) - half[k])
            out.append((m - axis, m + axis, float(np.hypot(hj, hk))))
    return out


def point_segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(M,) distance of points ``p`` (M, 3) to the segment a-b."""
    ab = b - a
    L2 = float(ab @ ab)
    t = np.zeros(len(p)) if L2 == 0 else np.clip((p - a) @ ab / L2, 0.0, 1.0)
    return np.linalg.norm(p - (a + t[:, None] * ab), axis=1)


def segment_distance_numpy(p1, q1, p2, q2) -> float:
    """Twin of :func:`segment_distance` (float64)."""
    p1, q1, p2, q2 = (np.asarray(v, dtype=np.float64) for v in (p1, q1, p2, q2))
    d1, d2, r = q1 - p1, q2 - p2, p1 - p2
    a, e, f = d1 @ d1, d2 @ d2, d2 @ r
    eps = 1.0e-12
    s = t = 0.0
    if a <= eps and e <= eps:
        pass
    elif a <= eps:
        t = float(np.clip(f / e, 0.0, 1.0))
    else:
        c = d1 @ r
        if e <= eps:
            s = float(np.clip(-c / a, 0.0, 1.0))
        else:
            b = d1 @ d2
            denom = a * e - b * b
            if denom > eps:
                s = float(np.clip((b * f - c * e) / denom, 0.0, 1.0))
            t = (b * s + f) / e
            if t < 0.0:
                t, s = 0.0, float(np.clip(-c / a, 0.0, 1.0))
            elif t > 1.0:
                t, s = 1.0, float(np.clip((b - c) / a, 0.0, 1.0))
    return float(np.linalg.norm((p1 + s * d1) - (p2 + t * d2)))


class PairReach:
    """The reach test of one self-collision model on one Warp device.

    Parameters
    ----------
    model : the self-collision vertex model (``local``, ``link``, ``n_frames``)
    prims : its primitives (each with ``frame``)
    pairs : the configured (a, b) frame pairs
    limit : the pass's cut (m); pairs are kept up to ``limit + REACH_MARGIN``
    """

    def __init__(self, model, prims, pairs, limit: float, device):
        self.device = device
        self.n_pairs = len(pairs)
        self.limit = float(limit) + REACH_MARGIN
        caps = [(p.frame, *c) for p in prims for c in primitive_capsules(p)]
        tgt = caps
        src = []  # (frame, p0, p1, R) holding every vertex
        local = np.asarray(model.local, dtype=np.float64)
        link = np.asarray(model.link)
        for f in range(model.n_frames):
            v = local[link == f]
            if not len(v):
                continue
            mine = [k for k, cap in enumerate(caps) if cap[0] == f]
            if not mine:
                c = 0.5 * (v.min(axis=0) + v.max(axis=0))
                src.append((f, c, c, float(np.linalg.norm(v - c, axis=1).max())))
                continue
            dist = np.stack([point_segment_distance(v, *caps[k][1:3]) for k in mine], axis=1)
            nearest = np.argmin(dist - np.array([caps[k][3] for k in mine])[None, :], axis=1)
            for j, k in enumerate(mine):
                held = dist[nearest == j, j]
                if len(held):
                    src.append((f, caps[k][1], caps[k][2], float(held.max())))
        self.sources, self.targets = src, tgt
        trips = []
        for pi, (a, b) in enumerate(pairs):
            for own, other in ((a, b), (b, a)):
                for i, s in enumerate(src):
                    if s[0] != own:
                        continue
                    for k, t in enumerate(tgt):
                        if t[0] == other:
                            trips.append((i, k, pi))
        self.triplets = np.array(trips, dtype=np.int32).reshape(-1, 3)
        arr = lambda a, dt: wp.array(a, dtype=dt, device=device)  # noqa: E731
        one = lambda rows, j: np.array([r[j] for r in rows] or [[0, 0, 0]], np.float32)  # noqa: E731
        self._src = (
            arr(np.array([s[0] for s in src] or [0], np.int32), wp.int32),
            arr(one(src, 1), wp.vec3),
            arr(one(src, 2), wp.vec3),
            arr(np.array([s[3] for s in src] or [0], np.float32), wp.float32),
        )
        self._tgt = (
            arr(np.array([t[0] for t in tgt] or [0], np.int32), wp.int32),
            arr(one(tgt, 1), wp.vec3),
            arr(one(tgt, 2), wp.vec3),
            arr(np.array([t[3] for t in tgt] or [0], np.float32), wp.float32),
        )
        tr = self.triplets if len(self.triplets) else np.zeros((1, 3), np.int32)
        self._trip = [arr(np.ascontiguousarray(tr[:, j]), wp.int32) for j in range(3)]
        self.reach = wp.zeros(max(self.n_pairs, 1), dtype=wp.int32, device=device)
        # the triplets of each pair (they are made pair by pair), for listing a pass's pairs
        of_pair = self.triplets[:, 2] if len(self.triplets) else np.zeros(0, np.int32)
        self._ranges = [np.flatnonzero(of_pair == k).astype(np.int32) for k in range(self.n_pairs)]
        self._listed = wp.zeros(max(len(self.triplets), 1), dtype=wp.int32, device=device)
        self._listed_np = self._listed.numpy() if device.is_cpu else None
        self._cmd = None

    def list_pairs(self, pairs: np.ndarray) -> int:
        """List the triplets of the pairs flagged in ``pairs`` (n_pairs,) for the next launch;
        returns how many."""
        lists = [r for r, on in zip(self._ranges, pairs, strict=True) if on]
        n = int(sum(len(r) for r in lists))
        if n:
            if self._listed_np is not None:
                np.concatenate(lists, out=self._listed_np[:n])
            else:
                full = np.zeros(self._listed.shape[0], np.int32)
                full[:n] = np.concatenate(lists)
                self._listed.assign(full)
        return n

    def command(self, frames):
        """The recorded launch on the pass's float32 ``frames`` array (made once)."""
        if self._cmd is None:
            self._cmd = wp.launch(
                pair_reach,
                dim=max(len(self.triplets), 1),
                inputs=[self._listed, frames, *self._src, *self._tgt, *self._trip, self.limit],
                outputs=[self.reach],
                device=self.device,
                record_cmd=True,
            )
        return self._cmd


def reach_margins_numpy(reach: PairReach, frames: np.ndarray) -> np.ndarray:
    """(n_pairs,) per pair the least ``dist(segments) - R_src - r_tgt`` (float64, inf for a
    pair without capsules): the twin of :func:`pair_reach` is ``margins < reach.limit``."""
    F = np.asarray(frames, dtype=np.float64)
    place = lambda f, p: F[f, :3, :3] @ p + F[f, :3, 3]  # noqa: E731
    out = np.full(reach.n_pairs, np.inf)
    for i, k, pi in reach.triplets:
        sf, s0, s1, sr = reach.sources[i]
        tf, t0, t1, tr = reach.targets[k]
        d = segment_distance_numpy(place(sf, s0), place(sf, s1), place(tf, t0), place(tf, t1))
        out[pi] = min(out[pi], d - sr - tr)
    return out


def reachable_numpy(reach: PairReach, frames: np.ndarray) -> np.ndarray:
    """(n_pairs,) bool twin of :func:`pair_reach` (float64)."""
    return reach_margins_numpy(reach, frames) < reach.limit
