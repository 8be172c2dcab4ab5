"""The pipeline's stages on their own: binning, the generic depth kernels, the launch and
graph caches, prepare(), settings updates, the declared ForceCore interface, mesh loading."""

from __future__ import annotations

import ast
from pathlib import Path

import numpy as np
import pytest
from kmovel.bench.scene import look_at
from kmovel.config import Settings
from kmovel.core import voxel_map as vm
from kmovel.core.robot_model import place_vertices
from kmovel.core.sensor import points_from_depth
from kmovel.core.types import SensorFrame
from kmovel.errors import ConfigError
from scipy.spatial import cKDTree

REPO = Path(__file__).resolve().parents[2]
Q = np.array([0.3, 0.4, -0.3, 0.2, 0.5, 0.1])
INTR = (130.0, 130.0, 79.5, 59.5)


def small_sensors(n: int):
    poses = [look_at((1.8, -0.6, 1.2), (0.4, 0.0, 0.6)), look_at((1.5, 1.0, 1.4), (0.3, 0.0, 0.5))]
    intr = {"width": 160, "height": 120, "fx": 130.0, "fy": 130.0, "cx": 79.5, "cy": 59.5}
    return [
        {"id": f"cam{k}", "intrinsics": intr, "sensor_to_base": poses[k].tolist()} for k in range(n)
    ]


def depth_image(seed: int) -> np.ndarray:
    """A smooth surface 1.2-2.4 m away (so the voxels have neighbours), 10 % pixels missing."""
    rng = np.random.default_rng(seed)
    v, u = np.mgrid[0:120, 0:160]
    d = 1200 + 5 * u + 3 * v + 150 * np.sin(u / (9 + seed)) * np.cos(v / 13)
    d = d.astype(np.uint16)
    d[rng.random(d.shape) < 0.1] = 0
    return d


# --- binning --------------------------------------------------------------------------------


@pytest.mark.parametrize("boxes", [True, False])
def test_binning_is_a_counting_sort(device, boxes):
    """Against numpy: per-bin counts, exclusive starts, each bin's points (in any order, the
    atomics decide it) and boxes; then a second sort of fewer points reuses the buffers."""
    import warp as wp
    from kmovel.core.binning import Binning

    rng = np.random.default_rng(3)
    origin, edge, dims = np.array([-0.5, -0.4, 0.0], np.float32), 0.1, (7, 5, 4)
    b = Binning(wp, wp.get_device(device), origin, dims, edge, 4000, boxes=boxes)
    for n in (3000, 1200):
        pts = rng.uniform(-0.7, 0.9, (n, 3)).astype(np.float32)  # some outside: clamped
        dev_pts = wp.array(pts, dtype=wp.vec3, device=device)
        b.sort(dev_pts, wp.array([n], dtype=wp.int32, device=device), 0, n)
        inv = np.float32(1.0) / np.float32(edge)
        c = np.clip((pts - origin) * inv, 0, np.array(dims) - 1).astype(np.int64)
        lin = c[:, 0] + dims[0] * (c[:, 1] + dims[1] * c[:, 2])
        count = np.bincount(lin, minlength=b.n_bins)
        np.testing.assert_array_equal(b.bins.count.numpy(), count)
        np.testing.assert_array_equal(b.bins.start.numpy(), np.cumsum(count) - count)
        srt, ids = b.sorted_points.numpy()[:n], b.sorted_ids.numpy()[:n]
        np.testing.assert_array_equal(srt, pts[ids])
        assert sorted(ids) == list(range(n))
        starts = np.cumsum(count) - count
        for k in np.flatnonzero(count)[::5]:
            got = ids[starts[k] : starts[k] + count[k]]
            assert set(got) == set(np.flatnonzero(lin == k))
            if boxes:
                np.testing.assert_array_equal(b.bins.lo.numpy()[k], pts[lin == k].min(0))
                np.testing.assert_array_equal(b.bins.hi.numpy()[k], pts[lin == k].max(0))
        if boxes:
            np.testing.assert_array_equal(b.bins.box.numpy(), [pts.min(0), pts.max(0)])
        else:
            assert b.bins.lo.shape[0] == b.bins.box.shape[0] == 0


# --- the generic depth kernels --------------------------------------------------------------


