"""kmovel bench peers: the parts that need no peer installed (capsule poses, the summary),
and one frame against coal where it is installed."""

from __future__ import annotations

import numpy as np
import pytest
from kmovel.bench import peers
from kmovel.core.kinematics import irb1600
from kmovel.core.robot_model import link_capsules


def test_capsule_poses_put_each_capsule_on_its_segment():
    """A peer's capsule (radius, length, centre pose with z along the axis) must cover
    exactly the segment p0-p1 of the link capsule at the link's pose."""
    chain = irb1600()
    caps = link_capsules("irb1600")
    frames = chain.link_frames(np.array([0.2, -0.3, 0.4, 0.1, 0.5, -0.2]))
    for c, (radius, length, P) in zip(caps, peers._capsule_frames(caps, frames), strict=True):
        T = frames[c.frame]
        a = T[:3, :3] @ np.asarray(c.p0) + T[:3, 3]
        b = T[:3, :3] @ np.asarray(c.p1) + T[:3, 3]
        ends = [P[:3, 3] + s * 0.5 * length * P[:3, 2] for s in (-1.0, 1.0)]
        assert radius == c.radius
        assert (
            min(
                np.abs(ends[0] - a).max() + np.abs(ends[1] - b).max(),
                np.abs(ends[0] - b).max() + np.abs(ends[1] - a).max(),
            )
            < 1e-9
        )
        np.testing.assert_allclose(P[:3, :3] @ P[:3, :3].T, np.eye(3), atol=1e-12)
        assert np.linalg.det(P[:3, :3]) == pytest.approx(1.0)


def test_summary_ratios_and_distance_check():
    rows = []
    for name, m, d in (("kmovel", 0.002, 0.001), ("coal", 0.004, 0.010)):
        for k in range(3):
            rows.append({"pipeline": name, "frame": k, "stage": "map", "wall_s": m, "cpu_s": m})
            rows.append(
                {"pipeline": name, "frame": k, "stage": "distance", "wall_s": d, "cpu_s": d}
            )
    doc = peers.summarise(rows, {"kmovel": 0.030, "coal": 0.018}, 0.010, 5, 3, {"cpu": "x"})
    (r,) = doc["ratios"]
    assert (r["peer"], r["map"], r["distance"], r["per_frame"]) == ("coal", 2.0, 10.0, 4.7)
    assert r["d_min_diff_mm"] == 12.0 and r["d_min_within_voxel"] is False
    assert "NOT within one voxel" in peers.format_table(doc)


@pytest.mark.parametrize("n_vertices", [2468, 12000])
def test_one_frame_against_coal_agrees_within_a_voxel(n_vertices):
    """The surface stage's distance agrees with coal's capsule-to-box within one voxel at
    the seed's vertex count too (the vertex distance alone was 11 mm off there)."""
    pytest.importorskip("coal")
    doc = peers.run(1, peers=("coal",), n_vertices=n_vertices, log=lambda m: None)
    (r,) = doc["ratios"]
    assert r["d_min_within_voxel"], r
    mins = doc["min_distance_m"]
    assert mins["kmovel"] < mins["kmovel_vertex"]
    assert {(s["pipeline"], s["stage"]) for s in doc["stages"]} >= {
        ("kmovel", "map"),
        ("kmovel", "distance"),
        ("kmovel", "surface"),
    }
