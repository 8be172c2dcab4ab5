"""The fail-safe state machine between the controller link, the sensors and the pipeline.

No sockets here: the TCP server hands in decoded requests and sends back what
:meth:`Runtime.handle` returns; the Zenoh adapter hands in sensor payloads. Per JOINTS
request, in this order (the first that applies decides the reply):

1. joints wrong in count or outside the chain's limits, degenerate TCP quaternion -> ERROR 6
2. FK(joints) flange vs reported flange: position > ``kinematic_tolerance`` or angle >
   ``kinematic_angle_tolerance``                                              -> STOP 5
3. two publishers seen on a configured sensor's id (``trust.SensorTrust``)    -> HOLD 9
4. a configured sensor has no frame yet                                       -> HOLD 1
5. a configured sensor's latest frame stamped more than ``max_clock_ahead`` after
   the service's wall clock at its arrival (that sensor host's clock runs ahead, so
   its frame ages cannot be trusted)                                         -> HOLD 20
   a configured sensor's latest frame older than ``max_frame_age``            -> HOLD 2
6. a configured sensor's latest frame degraded (valid < ``min_valid_fraction``) -> HOLD 3
7. new frames: the scene check (``core.scene_check``) fails                  -> HOLD 10
8. new frames since the last ingest -> ``pipeline.ingest(frames, q)``; then
   ``pipeline.compute(q, dt)``; min distance < ``stop_distance``              -> STOP 4
9. the optional collision detector fires                                      -> STOP 4
10. the robot's own guards (:mod:`kmovel.service.guards`): self-collision -> STOP 16, wrist
    singularity -> HOLD 17, no progress towards the GOAL while pushed -> HOLD 18
11. otherwise                                                  -> OK with the offset (mm)

HOLD and STOP carry a zero offset. A pipeline failure or a cycle not started (cycle lock,
or the worker's queue for TCP cycles) within the cycle timeout answers HOLD 8 (overloaded).
Settings written by ``request_settings`` (the HTTP PATCH) are swapped in at the start of
the next cycle, never inside one, and a frame is processed under exactly one settings
generation: its sensor pose and its plausibility are taken from the settings of the cycle
that ingests it.

Sensor payloads from the network (``submit_payload``) must be trusted (``trust``) and
plausible (``plausibility``); frames handed in by in-process code (``submit_frame``) are
taken as they are. :meth:`cycle_within` (the TCP server's entry) answers within the
deadline whatever the pipeline does: late work answers HOLD 8 and finishes in the
background.

Maps built off the reply path (``ingest_pipeline`` given, as ``kmovel serve`` does): a
:class:`~kmovel.service.map_worker.MapWorker` thread ingests every new frame on a second
pipeline and publishes the map with the frames it was built from. The order above stays
the order of every reply, with these meanings:

* 4-5 are about the frames of the **published map**, not the newest frames: while the
  newest frame is not in a map yet, the map's frame age is the one that counts (and is
  the age the reply reports); a sensor whose latest frame was dropped (source conflict)
  answers HOLD 1 even though its older frame is in the map.
* 6-7 (degraded, scene check) and the plausibility under the current settings are
  decided by the worker on exactly the frames of the map; a failing frame is published
  as a verdict (HOLD 3 / 10) and no reply is OK until a later map passes. A map that
  cannot be built (pipeline failure) publishes HOLD 8.
* 8 loads a newly published map into the reply pipeline (``load_obstacles``: copies and
  binning, no ingest, no table) before ``compute``; a map is swapped in whole.
* Self-removal uses the joints of the first valid JOINTS request that arrived at or after
  the newest frame (a short ring of ``(t, q)`` on the service clock): the joints the inline
  ingest used, not those at the frame's capture stamp, which is on the sensor's clock (see
  :mod:`kmovel.service.map_worker`). No map of a frame exists before such a request; the
  very first request waits for the first map, at most until its reply is due within
  ``map_worker.FIRST_REPLY_BUDGET`` (10 ms; HOLD 1 if no map came). The forces are
  computed at each request's own joints.
* Settings requested by a PATCH are prepared by the worker (tables for the new poses and
  frame sizes) and swapped in, at the start of a cycle, together with the first map built
  under them: a frame is still processed under exactly one settings generation.

Longer than the ~600 lines the tree keeps to, on purpose: the order of the checks above is
the service's safety promise, so it is read in one file. Everything that is not the order
lives beside it: ``cycle_state`` (the per-cycle record), ``cycle_job`` (the reply deadline),
``frame_intake`` (posing and checking frames), ``fairness``, ``trust``, ``plausibility`` and
``guards``.
"""

from __future__ import annotations

import logging
import math
import re
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from kmovel import units
from kmovel.config import MAX_STEP_CEILING_M, Settings
from kmovel.core.geometry import quaternion_from_matrix
from kmovel.core.types import CycleResult, SensorFrame
from kmovel.errors import ConfigError
from kmovel.protocol import codec
from kmovel.protocol.messages import (
    Bye,
    Goal,
    GoalAck,
    Hello,
    HelloAck,
    Joints,
    Message,
    Offset,
    Reason,
    Status,
)
from kmovel.service.cycle_job import DELIVERING, CycleJob, CycleQueue
from kmovel.service.cycle_state import Cycle as _Cycle
from kmovel.service.cycle_state import state as _state
from kmovel.service.fairness import FairLock
from kmovel.service.frame_intake import is_rigid, posed, prepare_sensors, scene_consistent
from kmovel.service.map_worker import (
    MERGE_WINDOW,
    JointsRing,
    MapState,
    MapWorker,
    first_map_wait_until,
)
from kmovel.service.metrics import Metrics
from kmovel.service.plausibility import FreezeDetector, check_payload
from kmovel.service.trust import SensorTrust, sensor_key

