"""The benchmark scene, its numpy baseline and the ``kmovel bench`` command (no timing checks)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from kmovel.bench import scene as sc
from kmovel.core.geometry import look_at
from kmovel.core.kinematics import irb1600
from typer.testing import CliRunner


def test_ray_cast_of_floor_box_and_cylinder():
    # camera 2 m above the floor looking straight down
    s = sc.Scene(
        boxes=[sc.Box((0.3, -0.1, 0.0), (0.5, 0.1, 0.4))],
        cylinders=[sc.Cylinder((-0.4, 0.0), 0.05, 0.0, 1.0)],
        sensor_to_base=look_at((0.0, 0.0, 2.0), (0.0, 0.0, 0.0), up=(1.0, 0.0, 0.0)),
    )
    depth = sc.depth_image(s)
    T = s.sensor_to_base
    fx, fy, cx, cy = s.intrinsics

    def pixel(p):
        x, y, z = (np.asarray(p) - T[:3, 3]) @ T[:3, :3]
        return int(round(y / z * fy + cy)), int(round(x / z * fx + cx))

    assert depth[pixel((0.0, 0.5, 0.0))] == 2000  # floor
    assert depth[pixel((0.4, 0.0, 0.4))] == 1600  # box top
    assert depth[pixel((-0.4, 0.0, 1.0))] == 1000  # cylinder top
    # a ray grazing the cylinder's side: its hit lies on the radius
    o, D = sc.ray_dirs(s)
    hit = o + D * (depth[..., None] / 1000.0)
    side = (depth > 1000) & (depth < 2000) & (np.abs(hit[..., 0] + 0.4) < 0.06)
    assert side.sum() > 20
    np.testing.assert_allclose(np.hypot(hit[side][:, 0] + 0.4, hit[side][:, 1]), 0.05, atol=0.003)


@pytest.fixture(scope="module")
def case():
    from kmovel.bench.force_bench import make_cases

    return make_cases(["2468v-10mm"])[0]


def test_bench_pose_puts_the_tool_beside_the_bottle(case):
    chain = irb1600()
    T = chain.tool0(case.q)
    tip = T[:3, 3] + T[:3, 2] * case.settings.robot.tool.length
    np.testing.assert_allclose(tip, [0.85, 0.13, 0.70], atol=2e-3)
    assert case.depth.shape == (480, 640) and case.depth.dtype == np.uint16
    assert (case.depth > 0).mean() > 0.9


def test_baseline_computes_the_same_as_the_pipeline(case, surface_ref):
    from kmovel.bench.baseline import BaselinePipeline
    from kmovel.core.pipeline import ForcePipeline
    from kmovel.core.types import SensorFrame

    p = ForcePipeline(case.settings, "cpu")
    stats = p.ingest([SensorFrame("kinect0", 0.0, case.sensor_to_base, depth=case.depth)], case.q)
    res = p.compute(case.q, 0.004)
    b = BaselinePipeline(case.settings, p.chain, p.model, p.removal_model)
    n = b.ingest(case.depth, case.sensor_to_base, case.q)
    ref = b.forces(case.q)
    assert stats.n_robot_removed > 1000 and stats.n_obstacle > 5000
    assert abs(n - stats.n_obstacle) <= 0.002 * n  # float32 vs float64 on voxel faces
    np.testing.assert_allclose(
        res.wrenches, ref["wrenches"], rtol=0, atol=2e-3 * np.abs(ref["wrenches"]).max()
    )
    # the baseline measures vertex to voxel centre; the pipeline's distance is the link
    # surface's, on the baseline's obstacles by brute force
    ref = surface_ref(p, p.chain.link_frames(case.q), b.obstacles, ref)
    assert res.min_distance == pytest.approx(ref["min_distance"], abs=1e-3)
    assert 0 < res.min_distance < 0.3  # the tool is near the bottle and table


def test_bench_command_writes_the_records(tmp_path):
    from kmovel.bench.cli import app

    out = tmp_path / "bench.json"
    r = CliRunner().invoke(
        app,
        [
            "--device",
            "cpu",
            "--cycles",
            "3",
            "--config",
            "2468v-10mm",
            "--baseline-reps",
            "1",
            "--json",
            str(out),
        ],
    )
    assert r.exit_code == 0, r.output
    doc = json.loads(out.read_text())
    assert set(doc) == {"machine", "results", "baseline"}
    assert doc["machine"]["cores"] >= 1 and doc["machine"]["cpu"]
    assert {(x["stage"], x["device"]) for x in doc["results"]} == {
        (s, "cpu") for s in ("ingest", "forces", "cycle")
    }
    for x in doc["results"]:
        assert set(x) == {"config", "device", "stage", "n", "p50_ms", "p99_ms"} and x["n"] == 3
        assert 0 < x["p50_ms"] <= x["p99_ms"]
    for x in doc["baseline"]:
        assert set(x) == {"config", "stage", "p50_ms", "speedup"} and x["speedup"] > 0
    assert "speedup" in r.output