@pytest.mark.parametrize("representation", ["sparse", "map25"])
def test_uint16_and_float32_depth_build_the_same_map(device, representation):
    from kmovel.core.pipeline import ForcePipeline

    s = Settings(robot={"n_vertices": 600}, map={"representation": representation})
    p = ForcePipeline(s, device)
    T = look_at((1.8, -0.6, 1.2), (0.4, 0.0, 0.6))
    depth = depth_image(2)
    metres = depth.astype(np.float32) / 1000
    metres[depth == 0] = np.nan  # the float encoding of a missing pixel
    sets = []
    for d in (depth, metres):
        st = p.ingest([SensorFrame("kinect0", 0.0, T, depth=d, intrinsics=INTR)], Q)
        sets.append((st.n_points, st.n_occupied, st.n_obstacle, p.obstacle_points()))
        assert st.n_obstacle > 100
    (na, oa, ba, a), (nb, ob, bb, b) = sets
    # float32 rounding of mm -> m may move a pixel lying on a voxel face or a range limit
    assert abs(na - nb) <= 2 and abs(oa - ob) <= 2 and abs(ba - bb) <= 4
    d, _ = cKDTree(b).query(a)  # Map2.5 keeps z unquantised: equal up to that rounding
    assert np.mean(d < 1e-5) >= 0.99
    if representation == "map25":  # and the depth path against the numpy reference
        pts = points_from_depth(depth, *INTR, min_range=0.5, max_range=4.5)
        rm = place_vertices(p.chain.link_frames(Q), p.removal_model)
        ref = vm.clean_map25(pts, T, p.bounds, rm, p.settings.robot.padding, 2)
        assert abs(sets[0][0] - ref.n_points) <= 2
        assert abs(sets[0][2] - len(ref.obstacles)) <= 0.01 * len(ref.obstacles) + 2


@pytest.mark.parametrize("graphs", [False, True])
def test_each_frame_maps_as_in_a_fresh_pipeline(device, graphs):
    """The sparse map empties only the bricks the previous frame filled: after frames that
    filled other bricks (a moved sensor, a moved surface, a frame of raw points), each map
    must equal, in content and order, the map a fresh pipeline builds from that frame."""
    from kmovel.core.pipeline import ForcePipeline

    s = Settings(robot={"n_vertices": 600})
    p = ForcePipeline(s, device, graphs=graphs)
    poses = [look_at((1.8, -0.6, 1.2), (0.4, 0.0, 0.6)), look_at((1.5, 1.0, 1.4), (0.3, 0.0, 0.5))]
    u, v = np.meshgrid(np.linspace(-0.3, 0.3, 90), np.linspace(-0.2, 0.2, 60))
    cloud = np.stack([u, v, 1.6 + 0.2 * u], -1).reshape(-1, 3).astype(np.float32)  # a wall
    frames = [
        SensorFrame("kinect0", 0.0, poses[0], depth=depth_image(1), intrinsics=INTR),
        SensorFrame("kinect0", 0.0, poses[1], depth=depth_image(4), intrinsics=INTR),
        SensorFrame("kinect0", 0.0, poses[1], points=cloud),
        SensorFrame("kinect0", 0.0, poses[0], depth=depth_image(1), intrinsics=INTR),
        SensorFrame("kinect0", 0.0, poses[0], depth=np.zeros((120, 160), np.uint16)),
    ]
    for k, f in enumerate(frames):
        st = p.ingest([f], Q)
        fresh = ForcePipeline(s, device, graphs=graphs)
        ref = fresh.ingest([f], Q)
        assert (st.n_points, st.n_occupied, st.n_robot_removed, st.n_obstacle) == (
            ref.n_points,
            ref.n_occupied,
            ref.n_robot_removed,
            ref.n_obstacle,
        ), k
        a, b = p.obstacle_points(), fresh.obstacle_points()
        if device == "cpu":  # one thread: the same order too
            np.testing.assert_array_equal(a, b)
        else:
            np.testing.assert_array_equal(np.unique(a, axis=0), np.unique(b, axis=0))
        assert st.n_obstacle > 50 or k == len(frames) - 1


# --- launch and graph caches ----------------------------------------------------------------


def test_graph_cache_is_bounded_and_keeps_the_newest():
    import warp as wp
    from kmovel.core.launch import Launcher

    wp.init()
    L = Launcher(wp, wp.get_device("cpu"), use_graphs=True, max_graphs=2)
    a = wp.zeros(4, dtype=wp.float32, device="cpu")
    runs = []
    for k in range(5):  # five launch sequences, each seen twice: captured on the second
        for _ in range(2):
            L.run(("call", k), lambda k=k: (runs.append(k), a.fill_(float(k))))
        L.run(("call", k), lambda: pytest.fail("a captured key must replay, not re-run"))
        np.testing.assert_array_equal(a.numpy(), k)
    assert L.graph_keys == [("call", 3), ("call", 4)]
    assert runs == [k for k in range(5) for _ in range(2)]


