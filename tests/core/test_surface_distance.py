"""The link-surface distance stage against brute force over every voxel, on cpu and cuda."""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest
from kmovel.config import Settings
from kmovel.core import robot_model
from kmovel.core.robot_model import place_vertices
from kmovel.core.surface_distance import (
    covering_radii,
    surface_distances_numpy,
    surface_prims,
)

DEVICES = ["cpu", "cuda"]


def boundary_points(prims, frame: int, n: int = 60_000) -> np.ndarray:
    """Dense points on the boundary of ``frame``'s union of primitives (closed solids)."""
    from kmovel.core.surface_distance import _closed

    mine = [_closed(p) for p in prims if p.frame == frame]
    out = [np.zeros((0, 3))]
    for k, prim in enumerate(mine):
        others = [o for j, o in enumerate(mine) if j != k]
        pts = prim.sample(*robot_model.r2_sequence(n, 0, (0.123, 0.789)))
        out.append(pts[robot_model._exposed(prim, others, pts)])
    return np.concatenate(out)


def _need(device: str) -> None:
    import warp as wp

    wp.config.quiet = True
    wp.init()
    if device == "cuda" and not wp.is_cuda_available():
        pytest.skip("no CUDA device")


@functools.lru_cache(maxsize=8)
def pipelines(device: str, n_vertices: int = 800, graphs: bool = False):
    """(with the stage, the same model without it: the vertex distance)."""
    from kmovel.core.pipeline import ForcePipeline

    s = Settings(robot={"n_vertices": n_vertices})
    a = ForcePipeline(s, device, graphs=graphs)
    b = ForcePipeline(s, device, graphs=graphs, force_model=a.model)
    return a, b


def scene(p, rng, q, spread=(0.02, 0.12), n=10, per=200) -> np.ndarray:
    """Clumps and sheets of points near random robot vertices (base frame)."""
    rob = place_vertices(p.chain.link_frames(q), p.model)
    centres = rob[rng.integers(0, len(rob), n)]
    centres = centres + rng.normal(0, 1, (n, 3)) * rng.uniform(*spread, (n, 1))
    pts = centres[:, None, :] + rng.normal(0, 0.03, (n, per, 3))
    # a flat sheet too: a plane's nearest voxel to a link is rarely the nearest vertex's
    u, v = rng.uniform(-0.3, 0.3, (2, 2000))
    k = rng.integers(0, len(rob))
    sheet = rob[k] + np.stack([u, v, np.full_like(u, rng.uniform(0.03, 0.1))], axis=1)
    return np.concatenate([pts.reshape(-1, 3), sheet]).astype(np.float32)


def random_q(p, rng) -> np.ndarray:
    lim = p.chain.limits
    return rng.uniform(lim[:, 0] * 0.5, lim[:, 1] * 0.5)


def link_rows(p) -> np.ndarray:
    return p.forces.out_host.numpy()[:, 6].astype(np.float64)


@pytest.mark.parametrize("dev", DEVICES)
@pytest.mark.parametrize("all_links", [True, False])
def test_link_distances_equal_brute_force_over_every_voxel(dev, all_links):
    """The candidate bound: the few voxels the kernel evaluates give the minimum over all."""
    _need(dev)
    p, _ = pipelines(dev)
    p.surface.all_links = all_links
    rng = np.random.default_rng(7 + all_links)
    try:
        for _ in range(6):
            q = random_q(p, rng)
            pts = scene(p, rng, q)
            p.load_obstacles(pts)
            res = p.compute(q, 0.004)
            got = link_rows(p)
            want = surface_distances_numpy(
                p.chain.link_frames(q),
                p.model,
                p.surface.prims,
                pts,
                p.bounds.voxel_size,
                p.settings.forces.r_max,
                None if all_links else p.surface.rho,
            )
            assert (want >= 0).sum() >= 3  # several links have obstacles in range
            np.testing.assert_array_equal(got < 0, want < 0)
            np.testing.assert_allclose(got, want, rtol=0, atol=2e-6)
            assert res.min_distance == pytest.approx(want[want >= 0].min(), abs=2e-6)
    finally:
        p.surface.all_links = False


@pytest.mark.parametrize("dev", DEVICES)
def test_forces_are_bit_identical_and_distance_never_larger(dev):
    """The stage only rewrites the distances: wrenches and offsets as without it."""
    _need(dev)
    a, b = pipelines(dev)
    assert a.surface is not None and b.surface is None
    rng = np.random.default_rng(3)
    shorter = 0
    for _ in range(5):
        q = random_q(a, rng)
        pts = scene(a, rng, q)
        for p in (a, b):
            p.reset_filter()
            p.load_obstacles(pts)
        for _ in range(2):  # the first sum on a map, then one from the candidate lists
            ra, rb = a.compute(q, 0.004), b.compute(q, 0.004)
            assert np.array_equal(ra.wrenches, rb.wrenches)
            assert np.array_equal(ra.offset, rb.offset)
            assert np.array_equal(ra.force_tcp_filtered, rb.force_tcp_filtered)
            da, db = link_rows(a), link_rows(b)
            np.testing.assert_array_equal(da < 0, db < 0)
            assert np.all(da <= db)
            assert ra.min_distance <= rb.min_distance
            shorter += ra.min_distance < rb.min_distance - 1e-3
    assert shorter >= 5


