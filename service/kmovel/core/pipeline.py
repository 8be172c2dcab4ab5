"""ForcePipeline: sensor frames + joints -> cleaned voxel map -> per-link wrenches -> TCP offset.

Warp on ``cpu`` or ``cuda``. The pipeline is a composition of stages, each in its module:

- :mod:`kmovel.core.launch` — recorded launches, the graph cache, host staging copies;
- :mod:`kmovel.core.staging` — frames and sensor transforms into staging buffers;
- :mod:`kmovel.core.device_kinematics` — the link frames at q, computed on the device;
- a map backend (:mod:`kmovel.core.maps`: :mod:`~kmovel.core.map_sparse` or
  :mod:`~kmovel.core.map25`) — frames -> occupied voxels -> obstacles;
- :mod:`kmovel.core.removal` — robot self-removal and outliers;
- :mod:`kmovel.core.force_stage` — obstacle bins, force sums, per-link reduction, offset;
- :mod:`kmovel.core.surface_distance` — the link distances exact to the link surface;
- :mod:`kmovel.core.guard_stage` — self-collision, circular fields, the offset's guards.

Every buffer is allocated in ``__init__``/``update_settings`` (and grown only if a frame
brings more points than any before); :meth:`ingest`, :meth:`compute` and :meth:`cycle` only
stage inputs, launch kernels and copy the small results back. Each call has a host half
(checks, staging into pinned host buffers, per-pose tables) and a device half (copies in,
kernels, copies out) that touches nothing on the host. On CUDA every launch has a fixed
dimension (kernels read list lengths from the device), so the device half is captured once
as a CUDA graph and replayed: one graph launch and ONE synchronisation per call. On the CPU
the same kernels are launched eagerly with the exact list lengths; ``graphs=True`` runs the
CUDA layout there too (Warp records CPU graphs), which the tests use.

Stages of a call (seed paper D Algorithm 1, paper E Algorithm 3):

1. place the removal vertex model at q and bin it (counting sort into a coarse grid);
2. deproject each depth frame (or take its raw points), transform into the base and insert
   the voxels into a hash table (sparse map) or the sensor's Map2.5;
3. flag voxels within ``robot.padding`` of a robot vertex, drop voxels with too few
   non-robot neighbours, collect the obstacle points and bin them;
4. (compute) place the force vertex model at q, sum the force law over the obstacles within
   r_max per vertex (bins and vertices far from every obstacle are skipped), reduce per link,
   then make the links' distances exact to their surface primitives (built-in robots).

The math is documented in :mod:`kmovel.core.voxel_map` and :mod:`kmovel.core.forces`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from kmovel.core import vertex_models
from kmovel.core.device_kinematics import DeviceKinematics
from kmovel.core.force_stage import ForceStage
from kmovel.core.guard_stage import GuardStage
from kmovel.core.kernels import common as KC
from kmovel.core.launch import Launcher
from kmovel.core.map25 import Map25Map
from kmovel.core.map_sparse import SparseBrickMap, next_pow2
from kmovel.core.maps import MapContext
from kmovel.core.removal import RemovalStage
from kmovel.core.staging import FrameStaging, check_frame
from kmovel.core.surface_distance import SurfaceDistanceStage, surface_prims
from kmovel.core.types import CycleResult, MapStats, SensorFrame, VertexModel
from kmovel.core.voxel_map import Bounds
from kmovel.errors import ConfigError


@dataclass(frozen=True)
class InsertedFrames:
    """Frames :meth:`ForcePipeline.insert_frames` put in the map ahead of their joints."""

    steps: list
    early: bool  # the device inserts ran (sparse map); else only the host half did
    seconds: float


class ForcePipeline:
    """Voxel map + force core on one Warp device (a :class:`~kmovel.core.interface.ForceCore`).

    Parameters
    ----------
    settings : kmovel.config.Settings (sections ``map``, ``robot``, ``forces``, ``sensors``)
    device : "cpu", "cuda" (or "cuda:N"), or "auto" (cuda when present)
    graphs : replay the device half of each call as a captured graph (default: on CUDA).
        A launch sequence is run eagerly the first time it is seen and captured the second
        time (a sensor that moves every frame never pays for captures).
    mesh_loader : ``mesh_loader(path) -> MeshRobot`` for settings with ``robot.urdf`` (the
        core reads no file: ``kmovel.robot_io.load_mesh_robot`` is the adapter's loader)
    description_loader : ``description_loader(path) -> MeshRobot`` with its ``chain``, for
        ``robot.model = "urdf"`` (``kmovel.robots.urdf_chain.load_mesh_robot``)
    force_model : a :class:`VertexModel` to sum the forces on instead of the one
        ``settings.robot`` names (benchmarks against other geometry); self-removal keeps
        the settings' model
    force_surface : the primitives ``force_model`` was sampled on: the link distances are
        then exact to them (:mod:`kmovel.core.surface_distance`), as for the built-in
        robots; without, a handed-in model keeps the vertex distance
    """

    def __init__(
        self,
        settings,
        device: str = "cpu",
        *,
        graphs: bool | None = None,
        mesh_loader=None,
        description_loader=None,
        force_model: VertexModel | None = None,
        force_surface=None,
    ):
        import warp as wp

        wp.config.quiet = True
        wp.init()
        if device == "auto":
            device = "cuda" if wp.is_cuda_available() else "cpu"
        self._wp = wp
        self.device = wp.get_device(device)
        self.is_cuda = self.device.is_cuda
        use_graphs = self.is_cuda if graphs is None else bool(graphs)
        self.launcher = Launcher(wp, self.device, use_graphs)
        self._mesh_loader = mesh_loader
        self._description_loader = description_loader
        self._force_model = force_model
        self._force_surface = tuple(force_surface) if force_surface is not None else None
        self._robot_meshes = None
        self._last_compute: float | None = None
        self._n_points_cap = 0
        self._stats = MapStats()
        #: buffer (re)allocations, per-sensor table builds and ingests so far: a warm
        #: pipeline whose counters do not move did none (what the no-cold-start tests check)
        self.n_allocations = 0
        self.n_table_builds = 0
        self.n_ingests = 0  # ingest and cycle calls (a pipeline that only loads maps: none)
        self._table_ids: dict[int, tuple] = {}
        self._inserted: InsertedFrames | None = None  # frames inserted ahead of their joints
        self.settings = None
        self.update_settings(settings)

    @property
    def use_graphs(self) -> bool:
        return self.launcher.use_graphs

    # --- configuration -----------------------------------------------------------------------

    def update_settings(self, settings, *, frames: bool = True) -> None:
        """Apply new settings (between cycles): rebuilds models and buffers when needed.

        A change of the forces (except r_max) or of the sensors (whose frames fit in the
        point capacity) keeps every buffer and only re-parameterises; anything else (map,
        robot, r_max, larger frames) rebuilds. ``frames=False``: this
        pipeline only computes on maps handed in (:meth:`load_obstacles`), so a new frame
        size of a sensor needs no new buffers here either (an ingest would still grow them).
        """
        from kmovel.core.kinematics import chain_by_name

        old, self.settings = self.settings, settings
        self._inserted = None  # frames inserted ahead under other settings are not completed
        if old is not None and self._same_buffers(old, settings, frames):
            self.staging.sensor_cfg = {s.id: s for s in settings.sensors}
            self.forces.configure(settings.forces, self.bounds.voxel_size)
            self.launcher.drop_graphs()
            self._guards = GuardStage(settings, self)
            return
        meshes = self._meshes(settings.robot)
        self._robot_meshes = meshes
        self.chain = (
            meshes.chain if meshes and meshes.chain else chain_by_name(settings.robot.model)
        )
        self.bounds = Bounds.from_config(settings.map)
        default = vertex_models.force_model(settings.robot, meshes)
        self.model = self._force_model or default
        self.removal_model = vertex_models.removal_model(
            settings.robot, settings.map.voxel_size, self.chain.n_joints, default, meshes
        )
        pts_cap = sum(s.intrinsics.width * s.intrinsics.height for s in settings.sensors)
        self._allocate(max(pts_cap, self._n_points_cap, 1024))
        self._guards = GuardStage(settings, self)

    def _same_buffers(self, a, b, frames: bool = True) -> bool:
        """Settings ``b`` need no new buffer after ``a``: same map, robot and r_max, and the
        sensors' frames fit in the point capacity (staging buffers of a new frame shape are
        made by the sensor's next stage, or by :meth:`prepare`)."""
        need = sum(s.intrinsics.width * s.intrinsics.height for s in b.sensors)
        return (
            a.map == b.map
            and a.robot == b.robot
            and a.forces.r_max == b.forces.r_max
            and (not frames or need <= self._n_points_cap)
        )

    def _meshes(self, robot):
        if robot.urdf is None:
            return None
        if robot.model == "urdf":  # chain and geometry from the file
            if self._description_loader is None:
                raise ConfigError(
                    'robot.model = "urdf" but this pipeline has no description loader '
                    "(pass description_loader=kmovel.robots.urdf_chain.load_mesh_robot)"
                )
            return self._description_loader(str(robot.urdf))
        if self._mesh_loader is None:
            raise ConfigError(
                "robot.urdf is set but this pipeline has no mesh loader "
                "(pass mesh_loader=kmovel.robot_io.load_mesh_robot)"
            )
        return self._mesh_loader(str(robot.urdf))

    def _allocate(self, pts_cap: int) -> None:
        s, L = self.settings, self.launcher
        self._n_points_cap = pts_cap
        self.n_allocations += 1
        self._inserted = None
        self._table_ids = {}
        L.forget_commands()
        L.drop_graphs()
        self.ctx = MapContext.allocate(
            L, self.bounds, pts_cap, s.robot.padding, s.map.min_neighbours
        )
        self.counts_host = L.twin(self.ctx.counts)
        self._obst_host = L.twin(self.ctx.obst)  # obstacles handed in by load_obstacles
        self.staging = FrameStaging(L, s.sensors)
        xforms_of = lambda: self.staging.xforms  # noqa: E731 - replaced when frames grow
        backend = SparseBrickMap if s.map.representation == "sparse" else Map25Map
        self.map = backend(self.ctx, xforms_of)
        self.removal = RemovalStage(self.ctx, self.removal_model)
        self.forces = ForceStage(self.ctx, self.model, s.forces)
        # the link distances exact to the primitives the force model samples (None: a model
        # without primitives keeps the vertex distance)
        prims = self._force_surface or surface_prims(s.robot, self._robot_meshes, self._force_model)
        self.surface = (
            None if not prims else SurfaceDistanceStage(self.forces, prims, s.map.voxel_size)
        )
        self.kinematics = DeviceKinematics(L, self.chain, self.model.n_frames)
        self._stats = MapStats()

    # --- ingest ------------------------------------------------------------------------------

    def ingest(self, frames: list[SensorFrame], q: np.ndarray) -> MapStats:
        """Fuse the sensor frames into the voxel map, remove the robot at ``q``, drop outliers.

        The map is rebuilt from these frames alone (a frame is a full view of the scene).
        """
        t0 = time.perf_counter()
        steps, key = self._plan_ingest(frames, q)
        split: dict = {}

        def ops():
            self._ingest_ops(steps, split)
            self.launcher.d2h(self.counts_host, self.ctx.counts)

        self.launcher.run(("ingest", key), ops)
        self.launcher.sync()
        return self._read_stats(t0, split)

    def _plan_ingest(self, frames, q) -> tuple[list, tuple]:
        """Host half of ingest: check and stage the inputs, find the per-sensor tables.

        Returns ``(steps, key)``: one staged frame per input frame, and a key that names the
        launch sequence (equal keys: equal launches, so a graph can be replayed).
        """
        steps, key = self._plan_frames(frames)
        self.kinematics.stage(q)
        self.forces.new_map()
        return steps, key

    def _plan_frames(self, frames) -> tuple[list, tuple]:
        """The part of :meth:`_plan_ingest` that needs no joints."""
        self._inserted = None  # any ingest discards frames inserted ahead of their joints
        frames = list(frames)
        self.n_ingests += 1
        need = sum(check_frame(f) for f in frames)
        if need > self._n_points_cap:
            self._allocate(next_pow2(need))
        if self.staging.stage_transforms(frames):
            self.launcher.drop_graphs()
        steps, key = [], [self.map.representation, len(frames)]
        for slot, f in enumerate(frames):
            st, new = self.staging.stage(slot, f)
            if new:
                self.launcher.drop_graphs()
            key.append(self.map.plan(st))
            ids = tuple(id(t) for t in st.tables.values())
            if self._table_ids.get(slot) != ids:  # the backend made this slot new tables
                self._table_ids[slot] = ids
                self.n_table_builds += 1
            steps.append(st)
        return steps, tuple(key)

    # --- split ingest: the frames now, the robot once its joints are known ---------------

    def insert_frames(self, frames: list[SensorFrame]) -> InsertedFrames:
        """The part of :meth:`ingest` that needs no joints, ahead of them: check and stage
        the frames, build their tables and, on the sparse map, deproject and insert them.

        :meth:`finish_ingest` with the joints then completes the map exactly as
        ``ingest(frames, q)`` does (bit for bit: the same kernels on the same inputs; the
        robot's placement only moves before the inserts, which never read it). A service
        cannot remove the robot before it knows where the robot is; this lets it do all
        the rest while it waits. Any other ingest in between discards the inserted frames.
        On the Map2.5 backend (self-removal per sensor grid) only the host half runs here.
        """
        t0 = time.perf_counter()
        steps, _ = self._plan_frames(frames)
        early = self.map.representation == "sparse"
        if early:  # eager: a split ingest is not a replayed sequence
            self.launcher.run(None, lambda: self._insert_ops(steps))
            self.launcher.sync()
        done = InsertedFrames(steps, early, time.perf_counter() - t0)
        self._inserted = done
        return done

    def finish_ingest(self, inserted: InsertedFrames, q: np.ndarray) -> MapStats:
        """Complete the map of :meth:`insert_frames` (``inserted``: what it returned) with
        the robot at ``q``: self-removal, outliers, obstacle binning. Raises ``ValueError``
        when another ingest came in between (those frames are no longer in the map)."""
        if inserted is None or inserted is not self._inserted:
            raise ValueError("these frames are no longer inserted: ingest them again")
        self._inserted = None
        t0 = time.perf_counter()
        self.kinematics.stage(q)
        self.forces.new_map()
        split: dict = {}
        steps, early = inserted.steps, inserted.early

        def ops():
            if early:
                self._robot_ops()
                t1 = time.perf_counter()
                self.map.finish(self.removal)
                t2 = time.perf_counter()
                self.forces.bin_obstacles()
                split.update(robot=t1 - t0, insert=inserted.seconds, clean=t2 - t1, bin_start=t2)
            else:
                self._ingest_ops(steps, split)
            self.launcher.d2h(self.counts_host, self.ctx.counts)

        self.launcher.run(None, ops)
        self.launcher.sync()
        return self._read_stats(t0, split)

    def _insert_ops(self, steps: list) -> None:
        """Device half of the inserts (sparse map: they read nothing of the robot)."""
        L, c = self.launcher, self.ctx
        self.map.begin()
        c.counts.zero_()
        self.staging.upload_transforms()
        for st in steps:
            L.h2d(st.arr, st.host, st.n)
            self.map.insert(st, self.removal)

    def _robot_ops(self) -> None:
        """Device half: the link frames at the staged q, the removal vertices placed and binned."""
        self.kinematics.ops()
        self.removal.place_and_bin(self.kinematics.frames)

    def _ingest_ops(self, steps: list, split: dict) -> None:
        """Device half of ingest (no host reads on CUDA: capturable as a graph)."""
        L, c = self.launcher, self.ctx
        t0 = time.perf_counter()
        self.map.begin()
        c.counts.zero_()
        self.staging.upload_transforms()
        self.kinematics.ops()
        self.removal.place_and_bin(self.kinematics.frames)
        t1 = time.perf_counter()
        for st in steps:
            L.h2d(st.arr, st.host, st.n)
            self.map.insert(st, self.removal)
        t2 = time.perf_counter()
        self.map.finish(self.removal)
        t3 = time.perf_counter()
        self.forces.bin_obstacles()
        split.update(robot=t1 - t0, insert=t2 - t1, clean=t3 - t2, bin_start=t3)

    def _read_stats(self, t0: float, split: dict) -> MapStats:
        """Map statistics from the counters copied back (after the call's one sync)."""
        c = self.counts_host.numpy()
        t4 = time.perf_counter()
        n_obstacle = int(min(c[KC.C_OBSTACLE], self.ctx.cap))
        self.forces.n_obstacle = n_obstacle
        if "bin_start" in split:  # eager: where the host time went (bin includes the sync)
            timings = {k: split[k] for k in ("robot", "insert", "clean")}
            timings["bin"] = t4 - split["bin_start"]
        else:  # replayed graph: one launch
            timings = {"graph": t4 - t0}
        timings["total"] = t4 - t0
        self._stats = MapStats(
            n_points=int(c[KC.C_POINTS]),
            n_occupied=int(c[KC.C_OCCUPIED]),
            n_robot_removed=int(c[KC.C_ROBOT]),
            n_outliers_removed=int(c[KC.C_OUTLIER]),
            n_obstacle=n_obstacle,
            timings=timings,
        )
        return self._stats

    def export_obstacles(self) -> np.ndarray:
        """(M, 3) float32 copy of the last ingest's obstacle list, in the order the map
        produced it (what :meth:`load_obstacles` of another pipeline takes)."""
        n = int(self.forces.n_obstacle)
        return self.ctx.obst.numpy()[:n].copy()

    def load_obstacles(self, points: np.ndarray, stats: MapStats | None = None) -> None:
        """Make ``points`` the map :meth:`compute` works on, as if an ingest had produced
        them: the obstacle list of another pipeline's ingest (the service ingests frames
        on a pipeline of its own, off the reply path, and hands the obstacles over).

        Only copies and the obstacle binning: no table, no allocation (unless the list is
        longer than this pipeline's capacity, which grows once).
        """
        pts = np.asarray(points, dtype=np.float32).reshape(-1, 3)
        n = len(pts)
        if n > self.ctx.cap:
            self._allocate(next_pow2(n))
        L, c = self.launcher, self.ctx
        self._obst_host.numpy()[:n] = pts
        # Only the obstacle count: the others describe this pipeline's own last ingest (the
        # sparse map empties the slots it used from them at its next ingest).
        self.counts_host.numpy()[KC.C_OBSTACLE] = n  # on the CPU: the counters themselves

        def ops():
            L.h2d(c.obst, self._obst_host, n)
            L.h2d(c.counts, self.counts_host)
            self.forces.bin_obstacles()

        L.run(None, ops)  # a host copy of new data each time: never a graph
        L.sync()
        self.forces.n_obstacle = n
        self._stats = stats if stats is not None else MapStats(n_obstacle=n)

    # --- forces ------------------------------------------------------------------------------

    def compute(self, q, dt: float | None = None) -> CycleResult:
        """Forces at joints ``q`` (rad) on the last ingested map.

        ``dt`` (s) drives the low-pass; None measures the time since the previous call.
        """
        t0 = time.perf_counter()
        dt = self._dt(t0, dt)
        self.kinematics.stage(q)
        fs = self.forces
        lists = fs.lists_for_next_sum()

        def ops():
            self.kinematics.ops()
            fs.ops(self.kinematics.frames, lists)
            self._surface_ops()
            fs.download()

        self.launcher.run(("compute", fs.slices, fs.link_slices, lists), ops)
        self.launcher.sync()
        return fs.result(dt, {"forces": time.perf_counter() - t0}, self._guards, q)

    def cycle(self, frames: list[SensorFrame], q, dt: float | None = None) -> CycleResult:
        """:meth:`ingest` then :meth:`compute` at the same ``q`` as one device call.

        On CUDA one graph replay and one synchronisation (the map counters and the per-link
        results come back together); :attr:`stats` holds the map statistics afterwards.
        """
        t0 = time.perf_counter()
        dt = self._dt(t0, dt)
        steps, key = self._plan_ingest(frames, q)
        split: dict = {}

        fs = self.forces
        lists = fs.lists_for_next_sum()  # the first sum on the new map: False

        def ops():
            self._ingest_ops(steps, split)
            fs.ops(self.kinematics.frames, lists)  # the frames at q are there already
            self._surface_ops()
            self.launcher.d2h(self.counts_host, self.ctx.counts)
            fs.download()

        self.launcher.run(("cycle", key, fs.slices, fs.link_slices), ops)
        self.launcher.sync()
        self._read_stats(t0, split)
        return fs.result(dt, {"cycle": time.perf_counter() - t0}, self._guards, q)

    def _surface_ops(self) -> None:
        if self.surface is not None:
            self.surface.ops(self.kinematics.frames)

    def _dt(self, now: float, dt: float | None) -> float:
        if dt is None:
            dt = 0.0 if self._last_compute is None else now - self._last_compute
        self._last_compute = now
        return dt

    def reset_filter(self) -> None:
        self.forces.reset_filter()
        self._last_compute = None

    # --- warm-up -----------------------------------------------------------------------------

    def prepare(self, sensors=None, q=None) -> float:
        """Build everything the configured sensors' frames will need, off the reply path.

        For each sensor (default ``settings.sensors``, in that order, as the runtime passes
        its frames): the staging buffer of its frame size, the ray table of its pose, its
        Map2.5 grid; kernels are loaded and, with graphs, the ingest, compute and cycle
        graphs of that launch sequence captured. Runs on empty (zero) depth frames, so the
        map is empty afterwards and the filter reset. Call it at start and after a settings
        change of the sensors. Returns the seconds it took.
        """
        t0 = time.perf_counter()
        sensors = list(self.settings.sensors if sensors is None else sensors)
        if q is None:
            q = np.asarray(self.chain.limits, dtype=np.float64).mean(axis=1)
        frames = [
            SensorFrame(
                s.id,
                0.0,
                np.asarray(s.sensor_to_base, dtype=np.float64),
                depth=np.zeros((s.intrinsics.height, s.intrinsics.width), np.uint16),
            )
            for s in sensors
        ]
        for _ in range(2 if self.use_graphs else 1):  # the second sighting is captured
            self.ingest(frames, q)
            self.compute(q, 0.0)
            self.cycle(frames, q, 0.0)
        self.reset_filter()
        return time.perf_counter() - t0

    # --- inspection --------------------------------------------------------------------------

    @property
    def stats(self) -> MapStats:
        return self._stats

    @property
    def force_slices(self) -> int:
        """Threads per force vertex (1 on the CPU, 32 on CUDA; any count gives the same sums)."""
        return self.forces.slices

    @force_slices.setter
    def force_slices(self, n: int) -> None:
        self.forces.slices = int(n)

    def obstacle_points(self) -> np.ndarray:
        """(M, 3) float32 obstacle points (voxel centres, base frame) of the last ingest."""
        return self.forces.obstacle_points()

    def robot_points(self, q) -> np.ndarray:
        """(N, 3) float64 force-model vertices placed at ``q`` (numpy, base frame)."""
        from kmovel.core.robot_model import place_vertices

        return place_vertices(self.chain.link_frames(np.asarray(q, dtype=np.float64)), self.model)
