"""Self-collision distances and link repulsion: the Warp kernels against the numpy twin."""

from __future__ import annotations

import numpy as np
import pytest
from kmovel.config import Settings
from kmovel.core.kinematics import irb1600
from kmovel.core.robot_model import place_vertices
from kmovel.core.self_collision import (
    SelfCollision,
    adjacent,
    link_sdf_numpy,
    reference_self_distances,
)

from tests.conftest import WARP_DEVICES

DEVICES = [
    "cpu",
    pytest.param(
        "cuda", marks=pytest.mark.skipif("cuda" not in WARP_DEVICES, reason="no CUDA device")
    ),
]


@pytest.fixture(scope="module")
def chain():
    return irb1600()


def _settings(**sc) -> Settings:
    return Settings(self_collision={"n_vertices": 2000, **sc})


@pytest.mark.parametrize("dev", DEVICES)
def test_distances_and_forces_match_the_numpy_reference_at_random_joints(dev, chain):
    s = _settings(radius=0.12)
    sc = SelfCollision(s, chain, dev)
    rng = np.random.default_rng(17)
    seen_near = 0
    for _ in range(12):
        q = rng.uniform(chain.limits[:, 0], chain.limits[:, 1])
        F = chain.link_frames(q)
        r = sc.compute(F)
        P = place_vertices(F, sc.model)
        ref, fref = reference_self_distances(
            P, sc.model.link, sc.prims, F, sc.pairs, sc.rho, s.self_collision.radius
        )
        near = np.isfinite(r.pair_distances)
        # beyond the cut-off the kernel reports nothing; the reference is far there
        assert np.all(ref[~near] > s.self_collision.radius)
        np.testing.assert_allclose(r.pair_distances[near], ref[near], atol=2e-5)
        link_f = np.zeros((sc.model.n_frames, 3))
        np.add.at(link_f, sc.model.link, fref)
        link_f *= s.self_collision.gain * sc._scale[:, None]
        np.testing.assert_allclose(r.forces, link_f, atol=1e-4 * max(1.0, np.abs(link_f).max()))
        if near.any():
            seen_near += 1
            k = int(np.argmin(ref))
            assert r.pair == sc.pairs[k]
            assert r.min_distance == pytest.approx(ref[k], abs=2e-5)
    assert seen_near >= 3  # the random joints did bring links close


def test_the_bound_never_exceeds_the_true_surface_distance(chain):
    """d(a, b) is a lower bound: the exact distance of the primitive surfaces (dense samples of
    a's surface measured against b's distance function) is never below it."""
    from kmovel.core import robot_model

    s = _settings(radius=0.3, stop_distance=0.3)
    sc = SelfCollision(s, chain, "cpu")
    rng = np.random.default_rng(3)
    for _ in range(6):
        q = rng.uniform(chain.limits[:, 0], chain.limits[:, 1])
        F = chain.link_frames(q)
        r = sc.compute(F)
        for k, (a, b) in enumerate(sc.pairs):
            if not np.isfinite(r.pair_distances[k]):
                continue
            pa = [p for p in sc.prims if p.frame == a]
            pb = [p for p in sc.prims if p.frame == b]
            dense = np.concatenate([p.sample(*robot_model.r2_sequence(4000)) for p in pa])
            world = dense @ F[a][:3, :3].T + F[a][:3, 3]
            true = link_sdf_numpy(world, pb, F[b]).min()
            assert r.pair_distances[k] <= true + 1e-6


def test_default_pairs_skip_joined_links_and_the_wrist_fork(chain):
    sc = SelfCollision(_settings(), chain, "cpu")
    n = chain.n_joints
    assert all(not adjacent(a, b, n) for a, b in sc.pairs)
    assert (5, 7) not in sc.pairs and (6, 7) not in sc.pairs  # the tool is link 6's body
    assert (4, 6) not in sc.pairs and (4, 7) not in sc.pairs  # inside the fork by design
    assert {(0, 6), (0, 7), (1, 7), (2, 7), (3, 7), (2, 4)} <= set(sc.pairs)
    # at q = 0 nothing configured is within the repulsion radius
    r = sc.compute(chain.link_frames(np.zeros(n)))
    assert r.min_distance > Settings().self_collision.radius


def test_configured_pairs_are_used_and_bad_frames_refused(chain):
    sc = SelfCollision(_settings(pairs=[(0, 7), (3, 7)]), chain, "cpu")
    assert sc.pairs == [(0, 7), (3, 7)]
    with pytest.raises(ValueError, match="frames run 0..7"):
        SelfCollision(_settings(pairs=[(0, 9)]), chain, "cpu")


def test_the_normal_opens_the_closest_pair(chain):
    """Moving a's closest point along the reported normal increases the pair's distance."""
    s = _settings(radius=0.2)
    sc = SelfCollision(s, chain, "cpu")
    rng = np.random.default_rng(8)
    checked = 0
    for _ in range(30):
        q = rng.uniform(chain.limits[:, 0], chain.limits[:, 1])
        F = chain.link_frames(q)
        r = sc.compute(F)
        if r.pair is None:
            continue
        a, b = r.pair
        pb = [p for p in sc.prims if p.frame == b]
        pa_pt = r.points[0]
        d0 = link_sdf_numpy(pa_pt[None], pb, F[b])[0]
        d1 = link_sdf_numpy((pa_pt + 1e-3 * r.normal)[None], pb, F[b])[0]
        assert d1 > d0
        checked += 1
    assert checked >= 5


def test_listing_only_the_active_pairs_items_gives_the_full_launchs_bits(chain):
    """A pass launches only the items of the pairs whose bounding spheres are near (in
    ascending order): every output equals, bit for bit, a launch over every item, and the
    stacked primitive placement equals one ``R @ u + t`` per primitive."""
    s = _settings(radius=0.12)
    listed, full = SelfCollision(s, chain, "cpu"), SelfCollision(s, chain, "cpu")
    n_items = len(full._item_vertex)

    def every_item(active):
        full._host(full._idx)[:n_items] = np.arange(n_items, dtype=np.int32)
        return n_items

    full._list_items = every_item
    rng = np.random.default_rng(23)
    near = partial = 0
    for _ in range(40):
        q = rng.uniform(chain.limits[:, 0], chain.limits[:, 1])
        F = chain.link_frames(q)
        a, b = listed.compute(F), full.compute(F)
        assert a.min_distance == b.min_distance and a.pair == b.pair
        for x, y in ((a.pair_distances, b.pair_distances), (a.forces, b.forces)):
            assert np.array_equal(x, y)
        assert np.array_equal(a.moments, b.moments)
        if a.points is not None:
            near += 1
            assert all(np.array_equal(u, v) for u, v in zip(a.points, b.points, strict=True))
            assert np.array_equal(a.normal, b.normal)
        partial += 0 < listed._n_listed < n_items
        pa, pb, rot = listed._placed_prims(F)
        for k, prim in enumerate(listed._prims):
            R, t = F[prim.frame][:3, :3], F[prim.frame][:3, 3]
            if listed._prim_box[k]:
                want = (R @ np.asarray(prim.centre) + t, np.asarray(prim.half), R @ prim.rotation)
            else:
                want = (R @ np.asarray(prim.p0) + t, R @ np.asarray(prim.p1) + t, np.eye(3))
            assert all(
                np.array_equal(u, v) for u, v in zip((pa[k], pb[k], rot[k]), want, strict=True)
            )
    assert near >= 3 and partial >= 10  # close pairs seen, and passes that skipped items
