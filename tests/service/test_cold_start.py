"""No cold start on the reply path: the first reply after start is due within
``FIRST_REPLY_BUDGET`` (HOLD when its map is not ready by then, OK on it when it is), the
first map is built from frames inserted before the first joints (the same map as a one-shot
ingest), nothing is run for the first time on the way to it, and a frame of the size a
pending PATCH asks for waits for its tables instead of holding the replies DEGRADED.
Sequenced with events and a hand-moved clock: no test here depends on how fast anything
runs."""

from __future__ import annotations

import threading

import numpy as np
import pytest
from kmovel.bench.scene import Scene, bench_frame
from kmovel.config import Settings
from kmovel.core.kinematics import irb1600
from kmovel.protocol import sensor_payload
from kmovel.protocol.messages import Reason, Status
from kmovel.service import map_worker as mw
from kmovel.service.runtime import Runtime

from tests.service.test_map_worker import (
    Clock,
    GatedIngest,
    GatedPrepare,
    depth_frame,
    joints,
    sensor_at,
)

#: The bench pose holds the tool ~15 mm (link-surface distance) from the bottle, below the
#: default stop distance: these tests of the first map's timing want OK replies there.
SAFETY = {"stop_distance": 0.010}


@pytest.fixture(scope="module")
def scene():
    depth, q, sc = bench_frame(irb1600(), Settings().robot.tool, scene=Scene())
    return depth, q, tuple(sc.intrinsics), Scene().sensor_to_base


def fresh_runtime(settings, clock, gated=False, spare_factory=None):
    """A runtime on pipelines of its own (none of them has run anything yet)."""
    from kmovel.core.pipeline import ForcePipeline

    reply, ingest = ForcePipeline(settings, "cpu"), ForcePipeline(settings, "cpu")
    ing = GatedIngest(ingest) if gated else ingest
    rt = Runtime(
        settings, pipeline=reply, ingest_pipeline=ing, merge_window=0.0,
        clock=clock.mono, wall_clock=clock.wall, spare_factory=spare_factory,
    )  # fmt: skip
    rt.map_sync = False  # the TCP path: a reply never waits for a map beyond its budget
    return rt, ingest, ing


def settle(rt) -> None:
    """The worker warmed up and looked at everything stored so far."""
    rt.map_worker.wake()
    assert rt.map_worker.catch_up(timeout=60.0)


def test_the_first_reply_may_wait_only_its_budget():
    until = mw.first_map_wait_until(100.0, 100.45)
    assert until == pytest.approx(100.0 + mw.FIRST_REPLY_BUDGET - mw.FIRST_REPLY_COMPUTE)
    assert 0 < mw.FIRST_REPLY_COMPUTE < mw.FIRST_REPLY_BUDGET <= 0.010
    assert mw.first_map_wait_until(100.0, 100.002) == pytest.approx(
        100.002 - mw.FIRST_REPLY_COMPUTE
    )  # a shorter deadline wins


def test_a_first_reply_whose_map_is_late_holds_at_its_budget(make_settings, scene, monkeypatch):
    """The map of the first request's joints is held in the worker; when the clock passes
    the reply's budget the reply goes: HOLD 1, without waiting for the map (the gate is
    still closed when it returns). The next request, once the map is there, is OK."""
    monkeypatch.setattr(mw, "MAX_FIRST_WAIT", 60.0)  # only the service clock ends the wait
    depth, q, intr, T = scene
    clock = Clock()
    rt, _, ing = fresh_runtime(
        make_settings(sensors=[sensor_at(T)], safety=SAFETY), clock, gated=True
    )
    try:
        rt.submit_frame(depth_frame(clock, depth, intr, T, 1))
        settle(rt)  # the frame is inserted; the map waits for joints
        ing.gate.clear()
        ing.entered.clear()
        worker = rt.map_worker

        replied = threading.Event()

        def clock_passes_the_budget():
            assert ing.entered.wait(30.0)  # the worker is on the first map ...
            clock.t += 2 * mw.FIRST_REPLY_BUDGET  # ... and the reply's time runs out
            with worker.progress.cond:
                worker.progress.cond.notify_all()
            if not replied.wait(30.0):  # a reply that keeps waiting gets its map (and fails)
                ing.gate.set()

        mover = threading.Thread(target=clock_passes_the_budget)
        mover.start()
        r = rt.cycle(joints(1, q))
        replied.set()
        mover.join()
        assert (r.status, r.reason) == (Status.HOLD, Reason.NO_SENSOR_DATA)
        assert not ing.gate.is_set() and rt._map is None  # it did not wait for the map
        ing.gate.set()
        assert worker.catch_up(timeout=30.0)
        assert rt.cycle(joints(2, q)).status == Status.OK
    finally:
        ing.gate.set()
        rt.close()


