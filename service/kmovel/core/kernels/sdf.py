"""Signed distances of a link's primitives, shared by the self-collision pass and the
link-surface distance stage (one definition, so both read the same primitive table the same
way; the numpy twins are the ``sdf`` methods of :mod:`kmovel.core.robot_model`).

Primitive kinds in the device tables: box (centre ``a``, half extents ``b``, axes ``rot`` as
columns), capsule (segment ``a``-``b``, ``radius``), cylinder (axis ``a``-``b``, ``radius``,
closed at both ends).
"""

from __future__ import annotations

import warp as wp

wp.set_module_options({"enable_backward": False})

#: Primitive kinds in the device tables.
BOX, CAPSULE, CYLINDER = 0, 1, 2


@wp.func
def prim_sdf(p: wp.vec3, kind: int, a: wp.vec3, b: wp.vec3, rot: wp.mat33, radius: float) -> float:
    """Signed distance of ``p`` to one primitive (``p`` in the frame of the primitive table).

    Box: centre a, half extents b, axes rot (columns). Capsule: segment a-b, radius.
    Cylinder: axis a-b, radius, closed at both ends.
    """
    if kind == 0:
        q = wp.transpose(rot) * (p - a)
        d = wp.vec3(wp.abs(q[0]) - b[0], wp.abs(q[1]) - b[1], wp.abs(q[2]) - b[2])
        o = wp.vec3(wp.max(d[0], 0.0), wp.max(d[1], 0.0), wp.max(d[2], 0.0))
        return wp.length(o) + wp.min(wp.max(d[0], wp.max(d[1], d[2])), 0.0)
    ab = b - a
    L2 = wp.dot(ab, ab)
    if kind == 1:
        t = 0.0
        if L2 > 0.0:
            t = wp.clamp(wp.dot(p - a, ab) / L2, 0.0, 1.0)
        return wp.length(p - (a + t * ab)) - radius
    L = wp.sqrt(L2)
    axis = ab / L
    rel = p - a
    t = wp.dot(rel, axis)
    radial = wp.length(rel - t * axis) - radius
    axial = wp.abs(t - 0.5 * L) - 0.5 * L
    o2 = wp.vec2(wp.max(radial, 0.0), wp.max(axial, 0.0))
    return wp.length(o2) + wp.min(wp.max(radial, axial), 0.0)


@wp.func
def link_sdf(
    p: wp.vec3,
    start: int,
    end: int,
    kind: wp.array(dtype=wp.int32),
    pa: wp.array(dtype=wp.vec3),
    pb: wp.array(dtype=wp.vec3),
    rot: wp.array(dtype=wp.mat33),
    radius: wp.array(dtype=wp.float32),
    centre: wp.array(dtype=wp.vec3),
    bound: wp.array(dtype=wp.float32),
    cap: float,
) -> float:
    """Distance of ``p`` to the union of primitives start..end-1 (one link), exact below
    ``cap``; at or above it some value >= ``cap`` (the callers use only what lies below).

    A primitive is convex and inside the ball (``centre``, ``bound``), so its sdf is at
    least |p - centre| - bound: one whose ball bound is no nearer than the best so far
    cannot lower the minimum and is not evaluated.
    """
    best = float(cap)
    for k in range(start, end):
        if wp.length(p - centre[k]) - bound[k] < best:
            best = wp.min(best, prim_sdf(p, kind[k], pa[k], pb[k], rot[k], radius[k]))
    return best
