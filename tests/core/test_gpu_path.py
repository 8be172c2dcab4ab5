"""The CUDA launch layout: fixed-size launches replayed as graphs, pinned uint16 staging.

``graphs=True`` runs that layout on any device (Warp records CPU graphs too), so the replay
logic is checked here on the CPU as well; the CUDA-only checks skip without a GPU.
"""

from __future__ import annotations

import functools

import numpy as np
import pytest
from kmovel.core.robot_model import place_vertices
from kmovel.core.types import SensorFrame


@functools.lru_cache(maxsize=1)
def bench_case():
    from kmovel.bench.force_bench import bench_settings
    from kmovel.bench.scene import bench_frame
    from kmovel.core.kinematics import irb1600

    s = bench_settings(800, 0.010)
    depth, q, scene = bench_frame(irb1600(), s.robot.tool)
    return s, depth, q, scene.sensor_to_base


def pipelines(device: str, **update):
    from kmovel.core.pipeline import ForcePipeline

    s, depth, q, T = bench_case()
    if update:
        s = s.model_copy(update={k: s.map.model_copy(update=v) for k, v in update.items()})
    return ForcePipeline(s, device, graphs=False), ForcePipeline(s, device, graphs=True)


def qs(q, n):
    i = np.arange(n)[:, None]
    return q[None, :] + np.radians(0.2) * np.sin(0.7 * i + np.arange(6)[None, :])


def stats_tuple(st):
    return (st.n_points, st.n_occupied, st.n_robot_removed, st.n_outliers_removed, st.n_obstacle)


def assert_same(a, b, device):
    # cpu: the same kernels in the same order, bit for bit; cuda: float atomics reorder sums
    tol = 0.0 if device == "cpu" else 1e-5 * max(np.abs(a.wrenches).max(), 1e-12)
    np.testing.assert_allclose(b.wrenches, a.wrenches, rtol=0, atol=tol)
    np.testing.assert_allclose(b.offset, a.offset, rtol=0, atol=1e-5 * 0.004)
    assert b.min_distance == pytest.approx(a.min_distance, rel=1e-6)
    assert (b.min_link, b.min_vertex) == (a.min_link, a.min_vertex)


def frame(depth, T):
    return SensorFrame("kinect0", 0.0, T, depth=depth)


@pytest.mark.parametrize("representation", ["sparse", "map25"])
def test_graph_replay_gives_the_eager_result(device, representation):
    _, depth, q, T = bench_case()
    eager, graph = pipelines(device, map={"representation": representation})
    for qk in qs(q, 4):  # the 2nd call captures, the 3rd and 4th replay
        sa, sb = eager.ingest([frame(depth, T)], qk), graph.ingest([frame(depth, T)], qk)
        assert stats_tuple(sb) == stats_tuple(sa) and sa.n_obstacle > 1000
        assert_same(eager.compute(qk, 0.004), graph.compute(qk, 0.004), device)
        assert_same(
            eager.cycle([frame(depth, T)], qk, 0.004),
            graph.cycle([frame(depth, T)], qk, 0.004),
            device,
        )
        assert stats_tuple(graph.stats) == stats_tuple(eager.stats)
    assert graph.use_graphs
    assert {k[0] for k in graph.launcher.graph_keys} == {"ingest", "compute", "cycle"}
    assert "graph" in graph.stats.timings  # the last cycle was a replay


def test_replayed_graph_reads_each_new_frame(device):
    """A replay must see new depth pixels, joints and raw points (staging, not baked data)."""
    _, depth, q, T = bench_case()
    eager, graph = pipelines(device)
    rng = np.random.default_rng(5)
    for k in range(4):
        d = depth.copy()
        if k % 2:  # a box of new pixels in front of the robot, and missing ones
            d[200:260, 300:380] = np.uint16(900 + 40 * k)
            d[rng.integers(0, 480, 500), rng.integers(0, 640, 500)] = 0
        qk = qs(q, 4)[k]
        a, b = eager.cycle([frame(d, T)], qk, 0.004), graph.cycle([frame(d, T)], qk, 0.004)
        assert stats_tuple(graph.stats) == stats_tuple(eager.stats)
        assert_same(a, b, device)
    pts = place_vertices(eager.chain.link_frames(q), eager.model)[::7] + [0.0, 0.0, 0.08]
    for k in range(3):  # equal point counts: one launch sequence, new coordinates each time
        p = (pts + 0.01 * k).astype(np.float32)
        f = SensorFrame("kinect0", 0.0, np.eye(4), points=p)
        a, b = eager.cycle([f], q, 0.004), graph.cycle([f], q, 0.004)
        assert stats_tuple(graph.stats) == stats_tuple(eager.stats)
        assert_same(a, b, device)
    assert any(k[0] == "cycle" and k[1][2][0] == "points" for k in graph.launcher.graph_keys)


