"""ForcePipeline on every Warp device against the numpy reference of core/forces.py."""

from __future__ import annotations

import functools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from kmovel.config import Settings
from kmovel.core import forces as F
from kmovel.core.robot_model import place_vertices
from kmovel.core.types import SensorFrame


@functools.lru_cache(maxsize=8)
def pipeline(device: str, law: str = "quadratic", mode: str = "normalised", gain: float = 1.0):
    from kmovel.core.pipeline import ForcePipeline

    s = Settings(robot={"n_vertices": 800}, forces={"law": law, "mode": mode, "gain": gain})
    return ForcePipeline(s, device)


def random_scene(p, rng, q) -> np.ndarray:
    """Clumps of points 5-25 cm around random robot vertices (base frame)."""
    rob = place_vertices(p.chain.link_frames(q), p.model)
    centres = rob[rng.integers(0, len(rob), 12)]
    centres = centres + rng.normal(0, 1, (12, 3)) * rng.uniform(0.05, 0.25, (12, 1))
    pts = centres[:, None, :] + rng.normal(0, 0.04, (12, 250, 3))
    return pts.reshape(-1, 3).astype(np.float32)


def random_q(p, rng) -> np.ndarray:
    lim = p.chain.limits
    return rng.uniform(lim[:, 0] * 0.5, lim[:, 1] * 0.5)


def assert_agrees(res, ref, rtol=1e-4):
    for cols in (slice(0, 3), slice(3, 6)):  # forces, moments
        want = ref["wrenches"][:, cols]
        scale = np.abs(want).max()
        assert scale > 0
        np.testing.assert_allclose(res.wrenches[:, cols], want, rtol=0, atol=rtol * scale)
    np.testing.assert_allclose(
        res.force_tcp, ref["force_tcp"], rtol=0, atol=rtol * np.abs(ref["force_tcp"]).max() + 1e-12
    )
    assert res.min_distance == pytest.approx(ref["min_distance"], rel=1e-5, abs=1e-6)
    assert (res.min_link, res.min_vertex) == (ref["min_link"], ref["min_vertex"])


@pytest.mark.parametrize(
    ("law", "mode"), [("quadratic", "normalised"), ("quadratic", "sum"), ("khatib", "sum")]
)
def test_forces_match_numpy_on_random_scenes(device, law, mode, reference):
    p = pipeline(device, law, mode)
    rng = np.random.default_rng({"quadratic": 1, "khatib": 2}[law] + len(mode))
    for _ in range(3):
        q = random_q(p, rng)
        pts = random_scene(p, rng, q)
        stats = p.ingest([SensorFrame("kinect0", 0.0, np.eye(4), points=pts)], q)
        obst = p.obstacle_points()
        assert stats.n_obstacle == len(obst) > 100
        p.reset_filter()
        res = p.compute(q, dt=0.004)
        assert_agrees(res, reference(p, q, obst))
        np.testing.assert_allclose(
            res.offset, ref_offset := reference(p, q, obst)["offset"], atol=1e-4 * 0.004
        )
        assert np.linalg.norm(ref_offset) <= p.settings.forces.max_step


def test_sliced_force_sum_matches(device, reference):
    """Several threads per vertex (the CUDA layout) give the same sums as one."""
    p = pipeline(device)
    rng = np.random.default_rng(21)
    q = random_q(p, rng)
    p.ingest([SensorFrame("kinect0", 0.0, np.eye(4), points=random_scene(p, rng, q))], q)
    ref = reference(p, q, p.obstacle_points())
    keep = p.force_slices
    try:
        for slices in (1, 5):
            p.force_slices = slices
            p.reset_filter()
            assert_agrees(p.compute(q, 0.004), ref)
    finally:
        p.force_slices = keep


def test_cpu_and_cuda_agree(cuda_device):
    rng = np.random.default_rng(8)
    cpu, gpu = pipeline("cpu"), pipeline(cuda_device)
    q = random_q(cpu, rng)
    pts = random_scene(cpu, rng, q)
    for p in (cpu, gpu):
        p.ingest([SensorFrame("kinect0", 0.0, np.eye(4), points=pts)], q)
        p.reset_filter()
    a, b = cpu.compute(q, 0.004), gpu.compute(q, 0.004)
    np.testing.assert_allclose(b.wrenches, a.wrenches, rtol=0, atol=1e-4 * np.abs(a.wrenches).max())
    assert (a.min_link, a.min_vertex) == (b.min_link, b.min_vertex)


