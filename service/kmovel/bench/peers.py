"""``kmovel bench peers``: kmovel against what users pick instead, on the same frames.

All on the CPU, one thread each (``OMP_NUM_THREADS=1`` for OctoMap's OpenMP loop, set by the
command before the peers load), the benchmark scene (:mod:`kmovel.bench.scene`), 10 mm, the
same capsule robot (:func:`kmovel.core.robot_model.link_capsules`: one capsule per built-in
primitive, enclosing it). Per frame, two stages:

- ``map``: kmovel's ``ingest`` (uint16 depth frame in: deprojection, cropping to the bounds,
  self-removal, outliers, obstacle binning) vs the peers' octree update;
- ``distance``: kmovel's ``compute`` (every link's wrench and the closest pair, on vertices
  sampled over the capsules, then the distance exact to the capsules) vs one distance query
  per capsule. ``surface`` (kmovel only, part of ``distance``): the surface-distance stage
  alone (:mod:`kmovel.core.surface_distance`), timed again on the same inputs.

Peers:

- ``moveit``: a MoveIt-style pipeline: an OctoMap (octomap-python) updated by ray casting
  every point from the sensor origin (``insertPointCloud``, the occupancy map updater's
  call), then python-fcl distance queries against the octree. MoveIt hands FCL the same
  ``octomap::OcTree``; the binding only takes a serialised tree, so that conversion is timed
  apart (``convert``) and left out of the totals.
- ``coal``: coal's octree built from the points (``coal.makeOctree``, no ray casting), then
  coal distance queries.

The peers get the frame's points already in the base frame, cropped to the bounds and with
the robot filtered out as kmovel removes it (within padding of a removal vertex at the first
frame's joints), prepared once and not timed: MoveIt does that in its self-filter before
the map; kmovel's ``map`` stage includes all of it (and the outlier filter).
Minimum distances: kmovel's is from the capsules (the primitives its vertices sample) to the
voxel centres less half a voxel diagonal (at most (√3 - 1)/2 voxel below the exact capsule
to box distance), the peers' capsule to occupied leaf box (an octree's boxes, not kmovel's
grid); the check is agreement within one voxel. ``kmovel_vertex`` is the vertex to voxel
centre distance the force sum gives (what kmovel reported before the surface stage).
"""

from __future__ import annotations

import time

import numpy as np

PEERS = ("moveit", "coal")


def versions() -> dict:
    from importlib.metadata import PackageNotFoundError, version

    out = {}
    for dist in ("coal", "python-fcl", "octomap-python", "warp-lang", "numpy"):
        try:
            out[dist] = version(dist)
        except PackageNotFoundError:
            out[dist] = None
    return out


def _capsule_frames(capsules, frames: np.ndarray) -> list[tuple[float, float, np.ndarray]]:
    """Per capsule (radius, length, 4x4 pose of its centre with z along its axis), base frame."""
    out = []
    for c in capsules:
        T = frames[c.frame]
        a = T[:3, :3] @ np.asarray(c.p0) + T[:3, 3]
        b = T[:3, :3] @ np.asarray(c.p1) + T[:3, 3]
        axis = b - a
        length = float(np.linalg.norm(axis))
        z = axis / length if length > 1e-9 else np.array([0.0, 0.0, 1.0])
        x = np.cross(z, [1.0, 0.0, 0.0])
        if np.linalg.norm(x) < 1e-6:
            x = np.cross(z, [0.0, 1.0, 0.0])
        x /= np.linalg.norm(x)
        P = np.eye(4)
        P[:3, 0], P[:3, 1], P[:3, 2], P[:3, 3] = x, np.cross(z, x), z, (a + b) / 2
        out.append((float(c.radius), length, P))
    return out


def peer_points(depth, scene, bounds, removal_vertices, padding: float) -> np.ndarray:
    """The frame's points for the peers: base frame, inside the bounds, and without the
    robot as kmovel removes it (points within ``padding`` of a placed removal vertex)."""
    from scipy.spatial import cKDTree

    from kmovel.core.geometry import transform_points
    from kmovel.core.sensor import points_from_depth

    fx, fy, cx, cy = scene.intrinsics
    pts = transform_points(scene.sensor_to_base, points_from_depth(depth, fx, fy, cx, cy, 0.5, 4.5))
    lo = np.asarray(bounds.origin)
    hi = lo + np.asarray(bounds.size)
    pts = pts[np.all((pts >= lo) & (pts < hi), axis=1)].astype(np.float64)
    d, _ = cKDTree(removal_vertices).query(pts, distance_upper_bound=padding * 1.001)
    return pts[d > padding]


def _timed(fn):
    w, t = time.perf_counter(), time.thread_time()
    out = fn()
    return out, time.perf_counter() - w, time.thread_time() - t


