"""Frames ingested by the map worker, off the reply path: what the replies may and may not
do with the maps it publishes. Sequenced with events (a gate in the worker's ingest, the
worker's progress), on a hand-moved clock: no test here depends on how fast anything runs.
"""

from __future__ import annotations

import threading

import numpy as np
import pytest
from kmovel.bench.scene import Scene, bench_frame
from kmovel.clients.controller import tcp_from_joints
from kmovel.config import Settings
from kmovel.core.kinematics import irb1600
from kmovel.core.types import SensorFrame
from kmovel.protocol.messages import Joints, Reason, Status
from kmovel.service import map_worker as mw
from kmovel.service.runtime import Runtime
from kmovel.units import deg_from_rad

WALL = 1.0e9  # the wall clock runs this far ahead of the monotonic one


class Clock:
    def __init__(self):
        self.t = 100.0

    def mono(self) -> float:
        return self.t

    def wall(self) -> float:
        return self.t + WALL


class GatedIngest:
    """A real pipeline whose ``ingest`` waits for ``gate`` (set ``entered`` first)."""

    def __init__(self, inner):
        self._inner = inner
        self.gate = threading.Event()
        self.gate.set()
        self.entered = threading.Event()
        self.qs: list = []
        self.fail = False  # the next ingest raises (a pipeline failure)

    def _pass_gate(self, q) -> None:
        self.entered.set()
        assert self.gate.wait(30.0), "the test never opened the gate"
        if self.fail:
            self.fail = False
            raise RuntimeError("ingest failed")
        self.qs.append(np.array(q))

    def ingest(self, frames, q):
        self._pass_gate(q)
        return self._inner.ingest(frames, q)

    def finish_ingest(self, inserted, q):  # the joints' half of a split ingest: the same
        self._pass_gate(q)
        return self._inner.finish_ingest(inserted, q)

    def __getattr__(self, name):
        return getattr(self._inner, name)


@pytest.fixture(scope="module")
def scene():
    """The benchmark depth frame (robot in view: the scene check passes), its joints."""
    depth, q, sc = bench_frame(irb1600(), Settings().robot.tool, scene=Scene())
    return depth, q, tuple(sc.intrinsics), Scene().sensor_to_base


@pytest.fixture
def make_runtime(make_settings, pipeline, ingest_pipeline):
    built = []

    def make(gated=False, **sections):
        # the bench pose holds the tool ~15 mm (link surface distance) from the bottle, below
        # the default stop distance: these tests of the map's timing want OK replies there
        sections["safety"] = {"stop_distance": 0.010, **sections.get("safety", {})}
        s = make_settings(**sections)
        pipeline.update_settings(s)
        ing = GatedIngest(ingest_pipeline) if gated else ingest_pipeline
        clock = Clock()
        rt = Runtime(
            s, pipeline=pipeline, ingest_pipeline=ing, merge_window=0.0,
            clock=clock.mono, wall_clock=clock.wall,
        )  # fmt: skip
        rt.map_worker.prepare(s)
        built.append(rt)
        return rt, clock, ing

    yield make
    for rt in built:
        rt.close()


def depth_frame(clock, depth, intr, T, seq, age=0.0) -> SensorFrame:
    d = depth.copy()
    d[-1, seq % d.shape[1]] += 1  # a camera's noise: no two frames alike
    return SensorFrame("kinect0", clock.wall() - age, T, depth=d, intrinsics=intr, seq=seq)


def joints(seq, q) -> Joints:
    q_deg = tuple(float(v) for v in deg_from_rad(q))
    return Joints(seq, q_deg, tcp_from_joints(q_deg))


def sensor_at(T, **extra) -> dict:
    return {"id": "kinect0", "sensor_to_base": np.asarray(T).tolist(), **extra}