def test_no_obstacle_gives_zero_force_and_infinite_distance(device):
    p = pipeline(device)
    far = np.array([[0.95, 0.95, 1.6], [0.95, 0.94, 1.6], [0.94, 0.95, 1.6]], dtype=np.float32)
    q = np.zeros(6)
    p.ingest([SensorFrame("kinect0", 0.0, np.eye(4), points=far)], q)
    res = p.compute(q, 0.004)
    assert res.min_distance == np.inf and (res.min_link, res.min_vertex) == (-1, -1)
    np.testing.assert_array_equal(res.offset, 0.0)
    np.testing.assert_array_equal(res.wrenches, 0.0)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_offset_never_exceeds_max_step(seed):
    p = pipeline("cpu", gain=1e6)  # forces far beyond what any step may express
    rng = np.random.default_rng(seed)
    q = random_q(p, rng)
    p.ingest([SensorFrame("kinect0", 0.0, np.eye(4), points=random_scene(p, rng, q))], q)
    res = p.compute(q, 0.004)
    assert np.linalg.norm(res.offset) <= p.settings.forces.max_step
    unshaped = not res.guards and not res.wrist_hold  # the guards may only shorten it
    K = p.forces.compliance
    if unshaped and np.linalg.norm(K @ res.force_tcp_filtered) > p.settings.forces.max_step:
        assert np.linalg.norm(res.offset) == pytest.approx(p.settings.forces.max_step)


def test_low_pass_filters_the_tcp_force(device):
    from kmovel.core.pipeline import ForcePipeline

    p = ForcePipeline(Settings(robot={"n_vertices": 800}, forces={"filter_tau": 0.1}), device)
    rng = np.random.default_rng(3)
    q = np.array([0.0, 0.3, 0.2, 0.0, 0.6, 0.0])
    tip = p.chain.tool0(q)[:3, 3]
    xs, zs = np.meshgrid(np.arange(-0.1, 0.1, 0.005), np.arange(-0.1, 0.1, 0.005))
    wall = tip + np.stack([xs.ravel(), np.full(xs.size, 0.12), zs.ravel()], 1)  # beside the tool
    empty = np.array([[0.9, 0.9, 1.6]], dtype=np.float32)
    p.ingest([SensorFrame("kinect0", 0.0, np.eye(4), points=empty)], q)
    first = p.compute(q, 0.01)
    np.testing.assert_array_equal(first.force_tcp_filtered, 0.0)
    p.ingest(
        [
            SensorFrame(
                "kinect0",
                0.0,
                np.eye(4),
                points=wall.astype(np.float32) + rng.normal(0, 1e-4, wall.shape).astype(np.float32),
            )
        ],
        q,
    )
    res = p.compute(q, 0.01)
    a = 0.01 / 0.11
    assert np.linalg.norm(res.force_tcp) > 0
    np.testing.assert_allclose(res.force_tcp_filtered, a * res.force_tcp, rtol=1e-9)
    want = F.tcp_offset(res.force_tcp_filtered, p.forces.compliance, 0.004)
    np.testing.assert_allclose(res.offset, want)
    p.reset_filter()
    np.testing.assert_allclose(p.compute(q, 0.01).force_tcp_filtered, res.force_tcp, rtol=1e-6)


def pipeline_buffers(p) -> list[int]:
    bufs = (p.map.hash.keys, p.ctx.occ.cell, p.ctx.obst, p.forces.vertices.pos, p.forces.out)
    return [id(b) for b in bufs]


def test_settings_update_between_cycles_and_buffers_are_reused(device):
    from kmovel.core.pipeline import ForcePipeline

    s = Settings(robot={"n_vertices": 800})
    p = ForcePipeline(s, device)
    rng = np.random.default_rng(12)
    q = random_q(p, rng)
    frame = SensorFrame("kinect0", 0.0, np.eye(4), points=random_scene(p, rng, q))
    p.ingest([frame], q)
    buffers = pipeline_buffers(p)
    a = p.compute(q, 0.004)
    for _ in range(3):
        p.ingest([frame], q)
        p.compute(q, 0.004)
    assert pipeline_buffers(p) == buffers
    p.update_settings(s.model_copy(update={"forces": s.forces.model_copy(update={"gain": 2.0})}))
    p.ingest([frame], q)
    b = p.compute(q, 0.004)
    np.testing.assert_allclose(b.wrenches, 2.0 * a.wrenches, rtol=1e-5, atol=1e-12)


def test_robot_points_are_the_placed_force_model(device):
    p = pipeline(device)
    q = np.array([0.1, 0.2, 0.3, 0.4, 0.5, 0.6])
    pts = p.robot_points(q)
    assert pts.shape == (p.model.n_vertices, 3)
    np.testing.assert_allclose(pts, place_vertices(p.chain.link_frames(q), p.model))
    p.compute(q, 0.004)
    np.testing.assert_allclose(p.forces.vertices.pos.numpy(), pts, atol=1e-5)