def run(
    n_frames: int = 10,
    voxel_size: float = 0.010,
    peers=PEERS,
    n_vertices: int = 2468,
    log=print,
) -> dict:
    """Time kmovel and each peer on ``n_frames`` repeats of the benchmark frame; JSON doc.

    ``n_vertices``: kmovel's vertices over the capsules. Its vertex distance exceeds the
    capsule's at short range by up to about sqrt(d² + (s/2)²) - d for vertex spacing s
    (2468 vertices: s ≈ 45 mm); the surface stage makes it the capsules' own.
    """
    from kmovel.bench.force_bench import bench_settings, joint_path, machine_info
    from kmovel.bench.scene import bench_frame
    from kmovel.core.kinematics import irb1600
    from kmovel.core.pipeline import ForcePipeline
    from kmovel.core.robot_model import link_capsules, primitives_vertex_model
    from kmovel.core.types import SensorFrame

    chain = irb1600()
    settings = bench_settings(int(n_vertices), voxel_size)
    depth, q0, scene = bench_frame(chain, settings.robot.tool)
    capsules = link_capsules("irb1600", settings.robot.tool)
    model = primitives_vertex_model(capsules, settings.robot.n_vertices, "irb1600")
    pipe = ForcePipeline(settings, "cpu", force_model=model, force_surface=capsules)
    frame = SensorFrame("kinect0", 0.0, scene.sensor_to_base, depth=depth)
    qs = joint_path(q0, n_frames + 2)
    fk = [chain.link_frames(q) for q in qs]
    from kmovel.core.robot_model import place_vertices

    removal = place_vertices(fk[0], pipe.removal_model)
    pts = peer_points(depth, scene, pipe.bounds, removal, settings.robot.padding)
    origin = np.asarray(scene.sensor_to_base[:3, 3], dtype=np.float64)
    rows, mins = [], {}

    def record(name, k, stage, wall, cpu):
        rows.append({"pipeline": name, "frame": k, "stage": stage, "wall_s": wall, "cpu_s": cpu})

    for k in range(-2, n_frames):  # two warm-up frames (kernel loads, allocations)
        q = qs[k + 2]
        _, w, c = _timed(lambda q=q: pipe.ingest([frame], q))
        res, w2, c2 = _timed(lambda q=q: pipe.compute(q, 0.004))
        vertex, w3, c3 = _surface_alone(pipe, q)
        if k >= 0:
            record("kmovel", k, "map", w, c)
            record("kmovel", k, "distance", w2, c2)
            record("kmovel", k, "surface", w3, c3)
            mins["kmovel"] = float(res.min_distance)
            mins["kmovel_vertex"] = vertex
    log(
        f"kmovel: {pipe.stats.n_obstacle} obstacle voxels, d_min {mins['kmovel'] * 1e3:.1f} mm "
        f"(vertex to voxel centre {mins['kmovel_vertex'] * 1e3:.1f} mm)"
    )
    if "moveit" in peers:
        mins["moveit"] = _moveit(pts, origin, capsules, fk, voxel_size, n_frames, record, log)
    if "coal" in peers:
        mins["coal"] = _coal(pts, capsules, fk, voxel_size, n_frames, record, log)
    doc = summarise(rows, mins, voxel_size, len(pts), n_frames, machine_info(["cpu"]))
    doc["kmovel_vertices"] = int(n_vertices)
    return doc


def _surface_alone(pipe, q) -> tuple[float, float, float]:
    """The vertex distance at ``q`` (a compute without the surface stage), then the stage
    alone on those very inputs, timed: (vertex d_min, wall s, cpu s)."""
    stage = pipe.surface
    pipe.surface = None
    pipe.launcher.drop_graphs()  # another launch sequence under the same call name
    try:
        vertex = float(pipe.compute(q, 0.004).min_distance)
    finally:
        pipe.surface = stage
        pipe.launcher.drop_graphs()

    def alone():
        stage.ops(pipe.kinematics.frames)
        pipe.launcher.sync()

    _, w, c = _timed(alone)
    return vertex, w, c


def _moveit(pts, origin, capsules, fk, vs, n_frames, record, log) -> float:
    import fcl
    import octomap

    tree = octomap.OcTree(vs)  # persistent, as MoveIt's occupancy map
    best = np.inf
    for k in range(-1, n_frames):
        _, w, c = _timed(lambda: tree.insertPointCloud(pts, origin, -1.0))
        data, w3, c3 = _timed(lambda: _fcl_octree(fcl, tree, vs))
        frames = fk[k + 2]

        def queries(frames=frames, data=data):
            oct_obj = fcl.CollisionObject(data, fcl.Transform())
            d = np.inf
            for radius, length, P in _capsule_frames(capsules, frames):
                obj = fcl.CollisionObject(
                    fcl.Capsule(radius, length), fcl.Transform(P[:3, :3], P[:3, 3])
                )
                d = min(d, fcl.distance(obj, oct_obj, fcl.DistanceRequest(), fcl.DistanceResult()))
            return d

        best, w2, c2 = _timed(queries)
        if k >= 0:
            record("moveit", k, "map", w, c)
            record("moveit", k, "distance", w2, c2)
            record("moveit", k, "convert", w3, c3)
    log(f"moveit: {tree.getNumLeafNodes()} leaves, d_min {best * 1e3:.1f} mm")
    return float(best)


