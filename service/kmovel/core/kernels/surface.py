"""Exact link-surface distances: the signed distance of the link's primitives, evaluated on the
few obstacle voxels that can be a link's minimum (the bound is :mod:`kmovel.core.surface_distance`).

Primitives live in their link frame (box: centre ``a``, half extents ``b``, axes ``rot``;
capsule: segment ``a``-``b`` and ``radius``; cylinder: axis ``a``-``b``, ``radius``, closed),
so the table is uploaded once and each call only moves the query points into the link frame:
nothing is placed on the host. Every launch has a fixed size (links × slices), nothing is read
back between the kernels: the stage can live inside a captured graph.
"""

from __future__ import annotations

import warp as wp

from kmovel.core.kernels.bins import PointBins, bin_range_lo
from kmovel.core.kernels.common import BIG
from kmovel.core.kernels.sdf import BOX, CAPSULE, CYLINDER, link_sdf  # noqa: F401 (kinds re-exported)

wp.set_module_options({"enable_backward": False})


@wp.kernel
def surface_scan(
    pos: wp.array(dtype=wp.vec3),
    dmin2: wp.array(dtype=wp.float32),
    link_start: wp.array(dtype=wp.int32),
    out: wp.array2d(dtype=wp.float32),
    reach: wp.array(dtype=wp.float32),
    frames: wp.array(dtype=wp.mat44),
    prim_start: wp.array(dtype=wp.int32),
    kind: wp.array(dtype=wp.int32),
    pa: wp.array(dtype=wp.vec3),
    pb: wp.array(dtype=wp.vec3),
    rot: wp.array(dtype=wp.mat33),
    radius: wp.array(dtype=wp.float32),
    centre: wp.array(dtype=wp.vec3),
    bound: wp.array(dtype=wp.float32),
    obst: PointBins,
    count: wp.array(dtype=wp.int32),
    start: wp.array(dtype=wp.int32),
    blo: wp.array(dtype=wp.vec3),
    bhi: wp.array(dtype=wp.vec3),
    pts: wp.array(dtype=wp.vec3),
    slices: int,
    half_diagonal: float,
    all_links: int,
    part: wp.array(dtype=wp.float32),
):
    """Thread (n, sl): the least link-n sdf over every slices-th obstacle of the query box.

    ``out[n, 6]`` is link n's vertex distance d (-1: none, the link is left alone). The
    candidate vertices are those with ``dmin2 <= (d + reach[n])²``; the query box is their
    bounding box grown by ``d + reach[n]``. Bins outside it are skipped, points outside it
    are not evaluated, nor are bins whose every point is provably no nearer than the best so
    far. ``part[n * slices + sl]`` gets min(d, the least sdf) (BIG: no distance for link n).

    ``all_links`` 0: only links that can hold the overall minimum are scanned. Link n's
    result is at least d - reach[n] - half_diagonal (the bound of kmovel.core.surface_distance
    read backwards), and the least vertex distance over all links is at least the overall
    result: a link whose lower bound exceeds it keeps its vertex distance.
    """
    t = wp.tid()
    n = t / slices
    sl = t - n * slices
    best = float(BIG)
    d = out[n, 6]
    p0 = prim_start[n]
    p1 = prim_start[n + 1]
    scan = d >= 0.0 and p1 > p0
    if scan and all_links == 0:
        least = float(BIG)
        for m in range(out.shape[0]):
            if out[m, 6] >= 0.0:
                least = wp.min(least, out[m, 6])
        if d - reach[n] - half_diagonal > least:
            scan = False
    if scan:
        # the voxel of the vertex distance has sdf <= d (its vertex is on the surface), so
        # the minimum is <= d: start there, which lets the bounds below prune from the start
        best = d
        r = d + reach[n]
        r2 = r * r
        lo = wp.vec3(BIG)
        hi = wp.vec3(-BIG)
        for i in range(link_start[n], link_start[n + 1]):
            if dmin2[i] <= r2:
                lo = wp.min(lo, pos[i])
                hi = wp.max(hi, pos[i])
        lo = lo - wp.vec3(r)
        hi = hi + wp.vec3(r)
        F = frames[n]
        o = wp.vec3(F[0, 3], F[1, 3], F[2, 3])
        Rt = wp.mat33(
            F[0, 0], F[1, 0], F[2, 0], F[0, 1], F[1, 1], F[2, 1], F[0, 2], F[1, 2], F[2, 2]
        )
        org, inv_e, dims = obst.origin, obst.inv_edge, obst.dims
        b0 = bin_range_lo(lo, org, inv_e, dims)
        b1 = bin_range_lo(hi, org, inv_e, dims)
        for bz in range(b0[2], b1[2] + 1):
            for by in range(b0[1], b1[1] + 1):
                for bx in range(b0[0], b1[0] + 1):
                    b = bx + dims[0] * (by + dims[1] * bz)
                    nb = count[b]
                    if nb == 0:
                        continue
                    ql = blo[b]
                    qh = bhi[b]
                    if ql[0] > hi[0] or ql[1] > hi[1] or ql[2] > hi[2]:
                        continue
                    if qh[0] < lo[0] or qh[1] < lo[1] or qh[2] < lo[2]:
                        continue
                    # sdf is 1-Lipschitz: no point of a bin beats best if its box centre is
                    # farther than best + the box's half diagonal from the surface
                    cb = Rt * (0.5 * (ql + qh) - o)
                    cap = best + 0.5 * wp.length(qh - ql)
                    if link_sdf(cb, p0, p1, kind, pa, pb, rot, radius, centre, bound, cap) >= cap:
                        continue
                    s = start[b]
                    for k in range(s + sl, s + nb, slices):
                        c = pts[k]
                        if c[0] < lo[0] or c[1] < lo[1] or c[2] < lo[2]:
                            continue
                        if c[0] > hi[0] or c[1] > hi[1] or c[2] > hi[2]:
                            continue
                        q = Rt * (c - o)
                        best = link_sdf(q, p0, p1, kind, pa, pb, rot, radius, centre, bound, best)
    part[t] = best


@wp.kernel
def surface_finish(
    part: wp.array(dtype=wp.float32),
    slices: int,
    half_diagonal: float,
    out: wp.array2d(dtype=wp.float32),
):
    """out[n, 6] = min(d, max(sdf_min - half_diagonal, 0)) where link n had a vertex distance
    d and a surface minimum (the minimum of floats: the same in any slice order)."""
    n = wp.tid()
    best = float(BIG)
    for k in range(n * slices, (n + 1) * slices):
        best = wp.min(best, part[k])
    d = out[n, 6]
    if d >= 0.0 and best < BIG:
        out[n, 6] = wp.min(d, wp.max(best - half_diagonal, 0.0))