def test_frame_age_is_the_age_of_the_frame_the_map_was_built_from(make_runtime, scene):
    """A newer frame that is not in a map yet does not make the map's frame young: the
    replies age into HOLD 2 on the map's frame while the worker is busy."""
    depth, q, intr, T = scene
    rt, clock, ing = make_runtime(gated=True, sensors=[sensor_at(T)])
    rt.submit_frame(depth_frame(clock, depth, intr, T, 1))
    assert rt.cycle(joints(1, q)).status == Status.OK  # waits for the first map
    rt.map_sync = False  # from here on the replies never wait (the TCP path)
    ing.gate.clear()
    ing.entered.clear()
    clock.t += 0.15
    rt.submit_frame(depth_frame(clock, depth, intr, T, 2))  # fresh, but held in the worker
    r = rt.cycle(joints(2, q))  # its joints start the map of frame 2 ...
    assert ing.entered.wait(30.0)  # ... which the gate holds in the worker
    assert r.status == Status.OK and r.frame_age_ms == 150  # the map's frame, not the new one
    r = rt.cycle(joints(2, q))
    assert r.status == Status.OK and r.frame_age_ms == 150
    clock.t += 0.1  # the map's frame is now 250 ms old, the newest one 100 ms
    r = rt.cycle(joints(3, q))
    assert (r.status, r.reason) == (Status.HOLD, Reason.STALE_SENSOR_DATA)
    assert r.frame_age_ms == 250 and (r.dx, r.dy, r.dz) == (0.0, 0.0, 0.0)
    ing.gate.set()
    assert rt.map_worker.catch_up(timeout=30.0)
    r = rt.cycle(joints(4, q))
    assert r.status == Status.OK and r.frame_age_ms == 100


def test_a_frame_failing_the_scene_check_holds_10_beside_a_good_older_map(make_runtime, scene):
    depth, q, intr, T = scene
    rt, clock, _ = make_runtime(sensors=[sensor_at(T)])
    rt.submit_frame(depth_frame(clock, depth, intr, T, 1))
    assert rt.cycle(joints(1, q)).status == Status.OK
    wall = np.full_like(depth, 3500)  # a wall behind where the robot must be seen
    rt.submit_frame(SensorFrame("kinect0", clock.wall(), T, depth=wall, intrinsics=intr, seq=2))
    r = rt.cycle(joints(2, q))  # the older good map is still fresh: it must not be used
    assert (r.status, r.reason) == (Status.HOLD, Reason.SCENE_INCONSISTENT)
    assert rt.metrics.text().decode().count('reason="scene_inconsistent"') >= 1
    rt.submit_frame(depth_frame(clock, depth, intr, T, 3))
    assert rt.cycle(joints(3, q)).status == Status.OK


def test_a_degraded_frame_holds_3_and_a_clock_ahead_holds_20(make_runtime, scene):
    depth, q, intr, T = scene
    rt, clock, _ = make_runtime(sensors=[sensor_at(T)])
    rt.submit_frame(depth_frame(clock, depth, intr, T, 1))
    assert rt.cycle(joints(1, q)).status == Status.OK
    rt.submit_frame(depth_frame(clock, depth, intr, T, 2), valid_fraction=0.01)
    r = rt.cycle(joints(2, q))
    assert (r.status, r.reason) == (Status.HOLD, Reason.DEGRADED_SENSOR_DATA)
    rt.submit_frame(depth_frame(clock, depth, intr, T, 3, age=-5.0))  # stamped 5 s ahead
    r = rt.cycle(joints(3, q))
    assert (r.status, r.reason) == (Status.HOLD, Reason.SENSOR_CLOCK_AHEAD)


def test_self_removal_uses_the_joints_of_the_first_request_after_the_frame(
    make_runtime, obstacle, q_deg
):
    """The map of a frame removes the robot at the joints of the first request that came
    after the frame (what the inline ingest used), never at those of an earlier request;
    no map of the frame is built before such a request."""
    from kmovel.units import rad_from_deg

    rt, clock, ing = make_runtime(gated=True)
    q1 = rad_from_deg(np.array(q_deg))
    q2 = q1 + rad_from_deg(np.array([5.0, 0, 0, 0, 0, 0]))
    rt.submit_frame(SensorFrame("kinect0", clock.wall(), np.eye(4), points=obstacle(), seq=1))
    rt.cycle(joints(1, q1))  # t = 100.0: the first map, at q1
    ing.qs.clear()
    clock.t += 0.05
    rt.submit_frame(SensorFrame("kinect0", clock.wall(), np.eye(4), points=obstacle(), seq=2))
    assert rt.map_worker.catch_up(timeout=30.0)  # looked: no request since the frame
    assert ing.qs == [] and rt._map.slots[0].frame.seq == 1
    clock.t += 0.004
    rt.cycle(joints(2, q2))  # the first request after frame 2
    assert len(ing.qs) == 1
    np.testing.assert_array_equal(ing.qs[0], q2)
    np.testing.assert_array_equal(rt._map.q, q2)
    assert rt._map.slots[0].frame.seq == 2