log = logging.getLogger(__name__)

#: Settings sections that only take effect on a restart (PATCH refuses to change them).
RESTART_ONLY = ("device", "robot", "controller", "http", "zenoh", "router", "recording")

#: The reply must be on its way within this share of ``cycle_timeout`` after the request
#: arrived at the socket; the rest is left for encoding and sending.
DEADLINE_SHARE = 0.9
#: Time kept back from the deadline when the first cycle waits for the first map (s).
FIRST_MAP_MARGIN = 0.005


@dataclass
class FrameSlot:
    """The latest accepted frame of one sensor and when it arrived."""

    frame: SensorFrame
    received: float  # service monotonic clock, s
    latency: float  # capture -> receipt (wall clocks), s, >= 0
    valid_fraction: float
    serial: int  # increments on every accepted frame of any sensor
    generation: int = 0  # the settings generation its checks were made under
    own_pose: bool = True  # False: the cycle's settings give the pose (sensor_to_base)
    checked: bool = False  # a network payload: checked again under newer settings
    ahead: float = 0.0  # s the stamp was ahead of the service's wall clock at receipt
    checked_under: object = None  # the Settings its checks were made under


class Runtime:
    """One service's state: settings, latest frames, the pipeline, the latest cycle.

    Parameters
    ----------
    settings : Settings
    pipeline : object with the ``ForcePipeline`` interface (``ingest``, ``compute``,
        ``update_settings``, ``reset_filter``, ``chain``), or None (every JOINTS then
        answers HOLD 8 after the sensor checks); a pipeline whose ``settings`` differ is
        updated to ``settings`` here
    chain : kinematic chain for the checks; defaults to ``pipeline.chain``, else built
        from ``settings.robot.model``
    recorder : optional ``kmovel.service.recording.Recorder``-like object
    clock : monotonic clock (s) for ages and latencies
    wall_clock : the clock sensor stamps use (``time.time``)
    metrics : Metrics to count into (a fresh one by default)
    ingest_pipeline : a second pipeline of the same settings: frames are then ingested on
        it by a :class:`~kmovel.service.map_worker.MapWorker` thread, off the reply path,
        and the replies compute on maps it publishes (see "Maps built off the reply path"
        in the module docstring); None: every cycle with new frames ingests them itself
    merge_window : the map worker's wait for the other sensors' frames of a round (s)
    spare_factory : ``spare_factory(settings) -> pipeline`` for the map worker: settings
        that need new per-sensor tables are prepared on a spare pipeline while maps go on
        (see :class:`~kmovel.service.map_worker.MapWorker`)
    """

    def __init__(
        self,
        settings: Settings,
        pipeline=None,
        chain=None,
        recorder=None,
        clock: Callable[[], float] = time.monotonic,
        wall_clock: Callable[[], float] = time.time,
        metrics: Metrics | None = None,
        ingest_pipeline=None,
        merge_window: float | None = None,
        spare_factory=None,
    ):
        self._settings = settings
        self._pending: Settings | None = None
        self.pipeline = pipeline
        if pipeline is not None and getattr(pipeline, "settings", settings) != settings:
            pipeline.update_settings(settings)  # a shared pipeline follows these settings
        if chain is None and pipeline is not None:
            chain = pipeline.chain
        if chain is None:
            from kmovel.robots.urdf_chain import robot_chain

            chain = robot_chain(settings.robot)
        self.chain = chain
        self._bounds = None  # (chain, lower, upper) of the joint-limit check
        self.recorder = recorder
        self.clock = clock
        self.wall_clock = wall_clock
        self.metrics = metrics or Metrics()
        self.metrics.bind_frame_ages(self.frame_ages)
        self._cycle_lock = FairLock()  # serialises pipeline access, first come first served
        self._generation = 0  # increments on every settings swap
        self._trust = SensorTrust(settings.sensors, settings.safety.source_conflict_window)
        self._freeze = FreezeDetector()
        self._jobs = CycleQueue()  # the TCP path's cycles, first come first served
        self._worker: threading.Thread | None = None
        self._worker_lock = threading.Lock()
        self._wait: Callable[[threading.Event, float], bool] = lambda ev, t: ev.wait(t)
        self._frames_lock = threading.Lock()  # guards _slots (Zenoh threads write)
        self._settings_lock = threading.Lock()
        self._slots: dict[str, FrameSlot] = {}
        self._detector = None  # kmovel.detect.Detector, built on first use
        self._detector_config = None
        self._serial = 0
        self._ingested_serial = 0
        self._last_compute: float | None = None
        self._computed_last_cycle = False
        self._latest: dict | None = None
        self._listeners: list[Callable[[dict], None]] = []
        self.controller_listening = False  # set by the TCP server
        self.n_cycles = 0
        from kmovel.core.stuck import StuckDetector

        self._stuck = StuckDetector(settings.stuck)
        self._joints = JointsRing()
        self._map: MapState | None = None  # the latest map the worker published
        self._loaded_generation = 0  # the published map the reply pipeline holds
        #: with a map worker: :meth:`cycle` first waits until the worker has every frame
        #: and settings request made so far in a map (in-process and virtual-time callers
        #: get the synchronous behaviour); the TCP path (:meth:`cycle_within`) never waits
        self.map_sync = True
        self.map_worker: MapWorker | None = None
        if ingest_pipeline is not None and pipeline is not None:
            if getattr(ingest_pipeline, "settings", settings) != settings:
                ingest_pipeline.update_settings(settings)
            window = MERGE_WINDOW if merge_window is None else merge_window
            self.map_worker = MapWorker(self, ingest_pipeline, window, spare_factory=spare_factory)
            self.map_worker.prepare(settings)  # the per-sensor tables before any frame
            self.map_worker.start()
        if recorder is not None:
            recorder.record_config(settings)

    def close(self) -> None:
        """Stop the map worker (if any)."""
        if self.map_worker is not None:
            self.map_worker.stop()

    # ----------------------------------------------------------------------------- settings
    @property
    def settings(self) -> Settings:
        """The settings the cycles use now."""
        return self._settings

    @property
    def requested_settings(self) -> Settings:
        """The latest accepted settings (pending ones win; what GET /config shows)."""
        with self._settings_lock:
            return self._pending or self._settings

    def request_settings(self, new: Settings) -> None:
        """Accept validated settings; they replace the current ones at the next cycle start."""
        cur = self.requested_settings
        for section in RESTART_ONLY:
            if getattr(new, section) != getattr(cur, section):
                raise ConfigError(f"{section}: changes need a restart of the service")
        for cfg in new.sensors:
            sensor_key(cfg)  # an unreadable key file is refused now, not at the swap
        with self._settings_lock:
            self._pending = new
        if self.map_worker is not None:
            self.map_worker.wake()

    def _drop_pending(self, settings) -> None:
        """Settings that could not be applied are forgotten (the current ones stay)."""
        with self._settings_lock:
            if self._pending is settings:
                self._pending = None

    def patch_settings(self, patch: dict) -> Settings:
        """Merge a partial nested dict into the latest settings, validate, request them.

        Raises ``pydantic.ValidationError`` (field named in ``loc``) or ``ConfigError``.
        """
        from kmovel.config import _deep_merge

        for section in RESTART_ONLY:
            if section in patch:
                raise ConfigError(f"{section}: changes need a restart of the service")
        base = self.requested_settings.model_dump()
        new = Settings.from_dict(_deep_merge(base, patch))
        self.request_settings(new)
        return new

    def _swap_settings(self) -> None:
        # The pending settings stay visible (requested_settings) until they are the current
        # ones: a frame that arrives meanwhile is checked against the new settings, and its
        # pose comes from the cycle's settings anyway.
        bg = self.map_worker is not None
        if bg:
            # With a map worker the settings arrive with the first map built under them:
            # the worker prepared its pipeline for them, so the swap costs no table build.
            m = self._map
            new = None if m is None or m.settings is self._settings else m.settings
        else:
            with self._settings_lock:
                new = self._pending
        if new is None:
            return
        try:
            if self.pipeline is not None:
                if bg:  # the reply pipeline never ingests: the sensors are not its business
                    if _beyond_sensors(getattr(self.pipeline, "settings", None), new):
                        self.pipeline.update_settings(new, frames=False)
                else:
                    self.pipeline.update_settings(new)
                changed = new.sensors != self._settings.sensors or new.map != self._settings.map
                if changed and not bg:
                    prepare_sensors(self.pipeline, new, self.chain)
            self._trust.configure(new.sensors, new.safety.source_conflict_window)
        except Exception:
            log.exception("new settings could not be applied; keeping the old ones")
            with self._settings_lock:
                if self._pending is new:
                    self._pending = None
            return
        with self._settings_lock:
            self._settings = new
            self._generation += 1
            if self._pending is new:
                self._pending = None
        self._freeze.forget(c.id for c in new.sensors)
        self._stuck.cfg = new.stuck
        # New settings may change the map geometry, extrinsics or the robot removal:
        # rebuild the map from the frames at hand in this cycle.
        self._ingested_serial = 0
        self._computed_last_cycle = False
        self.metrics.config_changes.inc()
        if self.recorder is not None:
            self.recorder.record_config(new)

    # ------------------------------------------------------------------------------ frames
    def sensor_config(self, sensor_id: str):
        for s in self.requested_settings.sensors:
            if s.id == sensor_id:
                return s
        return None

    def submit_payload(self, payload) -> bool:
        """A decoded Zenoh payload (``sensor_payload.SensorPayload``) -> latest frame of its sensor.

        In order: the sensor is configured, its publisher trusted (signature, counter, one
        source), the payload pose usable where configured, the frame plausible for the
        sensor and not frozen. The extrinsic is the cycle's ``sensor_to_base``; the
        payload's pose replaces it only when that sensor's ``use_payload_pose`` is set.
        Returns False (and counts the rejection by reason) otherwise.
        """
        with self._settings_lock:
            generation = self._generation
            settings = self._pending or self._settings
            if self._pending is not None:
                generation += 1  # checked against the settings of the next generation
        cfg = next((c for c in settings.sensors if c.id == payload.sensor_id), None)
        if cfg is None:
            self.reject("sensor", "unknown_sensor")
            return False
        why = self._trust.check(payload, self.clock())
        if why is not None:
            if why == "source_conflict":
                with self._frames_lock:  # the latest frame may be the intruder's
                    self._slots.pop(payload.sensor_id, None)
                if self.map_worker is not None:
                    self.map_worker.wake()
            self.reject("sensor", why)
            return False
        own_pose = bool(cfg.use_payload_pose)
        pose = np.asarray(cfg.sensor_to_base, dtype=np.float64)
        if own_pose:
            if payload.pose is None or not is_rigid(payload.pose):
                self.reject("sensor", "bad_pose")
                return False
            pose = payload.pose
        verdict = check_payload(payload, cfg, settings.zenoh.max_points)
        if verdict.reason is not None:
            self.reject("sensor", verdict.reason)
            return False
        frozen = self._freeze.check(payload.sensor_id, payload.stamp, payload.digest)
        if frozen is not None:
            self.reject("sensor", frozen)
            return False
        self._freeze.accept(payload.sensor_id, payload.stamp, payload.digest)
        if payload.points is not None:
            pts = payload.points
            frame = SensorFrame(
                payload.sensor_id,
                payload.stamp,
                pose,
                points=pts[np.isfinite(pts).all(axis=1)],
                seq=payload.seq,
            )
        else:
            frame = SensorFrame(
                payload.sensor_id,
                payload.stamp,
                pose,
                depth=payload.depth,
                intrinsics=payload.intrinsics,
                seq=payload.seq,
            )
        return self._store(
            frame, verdict.valid_fraction, generation, own_pose, checked=True, under=settings
        )

    def submit_frame(self, frame: SensorFrame, valid_fraction: float | None = None) -> bool:
        """Make ``frame`` its sensor's latest (drop-oldest). In-process sources call this;
        their frames are trusted and keep their own pose."""
        if self.sensor_config(frame.sensor_id) is None:
            self.reject("sensor", "unknown_sensor")
            return False
        if valid_fraction is None:
            valid_fraction = frame.valid_fraction
        return self._store(frame, valid_fraction, None, True)

    def _store(
        self, frame, valid_fraction, generation, own_pose, checked=False, under=None
    ) -> bool:
        received = self.clock()
        # Frame age is end to end (capture stamp -> reply), across hosts: it assumes the
        # sensor and service clocks agree (NTP/PTP). A stamp from the future means they do
        # not: it counts as age 0 here and its sensor answers HOLD 20 until it is back.
        skew = frame.stamp - self.wall_clock()
        latency, ahead = max(0.0, -skew), max(0.0, skew)
        with self._frames_lock:
            self._serial += 1
            self._slots[frame.sensor_id] = FrameSlot(
                frame,
                received,
                latency,
                valid_fraction,
                self._serial,
                self._generation if generation is None else generation,
                own_pose,
                checked,
                ahead,
                under,
            )
        if self.map_worker is not None:
            self.map_worker.wake()
        self.metrics.frames.labels(frame.sensor_id).inc()
        if self.recorder is not None:
            self.recorder.record_frame(frame)
        return True

    def latest_frames(self) -> dict[str, SensorFrame]:
        """The latest accepted frame of each sensor (e.g. for calibration routers)."""
        with self._frames_lock:
            return {k: v.frame for k, v in self._slots.items()}

    def reject(self, source: str, reason: str) -> None:
        """Count a rejected input (``source`` "controller" or "sensor")."""
        self.metrics.count_rejected(source, reason)

    def frame_ages(self) -> dict[str, float | None]:
        """Seconds since capture of each configured sensor's latest frame (None: none yet)."""
        now = self.clock()
        with self._frames_lock:
            slots = dict(self._slots)
        out = {}
        for s in self._settings.sensors:
            slot = slots.get(s.id)
            out[s.id] = None if slot is None else now - slot.received + slot.latency
        return out

    # ------------------------------------------------------------------------------ cycles
    def add_cycle_listener(self, fn: Callable[[dict], None]) -> None:
        """``fn(state)`` after every JOINTS cycle (state as in :attr:`latest`); must not block."""
        self._listeners.append(fn)

    @property
    def latest(self) -> dict | None:
        """JSON-ready summary of the latest JOINTS cycle (GET /state, Zenoh status)."""
        return self._latest

    def hello_ack(self, msg: Hello) -> HelloAck:
        s = self._settings
        if msg.n_joints != self.chain.n_joints or not robot_names_match(
            msg.robot_name, self.chain.name
        ):
            log.warning(
                "HELLO from %r with %d joints refused: the loaded robot is %r with %d joints",
                msg.robot_name, msg.n_joints, self.chain.name, self.chain.n_joints,
            )  # fmt: skip
            self.reject("controller", "robot_mismatch")
            self.metrics.count_reply(Status.ERROR, Reason.ROBOT_MISMATCH)
            return HelloAck(msg.seq, Status.ERROR, Reason.ROBOT_MISMATCH, 0.0, 0.0)
        max_step = min(s.forces.max_step, MAX_STEP_CEILING_M)
        self.metrics.count_reply(Status.OK, Reason.NONE)
        return HelloAck(
            msg.seq,
            Status.OK,
            Reason.NONE,
            float(units.mm_from_m(max_step)),
            float(units.ms_from_s(s.controller.cycle_timeout)),
        )

    def handle(self, msg: Message, t_recv: float | None = None) -> Message | None:
        """Reply to one decoded request (None for messages that get no reply)."""
        if isinstance(msg, Hello):
            return self.hello_ack(msg)
        if isinstance(msg, Joints):
            return self.cycle(msg, t_recv)
        if isinstance(msg, Bye):
            return Bye(msg.seq)
        if isinstance(msg, Goal):
            return self.goal(msg)
        # HELLO_ACK / OFFSET / GOAL_ACK are service -> controller only.
        self.reject("controller", "unexpected_type")
        self.metrics.count_reply(Status.ERROR, Reason.MALFORMED_REQUEST)
        return _offset(msg.seq, Status.ERROR, Reason.MALFORMED_REQUEST)

    def goal(self, msg: Goal) -> GoalAck:
        """The controller's next KMoveL target: the stuck detector measures progress to it."""
        with self._cycle_lock:
            self._stuck.set_goal(units.m_from_mm(msg.goal_mm), units.m_from_mm(msg.tool_mm))
        self.metrics.count_reply(Status.OK, Reason.NONE)
        return GoalAck(msg.seq, Status.OK, Reason.NONE)

    def cycle(self, req: Joints, t_recv: float | None = None) -> Offset:
        """One JOINTS request -> its OFFSET reply (see the module docstring), computed on
        the caller's thread however long it takes (in-process and virtual-time callers)."""
        t_recv = self.clock() if t_recv is None else t_recv
        timeout = self._settings.controller.cycle_timeout
        if self.map_worker is not None and self.map_sync:
            q = self._checked_joints(req)  # a request refused by checks 1-2 needs no map
            if q is not None:
                self._joints.add(t_recv, q)
                self.map_worker.wake()
                self.map_worker.catch_up(timeout=max(timeout, 10.0))
        if not self._cycle_lock.acquire(timeout=timeout):
            self.metrics.count_reply(Status.HOLD, Reason.OVERLOADED)
            return _offset(req.seq, Status.HOLD, Reason.OVERLOADED)
        try:
            return self._cycle_locked(req, t_recv)
        finally:
            self._cycle_lock.release()

    def cycle_within(self, req: Joints, t_recv: float, deliver=None) -> Offset:
        """One JOINTS request answered by ``t_recv + DEADLINE_SHARE * cycle_timeout``.

        ``t_recv`` is when the request's first byte reached the socket (``self.clock``).
        The cycle runs on the runtime's worker thread, the queued cycles in arrival order;
        if it is not done by the deadline the reply is HOLD 8 and the cycle finishes in the
        background (its map stays, its reply is dropped and recorded as the HOLD 8 that was
        sent); a cycle still queued at its deadline is never computed.

        ``deliver(reply)``: called on the worker's thread with the reply it decided in
        time, after the cycle's bookkeeping and before this returns (the TCP server sends
        it from there: one thread handoff per reply instead of two). The return value is
        the reply either way; when ``deliver`` was not called (HOLD 8 on the deadline) the
        caller sends it.
        """
        deadline = t_recv + DEADLINE_SHARE * self._settings.controller.cycle_timeout
        if deadline - self.clock() <= 0:
            self.metrics.count_reply(Status.HOLD, Reason.OVERLOADED)
            return _offset(req.seq, Status.HOLD, Reason.OVERLOADED)
        job = CycleJob(req, t_recv, _offset(req.seq, Status.HOLD, Reason.OVERLOADED), deliver)
        self._start_worker()
        self._jobs.put(job)
        if self._wait(job.done, max(0.0, deadline - self.clock())):
            return job.reply
        late = job.abandon()
        if late is DELIVERING:  # claimed by the worker just in time: it sends that reply
            job.done.wait()
            return job.reply
        if not job.started:  # never computed: nobody else counts this reply
            self.metrics.count_reply(Status.HOLD, Reason.OVERLOADED)
        return late

    def _start_worker(self) -> None:
        if self._worker is None or not self._worker.is_alive():
            with self._worker_lock:
                if self._worker is None or not self._worker.is_alive():
                    self._worker = threading.Thread(
                        target=self._work, name="kmovel-cycle", daemon=True
                    )
                    self._worker.start()

    def _work(self) -> None:
        while True:
            job = self._jobs.take()
            # the cycle lock still excludes the in-process callers (cycle, goal)
            self._cycle_lock.acquire()
            try:
                if not job.begin():
                    continue  # its deadline passed while queued: HOLD 8 was sent
                self._cycle_locked(job.req, job.t_recv, job)
            except Exception:
                log.exception("cycle failed; answering HOLD 8")
                job.claim(_offset(job.req.seq, Status.HOLD, Reason.OVERLOADED))
            finally:
                # the reply leaves once the cycle is recorded: whoever sees it sees its state
                job.finish()
                self._cycle_lock.release()

    def _cycle_locked(self, req: Joints, t_recv: float, job: CycleJob | None = None) -> Offset:
        self._swap_settings()
        s = self._settings
        ctx = _Cycle(req, t_recv)
        reply = self._decide(req, s, ctx)
        if job is not None:
            reply = job.claim(reply)  # HOLD 8 if the deadline passed: what was sent
        self._computed_last_cycle = ctx.result is not None and reply.reason != Reason.OVERLOADED
        t_done = self.clock()
        self.n_cycles += 1
        self.metrics.cycle_latency.observe(t_done - t_recv)
        if ctx.compute_s is not None:
            self.metrics.compute_latency.observe(ctx.compute_s)
        self.metrics.count_reply(reply.status, reply.reason)
        state = _state(req, reply, ctx, self.wall_clock(), t_done - t_recv)
        self._latest = state
        for fn in self._listeners:
            try:
                fn(state)
            except Exception:
                log.exception("cycle listener failed")
        if self.recorder is not None:
            from kmovel.service.recording import CycleRecord

            latency = t_done - t_recv
            self.recorder.record_cycle(
                CycleRecord(
                    t_recv=self.wall_clock() - (self.clock() - t_recv),  # arrival, wall clock
                    request=req,
                    reply=reply,
                    result=ctx.result,
                    compute_s=latency,
                    frame_seqs=ctx.frame_seqs,
                    ingested=ctx.ingested,
                    dt=ctx.dt,
                )
            )
        return reply

    def _limit_bounds(self, chain) -> tuple[np.ndarray, np.ndarray]:
        """The accepted joint range of ``chain`` (its limits widened by 1e-6 rad), built
        once per chain rather than per request."""
        cached = self._bounds
        if cached is None or cached[0] is not chain:
            lim = np.asarray(chain.limits)
            cached = self._bounds = (chain, lim[:, 0] - 1e-6, lim[:, 1] + 1e-6)
        return cached[1], cached[2]

    def _checked_joints(self, req: Joints):
        """The request's joints (rad) if checks 1 and 2 pass, else None."""
        chain = self.chain
        if len(req.joints_deg) != chain.n_joints:
            return None
        q = units.rad_from_deg(req.joints_deg)
        lo, hi = self._limit_bounds(chain)
        if np.any(q < lo) or np.any(q > hi):
            return None
        try:
            q_rep = units.quaternion_from_abb(req.tcp[3:])
        except ValueError:
            return None
        T = chain.tool0(q)
        s = self._settings
        pos_err = float(np.linalg.norm(T[:3, 3] - units.m_from_mm(req.tcp[:3])))
        dot = abs(float(np.dot(quaternion_from_matrix(T[:3, :3]), q_rep)))
        if pos_err > s.safety.kinematic_tolerance:
            return None
        if 2.0 * math.acos(min(1.0, dot)) > s.safety.kinematic_angle_tolerance:
            return None
        return q

    def _publish_map(self, state: MapState) -> None:
        """The map worker's newest map (or verdict); the next cycle uses it."""
        self._map = state
        if state.usable:
            self.metrics.ingests.inc()

    def _map_slots(self, s: Settings) -> tuple[list, MapState | None]:
        """With a map worker: the slots of the published map (what the frame checks and
        ages are about), None for a sensor whose live slot was dropped since."""
        m = self._map
        if m is None or m.settings is not s:
            return [None] * len(s.sensors), None
        with self._frames_lock:
            live = [self._slots.get(c.id) is not None for c in s.sensors]
        return [sl if ok else None for sl, ok in zip(m.slots, live, strict=True)], m

    def _decide(self, req: Joints, s: Settings, ctx: _Cycle) -> Offset:
        chain = self.chain
        # 1. joints and TCP well-formed for this robot
        if len(req.joints_deg) != chain.n_joints:
            return self._error(req, "joint_count")
        q = units.rad_from_deg(req.joints_deg)
        lo, hi = self._limit_bounds(chain)
        if np.any(q < lo) or np.any(q > hi):
            return self._error(req, "joint_limits")
        try:
            q_rep = units.quaternion_from_abb(req.tcp[3:])
        except ValueError:
            return self._error(req, "tcp_quaternion")
        # Frame ages first, so that every reply below reports the sensor age.
        now = self.clock()
        bg = self.map_worker is not None
        m = None
        if bg:
            slots, m = self._map_slots(s)
        else:
            with self._frames_lock:
                slots = [self._slots.get(c.id) for c in s.sensors]
        ages = [None if sl is None else now - sl.received + sl.latency for sl in slots]
        ctx.frame_age = max((a for a in ages if a is not None), default=None)
        # 2. kinematic check: the reported flange must be where FK puts it
        T = chain.tool0(q)
        pos_err = float(np.linalg.norm(T[:3, 3] - units.m_from_mm(req.tcp[:3])))
        dot = abs(float(np.dot(quaternion_from_matrix(T[:3, :3]), q_rep)))
        ang_err = 2.0 * math.acos(min(1.0, dot))
        ctx.kinematic_error = (pos_err, ang_err)
        if pos_err > s.safety.kinematic_tolerance or ang_err > s.safety.kinematic_angle_tolerance:
            return _offset(req.seq, Status.STOP, Reason.KINEMATIC_MISMATCH, ctx.frame_age)
        first = bg and self._joints.add(ctx.t_recv, q)
        if first or (bg and self.map_worker.progress.no_joints):
            self.map_worker.wake()  # the worker waits for joints to remove the robot with
        if (first or (bg and self._map is None)) and not (m is not None and m.usable):
            # The first map needs the first joints: wait for it (within the reply's
            # deadline) rather than answer HOLD 1 with the frames at hand.
            deadline = ctx.t_recv + DEADLINE_SHARE * s.controller.cycle_timeout
            after = 0 if self._map is None else self._map.generation
            until = first_map_wait_until(ctx.t_recv, deadline - FIRST_MAP_MARGIN)
            self.map_worker.wait_published(self.clock, until, after)
            slots, m = self._map_slots(s)
            ages = [None if sl is None else now - sl.received + sl.latency for sl in slots]
            ctx.frame_age = max((a for a in ages if a is not None), default=None)
        # 3-6. one source per sensor; data present, fresh and not degraded, for every sensor
        if any(self._trust.in_conflict(c.id, now) for c in s.sensors):
            return _offset(req.seq, Status.HOLD, Reason.SENSOR_CONFLICT, ctx.frame_age)
        if any(sl is None for sl in slots):
            return _offset(req.seq, Status.HOLD, Reason.NO_SENSOR_DATA, ctx.frame_age)
        if any(sl.ahead > s.safety.max_clock_ahead for sl in slots):
            return _offset(req.seq, Status.HOLD, Reason.SENSOR_CLOCK_AHEAD, ctx.frame_age)
        if any(a > s.safety.max_frame_age for a in ages):
            return _offset(req.seq, Status.HOLD, Reason.STALE_SENSOR_DATA, ctx.frame_age)
        if bg:  # 6-7 were decided by the map worker on these very frames
            ctx.scene = m.scene
            if m.verdict is not None:
                return _offset(req.seq, Status.HOLD, Reason(m.verdict), ctx.frame_age)
            ctx.frame_seqs = tuple((sl.frame.sensor_id, sl.frame.seq) for sl in slots)
            return self._compute_on_map(req, s, ctx, q, T, m)
        gen = self._generation
        valid = [
            self._valid_fraction(sl, c, s, gen) for sl, c in zip(slots, s.sensors, strict=True)
        ]
        if any(
            v is None or v < c.min_valid_fraction for v, c in zip(valid, s.sensors, strict=True)
        ):
            return _offset(req.seq, Status.HOLD, Reason.DEGRADED_SENSOR_DATA, ctx.frame_age)
        ctx.frame_seqs = tuple((sl.frame.sensor_id, sl.frame.seq) for sl in slots)
        if self.pipeline is None:
            return _offset(req.seq, Status.HOLD, Reason.OVERLOADED, ctx.frame_age)
        frames = [posed(sl, c) for sl, c in zip(slots, s.sensors, strict=True)]
        newest = max(sl.serial for sl in slots)
        # 7. a new view must show the robot (or the reference region) where it is predicted
        if newest != self._ingested_serial and not self._scene_consistent(frames, s, q, ctx):
            return _offset(req.seq, Status.HOLD, Reason.SCENE_INCONSISTENT, ctx.frame_age)
        # 6. ingest new frames, compute forces at the request's joints
        t0 = self.clock()
        try:
            if not self._computed_last_cycle:
                self.pipeline.reset_filter()  # the filter state is stale after a HOLD
                self._last_compute = None
            dt = None if self._last_compute is None else t0 - self._last_compute
            ctx.dt = dt
            if newest != self._ingested_serial:
                # new frames: map + forces at the request's joints in one device call
                # (one CUDA graph and one synchronisation on the GPU)
                result: CycleResult = self.pipeline.cycle(frames, q, dt)
                ctx.map_stats = self.pipeline.stats
                self._ingested_serial = newest
                ctx.ingested = True
                self.metrics.ingests.inc()
            else:
                result = self.pipeline.compute(q, dt)
        except Exception:
            log.exception("pipeline failed; answering HOLD 8")
            return _offset(req.seq, Status.HOLD, Reason.OVERLOADED, ctx.frame_age)
        return self._reply(req, s, ctx, q, T, result, t0)

    def _compute_on_map(self, req: Joints, s: Settings, ctx: _Cycle, q, T, m: MapState):
        """8. forces at the request's joints on the map the worker published (loaded into
        the reply pipeline first when it is new: copies and binning, no ingest)."""
        t0 = self.clock()
        try:
            if not self._computed_last_cycle:
                self.pipeline.reset_filter()  # the filter state is stale after a HOLD
                self._last_compute = None
            if m.generation != self._loaded_generation:
                self.pipeline.load_obstacles(m.points, m.stats)
                self._loaded_generation = m.generation
                ctx.ingested = True
                ctx.map_stats = m.stats
                ctx.ingest_s = m.ingest_s
                ctx.ingest_frames = m.n_frames
            dt = None if self._last_compute is None else t0 - self._last_compute
            ctx.dt = dt
            result = self.pipeline.compute(q, dt)
        except Exception:
            log.exception("pipeline failed; answering HOLD 8")
            return _offset(req.seq, Status.HOLD, Reason.OVERLOADED, ctx.frame_age)
        return self._reply(req, s, ctx, q, T, result, t0)

    def _reply(self, req: Joints, s: Settings, ctx: _Cycle, q, T, result, t0: float) -> Offset:
        """8-11 on a computed result: distance STOP, detector, guards, the clamped OK."""
        t1 = self.clock()
        ctx.compute_s = t1 - t0
        ctx.result = result
        self._last_compute = t0
        dmin = float(result.min_distance)
        if not (math.isfinite(dmin) or dmin == math.inf) or not np.all(np.isfinite(result.offset)):
            log.error("pipeline returned a non-finite result; answering HOLD 8")
            return _offset(req.seq, Status.HOLD, Reason.OVERLOADED, ctx.frame_age)
        dmin_mm = (
            codec.MIN_DISTANCE_NONE_IN_RANGE_MM
            if dmin == math.inf
            else min(float(units.mm_from_m(dmin)), codec.MIN_DISTANCE_NONE_IN_RANGE_MM)
        )
        fnorm = float(np.linalg.norm(result.force_tcp_filtered))
        if dmin < s.safety.stop_distance:
            return _offset(
                req.seq, Status.STOP, Reason.OBSTACLE_TOO_CLOSE, ctx.frame_age, dmin_mm, fnorm
            )
        # 7. optional collision detector of the seed's papers A-C on the same map
        if s.detection.enabled and self._detection_fired(s, q):
            return _offset(
                req.seq, Status.STOP, Reason.OBSTACLE_TOO_CLOSE, ctx.frame_age, dmin_mm, fnorm
            )
        # 8. the robot's own guards: self-collision, wrist singularity, local minimum
        from kmovel.service.guards import guard_verdict

        verdict = guard_verdict(s, result, self._stuck, T, self.clock())
        if verdict is not None:
            return _offset(req.seq, *verdict, ctx.frame_age, dmin_mm, fnorm)
        # Defence in depth: the pipeline clamps too, but the ceiling is the service's promise.
        step = np.asarray(result.offset, dtype=np.float64)
        limit = min(s.forces.max_step, MAX_STEP_CEILING_M)
        n = float(np.linalg.norm(step))
        if n > limit:
            step = step * (limit / n)
        d_mm = units.mm_from_m(step)
        return Offset(
            req.seq,
            Status.OK,
            Reason.NONE,
            float(d_mm[0]),
            float(d_mm[1]),
            float(d_mm[2]),
            dmin_mm,
            fnorm,
            _age_ms(ctx.frame_age),
        )

    def _valid_fraction(self, slot: FrameSlot, cfg, s: Settings, generation: int):
        """The slot's valid fraction under the cycle's settings (None: not plausible now).

        A frame checked under another settings generation is checked again against these.
        """
        if not slot.checked or slot.generation == generation:
            return slot.valid_fraction
        verdict = check_payload(slot.frame, cfg, s.zenoh.max_points)
        if verdict.reason is not None:
            self.reject("sensor", verdict.reason)
            return None
        return verdict.valid_fraction

    def _scene_consistent(self, frames, s: Settings, q, ctx: _Cycle) -> bool:
        """The scene check of every depth frame whose sensor asks for it."""
        ok, ctx.scene, why = scene_consistent(self.pipeline, frames, s.sensors, q)
        if not ok:
            self.reject("sensor", why)
        return ok

    def _detection_fired(self, s: Settings, q: np.ndarray) -> bool:
        """Run ``kmovel.detect.Detector`` on the cleaned map at joints ``q``; a detector
        that cannot run (bad input) counts as fired: when in doubt, stop."""
        from kmovel.detect.detector import Detector

        if self._detector is None or self._detector_config != s.detection:
            self._detector = Detector(s)
            self._detector_config = s.detection
        try:
            hit = self._detector.check(
                self.pipeline.obstacle_points(),
                self.pipeline.robot_points(q),
                self.pipeline.model.link,
                q=q,
            )
        except Exception:
            log.exception("collision detector failed; answering STOP 4")
            self.metrics.count_rejected("sensor", "detector_failed")
            return True
        if hit.fired:
            self.metrics.detections.labels(s.detection.method).inc()
            log.warning("collision detector fired: %s", hit.reason)
        return hit.fired

    def _error(self, req: Joints, why: str) -> Offset:
        self.reject("controller", why)
        return _offset(req.seq, Status.ERROR, Reason.MALFORMED_REQUEST)

    # ------------------------------------------------------------------------------- ready
    def readiness(self) -> dict:
        """What GET /ready reports: sensors fresh, robot model loaded, link listening."""
        s = self._settings
        ages = self.frame_ages()
        with self._frames_lock:
            slots = dict(self._slots)
        sensors = {}
        for c in s.sensors:
            age = ages.get(c.id)
            sl = slots.get(c.id)
            sensors[c.id] = {
                "age_s": age,
                "fresh": age is not None and age <= s.safety.max_frame_age,
                "valid_fraction": None if sl is None else sl.valid_fraction,
                "degraded": sl is not None and sl.valid_fraction < c.min_valid_fraction,
            }
        checks = {
            "sensors_fresh": all(v["fresh"] and not v["degraded"] for v in sensors.values()),
            "robot_model_loaded": self.pipeline is not None,
            "controller_listening": bool(self.controller_listening),
        }
        return {"ready": all(checks.values()), "checks": checks, "sensors": sensors}


def robot_names_match(hello_name: str, model_name: str) -> bool:
    """The controller's robot name against the loaded model's: lower-case letters and digits
    only, a match when either contains the other; an empty name is not checked."""
    a = re.sub(r"[^a-z0-9]", "", hello_name.lower())
    b = re.sub(r"[^a-z0-9]", "", model_name.lower())
    return not a or a in b or b in a


def _beyond_sensors(old, new) -> bool:
    """``new`` differs from ``old`` in more than the sensors (poses, frame sizes)."""
    return old is None or old.model_copy(update={"sensors": new.sensors}) != new


def _age_ms(age: float | None) -> int:
    if age is None:
        return codec.FRAME_AGE_NONE_MS
    return int(min(max(round(float(units.ms_from_s(age))), 0), codec.U32_MAX - 1))


def _offset(seq, status, reason, age=None, dmin_mm=None, fnorm=0.0) -> Offset:
    return Offset(
        seq,
        status,
        reason,
        0.0,
        0.0,
        0.0,
        codec.MIN_DISTANCE_NOT_COMPUTED_MM if dmin_mm is None else dmin_mm,
        fnorm,
        _age_ms(age),
    )


__all__ = ["FrameSlot", "Runtime", "prepare_sensors"]