def test_the_first_map_is_built_from_frames_inserted_before_the_joints(make_settings, scene):
    """Frames before the first request: the worker inserts them at once; the first joints
    only complete the map. That map is the one-shot ingest's, bit for bit, and nothing on
    the way to it ran for the first time (the warm-up did: no new launch command, table or
    buffer), on either pipeline."""
    from kmovel.core.pipeline import ForcePipeline

    depth, q, intr, T = scene
    clock = Clock()
    s = make_settings(sensors=[sensor_at(T)], safety=SAFETY)
    rt, ingest, _ = fresh_runtime(s, clock)
    try:
        settle(rt)  # started: warm
        reply = rt.pipeline
        before = [
            (p.launcher.n_commands, p.n_table_builds, p.n_allocations) for p in (ingest, reply)
        ]
        n_ingests = ingest.n_ingests
        frame = depth_frame(clock, depth, intr, T, 1)
        rt.submit_frame(frame)
        settle(rt)
        assert ingest.n_ingests == n_ingests + 1 and rt._map.generation == 1  # no map yet
        assert rt._map.verdict is None and rt._map.points is None or not rt._map.usable
        r = rt.cycle(joints(1, q))
        assert r.status == Status.OK, r
        assert rt.map_worker.n_inserted_ahead == 1 and ingest.n_ingests == n_ingests + 1
        m = rt._map
        assert m.usable and m.stats.n_robot_removed > 0
        one_shot = ForcePipeline(s, "cpu")
        want = one_shot.ingest([frame], m.q)
        np.testing.assert_array_equal(m.points, one_shot.export_obstacles())
        assert (m.stats.n_occupied, m.stats.n_obstacle) == (want.n_occupied, want.n_obstacle)
        after = [
            (p.launcher.n_commands, p.n_table_builds, p.n_allocations) for p in (ingest, reply)
        ]
        assert after == before
    finally:
        rt.close()


def test_a_frame_of_the_patched_size_waits_for_its_tables_instead_of_holding(make_settings, scene):
    """A PATCH to half the resolution, the spare's tables held; the camera already sends
    frames of the new size: the replies stay OK on the map they have (no HOLD 3, no
    rejection counted), and the new size comes in with its tables."""
    from kmovel.core.pipeline import ForcePipeline

    depth, q, intr, T = scene
    clock = Clock()
    s = make_settings(sensors=[sensor_at(T)], safety=SAFETY)
    spare = GatedPrepare(ForcePipeline(s, device="cpu"))
    rt, _, _ = fresh_runtime(s, clock, spare_factory=lambda settings: spare)
    seq = 0

    def send(d, intr_):
        nonlocal seq
        seq += 1
        clock.t += 0.03
        f = depth_frame(clock, d, intr_, T, seq)
        data = sensor_payload.encode_depth("kinect0", seq, f.stamp, f.depth, intr_)
        assert rt.submit_payload(sensor_payload.decode_sensor_payload(data))
        return rt._serial

    try:
        send(depth, intr)
        settle(rt)
        assert rt.cycle(joints(seq, q)).status == Status.OK
        spare.gate.clear()
        i = s.sensors[0].intrinsics
        half = i.model_copy(
            update={"width": i.width // 2, "height": i.height // 2, "fx": i.fx / 2,
                    "fy": i.fy / 2, "cx": i.cx / 2, "cy": i.cy / 2}
        )  # fmt: skip
        new = s.model_copy(
            update={"sensors": [s.sensors[0].model_copy(update={"intrinsics": half})]}
        )
        rt.request_settings(new)
        assert spare.entered.wait(30.0)  # the new size's tables are being built
        fx, fy, cx, cy = intr
        small = np.ascontiguousarray(depth[::2, ::2])
        serial = send(small, (fx / 2, fy / 2, cx / 2, cy / 2))
        worker = rt.map_worker
        with worker.progress.cond:  # the worker looked at the frame of the new size
            assert worker.progress.cond.wait_for(lambda: worker.progress.serial >= serial, 30)
        r = rt.cycle(joints(seq, q))
        assert r.status == Status.OK, r  # the previous map, 30 ms old: not HOLD 3
        assert r.frame_age_ms == 30 and rt.settings is s
        assert rt.metrics.rejected.labels("sensor", "wrong_resolution")._value.get() == 0
        spare.gate.set()
        assert worker.catch_up(timeout=30.0)
        r = rt.cycle(joints(seq, q))
        assert r.status == Status.OK and r.frame_age_ms == 0 and rt.settings is new
    finally:
        spare.gate.set()
        rt.close()


def test_the_first_map_takes_the_frames_inserted_ahead_over_newer_ones(make_settings, scene):
    """Two sensors; their frames are inserted while no joints are known; a newer frame of
    one sensor comes with the first joints: the first map is built from the inserted
    frames (only the robot left to remove), the newer frame gets the next map. The worker
    is driven step by step on the test's thread (not started)."""
    from kmovel.core.pipeline import ForcePipeline

    depth, q, intr, T = scene
    clock = Clock()
    s = make_settings(sensors=[sensor_at(T), {**sensor_at(T), "id": "kinect1"}], safety=SAFETY)
    rt = Runtime(
        s, pipeline=ForcePipeline(s, "cpu"), clock=clock.mono, wall_clock=clock.wall
    )  # no worker of its own: this test's worker is never started
    worker = mw.MapWorker(rt, ForcePipeline(s, "cpu"), merge_window=0.0)
    rt.map_worker = worker
    try:
        worker.prepare(s)
        worker._warm_if_pending()

        def frame(sensor, seq):
            f = depth_frame(clock, depth, intr, T, seq)
            return type(f)(sensor, f.stamp, T, depth=f.depth, intrinsics=intr, seq=seq)

        rt.submit_frame(frame("kinect0", 1))
        rt.submit_frame(frame("kinect1", 1))
        worker._update()  # no joints: both frames inserted ahead, no map
        assert rt._map is None and worker._ahead is not None
        clock.t += 0.01
        rt.submit_frame(frame("kinect0", 2))
        rt._joints.add(clock.t, np.asarray(q, dtype=np.float64))  # the first request
        worker._update()
        m = rt._map
        assert m.usable and [sl.frame.seq for sl in m.slots] == [1, 1]
        assert worker.n_inserted_ahead == 1
        worker._update()  # the newer frame's map
        assert [sl.frame.seq for sl in rt._map.slots] == [2, 1] and rt._map.usable
    finally:
        worker.stop()
        rt.close()