def test_joints_ring_picks_the_first_at_or_after_and_is_bounded():
    ring = mw.JointsRing(maxlen=3)
    assert ring.after(5.0) is None
    assert ring.add(1.0, np.array([1.0])) is True
    assert ring.add(2.0, np.array([2.0])) is False
    ring.add(3.0, np.array([3.0]))
    assert ring.after(1.5)[0] == 2.0 and ring.after(2.0)[0] == 2.0 and ring.after(9.0) is None
    assert ring.after(0.5)[0] == 1.0  # before every request kept: the oldest one
    ring.add(4.0, np.array([4.0]))  # the oldest falls out
    assert ring.after(0.5)[0] == 2.0 and ring.count == 4


def test_reply_pipeline_builds_nothing_after_warm_up(
    make_runtime, pipeline, ingest_pipeline, scene
):
    """No cold start on the reply path: after warm-up, new frames, a PATCH of the sensor
    pose and a PATCH to a new frame size make the reply pipeline ingest, allocate and
    build tables never; the ingest pipeline builds the new pose's tables when the settings
    arrive (in the worker), not when the first frame at that pose does. Frames come as
    network payloads: their pose is the settings' (``sensor_to_base``)."""
    from kmovel.protocol import sensor_payload as zenoh_io

    depth, q, intr, T = scene
    rt, clock, _ = make_runtime(sensors=[sensor_at(T)])
    seq = 0

    def frames_then_ok(d, intr_, n=2):
        nonlocal seq
        for _ in range(n):
            seq += 1
            clock.t += 0.03
            f = depth_frame(clock, d, intr_, T, seq)
            data = zenoh_io.encode_depth("kinect0", seq, f.stamp, f.depth, intr_)
            assert rt.submit_payload(zenoh_io.decode_sensor_payload(data))
            r = rt.cycle(joints(seq, q))
            assert r.status == Status.OK, r

    frames_then_ok(depth, intr)
    before = (pipeline.n_ingests, pipeline.n_allocations, pipeline.n_table_builds)
    frames_then_ok(depth, intr)
    # a recalibration: 5 mm along x
    T2 = np.array(T, dtype=np.float64)
    T2[0, 3] += 0.005
    sensor = rt.settings.sensors[0].model_copy(update={"sensor_to_base": T2.tolist()})
    rt.request_settings(rt.settings.model_copy(update={"sensors": [sensor]}))
    assert rt.map_worker.catch_up(timeout=30.0)
    assert np.allclose(rt._map.settings.sensors[0].sensor_to_base, T2)
    builds = ingest_pipeline.n_table_builds
    frames_then_ok(depth, intr)
    assert ingest_pipeline.n_table_builds == builds  # prepared before the first frame
    assert np.allclose(rt.settings.sensors[0].sensor_to_base, T2)
    # half the resolution
    i = rt.settings.sensors[0].intrinsics
    half = i.model_copy(
        update={
            "width": i.width // 2,
            "height": i.height // 2,
            "fx": i.fx / 2,
            "fy": i.fy / 2,
            "cx": i.cx / 2,
            "cy": i.cy / 2,
        }
    )
    sensor = rt.settings.sensors[0].model_copy(update={"intrinsics": half})
    rt.request_settings(rt.settings.model_copy(update={"sensors": [sensor]}))
    assert rt.map_worker.catch_up(timeout=30.0)
    builds = ingest_pipeline.n_table_builds
    fx, fy, cx, cy = intr
    frames_then_ok(np.ascontiguousarray(depth[::2, ::2]), (fx / 2, fy / 2, cx / 2, cy / 2))
    assert ingest_pipeline.n_table_builds == builds
    assert rt.settings.sensors[0].intrinsics.width == i.width // 2
    assert (pipeline.n_ingests, pipeline.n_allocations, pipeline.n_table_builds) == before


