"""Regenerate the canonical recordings in this folder.

    python recordings/regenerate.py            # all of them
    python recordings/regenerate.py NAME ...   # some of them

Every recording runs the real service runtime (``kmovel.service.runtime``) on the real
``ForcePipeline`` (CPU) with a recorder attached:

* ``demo_<scenario>``: ``kmovel demo --scenario <scenario> --width 160 --record`` (the
  emulated IRC5 running rapid/ValveDemo.mod, the simulated Kinect over Zenoh, the service);
* ``scripted_*``: a small scripted session playing controller and camera: an IRB1600 moving
  past an obstacle seen by one sensor, with a HOLD before the first frame, a config change
  (gain and stop distance patched mid-run, as over HTTP), a kinematic-mismatch STOP and,
  in ``scripted_filtered``, the low-pass filter on.

Regenerate only on purpose (an intended change of results), in its own commit.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent


def _sensor_to_base() -> np.ndarray:
    """Sensor 1.7 m in front of the robot looking along -x (paper E), optical y down."""
    T = np.eye(4)
    # optical axes: z (view) = -x_base, x (right) = +y_base, y (down) = -z_base
    T[:3, :3] = np.array([[0.0, 0.0, -1.0], [1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    T[:3, 3] = (1.7, 0.0, 0.8)
    return T


#: Depth of the obstacle's centre below the tool at mid-path (m).
OBSTACLE_BELOW = 0.28


def _sphere_points(centre, radius, n, rng) -> np.ndarray:
    v = rng.normal(size=(n, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    return np.asarray(centre) + radius * v


def scripted_session(
    path: str | Path,
    n_cycles: int = 120,
    filter_tau: float = 0.0,
    seed: int = 0,
    frame_every: int = 4,
    n_vertices: int = 600,
    frame_decimation: int = 1,
) -> dict:
    """Record a scripted session to ``path`` through the real runtime; returns counts.

    Virtual clocks (the runtime accepts injected clocks): a cycle every 20 ms, a frame
    every ``frame_every`` cycles, so ages and dt are deterministic.
    """
    from kmovel import units
    from kmovel.config import Settings
    from kmovel.core.geometry import invert_transform, transform_points
    from kmovel.core.pipeline import ForcePipeline
    from kmovel.core.types import SensorFrame
    from kmovel.protocol.messages import Joints, Status
    from kmovel.service.recording import Recorder
    from kmovel.service.runtime import Runtime

    rng = np.random.default_rng(seed)
    T_sb = _sensor_to_base()
    settings = Settings(
        sensors=[{"id": "kinect0", "sensor_to_base": T_sb.tolist()}],
        # the padding must cover the stop distance patched below (padding >= stop distance)
        robot={"n_vertices": n_vertices, "padding": 0.10},
        forces={"filter_tau": filter_tau, "gain": 20.0},
        safety={"max_frame_age": 0.5},
    )
    pipeline = ForcePipeline(settings, device="cpu")
    chain = pipeline.chain
    clock = {"t": 100.0}
    wall0 = 1.75e9

    def now() -> float:
        return clock["t"]

    def wall() -> float:
        return wall0 + clock["t"]

    # a path of joint 1 from -0.5 to 0.5 rad with the tool pointing down; the obstacle (a
    # sphere of points) sits under the middle of the path, inside r_max of the tool
    def q_at(i: int) -> np.ndarray:
        s = i / max(1, n_cycles - 1)
        return np.array([-0.5 + s, 0.35, 0.05, 0.0, np.pi / 2 - 0.4, 0.0])

    tool_mid = chain.tool0(q_at(n_cycles // 2))[:3, 3]
    obstacle = _sphere_points(tool_mid - np.array([0.0, 0.0, OBSTACLE_BELOW]), 0.06, 1500, rng)
    table = np.stack(
        np.meshgrid(np.linspace(0.55, 1.2, 27), np.linspace(-0.5, 0.5, 41), [0.05]), -1
    ).reshape(-1, 3)

    rec = Recorder(path, frame_decimation=frame_decimation)
    rt = Runtime(settings, pipeline, recorder=rec, clock=now, wall_clock=wall)
    seq_frame = 0
    counts: dict[str, int] = {}
    for i in range(n_cycles):
        q = q_at(i)
        if i >= 2 and (i - 2) % frame_every == 0:  # cycles 0-1: HOLD, no sensor data yet
            robot = pipeline.robot_points(q)  # seen by the camera, removed by the pipeline
            pts_base = np.concatenate([obstacle, table, robot[::3]])
            pts_base = pts_base + rng.normal(0, 0.001, pts_base.shape)
            pts = transform_points(invert_transform(T_sb), pts_base).astype(np.float32)
            rt.submit_frame(SensorFrame("kinect0", wall(), T_sb, points=pts, seq=seq_frame))
            seq_frame += 1
        if i == n_cycles // 2:  # as a PATCH /config would; STOP 4 while the tool is near
            rt.patch_settings({"forces": {"gain": 30.0}, "safety": {"stop_distance": 0.10}})
        if i == n_cycles // 2 + 8:
            rt.patch_settings({"safety": {"stop_distance": 0.03}})
        pos, quat = units.abb_from_pose_m(chain.tool0(q))
        if i == n_cycles - 10:
            pos = pos + np.array([0.0, 0.0, 12.0])  # reported TCP 12 mm off: STOP 5
        joints = tuple(float(np.float32(v)) for v in units.deg_from_rad(q))  # wire float32
        tcp = tuple(float(np.float32(v)) for v in (*pos, *quat))
        reply = rt.cycle(Joints(i, joints, tcp), t_recv=now())
        name = f"{Status(reply.status).name}/{reply.reason.name}"
        counts[name] = counts.get(name, 0) + 1
        clock["t"] += 0.02
    stats = rec.close()
    counts["dropped"] = stats.dropped
    return counts


#: Scripted sessions: name -> scripted_session() arguments.
SESSIONS = {
    "scripted_bottle": dict(n_cycles=120, filter_tau=0.0, seed=0),
    "scripted_filtered": dict(n_cycles=90, filter_tau=0.05, seed=1, frame_every=3),
}

#: Emulator scenarios recorded with `kmovel demo --scenario NAME --record FILE`.
DEMO_SCENARIOS = ("indoor_bottle", "dynamic_human")

#: What `python recordings/regenerate.py` writes (<= 4 files, <= 5 MB together).
CANONICAL = ("scripted_filtered", *(f"demo_{s}" for s in DEMO_SCENARIOS))


def demo_session(scenario: str, path: Path) -> None:
    """`kmovel demo --scenario NAME --record PATH` at 128x96 depth: a whole scenario stays
    near 0.5-1.3 MB (640x480 frames are ~100 KB each after zstd); the service ingests every
    frame the camera renders, so frames are not decimated."""
    cmd = [sys.executable, "-m", "kmovel.cli", "demo", "--scenario", scenario, "--width", "128"]
    summary = path.with_suffix(".json")
    try:
        rc = subprocess.run([*cmd, "--record", str(path), "--json", str(summary)]).returncode
        result = json.loads(summary.read_text())
    finally:
        summary.unlink(missing_ok=True)
    # A demo that the service STOPs short of its goal exits 1 and is still a faithful
    # recording; one that touches an obstacle, or fails otherwise, is not.
    stopped = rc == 1 and result.get("service_stops", 0) > 0
    if result.get("collided") or not (rc == 0 or stopped):
        raise SystemExit(f"{path.name}: demo {scenario} failed (exit {rc}): {result}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("names", nargs="*", help=f"default {list(CANONICAL)}; also {sorted(SESSIONS)}")
    args = ap.parse_args()
    for name in args.names or CANONICAL:
        out = HERE / f"{name}.mcap"
        if name.startswith("demo_"):
            demo_session(name[len("demo_") :], out)
            print(f"{out.name}: {out.stat().st_size / 1e6:.2f} MB")
        else:
            counts = scripted_session(out, **SESSIONS[name])
            print(f"{out.name}: {out.stat().st_size / 1e6:.2f} MB, replies {counts}")
    total = sum(p.stat().st_size for p in HERE.glob("*.mcap"))
    print(f"recordings/*.mcap: {total / 1e6:.2f} MB together (limit 5 MB)")


if __name__ == "__main__":
    main()
