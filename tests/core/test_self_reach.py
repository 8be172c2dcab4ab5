"""The self-collision pass's reach test: capsules that hold the links, and the Warp kernel
against its numpy twin and against brute force."""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp
from kmovel.config import Settings
from kmovel.core import robot_model
from kmovel.core.kinematics import irb1600
from kmovel.core.robot_model import place_vertices
from kmovel.core.self_collision import SelfCollision, link_sdf_numpy
from kmovel.core.self_reach import (
    point_segment_distance,
    primitive_capsules,
    reach_margins_numpy,
    reachable_numpy,
    segment_distance,
    segment_distance_numpy,
)

from tests.conftest import WARP_DEVICES

DEVICES = [
    "cpu",
    pytest.param(
        "cuda", marks=pytest.mark.skipif("cuda" not in WARP_DEVICES, reason="no CUDA device")
    ),
]


@wp.kernel
def _segment_distances(seg: wp.array2d(dtype=wp.vec3), out: wp.array(dtype=wp.float32)):
    t = wp.tid()
    out[t] = segment_distance(seg[t, 0], seg[t, 1], seg[t, 2], seg[t, 3])


def _sampled_distance(s):
    u = np.linspace(0.0, 1.0, 401)[:, None]
    a = s[0] + u * (s[1] - s[0])
    b = s[2] + u * (s[3] - s[2])
    return float(np.sqrt(((a[:, None, :] - b[None, :, :]) ** 2).sum(-1)).min())


@pytest.mark.parametrize("dev", DEVICES)
def test_segment_distance_matches_its_twin_and_dense_samples(dev):
    rng = np.random.default_rng(3)
    segs = rng.normal(size=(300, 4, 3))
    segs[::7, 1] = segs[::7, 0]  # point against segment
    segs[::11, 3] = segs[::11, 2]  # segment against point
    segs[::13, 1], segs[::13, 3] = segs[::13, 0], segs[::13, 2]  # two points
    segs[5::17, 2:] = segs[5::17, :2] + np.array([0.3, 0.0, 0.0])  # parallel
    out = wp.zeros(len(segs), dtype=wp.float32, device=dev)
    wp.launch(
        _segment_distances,
        dim=len(segs),
        inputs=[wp.array(segs.astype(np.float32), dtype=wp.vec3, device=dev)],
        outputs=[out],
        device=dev,
    )
    got = out.numpy()
    for k, s in enumerate(segs):
        twin = segment_distance_numpy(*s)
        assert got[k] == pytest.approx(twin, abs=1e-5)
        sampled = _sampled_distance(s)
        # exact distance: never above the sampled one, and within the samples' spacing
        assert twin <= sampled + 1e-12
        assert sampled - twin < 0.01 * max(1.0, np.linalg.norm(s[1] - s[0]))


def test_the_capsules_hold_every_primitive():
    prims = robot_model.model_surface("irb1600", None)
    u, v = robot_model.r2_sequence(4000)
    boxes = 0
    for prim in prims:
        caps = primitive_capsules(prim)
        pts = prim.sample(u, v)
        if isinstance(prim, robot_model.Box):
            boxes += 1
            assert len(caps) > 1
            # the box's inside too: its corners and centre
            c, R, h = np.asarray(prim.centre), prim.rotation, np.asarray(prim.half)
            corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)])
            pts = np.concatenate([pts, c + (corners * h) @ R.T, c[None]])
        held = np.min([point_segment_distance(pts, a, b) - r for a, b, r in caps], axis=0)
        assert held.max() <= 1e-9
    assert boxes >= 2


@pytest.mark.parametrize("dev", DEVICES)
def test_reach_kernel_matches_its_twin_and_never_drops_a_near_pair(dev):
    """The kernel's pairs equal the numpy twin's (away from the limit), and a pair judged out
    of reach has no vertex of either link within the cut of the other (brute force)."""
    chain = irb1600()
    s = Settings(self_collision={"n_vertices": 2000, "radius": 0.12})
    sc = SelfCollision(s, chain, dev)
    reach = sc._reach
    assert len(reach.triplets) > 0
    rng = np.random.default_rng(29)
    dropped = kept = n_tested = 0
    for _ in range(25):
        q = rng.uniform(chain.limits[:, 0], chain.limits[:, 1])
        F = chain.link_frames(q)
        sc.compute(F)  # runs the kernel on the frames of this pass
        margins = reach_margins_numpy(reach, F)
        got = reach.reach.numpy()[: reach.n_pairs] != 0
        # the pass tests only the pairs whose bounding spheres are near (sc._active)
        tested = sc._host(sc._active)[: reach.n_pairs] != 0
        assert not got[~tested].any()
        on_limit = np.abs(margins - reach.limit) < 1e-4  # float32 may go either way there
        assert np.all((got == reachable_numpy(reach, F)) | on_limit | ~tested)
        n_tested += int(tested.sum())
        P = place_vertices(F, sc.model)
        for pi, (a, b) in enumerate(sc.pairs):
            if got[pi]:
                kept += 1
                continue
            dropped += 1
            for own, other in ((a, b), (b, a)):
                mine = [p for p in sc.prims if p.frame == other]
                d = link_sdf_numpy(P[sc.model.link == own], mine, F[other])
                assert d.min() >= sc._cut
    assert dropped > 50 and kept > 10 and n_tested > kept


@wp.kernel
def _count_to(out: wp.array(dtype=wp.int32)):
    out[wp.tid()] = wp.tid() + 1


def test_recorded_launch_runs_at_any_dimension_direct_or_through_warp():
    """RecordedLaunch (the pass's launches): the direct CPU entry call and Warp's own path
    write exactly the first ``dim`` entries, whatever the dimension before."""
    from kmovel.core.launch import RecordedLaunch

    for direct in (True, False):
        out = wp.zeros(16, dtype=wp.int32, device="cpu")
        cmd = wp.launch(_count_to, dim=16, inputs=[out], device="cpu", record_cmd=True)
        run = RecordedLaunch(cmd, 16)
        assert (run.direct is not None) or not direct
        if not direct:
            run.direct = None
        for dim in (3, 3, 1, 16, 0, 5):
            out.zero_()
            run.run(dim)
            want = np.zeros(16, np.int32)
            want[:dim] = np.arange(1, dim + 1)
            assert np.array_equal(out.numpy(), want)