def test_launch_cache_is_bounded():
    import warp as wp
    from kmovel.core.kernels import forces as KF
    from kmovel.core.launch import Launcher

    wp.init()
    L = Launcher(wp, wp.get_device("cpu"), use_graphs=False, max_commands=3)
    link = wp.zeros(1, dtype=wp.int32, device="cpu")
    local = wp.zeros(1, dtype=wp.vec3, device="cpu")
    out = wp.zeros(1, dtype=wp.vec3, device="cpu")
    keep = []
    for k in range(6):  # a new first argument each time: a new command
        T = np.eye(4, dtype=np.float32)
        T[0, 3] = k
        frames = wp.array(T[None], dtype=wp.mat44, device="cpu")
        keep.append(frames)  # alive, so no id is reused
        L.launch(KF.place_vertices, 1, [frames, local, link, out])
        np.testing.assert_array_equal(out.numpy(), [[k, 0.0, 0.0]])
    assert L.n_commands == 3


# --- prepare and settings updates -----------------------------------------------------------


@pytest.mark.parametrize("n_sensors", [1, 2])
def test_prepare_leaves_nothing_to_build_for_the_first_real_cycle(device, n_sensors):
    from kmovel.core.pipeline import ForcePipeline

    s = Settings(robot={"n_vertices": 600}, sensors=small_sensors(n_sensors))
    eager = ForcePipeline(s, device, graphs=False)
    p = ForcePipeline(s, device, graphs=True)
    assert p.prepare() >= 0.0
    assert p.stats.n_obstacle == 0 and p.obstacle_points().shape == (0, 3)
    assert {k[0] for k in p.launcher.graph_keys} == {"ingest", "compute", "cycle"}
    keys = p.launcher.graph_keys
    frames = [
        SensorFrame(c.id, 0.0, np.asarray(c.sensor_to_base), depth=depth_image(k))
        for k, c in enumerate(s.sensors)
    ]
    a, b = eager.cycle(frames, Q, 0.004), p.cycle(frames, Q, 0.004)
    assert "graph" in p.stats.timings  # the first real cycle replays the prepared graph
    assert p.launcher.graph_keys == keys  # and captured nothing new
    assert p.stats.n_obstacle == eager.stats.n_obstacle > 100
    tol = 0.0 if device == "cpu" else 1e-5 * max(np.abs(a.wrenches).max(), 1e-12)
    np.testing.assert_allclose(b.wrenches, a.wrenches, rtol=0, atol=tol)


def test_forces_update_keeps_buffers_and_a_map_update_rebuilds(device):
    from kmovel.core.pipeline import ForcePipeline

    s = Settings(robot={"n_vertices": 600}, sensors=small_sensors(1))
    p = ForcePipeline(s, device)
    T = np.asarray(s.sensors[0].sensor_to_base)
    f = SensorFrame("cam0", 0.0, T, depth=depth_image(4))
    a = p.cycle([f], Q, 0.0)
    ctx, fs = p.ctx, p.forces
    gain = s.model_copy(update={"forces": s.forces.model_copy(update={"gain": 3.0})})
    p.update_settings(gain)
    assert p.ctx is ctx and p.forces is fs and p.settings is gain
    b = p.cycle([f], Q, 0.0)
    np.testing.assert_allclose(b.wrenches, 3.0 * a.wrenches, rtol=1e-5, atol=1e-12)
    moved = Settings.model_validate({**gain.model_dump(), "sensors": small_sensors(2)[1:]})
    p.update_settings(moved)
    assert p.ctx is ctx  # a new pose, same sizes: the ray table follows the frame's pose
    coarse = gain.model_copy(update={"map": gain.map.model_copy(update={"voxel_size": 0.02})})
    p.update_settings(coarse)
    assert p.ctx is not ctx and p.bounds.voxel_size == 0.02
    assert p.cycle([f], Q, 0.0).n_obstacle < b.n_obstacle


# --- the declared interface -----------------------------------------------------------------


def _members_used(path: Path, names: set[str]) -> set[str]:
    """Attributes read on ``<x>.pipeline`` / ``<x>._pipeline`` / a local named in ``names``."""
    used = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Attribute):
            v = node.value
            owner = v.attr if isinstance(v, ast.Attribute) else getattr(v, "id", None)
            if owner in names:
                used.add(node.attr)
    return used


