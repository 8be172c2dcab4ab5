"""The outlier filter must not delete real surfaces: a voxel that needs more neighbours than
its own row of samples gives (map.min_neighbours > 2) is only safe while the camera's points
land within a voxel of each other. At 128x96 px, 4 neighbours filtered the robot's side of
paper E's bottle top out of the map, and the arm touched the bottle while the service
replied OK; such settings are refused, and the scenario keeps the default 2."""

from __future__ import annotations

import numpy as np
import pytest
from kmovel.config import Settings
from kmovel.core import voxel_map as vm
from kmovel.core.sensor import points_from_depth
from kmovel.emulator.cell.camera import Camera
from kmovel.emulator.cell.camera_bridge import scaled_intrinsics
from kmovel.emulator.cell.scenarios import load_scenario
from kmovel.emulator.demo import run_demo
from pydantic import ValidationError

BOTTLE_AXIS = (0.7, 0.0)  # indoor_bottle.toml: cylinder r 0.04 m, top at z 0.50 m
FAR_AWAY = np.array([[10.0, 10.0, 10.0]], np.float32)  # no robot in this map


def _bottle_top_robot_side(width: int, min_neighbours: int) -> int:
    """Voxels of the bottle's top, on the robot's side of its axis, that the reference
    pipeline keeps from one noiseless frame of the demo camera at ``width`` px."""
    sc = load_scenario("indoor_bottle")
    T = np.asarray(sc.sensor_to_base())
    intr = scaled_intrinsics(width)
    r = Camera(intr, T).render(sc.build_scene().static_meshes())
    depth = np.where(np.isfinite(r.depth), r.depth, 0.0).astype(np.float32)
    p = points_from_depth(depth, intr.fx, intr.fy, intr.cx, intr.cy, 0.5, 4.5)
    base = (p @ T[:3, :3].T + T[:3, 3]).astype(np.float32)
    bounds = vm.Bounds.from_config(sc.settings().map)
    o = vm.clean_sparse_map(base, bounds, FAR_AWAY, 0.03, min_neighbours).obstacles
    near_axis = np.hypot(o[:, 0] - BOTTLE_AXIS[0], o[:, 1] - BOTTLE_AXIS[1]) < 0.045
    return int((near_axis & (o[:, 2] > 0.48) & (o[:, 0] < BOTTLE_AXIS[0])).sum())


def test_four_neighbours_delete_the_bottle_top_at_128_px_but_not_at_640():
    assert _bottle_top_robot_side(128, 2) > 0
    assert _bottle_top_robot_side(128, 4) == 0  # the surface the arm touched is gone
    assert _bottle_top_robot_side(640, 4) == _bottle_top_robot_side(640, 2) > 0


@pytest.mark.parametrize("width", [128, 160])
def test_four_neighbours_with_a_coarse_camera_are_refused(width):
    sc = load_scenario("indoor_bottle")
    intr = scaled_intrinsics(width).model_dump()
    with pytest.raises(ValidationError, match=r"map\.min_neighbours: .* mm apart at the map"):
        sc.settings(intrinsics=intr, map={"min_neighbours": 4})
    assert sc.settings(intrinsics=intr).map.min_neighbours == 2  # what the scenario uses


def test_four_neighbours_are_accepted_where_pixels_land_within_a_voxel():
    sc = load_scenario("indoor_bottle")
    for width in (320, 640):  # 8.8 mm and 4.4 mm apart at the map's far edge (2.31 m)
        s = sc.settings(intrinsics=scaled_intrinsics(width).model_dump(), map={"min_neighbours": 4})
        assert s.map.min_neighbours == 4
    # the same 128 px camera with 25 mm voxels: its 22 mm spacing is within a voxel
    coarse = sc.settings(
        intrinsics=scaled_intrinsics(128).model_dump(),
        map={"min_neighbours": 4, "voxel_size": 0.025},
    )
    assert coarse.map.voxel_size == 0.025
    # up to a row's two neighbours there is no such constraint
    assert Settings(sensors=[{"intrinsics": scaled_intrinsics(64).model_dump()}]).map
    with pytest.raises(ValidationError, match="min_neighbours"):
        Settings(
            map={"min_neighbours": 3},
            sensors=[{"intrinsics": scaled_intrinsics(64).model_dump()}],
        )


def test_indoor_bottle_at_128_px_does_not_touch_the_bottle():
    """What recordings/regenerate.py runs: before, every reply was OK and the arm went
    18 mm into the bottle; now the service sees the bottle's top and STOPs or goes round."""
    r = run_demo("indoor_bottle", width=128)
    assert not r.collided, r.output
    assert r.min_clearance_mm > 0
    assert r.program_status == "completed" or r.summary()["service_stops"] > 0