def test_cpu_graph_replay_equals_eager():
    """Fixed launch sizes, no host reads: the stage replays inside the captured graph."""
    eager, _ = pipelines("cpu")
    graphs, _ = pipelines("cpu", graphs=True)
    rng = np.random.default_rng(11)
    q = random_q(eager, rng)
    pts = scene(eager, rng, q)
    for p in (eager, graphs):
        p.load_obstacles(pts)
    for k in range(4):
        qk = q + 0.002 * k
        ra, rg = eager.compute(qk, 0.004), graphs.compute(qk, 0.004)
        np.testing.assert_array_equal(link_rows(eager), link_rows(graphs))
        assert ra.min_distance == rg.min_distance
    assert graphs.launcher.graph_keys  # it did replay a captured graph


def test_cpu_and_cuda_agree():
    _need("cuda")
    cpu, _ = pipelines("cpu")
    gpu, _ = pipelines("cuda")
    rng = np.random.default_rng(5)
    for _ in range(3):
        q = random_q(cpu, rng)
        pts = scene(cpu, rng, q)
        for p in (cpu, gpu):
            p.load_obstacles(pts)
        a, b = cpu.compute(q, 0.004), gpu.compute(q, 0.004)
        np.testing.assert_allclose(link_rows(cpu), link_rows(gpu), rtol=0, atol=2e-6)
        assert (a.min_link, a.min_vertex) == (b.min_link, b.min_vertex)


def test_distance_is_within_a_voxel_of_the_exact_box_distance_and_never_above():
    """Centre minus half diagonal: at most (√3 - 1) h below the exact surface-to-box
    distance, never above it (the box distance sampled densely on the box surface)."""
    p, _ = pipelines("cpu")
    vs = p.bounds.voxel_size
    h = vs / 2
    q = np.zeros(p.chain.n_joints)
    F = p.chain.link_frames(q)
    prims = [pr for pr in p.surface.prims if pr.frame == 2]  # the lower arm's capsule & hubs
    rng = np.random.default_rng(1)
    grid = np.stack(np.meshgrid(*[np.linspace(-h, h, 21)] * 3, indexing="ij"), -1).reshape(-1, 3)
    face = grid[np.any(np.abs(grid) == h, axis=1)]
    checked = 0
    p.surface.all_links = True  # link 2 need not be the closest link
    for _ in range(40):
        centre = place_vertices(F, p.model)[rng.integers(0, p.model.n_vertices)]
        centre = centre + rng.normal(0, 1, 3) * rng.uniform(0.015, 0.08)
        p.load_obstacles(centre[None, :].astype(np.float32))
        p.compute(q, 0.004)
        got = link_rows(p)[2]
        if got <= 0:
            continue
        box = np.asarray(centre, np.float32).astype(np.float64) + face
        local = (box - F[2][:3, 3]) @ F[2][:3, :3]
        exact = float(np.min([pr.sdf(local) for pr in prims], axis=0).min())
        if exact <= 0:
            continue
        assert got <= exact + 1e-6
        assert got >= exact - (math.sqrt(3) - 1) * h - 1e-4  # the face sample's own gap
        checked += 1
    p.surface.all_links = False
    assert checked >= 10


def test_obstacle_touching_the_surface_reads_zero():
    p, _ = pipelines("cpu")
    q = np.zeros(p.chain.n_joints)
    v = place_vertices(p.chain.link_frames(q), p.model)[p.model.link == 4][0]
    p.load_obstacles(v[None, :].astype(np.float32))
    res = p.compute(q, 0.004)
    assert res.min_distance == 0.0 and res.min_link == 4


def test_covering_radius_bounds_every_boundary_point():
    """No boundary point of a link's solid lies farther than rho from a vertex (a third,
    denser sample than the two the radius was measured on)."""
    from scipy.spatial import cKDTree

    model = robot_model.vertex_model("irb1600", 800)
    prims = robot_model.model_surface("irb1600")
    rho = covering_radii(model, prims)
    for f in range(model.n_frames):
        pts = boundary_points(prims, f)
        if len(pts) == 0:
            assert rho[f] == 0.0
            continue
        d = cKDTree(model.local[model.link == f].astype(np.float64)).query(pts)[0]
        assert d.max() <= rho[f]
        assert rho[f] < 0.1  # and it is a usable bound, not a huge one


def test_robots_without_primitives_keep_the_vertex_distance():
    from kmovel.config import RobotConfig

    assert surface_prims(RobotConfig(), None, None)  # the built-in IRB1600
    assert surface_prims(RobotConfig(), None, object()) is None  # a model handed in
    assert surface_prims(RobotConfig(), object(), None) is None  # meshes (a URDF)
    _, b = pipelines("cpu")
    assert b.surface is None