def test_force_core_declares_what_the_callers_use():
    from kmovel.core.interface import ForceCore
    from kmovel.core.pipeline import ForcePipeline

    declared = {
        n for n in dir(ForceCore) if not n.startswith("_")
    } | ForceCore.__annotations__.keys()
    callers = {
        "service/kmovel/service/runtime.py": {"pipeline"},
        "service/kmovel/service/process.py": {"_pipeline"},
        "clients/kmovel/clients/replay.py": {"pipeline"},
        "emulator/kmovel/emulator/lwr/arm.py": {"pipe"},
    }
    for rel, names in callers.items():
        used = _members_used(REPO / rel, names)
        assert used, rel
        assert used <= declared, f"{rel} uses undeclared {sorted(used - declared)}"
    p = ForcePipeline(Settings(robot={"n_vertices": 300}), "cpu")
    assert isinstance(p, ForceCore)
    assert {"cycle", "compute", "ingest", "update_settings", "prepare"} <= declared


# --- robot files stay out of the core -------------------------------------------------------


def test_a_urdf_needs_a_mesh_loader(tmp_path):
    from kmovel.core.pipeline import ForcePipeline

    s = Settings(robot={"n_vertices": 300, "urdf": str(tmp_path / "robot.urdf")})
    with pytest.raises(ConfigError, match="mesh loader"):
        ForcePipeline(s, "cpu")


def test_missing_robot_description_is_a_one_line_error(tmp_path):
    from kmovel.robot_io import load_mesh_robot

    with pytest.raises(FileNotFoundError, match="robot description .*gone.urdf") as e:
        load_mesh_robot(tmp_path / "gone.urdf")
    assert "\n" not in str(e.value)


def test_core_modules_read_no_files():
    """No core module imports a file reader (the adapters do: kmovel.urdf, kmovel.robot_io)."""
    banned = {"kmovel.urdf", "kmovel.robot_io", "xml.etree.ElementTree", "pathlib"}
    for path in sorted((REPO / "service/kmovel/core").rglob("*.py")):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom):
                assert node.module not in banned, f"{path.name} imports {node.module}"
            elif isinstance(node, ast.Import):
                for a in node.names:
                    assert a.name not in banned, f"{path.name} imports {a.name}"
            elif isinstance(node, ast.Call) and getattr(node.func, "attr", "") in ("load", "open"):
                assert getattr(node.func.value, "id", "") not in ("trimesh", "np"), path.name
            elif isinstance(node, ast.Call) and getattr(node.func, "id", "") == "open":
                pytest.fail(f"{path.name} opens a file")


# --- the force stage's distance bounds ------------------------------------------------------


def test_skipped_vertices_never_miss_an_obstacle(device, reference):
    """Vertices keep a distance bound between calls and skip the sum while it holds; a robot
    that creeps, then jumps, towards the obstacles must still match the numpy reference at
    every call, and a new map must void every bound."""
    from kmovel.core.pipeline import ForcePipeline

    p = ForcePipeline(Settings(robot={"n_vertices": 800}), device)
    rng = np.random.default_rng(17)
    q0 = np.array([0.0, 0.3, 0.2, 0.0, 0.6, 0.0])
    rob = place_vertices(p.chain.link_frames(q0), p.model)
    # a wall of points 5-35 cm from the forearm and tool
    near = rob[p.model.link >= 4][rng.integers(0, (p.model.link >= 4).sum(), 40)]
    pts = ((near + [0.25, 0.0, 0.0])[:, None] + rng.normal(0, 0.03, (40, 120, 3))).reshape(-1, 3)
    p.ingest([SensorFrame("kinect0", 0.0, np.eye(4), points=pts.astype(np.float32))], q0)
    obst = p.obstacle_points()
    steps = [np.radians(0.05)] * 5 + [np.radians(2.0)] * 5 + [np.radians(-6.0)] * 3
    q = q0.copy()
    skipped = 0
    for dq in steps:
        q = q + dq * np.array([1.0, 0.5, -0.5, 0.0, 0.3, 0.0])
        p.reset_filter()
        res = p.compute(q, 0.004)
        skipped += int(p.forces._skip.numpy().sum())
        ref = reference(p, q, obst)
        scale = np.abs(ref["wrenches"]).max()
        np.testing.assert_allclose(res.wrenches, ref["wrenches"], rtol=0, atol=1e-4 * scale)
        assert res.min_distance == pytest.approx(ref["min_distance"], rel=1e-5, abs=1e-6)
        assert (res.min_link, res.min_vertex) == (ref["min_link"], ref["min_vertex"])
    assert skipped > 0  # the bounds did skip vertices (else this test tests nothing)
    far = np.array([[0.95, 0.95, 1.6], [0.95, 0.94, 1.6], [0.94, 0.95, 1.6]], np.float32)
    p.ingest([SensorFrame("kinect0", 0.0, np.eye(4), points=far)], q)
    assert not p.forces._skip.numpy().any() or p.forces._reach.numpy().max() <= 0.0
    p.ingest([SensorFrame("kinect0", 0.0, np.eye(4), points=pts.astype(np.float32))], q)
    res = p.compute(q, 0.004)  # bounds from before the far map must not hide these
    ref = reference(p, q, p.obstacle_points())
    assert res.min_distance == pytest.approx(ref["min_distance"], rel=1e-5, abs=1e-6)


