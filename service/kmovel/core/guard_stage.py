"""The force stage's guards: self-collision, circular fields and the offset shaping.

One object per :class:`kmovel.core.pipeline.ForcePipeline`, run after the obstacle forces of
a cycle at the same joints: it adds the links' mutual repulsion and the circular-field forces
to the per-link wrenches (before F_tcp is formed), and shapes the TCP offset so that it never
closes the nearest pair of links nor turns the wrist towards its singularity
(:mod:`kmovel.core.offset_guards`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kmovel.core.circular_field import CircularField
from kmovel.core.offset_guards import GuardResult, guard_offset
from kmovel.core.self_collision import SelfCollision, SelfCollisionResult

#: A point of the arm moves at most this far (m) per radian of summed joint motion (the
#: IRB1600's reach with a tool): the bound of a reused self-distance is lowered by it.
REACH_PER_RAD = 1.6
#: Reuse the last self-distance while the arm moved less than this (m): EGM asks 250 times a
#: second with joints that barely change, and the pass costs milliseconds on the CPU.
REUSE_MOTION = 0.003


@dataclass
class GuardInputs:
    """What the guards measured at q before the offset was formed."""

    wrench: np.ndarray  # (n_frames, 6) added to the obstacle wrenches
    self_result: SelfCollisionResult | None


class GuardStage:
    def __init__(self, settings, pipeline):
        self.pipeline = pipeline
        self.settings = settings
        chain, dev = pipeline.chain, pipeline.device
        self.self_collision = None
        # the self-collision model is built from the built-in primitives: a robot described
        # by its URDF has none, so it runs without that check (docs/robots.md)
        if settings.self_collision.enabled and settings.robot.model != "urdf":
            self.self_collision = SelfCollision(settings, chain, str(dev))
        self.circular = CircularField(settings, pipeline.model, dev)
        self._last: tuple[np.ndarray, SelfCollisionResult] | None = None

    def _self_distance(self, q: np.ndarray, frames: np.ndarray) -> SelfCollisionResult:
        """The self-collision pass at q (``frames``: the link frames there), or the last one
        lowered by how far the arm moved."""
        if self._last is not None:
            q0, r0 = self._last
            moved = REACH_PER_RAD * float(np.abs(q - q0).sum())
            if moved < REUSE_MOTION:
                # built directly: dataclasses.replace inspects the fields on every call
                return SelfCollisionResult(
                    r0.min_distance - moved,
                    r0.pair,
                    r0.points,
                    r0.normal,
                    r0.pair_distances - moved,
                    r0.forces,
                    r0.moments,
                )
        r = self.self_collision.compute(frames)
        self._last = (q.copy(), r)
        return r

    def measure(self, q) -> GuardInputs:
        """Self-distance and the extra wrenches at joints ``q`` (after the force kernels)."""
        p = self.pipeline
        n_frames = p.model.n_frames
        wrench = np.zeros((n_frames, 6))
        res = None
        q = np.asarray(q, dtype=np.float64)
        # one forward kinematics at q for the self-collision pass and the offset's guards
        frames, self._tool0_jacobian = p.chain.link_frames_and_tool0_jacobian(q)
        self._jacobian_q = q.copy()
        if self.self_collision is not None:
            res = self._self_distance(q, frames)
            if self.settings.self_collision.guard:
                m = min(n_frames, len(res.forces))
                wrench[:m, :3] += res.forces[:m]
                wrench[:m, 3:] += res.moments[:m]
        circ = self.circular.compute(p)
        if circ is not None:
            s = p.forces.link_scale()[:, None]
            wrench[:, :3] += circ[0] * s
            wrench[:, 3:] += circ[1] * s
        return GuardInputs(wrench, res)

    def shape(self, q, offset, inputs: GuardInputs) -> GuardResult:
        q = np.asarray(q, dtype=np.float64)
        J = None
        if getattr(self, "_jacobian_q", None) is not None and np.array_equal(q, self._jacobian_q):
            J = self._tool0_jacobian  # measured at this q
        return guard_offset(self.pipeline.chain, q, offset, self.settings, inputs.self_result, J)
