"""Frame ingest off the reply path: a thread that turns new sensor frames into maps.

The reply cycles of :mod:`kmovel.service.runtime` compute forces on a map; building that
map from the frames (deprojection, fusion, self-removal, outliers: milliseconds per frame)
must not happen while controllers wait. :class:`MapWorker` owns a pipeline of its own
(the *ingest pipeline*) and, whenever frames or settings change, builds the map from the
latest frame of every configured sensor and publishes it as a :class:`MapState`: the
frames it was built from, the settings it was built under, and either the obstacle list
or the verdict (a HOLD reason) that forbids using these frames. The reply path loads a
new state's obstacles into its own pipeline (``ForcePipeline.load_obstacles``: copies and
binning, no ingest) between two computes, so a map is swapped in whole, never half built.

Self-removal needs the robot where the frames show it: the joints of the first valid
JOINTS request that arrived at or after the newest frame (a short ring of ``(t, q)`` on the
service clock, :class:`JointsRing`), which are the joints the inline ingest used (the
cycle that first saw the frame). Not the request at or before the frame's capture stamp:
that stamp is on the sensor's clock, and a camera that renders the controller's latest
feedback (the emulator's, in virtual time) shows the robot where the *next* request puts
it; removing it at the previous request's joints leaves its surface in the map (the
no-obstacle demo then stops at 4 mm). Until such a request arrives no map of that frame is
built (at 250 Hz: at most one controller period); only the very first map of a service
uses the latest request before the frame (a lone first request must not wait for frames
that keep arriving). Meanwhile the worker does what needs no joints: it inserts the frames
into the map (``ForcePipeline.insert_frames``), so that the request's joints leave only the
robot removal, the outliers and the binning (``finish_ingest``; the same map, bit for bit).
That is what makes the first map of a service come within the first reply's budget
(``FIRST_REPLY_BUDGET``); a first reply whose map is not ready by then holds.

Nothing is built for the first time on the way to a map: :meth:`MapWorker.prepare` (at
start, and for every settings change that needs new tables) warms the pipeline on frames
with content, so every kernel has run once and the first real map costs what the next ones
cost. With a ``spare_factory`` the spare pipeline is built at start too (a pipeline built
while replies run holds the interpreter for milliseconds at a time).

Frames of several sensors are fused into one map per update (the backends rebuild the map
from all frames of a call). When one sensor's frame arrives the worker waits up to
``merge_window`` for the other sensors' frames of the same round, so that k sensors at a
common rate cost about one update of k frames per round, not k updates of k frames.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np

from kmovel.protocol.messages import Reason
from kmovel.service.frame_intake import posed, prepare_sensors, scene_consistent
from kmovel.service.map_warmup import warm_reply, warm_up
from kmovel.service.plausibility import check_payload

log = logging.getLogger(__name__)

#: Default wait for the other sensors' frames of a round (s); well below a frame period.
MERGE_WINDOW = 0.012
#: JOINTS requests kept for self-removal (4 controllers at 250 Hz: half a second).
JOINTS_RING = 512
#: The longest real time a first cycle waits for the first map (s).
MAX_FIRST_WAIT = 1.0
#: A cycle that waits for the first map replies this soon after its request arrived (s):
#: with that map if it came in time, else with the HOLD of the frames at hand.
FIRST_REPLY_BUDGET = 0.010
#: Of that budget, what the reply needs after the map came: load, forces, guards (s).
FIRST_REPLY_COMPUTE = 0.004


def first_map_wait_until(t_recv: float, deadline: float) -> float:
    """Until when (service clock) a cycle whose request arrived at ``t_recv`` may wait for
    the first map: its reply must leave within ``FIRST_REPLY_BUDGET`` (and before its
    ``deadline``), so the wait ends early enough to compute on the map that came."""
    return min(t_recv + FIRST_REPLY_BUDGET, deadline) - FIRST_REPLY_COMPUTE


#: ``MapWorker._build``: these frames wait for the settings the spare is being prepared for.
_FOR_NEWER = object()


@dataclass(frozen=True)
class MapState:
    """One published map, or the verdict that the frames at hand give none.

    ``slots``: the ``FrameSlot`` of each configured sensor the map was built from (None:
    no frame), in the order of ``settings.sensors``; ``verdict``: a HOLD reason, or None
    with ``points`` the obstacle list; ``serial``: the newest slot serial in it.
    """

    settings: object
    slots: tuple
    serial: int
    verdict: int | None = None
    points: np.ndarray | None = None
    stats: object = None
    ingest_s: float | None = None
    n_frames: int = 0  # frames in this update that were not in the previous one
    q: np.ndarray | None = None
    scene: dict | None = None
    generation: int = 0  # increments on every published state
    reject: str | None = None  # the rejected-input label of the verdict, if any

    @property
    def usable(self) -> bool:
        return self.verdict is None and self.points is not None


class JointsRing:
    """The latest ``(t, q)`` of valid JOINTS requests (service clock), bounded."""

    def __init__(self, maxlen: int = JOINTS_RING):
        self._ring: deque = deque(maxlen=maxlen)
        self._lock = threading.Lock()
        self.count = 0  # requests added so far

    def add(self, t: float, q: np.ndarray) -> bool:
        """Keep ``q`` (rad) seen at ``t``; True when it is the first one."""
        with self._lock:
            first = not self._ring
            self._ring.append((float(t), np.array(q, dtype=np.float64)))
            self.count += 1
        return first

    def __bool__(self) -> bool:
        return bool(self._ring)

    def latest(self) -> np.ndarray | None:
        with self._lock:
            return self._ring[-1][1] if self._ring else None

    def after(self, t: float) -> np.ndarray | None:
        """The joints of the first request at or after ``t`` (None: none yet; the oldest
        kept when every request kept is later)."""
        with self._lock:
            best = None
            for tq, q in reversed(self._ring):
                if tq < t:
                    break
                best = q
            return best


@dataclass
class _SpareJob:
    """A spare pipeline being prepared for ``settings`` (``pipeline`` set when it is)."""

    settings: object
    pipeline: object = None
    done: threading.Event = field(default_factory=threading.Event)


@dataclass
class _Progress:
    """What the worker has done, for callers that wait on it (``MapWorker.catch_up``)."""

    serial: int = 0
    settings: object = None
    no_joints: bool = False  # the last update found no joints to build a map with
    joints_seen: int = 0  # ``JointsRing.count`` when it looked
    cond: threading.Condition = field(default_factory=threading.Condition)


class MapWorker:
    """Builds maps from the runtime's latest frames on its own thread and pipeline.

    Parameters
    ----------
    runtime : the :class:`~kmovel.service.runtime.Runtime` whose frames and settings it reads
        and to which it publishes (``runtime._publish_map``)
    pipeline : the ingest pipeline (a ``ForcePipeline`` not used by the reply path)
    merge_window : s to wait for the other sensors' frames of a round (0: never wait)
    wait : ``wait(event, timeout) -> bool`` (tests inject one that does not sleep)
    spare_factory : ``spare_factory(settings) -> pipeline``: with it, settings that need new
        per-sensor tables (a PATCH of a pose, a frame size, the map) are prepared on a
        spare pipeline by a thread of their own while this worker goes on building maps
        under the current settings; the spare then becomes the ingest pipeline (and the
        old one the spare). Without it the worker prepares them itself, and the maps age
        meanwhile.
    """

    def __init__(
        self,
        runtime,
        pipeline,
        merge_window: float = MERGE_WINDOW,
        wait: Callable[[threading.Event, float], bool] | None = None,
        spare_factory: Callable | None = None,
    ):
        self.runtime = runtime
        self.pipeline = pipeline
        self.merge_window = float(merge_window)
        self._wait = wait or (lambda ev, t: ev.wait(t))
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._prepared = None  # the settings object the ingest pipeline is prepared for
        self._published_serial = 0
        self._published_settings = None
        self._generation = 0
        self._generation_usable = 0  # usable maps published so far
        self._last_slots: tuple = ()
        self._forced = 0
        self.progress = _Progress()
        self.n_updates = 0
        self._spare_factory = spare_factory
        self._spare = None  # the pipeline not in use (after the first swap)
        self._spare_job: _SpareJob | None = None
        self.n_swaps = 0
        self._ahead = None  # (settings, slots, pipeline, InsertedFrames): no joints yet
        self._warm_pending = False  # prepare() asks the worker's thread for a warm map
        self._helper = ThreadPoolExecutor(1, thread_name_prefix="kmovel-map-check")
        self.n_inserted_ahead = 0  # maps whose frames were inserted before their joints

    # ------------------------------------------------------------------------ lifecycle
    def start(self) -> MapWorker:
        if self._thread is None or not self._thread.is_alive():
            self._stop.clear()
            self._thread = threading.Thread(target=self._run, name="kmovel-map", daemon=True)
            self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        self._helper.shutdown(wait=False)

    def _beside(self, fn, *args) -> Future:
        """``fn(*args)`` on the worker's helper thread (the caller goes on meanwhile)."""
        return self._helper.submit(fn, *args)

    def prepare(self, settings) -> float:
        """Build the ingest pipeline's per-sensor tables for ``settings`` (at start: before
        the first frame). Returns the seconds it took."""
        t0 = time.perf_counter()
        if self._prepared is settings:
            return 0.0
        if self._prepared is None:  # at start, before any cycle: the replies' path too
            warm_reply(self.runtime.pipeline, self.runtime.chain)
        if self.pipeline.settings != settings:
            self.pipeline.update_settings(settings)
        prepare_sensors(self.pipeline, settings, self.runtime.chain)
        self._prepared = settings
        # The warm map runs on the worker's own thread, first thing: numpy's buffers come
        # from a per-thread heap, and a thread's first large ones cost page faults (ms).
        self._warm_pending = True
        if self._thread is not None and self._thread.is_alive():
            self.wake()
        if self._spare_factory is not None and self._spare is None and self._spare_job is None:
            self._spare = self._spare_factory(settings)  # prepared when a PATCH needs it
        return time.perf_counter() - t0

    def _prepare_tables(self, pipeline, settings) -> None:
        """The per-sensor tables of ``settings`` and one warm map (see :func:`warm_up`:
        its frames have the configured sizes and poses, so they build those tables)."""
        if not warm_up(pipeline, settings, self.runtime.chain):
            prepare_sensors(pipeline, settings, self.runtime.chain)

    def wake(self) -> None:
        """New frames, joints or settings: look again."""
        self._wake.set()

    def catch_up(self, timeout: float | None = None) -> bool:
        """Wait until every frame stored and the settings requested before this call are
        in a published state (in-process callers that want the synchronous behaviour).
        False if the worker is not running or ``timeout`` passed."""
        rt = self.runtime
        target = rt._serial
        target_joints = rt._joints.count
        settings = rt.requested_settings
        if self._thread is None or not self._thread.is_alive():
            return False
        p = self.progress
        with p.cond:
            self._forced += 1
        self.wake()
        try:
            with p.cond:
                return p.cond.wait_for(
                    lambda: (
                        p.serial >= target
                        and p.settings is settings
                        # no joints for the frame then, but requests came since: again
                        and (not p.no_joints or p.joints_seen >= target_joints)
                    ),
                    timeout,
                )
        finally:
            with p.cond:
                self._forced -= 1

    def wait_published(self, clock: Callable[[], float], until: float, after: int = 0) -> bool:
        """Wait until the worker published a state newer than generation ``after``, at
        most until ``clock() >= until``
        (and never longer than ``MAX_FIRST_WAIT`` real seconds: a clock that does not move
        must not hang the caller)."""
        p = self.progress
        hard = time.monotonic() + MAX_FIRST_WAIT
        with p.cond:
            while self.runtime._map is None or self.runtime._map.generation <= after:
                left = min(until - clock(), hard - time.monotonic())
                if left <= 0 or self._thread is None or not self._thread.is_alive():
                    return False
                p.cond.wait(min(left, 0.05))
        return True

    # ----------------------------------------------------------------------------- loop
    def _run(self) -> None:
        while not self._stop.is_set():
            self._warm_if_pending()
            self._wake.wait()
            self._wake.clear()
            if self._stop.is_set():
                return
            self._warm_if_pending()
            try:
                self._update()
            except Exception:
                log.exception("map update failed; the replies hold until a map is built")
                self._publish_failure()

    def _warm_if_pending(self) -> None:
        if self._warm_pending:
            self._warm_pending = False
            warm_up(self.pipeline, self._prepared, self.runtime.chain, self._beside)
            self._ahead = None  # the warm map replaced what was inserted

    def _update(self) -> None:
        rt = self.runtime
        joints_seen = rt._joints.count
        settings = rt.requested_settings
        newer = None  # settings being prepared on the spare while maps go on under these
        if settings is not self._prepared:
            if self._spare_factory is not None and self._needs_tables(settings):
                if not self._spare_ready(settings):
                    newer, settings = settings, self._prepared  # maps go on meanwhile
            elif not self._apply(settings):
                settings = rt.settings  # refused: the current settings stay
        slots, serial, seen = self._snapshot(settings)
        if serial == self._published_serial and settings is self._published_settings:
            self._done(seen, settings)
            return
        first = self._first_from_ahead(settings, slots)
        if first is not None:
            # The service's very first map: from the frames inserted while no joints were
            # known, not from newer ones that would have to be inserted first (the first
            # reply is waiting); the newer frames get the next map.
            slots = first
            serial = seen = max(sl.serial for sl in first)
            self.wake()
        elif not self._round_complete(slots) and self.merge_window > 0 and not self._forced:
            # the other sensors' frames of this round are probably on their way
            self._wait(self._round_event(), self.merge_window)
            slots, serial, seen = self._snapshot(settings)
        state = self._build(settings, slots, serial, newer)
        if first is not None:
            self._ahead = None  # used once, whatever became of it (a verdict: not again)
        if state is _FOR_NEWER:  # the spare's swap wakes the worker again
            self._done(seen, settings)
            return
        if state is None:  # no joints yet: the first valid request wakes the worker again
            self._done(seen, settings, no_joints=True, joints_seen=joints_seen)
            if rt._joints.count != joints_seen:
                # a request came while the frames were inserted, before no_joints was set
                # (it saw none to wake the worker for): look again
                self.wake()
            return
        self._publish(state)
        self._done(seen, settings)

    def _apply(self, settings) -> bool:
        """Prepare the ingest pipeline for new settings; False (and the request dropped)
        when they cannot be applied."""
        rt = self.runtime
        p = self.pipeline
        try:
            old = self._prepared
            p.update_settings(settings)
            if old is None or settings.sensors != old.sensors or settings.map != old.map:
                self._prepare_tables(p, settings)
        except Exception:
            log.exception("new settings could not be applied; keeping the old ones")
            rt._drop_pending(settings)
            if self._prepared is not None:
                p.update_settings(self._prepared)
            return False
        self._prepared = settings
        return True

    def _needs_tables(self, settings) -> bool:
        old = self._prepared
        return old is not None and (settings.sensors != old.sensors or settings.map != old.map)

    def _spare_ready(self, settings) -> bool:
        """True once a spare pipeline is prepared for ``settings`` and swapped in; else
        start (or wait for) its preparation and False."""
        job = self._spare_job
        if job is not None and not job.done.is_set():
            return False  # one preparation at a time; it wakes the worker when done
        if job is None or job.settings is not settings:
            # (a finished preparation for settings requested before these is reused)
            spare = job.pipeline if job is not None and job.pipeline is not None else None
            spare, self._spare = spare or self._spare, None
            job = _SpareJob(settings)
            self._spare_job = job
            threading.Thread(
                target=self._prepare_spare, args=(job, spare), name="kmovel-map-prepare",
                daemon=True,
            ).start()  # fmt: skip
            return False
        self._spare_job = None
        if job.pipeline is None:  # could not be prepared: the request is dropped
            self.runtime._drop_pending(settings)
            return False
        self._spare, self.pipeline = self.pipeline, job.pipeline
        self._prepared = settings
        self.n_swaps += 1
        return True

    def _prepare_spare(self, job: _SpareJob, spare) -> None:
        try:
            p = spare if spare is not None else self._spare_factory(job.settings)
            if p.settings != job.settings:
                p.update_settings(job.settings)
            self._prepare_tables(p, job.settings)
            job.pipeline = p
        except Exception:
            log.exception("new settings could not be applied; keeping the old ones")
            self._spare = spare
        finally:
            job.done.set()
            self.wake()

    def _snapshot(self, settings) -> tuple[tuple, int, int]:
        """The configured sensors' latest slots, their newest serial, and the runtime's
        serial (every frame stored so far) at that moment."""
        rt = self.runtime
        with rt._frames_lock:
            slots = tuple(rt._slots.get(c.id) for c in settings.sensors)
            seen = rt._serial
        serial = max((sl.serial for sl in slots if sl is not None), default=0)
        return slots, serial, seen

    def _round_complete(self, slots) -> bool:
        """Every sensor has a frame newer than the one in the last published map."""
        prev = {id(sl) for sl in self._last_slots if sl is not None}
        return all(sl is not None and id(sl) not in prev for sl in slots)

    def _round_event(self) -> threading.Event:
        self._wake.clear()
        return self._wake

    def _build(self, settings, slots, serial, newer=None) -> MapState | None:
        """The map of these frames, or the verdict that holds the replies; None: no joints
        for them yet; ``_FOR_NEWER``: a frame checked under ``newer`` (settings whose
        tables the spare is building) does not fit ``settings`` (a new frame size): it
        waits for them, and the replies keep the map they have (its frames age as usual),
        rather than hold DEGRADED for the frame being of the size they asked for."""
        rt = self.runtime
        prev = {id(sl) for sl in self._last_slots if sl is not None}
        n_new = sum(1 for sl in slots if sl is not None and id(sl) not in prev)
        base = dict(settings=settings, slots=slots, serial=serial, n_frames=n_new)
        if any(sl is None for sl in slots):
            return MapState(**base, verdict=int(Reason.NO_SENSOR_DATA))
        if any(sl.ahead > settings.safety.max_clock_ahead for sl in slots):
            return MapState(**base, verdict=int(Reason.SENSOR_CLOCK_AHEAD))
        for sl, c in zip(slots, settings.sensors, strict=True):
            for_newer = newer is not None and sl.checked and sl.checked_under is newer
            v = self._valid_fraction(sl, c, settings, count=not for_newer)
            if v is None and for_newer:
                return _FOR_NEWER
            if v is None or v < c.min_valid_fraction:
                return MapState(**base, verdict=int(Reason.DEGRADED_SENSOR_DATA))
        arrived = max(sl.received for sl in slots)  # service clock
        q = rt._joints.after(arrived)
        if q is None and self._generation_usable == 0:
            # The very first map: the latest request's joints (a robot at rest, at start)
            # rather than a first reply that waits for a request after a frame while the
            # frames keep coming.
            q = rt._joints.latest()
        frames = [posed(sl, c) for sl, c in zip(slots, settings.sensors, strict=True)]
        ahead = self._inserted_ahead(settings, slots)
        if q is None:
            # no request since the frame: the next one wakes the worker, which then only
            # has to remove the robot from the frames inserted now
            if ahead is None:
                inserted = self.pipeline.insert_frames(frames)
                self._ahead = (settings, slots, self.pipeline, inserted)
            return None
        # The scene check (host numpy) runs beside the map's kernels (Warp, which releases
        # the interpreter): the map of frames that fail it is built and then not published.
        check = self._beside(scene_consistent, self.pipeline, frames, settings.sensors, q)
        t0 = time.perf_counter()
        self._ahead = None
        try:
            stats = None
            if ahead is not None:
                try:
                    stats = self.pipeline.finish_ingest(ahead, q)
                    self.n_inserted_ahead += 1
                except ValueError:  # another ingest came in between: these frames again
                    ahead = None
            if stats is None:
                stats = self.pipeline.ingest(frames, q)
            points = self.pipeline.export_obstacles()
        finally:
            ok, scene, why = check.result()
        dt = time.perf_counter() - t0
        if not ok:
            return MapState(
                **base, verdict=int(Reason.SCENE_INCONSISTENT), scene=scene, reject=why, q=q
            )
        if ahead is not None:
            dt += ahead.seconds  # the map's cost, wherever it was paid
        return MapState(**base, points=points, stats=stats, ingest_s=dt, q=q, scene=scene)

    def _first_from_ahead(self, settings, slots):
        """Before the first usable map, once joints came: the slots of the frames inserted
        ahead, when they are complete and older than ``slots`` (else None; without joints
        the newer frames are inserted ahead instead)."""
        a = self._ahead
        if self._generation_usable or a is None or a[0] is not settings:
            return None
        if not self.runtime._joints:
            return None
        if a[2] is not self.pipeline or any(sl is None for sl in a[1]):
            return None
        if len(a[1]) == len(slots) and all(x is y for x, y in zip(a[1], slots, strict=True)):
            return None  # they are the latest: the usual path
        return a[1]

    def _inserted_ahead(self, settings, slots):
        """The frames of exactly these slots inserted ahead into the ingest pipeline under
        these settings, if they still are (else None)."""
        a = self._ahead
        if a is None or a[0] is not settings or a[2] is not self.pipeline:
            return None
        if len(a[1]) != len(slots) or any(x is not y for x, y in zip(a[1], slots, strict=True)):
            return None
        return a[3]

    def _valid_fraction(self, slot, cfg, settings, count: bool = True):
        """The slot's valid fraction under ``settings`` (None: not plausible under them):
        a network frame checked under other settings is checked again (``count``: a
        rejection is counted)."""
        if not slot.checked or slot.checked_under is settings:
            return slot.valid_fraction
        verdict = check_payload(slot.frame, cfg, settings.zenoh.max_points)
        if verdict.reason is not None:
            if count:
                self.runtime.reject("sensor", verdict.reason)
            return None
        return verdict.valid_fraction

    def _publish(self, state: MapState) -> None:
        self._generation += 1
        state = _with_generation(state, self._generation)
        if state.reject is not None:
            self.runtime.reject("sensor", state.reject)
        self._last_slots = state.slots if state.usable else self._last_slots
        self._generation_usable += int(state.usable)
        self._published_serial = state.serial
        self._published_settings = state.settings
        self.n_updates += 1
        self.runtime._publish_map(state)

    def _publish_failure(self) -> None:
        rt = self.runtime
        settings = self._prepared or rt.settings
        slots, serial, seen = self._snapshot(settings)
        self._publish(MapState(settings, slots, serial, verdict=int(Reason.OVERLOADED)))
        self._done(seen, settings)

    def _done(self, serial: int, settings, no_joints: bool = False, joints_seen: int = 0) -> None:
        p = self.progress
        with p.cond:
            p.serial = max(p.serial, serial)
            p.settings = settings
            p.no_joints = no_joints
            p.joints_seen = joints_seen
            p.cond.notify_all()


def _with_generation(state: MapState, generation: int) -> MapState:
    from dataclasses import replace

    return replace(state, generation=generation)