def test_moving_sensor_and_new_settings_recapture(device):
    _, depth, q, T = bench_case()
    eager, graph = pipelines(device)
    for k in range(3):
        Tk = T.copy()
        Tk[:3, 3] += [0.0, 0.002 * k, 0.0]  # a new pose: a new ray table every frame
        a, b = eager.cycle([frame(depth, Tk)], q, 0.004), graph.cycle([frame(depth, Tk)], q, 0.004)
        assert stats_tuple(graph.stats) == stats_tuple(eager.stats)
        assert_same(a, b, device)
    s = graph.settings
    new = s.model_copy(update={"forces": s.forces.model_copy(update={"gain": 3.0})})
    for p in (eager, graph):
        p.update_settings(new)
    for _ in range(3):
        a, b = eager.cycle([frame(depth, T)], q, 0.004), graph.cycle([frame(depth, T)], q, 0.004)
        assert_same(a, b, device)
    assert graph.launcher.graph_keys  # captured again after the settings change


def test_graph_cycle_matches_the_numpy_reference(device, reference):
    _, depth, q, T = bench_case()
    _, p = pipelines(device)
    for _ in range(3):
        p.reset_filter()
        res = p.cycle([frame(depth, T)], q, 0.004)
    obst = p.obstacle_points()
    assert len(obst) == p.stats.n_obstacle == res.n_obstacle > 1000
    ref = reference(p, q, obst)
    for cols in (slice(0, 3), slice(3, 6)):
        want = ref["wrenches"][:, cols]
        np.testing.assert_allclose(res.wrenches[:, cols], want, atol=1e-4 * np.abs(want).max())
    assert res.min_distance == pytest.approx(ref["min_distance"], rel=1e-5, abs=1e-6)
    assert (res.min_link, res.min_vertex) == (ref["min_link"], ref["min_vertex"])
    np.testing.assert_allclose(res.offset, ref["offset"], atol=1e-4 * 0.004)


def test_cuda_stages_uint16_through_pinned_memory(cuda_device):
    _, depth, q, T = bench_case()
    _, p = pipelines(cuda_device)
    assert p.use_graphs and p.is_cuda
    p.cycle([frame(depth, T)], q, 0.004)
    ((dev, host),) = [v for k, v in p.staging.buffers().items() if k[0] == "depth"]
    assert dev.device.is_cuda and host.device.is_cpu and host.pinned
    assert dev.dtype.__name__ == host.dtype.__name__ == "uint16" and dev.size == depth.size
    for buf in (p.counts_host, p.forces.out_host, p.kinematics.q_host, p.staging.xforms_host):
        assert buf.pinned


def test_cuda_graph_cycle_agrees_with_the_cpu(cuda_device):
    _, depth, q, T = bench_case()
    cpu, _ = pipelines("cpu")
    _, gpu = pipelines(cuda_device)
    for qk in qs(q, 4):
        a, b = cpu.cycle([frame(depth, T)], qk, 0.004), gpu.cycle([frame(depth, T)], qk, 0.004)
        assert abs(gpu.stats.n_obstacle - cpu.stats.n_obstacle) <= 1e-3 * cpu.stats.n_obstacle
        np.testing.assert_allclose(
            b.wrenches, a.wrenches, rtol=0, atol=1e-3 * np.abs(a.wrenches).max()
        )
        assert b.min_distance == pytest.approx(a.min_distance, abs=1e-5)
    assert gpu.launcher.graph_keys


@pytest.mark.parametrize("robot", ["irb1600", "lwr4"])
def test_device_kinematics_equal_the_chain(device, robot):
    """Only q is uploaded per call; the frames computed on the device are Chain.link_frames."""
    from kmovel.config import Settings
    from kmovel.core.pipeline import ForcePipeline

    p = ForcePipeline(Settings(robot={"model": robot, "n_vertices": 300}), device)
    rng = np.random.default_rng(9)
    for _ in range(3):
        q = rng.uniform(p.chain.limits[:, 0], p.chain.limits[:, 1])
        p.kinematics.stage(q)
        p.kinematics.ops()
        want = p.chain.link_frames(q)
        np.testing.assert_allclose(p.kinematics.frames.numpy(), want, rtol=0, atol=1e-6)
    with pytest.raises(ValueError):
        p.kinematics.stage(np.zeros(p.chain.n_joints + 1))


def test_bench_reports_which_launch_mode_it_timed():
    from kmovel.bench import force_bench

    for graphs, want in ((None, False), (True, True)):  # None: the default (eager on the CPU)
        doc = force_bench.run("cpu", 3, ["2468v-10mm"], 1, log=lambda s: None, graphs=graphs)
        assert doc["machine"]["graphs"] == {"cpu": want}
        assert {r["stage"] for r in doc["results"]} == set(force_bench.STAGES)