@pytest.mark.parametrize("law", ["quadratic", "khatib"])
def test_candidate_lists_give_the_full_scan_sums_bit_for_bit(device, reference, law):
    """A full force sum lists the obstacles within r_max + margin; later sums within the
    margin run over the list. Creeping (lists reused), jumping (lists rebuilt) and a new map
    must give exactly the sums of a pipeline without lists, and match the numpy reference."""
    from kmovel.core.force_stage import LIST_MARGIN
    from kmovel.core.pipeline import ForcePipeline

    s = Settings(robot={"n_vertices": 800}, forces={"law": law})
    p, plain = ForcePipeline(s, device), ForcePipeline(s, device)
    plain.forces.candidate_lists = False
    assert not plain.forces.candidate_lists
    assert p.forces.candidate_lists == (device == "cpu")  # CUDA: slices share a vertex
    rng = np.random.default_rng(5)
    q0 = np.array([0.0, 0.3, 0.2, 0.0, 0.6, 0.0])
    rob = place_vertices(p.chain.link_frames(q0), p.model)
    near = rob[p.model.link >= 4][rng.integers(0, (p.model.link >= 4).sum(), 40)]
    pts = ((near + [0.2, 0.0, 0.0])[:, None] + rng.normal(0, 0.03, (40, 150, 3))).reshape(-1, 3)
    frame = SensorFrame("kinect0", 0.0, np.eye(4), points=pts.astype(np.float32))
    for pipe in (p, plain):
        pipe.ingest([frame], q0)
    axis = np.array([1.0, 0.5, -0.5, 0.0, 0.3, 0.0])
    steps = [np.radians(0.02)] * 6 + [np.radians(1.5)] * 4 + [np.radians(-4.0)] * 2
    q, reused = q0.copy(), 0
    for k, dq in enumerate(steps):
        q = q + dq * axis
        pool_before = int(p.forces._pool_n.numpy()[0])
        a, b = p.compute(q, 0.004), plain.compute(q, 0.004)
        if 1 < k < 6:  # creeping (~0.5 mm a step at the tool): the lists of sum 1 serve
            assert LIST_MARGIN > 0.005
            reused += int(p.forces._pool_n.numpy()[0] == pool_before)
        np.testing.assert_array_equal(a.wrenches, b.wrenches)
        assert (a.min_distance, a.min_link, a.min_vertex) == (
            b.min_distance,
            b.min_link,
            b.min_vertex,
        )
        ref = reference(p, q, p.obstacle_points())
        scale = np.abs(ref["wrenches"]).max()
        np.testing.assert_allclose(a.wrenches, ref["wrenches"], rtol=0, atol=1e-4 * scale)
        assert a.min_distance == pytest.approx(ref["min_distance"], rel=1e-5)
    if device == "cpu":
        assert reused == 4  # the creeping sums ran on their lists (else this tests nothing)
        assert (p.forces._cand_len.numpy() > 0).any()
    # a new map voids every list: the old obstacles' lists must not hide the new ones
    moved = (pts + [-0.08, 0.0, 0.0]).astype(np.float32)
    for pipe in (p, plain):
        pipe.ingest([SensorFrame("kinect0", 0.0, np.eye(4), points=moved)], q)
    for dq in (0.0, np.radians(0.02), np.radians(0.02)):  # sums 1, 2 (lists made), 3 (used)
        q = q + dq * axis
        a, b = p.compute(q, 0.004), plain.compute(q, 0.004)
        np.testing.assert_array_equal(a.wrenches, b.wrenches)
        ref = reference(p, q, p.obstacle_points())
        assert a.min_distance == pytest.approx(ref["min_distance"], rel=1e-5)