def test_the_first_cycle_waits_for_the_first_map(make_runtime, scene, monkeypatch):
    """Frames before the first request: the first reply waits (within its deadline) for
    the map the worker builds with its joints, instead of answering HOLD 1."""
    monkeypatch.setattr(mw, "MAX_FIRST_WAIT", 60.0)  # the hand-moved clock never runs out
    depth, q, intr, T = scene
    rt, clock, _ = make_runtime(sensors=[sensor_at(T)])
    rt.map_sync = False
    rt.submit_frame(depth_frame(clock, depth, intr, T, 1))
    assert rt.cycle(joints(1, q)).status == Status.OK


def test_a_worker_failure_holds_8_and_the_next_frame_recovers(make_runtime, scene):
    depth, q, intr, T = scene
    rt, clock, ing = make_runtime(gated=True, sensors=[sensor_at(T)])
    rt.submit_frame(depth_frame(clock, depth, intr, T, 1))
    assert rt.cycle(joints(1, q)).status == Status.OK
    ing.fail = True
    rt.submit_frame(depth_frame(clock, depth, intr, T, 2))
    r = rt.cycle(joints(2, q))  # the map of the newest frame could not be built
    assert (r.status, r.reason) == (Status.HOLD, Reason.OVERLOADED)
    rt.submit_frame(depth_frame(clock, depth, intr, T, 3))
    assert rt.cycle(joints(3, q)).status == Status.OK


class GatedPrepare(GatedIngest):
    """A real pipeline whose preparation for new settings (the per-sensor tables: its
    ``prepare``, or the warm map's ``insert_frames`` that builds them) waits for ``gate``."""

    def prepare(self, sensors=None, q=None):
        self.entered.set()
        assert self.gate.wait(30.0), "the test never opened the gate"
        return self._inner.prepare(sensors, q)

    def insert_frames(self, frames):
        self.entered.set()
        assert self.gate.wait(30.0), "the test never opened the gate"
        return self._inner.insert_frames(frames)


def test_a_patch_is_prepared_on_a_spare_while_maps_go_on(
    make_settings, pipeline, ingest_pipeline, scene
):
    """With a spare pipeline, the tables of a PATCHed pose are built beside the maps: while
    they are, new frames still become maps (under the current pose) and the replies stay
    OK; then the settings and the prepared spare come in together. The spare is built at
    start (not while replies run), its tables when the PATCH asks for them."""
    from kmovel.core.pipeline import ForcePipeline

    depth, q, intr, T = scene
    s = make_settings(sensors=[sensor_at(T)], safety={"stop_distance": 0.010})  # as make_runtime
    pipeline.update_settings(s)
    spare = GatedPrepare(ForcePipeline(s, device="cpu"))
    made = []

    def factory(settings):
        made.append(settings)
        return spare

    clock = Clock()
    rt = Runtime(s, pipeline=pipeline, ingest_pipeline=ingest_pipeline, merge_window=0.0,
                 clock=clock.mono, wall_clock=clock.wall, spare_factory=factory)  # fmt: skip
    try:
        assert made == [s] and rt.map_worker._spare is spare  # built with the runtime
        rt.submit_frame(depth_frame(clock, depth, intr, T, 1))
        assert rt.cycle(joints(1, q)).status == Status.OK
        rt.map_sync = False
        spare.gate.clear()
        T2 = np.array(T, dtype=np.float64)
        T2[0, 3] += 0.005
        sensor = s.sensors[0].model_copy(update={"sensor_to_base": T2.tolist()})
        new = s.model_copy(update={"sensors": [sensor]})
        rt.request_settings(new)
        assert spare.entered.wait(30.0)  # the spare's tables are being built
        worker = rt.map_worker
        for seq in (2, 3):
            clock.t += 0.03
            rt.submit_frame(depth_frame(clock, depth, intr, T, seq))
            serial = rt._serial
            assert rt.cycle(joints(seq, q)).status == Status.OK  # its joints start the map
            with worker.progress.cond:
                assert worker.progress.cond.wait_for(lambda n=serial: rt._map.serial >= n, 30.0)
            r = rt.cycle(joints(seq, q))
            assert r.status == Status.OK and r.frame_age_ms == 0  # a fresh map, old pose
            assert rt.settings is s and rt._map.settings is s
        assert worker.pipeline is ingest_pipeline and made == [s]  # no second build
        spare.gate.set()
        assert worker.catch_up(timeout=30.0)
        assert rt.cycle(joints(4, q)).status == Status.OK
        assert rt.settings is new and worker.pipeline is spare and worker.n_swaps == 1
    finally:
        rt.close()
