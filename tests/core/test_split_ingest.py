"""An ingest split in two (``insert_frames`` before the joints are known, ``finish_ingest``
with them) builds the very map a one-shot ``ingest`` builds: same obstacle list in the same
order, same counters, same forces. The service inserts the first frames while it waits for
the first request's joints."""

from __future__ import annotations

import functools

import numpy as np
import pytest
from kmovel.bench.force_bench import bench_settings
from kmovel.bench.scene import Scene, bench_frame
from kmovel.core.robot_model import place_vertices
from kmovel.core.types import SensorFrame


@functools.lru_cache(maxsize=4)
def pair(device: str, representation: str):
    from kmovel.core.pipeline import ForcePipeline

    s = bench_settings(800, 0.010)
    s = s.model_copy(update={"map": s.map.model_copy(update={"representation": representation})})
    return ForcePipeline(s, device), ForcePipeline(s, device)


@functools.lru_cache(maxsize=1)
def depth_scene():
    from kmovel.core.kinematics import irb1600

    depth, q, sc = bench_frame(irb1600(), bench_settings(800, 0.010).robot.tool, scene=Scene())
    return depth, q, tuple(sc.intrinsics), Scene().sensor_to_base


def cloud(p, rng, q) -> np.ndarray:
    rob = place_vertices(p.chain.link_frames(q), p.model)
    centres = rob[rng.integers(0, len(rob), 10)] + rng.normal(0, 0.15, (10, 3))
    return (centres[:, None, :] + rng.normal(0, 0.04, (10, 300, 3))).reshape(-1, 3)


def frames_at(p, rng, q, k):
    """A depth frame (the benchmark scene, robot in view) and a point cloud near the robot."""
    depth, _, intr, T = depth_scene()
    d = depth.copy()
    d[-1, k] += 1
    pts = cloud(p, rng, q).astype(np.float32)
    return [
        SensorFrame("kinect0", 0.0, T, depth=d, intrinsics=intr, seq=k),
        SensorFrame("cloud", 0.0, np.eye(4), points=pts, seq=k),
    ]


def same_map(a, b, sa, sb) -> None:
    np.testing.assert_array_equal(a.export_obstacles(), b.export_obstacles())  # order too
    fields = ("n_points", "n_occupied", "n_robot_removed", "n_outliers_removed", "n_obstacle")
    assert [getattr(sa, f) for f in fields] == [getattr(sb, f) for f in fields]


@pytest.mark.parametrize("representation", ["sparse", "map25"])
def test_split_ingest_is_the_one_shot_ingest_bit_for_bit(device, representation):
    one, split = pair(device, representation)
    rng = np.random.default_rng(11)
    _, q0, _, _ = depth_scene()
    for k, dq in enumerate((0.0, 0.05, -0.1)):
        q = np.asarray(q0, dtype=np.float64) + dq
        frames = frames_at(one, rng, q, k)
        want = one.ingest(frames, q)
        ins = split.insert_frames(frames)
        got = split.finish_ingest(ins, q)
        assert got.n_robot_removed > 0 and got.n_obstacle > 0  # robot and obstacles in view
        same_map(one, split, want, got)
        a, b = one.compute(q, 0.0), split.compute(q, 0.0)
        np.testing.assert_array_equal(a.wrenches, b.wrenches)
        np.testing.assert_array_equal(a.offset, b.offset)
        assert (a.min_distance, a.min_link) == (b.min_distance, b.min_link)


def test_frames_inserted_long_before_their_joints_give_the_same_map(device):
    """Joints that come later than the frames (and differ from any joints of a previous
    map): the inserted frames wait, the robot is removed where those joints put it."""
    one, split = pair(device, "sparse")
    rng = np.random.default_rng(12)
    _, q0, _, _ = depth_scene()
    q1 = np.asarray(q0, dtype=np.float64)
    frames = frames_at(one, rng, q1, 0)
    ins = split.insert_frames(frames)
    q2 = q1 + np.array([0.2, 0.0, 0.0, 0.0, 0.0, 0.0])  # the robot moved meanwhile
    got = split.finish_ingest(ins, q2)
    want = one.ingest(frames, q2)
    same_map(one, split, want, got)


def test_an_ingest_between_the_halves_discards_the_inserted_frames(device):
    one, split = pair(device, "sparse")
    rng = np.random.default_rng(13)
    _, q, _, _ = depth_scene()
    frames = frames_at(one, rng, q, 0)
    ins = split.insert_frames(frames)
    n = split.n_ingests
    split.ingest(frames_at(one, rng, q, 1), q)
    with pytest.raises(ValueError, match="no longer inserted"):
        split.finish_ingest(ins, q)
    with pytest.raises(ValueError):
        split.finish_ingest(None, q)
    assert split.n_ingests == n + 1  # the split counts once, at its insert
    ins = split.insert_frames(frames)
    split.update_settings(split.settings.model_copy(deep=True))  # settings swapped in between
    with pytest.raises(ValueError):
        split.finish_ingest(ins, q)
