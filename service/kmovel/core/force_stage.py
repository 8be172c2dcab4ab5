"""The force stage: obstacles binned, the force law summed per vertex, reduced per link, and
the host's TCP offset (seed paper E Algorithm 3; the math is :mod:`kmovel.core.forces`).

Device half: the obstacles of the last ingest are counting-sorted into bins of edge
~ r_max / 2 (at the end of the ingest); per call the force vertices are placed at q, each
sums the law over the obstacles within r_max (bins, and whole vertices, out of reach are
skipped), then per link the wrench, the closest pair and its vertex. Host half: F_tcp, the
low-pass, the compliance and the max-step clamp.
"""

from __future__ import annotations

import numpy as np

from kmovel.core import forces as F
from kmovel.core.binning import Binning, grid_dims
from kmovel.core.kernels import common as KC
from kmovel.core.kernels import forces as KF
from kmovel.core.maps import MapContext
from kmovel.core.removal import VertexBuffers, bin_edge
from kmovel.core.types import CycleResult, VertexModel


def guard_fields(inputs, shaped) -> dict:
    """The CycleResult fields of the guard stage (self-distance, wrist, shaping)."""
    sr = inputs.self_result
    return {
        "self_distance": float("inf") if sr is None else sr.min_distance,
        "self_pair": None if sr is None else sr.pair,
        "theta5": shaped.theta5,
        "manipulability": shaped.manipulability,
        "wrist_hold": shaped.hold,
        "guards": shaped.applied,
    }


#: CUDA threads per force vertex (a near vertex sums thousands of points).
CUDA_SLICES = 32
#: CUDA threads per link in the per-link reduction (a link has up to ~1500 vertices).
CUDA_LINK_SLICES = 64
#: m: a full force sum on the CPU lists the obstacles within r_max + this of the vertex;
#: the list serves the vertex's next sums while it stays closer than this to where it was
#: made (kernels.forces.vertex_forces). 10 mm: a few per cent more points to test than the
#: r_max ball, and at 250 Hz the arm's vertices move ~1 mm a cycle, so a list lasts until
#: the next camera frame replaces the map.
LIST_MARGIN = 0.010
#: Obstacle indices the CPU candidate lists may hold per map (16 MB); a vertex that finds
#: the pool full sums without a list (correct, slower) until the next map.
LIST_POOL = 1 << 22