def _fcl_octree(fcl, tree, vs):
    data = tree.writeBinary()
    body = data[data.index(b"data\n") + 5 :]
    return fcl.OcTree(vs, np.frombuffer(body, np.int8).tolist())


def _coal(pts, capsules, fk, vs, n_frames, record, log) -> float:
    import coal

    best = np.inf
    for k in range(-1, n_frames):
        tree, w, c = _timed(lambda: coal.makeOctree(pts, vs))
        frames = fk[k + 2]

        def queries(tree=tree, frames=frames):
            d = np.inf
            ident = coal.Transform3s()
            for radius, length, P in _capsule_frames(capsules, frames):
                pose = coal.Transform3s(P[:3, :3], P[:3, 3])
                r = coal.distance(
                    coal.Capsule(radius, length),
                    pose,
                    tree,
                    ident,
                    coal.DistanceRequest(),
                    coal.DistanceResult(),
                )
                d = min(d, r)
            return d

        best, w2, c2 = _timed(queries)
        if k >= 0:
            record("coal", k, "map", w, c)
            record("coal", k, "distance", w2, c2)
    log(f"coal: d_min {best * 1e3:.1f} mm")
    return float(best)


def summarise(rows, mins, vs, n_points, n_frames, machine) -> dict:
    """Per pipeline and stage: p50 of wall and CPU time (ms); ratios to kmovel; d_min check."""
    table = {}
    for r in rows:
        table.setdefault((r["pipeline"], r["stage"]), []).append(r)
    stages = []
    for (name, stage), rs in table.items():
        stages.append(
            {
                "pipeline": name,
                "stage": stage,
                "n": len(rs),
                "wall_p50_ms": round(float(np.median([r["wall_s"] for r in rs])) * 1e3, 3),
                "cpu_p50_ms": round(float(np.median([r["cpu_s"] for r in rs])) * 1e3, 3),
            }
        )
    by = {(s["pipeline"], s["stage"]): s for s in stages}
    ratios = []
    for name in sorted({s["pipeline"] for s in stages} - {"kmovel"}):
        row = {"peer": name}
        for stage in ("map", "distance"):
            a, b = by.get((name, stage)), by[("kmovel", stage)]
            if a is not None:
                row[stage] = round(a["cpu_p50_ms"] / max(b["cpu_p50_ms"], 1e-9), 1)
        tot_peer = sum(by[(name, s)]["cpu_p50_ms"] for s in ("map", "distance"))
        tot_k = sum(by[("kmovel", s)]["cpu_p50_ms"] for s in ("map", "distance"))
        row["per_frame"] = round(tot_peer / tot_k, 1)
        row["d_min_diff_mm"] = round((mins["kmovel"] - mins[name]) * 1e3, 2)
        row["d_min_within_voxel"] = bool(abs(mins["kmovel"] - mins[name]) <= vs)
        if "kmovel_vertex" in mins:
            row["d_min_vertex_diff_mm"] = round((mins["kmovel_vertex"] - mins[name]) * 1e3, 2)
        ratios.append(row)
    return {
        "machine": {**machine, "clock": "thread (cpu_*) and wall"},
        "versions": versions(),
        "voxel_size_m": vs,
        "frames": n_frames,
        "peer_points": n_points,
        "min_distance_m": mins,
        "stages": stages,
        "ratios": ratios,
    }


def format_table(doc: dict) -> str:
    v = doc["versions"]
    lines = [
        f"kmovel bench peers — {doc['machine']['cpu']}, {doc['frames']} frames, "
        f"{doc['voxel_size_m'] * 1e3:.0f} mm, {doc['peer_points']} peer points; "
        + ", ".join(f"{k} {val}" for k, val in v.items()),
        "",
        f"{'pipeline':8s} {'stage':9s} {'cpu p50 ms':>11s} {'wall p50 ms':>12s}",
    ]
    for s in doc["stages"]:
        lines.append(
            f"{s['pipeline']:8s} {s['stage']:9s} {s['cpu_p50_ms']:11.2f} {s['wall_p50_ms']:12.2f}"
        )
    lines += [
        "",
        "peer / kmovel (cpu p50): map, distance, per frame; d_min kmovel - peer "
        "(surface; the vertex distance in brackets)",
    ]
    for r in doc["ratios"]:
        m, d = r.get("map", float("nan")), r.get("distance", float("nan"))
        vertex = r.get("d_min_vertex_diff_mm")
        lines.append(
            f"{r['peer']:8s} {m:7.1f}x {d:7.1f}x {r['per_frame']:7.1f}x   "
            f"{r['d_min_diff_mm']:+.2f} mm "
            + ("" if vertex is None else f"[{vertex:+.2f} mm] ")
            + f"({'within' if r['d_min_within_voxel'] else 'NOT within'} one voxel)"
        )
    return "\n".join(lines)