class ForceStage:
    """Obstacle bins, force vertices and the per-link results of one pipeline.

    Parameters
    ----------
    ctx : the pipeline's :class:`~kmovel.core.maps.MapContext` (obstacles, counters)
    model : the force vertex model
    forces : ``settings.forces``
    """

    def __init__(self, ctx: MapContext, model: VertexModel, forces):
        L = ctx.launcher
        wp = L.wp
        self.ctx = ctx
        self.model = model
        self.slices = CUDA_SLICES if L.is_cuda else 1
        self.link_slices = CUDA_LINK_SLICES if L.is_cuda else 1
        b = ctx.bounds
        edge = bin_edge(forces.r_max / 2.0, b.voxel_size)
        self.obstacles = Binning(
            wp, L.device, b.origin, grid_dims(b.size, edge), edge, ctx.cap, launch=L.launch
        )
        self.vertices = VertexBuffers(L, model)
        n = model.n_vertices
        self._force = L.zeros(n, wp.vec3)
        self._dmin2 = L.zeros(n, wp.float32)
        # per vertex: where its obstacle distance bound was taken, the bound (<= 0: none),
        # and whether this call may skip it (kernels.forces.place_force_vertices)
        self._prev = L.zeros(n, wp.vec3)
        self._reach = L.zeros(n, wp.float32)
        self._skip = L.zeros(n, wp.int32)
        # per vertex: its candidate list (kernels.forces.vertex_forces), CPU only: on CUDA
        # the slices of a vertex cannot append to one list in scan order
        self._cand_at = L.zeros(n, wp.vec3)
        self._cand_start = L.zeros(n, wp.int32)
        self._cand_len = wp.full(n, -1, dtype=wp.int32, device=L.device)
        self._pool = L.zeros(1 if self.slices > 1 else LIST_POOL, wp.int32)
        self._pool_n = L.zeros(1, wp.int32)
        starts = np.searchsorted(model.link, np.arange(model.n_frames + 1)).astype(np.int32)
        self._link_start = L.array(starts, wp.int32)
        nf = model.n_frames
        self._part = wp.zeros((nf * CUDA_LINK_SLICES, 8), dtype=wp.float32, device=L.device)
        self.out = wp.zeros((nf, 8), dtype=wp.float32, device=L.device)
        self.out_host = L.twin(self.out)
        # its numpy view, made once (host memory on either device: Warp builds a new view
        # per numpy() call, a few microseconds each cycle)
        self._out_np = self.out_host.numpy()
        self.n_obstacle = 0
        self._filter = F.LowPass(0.0)
        self.configure(forces, b.voxel_size)

    def configure(self, forces, voxel_size: float) -> None:
        """Parameters that need no new buffers (the law, gains, filter, compliance)."""
        wp = self.ctx.launcher.wp
        self.settings = forces
        self._filter.tau = float(forces.filter_tau)
        self.compliance = np.asarray(forces.compliance, dtype=np.float64)
        counts = np.bincount(self.model.link, minlength=self.model.n_frames)
        scale = F.link_scale(forces.mode, counts, voxel_size, forces.r_max)
        self._scale_np = scale.astype(np.float64)
        self._scale = self.ctx.launcher.array(scale.astype(np.float32), wp.float32)
        law = KF.ForceLaw()
        law.r_max = float(forces.r_max)
        law.gain = float(forces.gain)
        law.kind = int(F.LAWS[forces.law])
        law.l_min = float(F.KHATIB_MIN_DISTANCE)
        self._law = law
        self.void_bounds()

    @property
    def candidate_lists(self) -> bool:
        """Whether full sums leave candidate lists for the next ones (CPU: on by default)."""
        return self._pool.shape[0] > 1

    @candidate_lists.setter
    def candidate_lists(self, on: bool) -> None:
        L = self.ctx.launcher
        self._pool = L.zeros(LIST_POOL if on and self.slices == 1 else 1, L.wp.int32)
        self.void_bounds()

    def void_bounds(self) -> None:
        """Forget every distance bound and candidate list (a new map, a new law)."""
        self._reach.zero_()
        self._cand_len.fill_(-1)
        self._pool_n.zero_()

    # --- device half -------------------------------------------------------------------------

    def bin_obstacles(self) -> None:
        """At the end of an ingest: the obstacle list into the bins."""
        c = self.ctx
        n = c.launcher.count(KC.C_OBSTACLE, c.cap)
        self.obstacles.sort(c.obst, c.counts, KC.C_OBSTACLE, n)
        self.void_bounds()  # new obstacles: every distance bound and list is void

    def new_map(self) -> None:
        """Host half of an ingest: the next force sum is the first on a new map."""
        self._sums_on_map = 0

    def lists_for_next_sum(self) -> bool:
        """Host half of a force sum: whether it uses and writes candidate lists. Not the
        first sum on a map: every vertex then scans in full anyway (its bound is void), and
        writing lists there would make the costliest call of a map costlier still (+25 %);
        from the second sum on, a vertex that still scans leaves a list for the next ones."""
        n = getattr(self, "_sums_on_map", 0)
        self._sums_on_map = n + 1
        return n > 0 and self.candidate_lists

    def ops(self, frames, lists: bool = True) -> None:
        """Place, per-vertex force sums, per-link reduction (into ``out``); ``lists``: see
        :meth:`lists_for_next_sum`."""
        L = self.ctx.launcher
        v = self.vertices
        r_max = float(self.settings.r_max)
        L.launch(
            KF.place_force_vertices,
            v.n,
            [frames, v.local, v.link, r_max, self._prev, self._reach, v.pos, self._skip],
        )
        slices = self.slices
        if slices > 1:
            self._force.zero_()
            self._dmin2.fill_(1e30)
        ob = self.obstacles.bins
        L.launch(
            KF.vertex_forces,
            v.n * slices,
            [
                v.pos,
                self._skip,
                ob,
                ob.count,
                ob.start,
                ob.lo,
                ob.hi,
                ob.pts,
                self._law,
                slices,
                self._force,
                self._dmin2,
                self._prev,
                self._reach,
                LIST_MARGIN if lists else 0.0,
                self._cand_at,
                self._cand_start,
                self._cand_len,
                self._pool,
                self._pool_n,
            ],
        )
        ls = self.link_slices
        L.launch(
            KF.link_partial,
            self.model.n_frames * ls,
            [v.pos, self._force, self._dmin2, self._link_start, frames, ls, self._part],
        )
        L.launch(KF.link_finish, self.model.n_frames, [self._part, ls, self._scale, self.out])

    def download(self) -> None:
        self.ctx.launcher.d2h(self.out_host, self.out)

    # --- host half ---------------------------------------------------------------------------

    def result(self, dt: float, timings: dict, guards=None, q=None) -> CycleResult:
        """The cycle's result from the per-link rows copied back (after the call's sync).

        ``guards`` (a :class:`~kmovel.core.guard_stage.GuardStage`, with the joints ``q``)
        adds the links' own wrenches before F_tcp is formed and shapes the offset.
        """
        out = self._out_np
        wrenches = out[:, :6].astype(np.float64)
        g_in = None if guards is None else guards.measure(q)
        if g_in is not None:
            wrenches = wrenches + g_in.wrench
        ftcp = wrenches[list(self.model.tcp_links), :3].sum(axis=0)
        filt = self._filter(ftcp, dt)
        offset = F.tcp_offset(filt, self.compliance, float(self.settings.max_step))
        shaped = None if g_in is None else guards.shape(q, offset, g_in)
        if shaped is not None:
            offset = shaped.offset
        d = out[:, 6]
        has = d >= 0
        if has.any():
            n = int(np.argmin(np.where(has, d, np.inf)))
            dist, link, vert = float(d[n]), n, int(out[n, 7])
        else:
            dist, link, vert = float("inf"), -1, -1
        return CycleResult(
            offset=offset,
            force_tcp=ftcp,
            force_tcp_filtered=filt,
            wrenches=wrenches,
            min_distance=dist,
            min_link=link,
            min_vertex=vert,
            n_obstacle=self.n_obstacle,
            timings=timings,
            **({} if shaped is None else guard_fields(g_in, shaped)),
        )

    def reset_filter(self) -> None:
        self._filter.reset()

    def link_scale(self) -> np.ndarray:
        """(n_frames,) the per-link factor s_n of :mod:`kmovel.core.forces` (host copy)."""
        return self._scale_np

    def obstacle_points(self) -> np.ndarray:
        """(M, 3) float32 obstacle points (voxel centres, base frame) of the last ingest."""
        return self.obstacles.sorted_points.numpy()[: self.n_obstacle].copy()
