"""Forward kinematics and geometric Jacobians of serial revolute chains.

Every joint ``i`` (1..n) is modelled as

.. math:: {}^{0}T_i = {}^{0}T_{i-1} \\, A_i \\, \\mathrm{Rot}(a_i, q_i + \\theta_i) \\, B_i

with ``A_i`` a fixed transform before the joint (a URDF joint origin), ``a_i`` the joint axis in
the frame ``T_{i-1} A_i``, ``theta_i`` an angle offset and ``B_i`` a fixed transform after it.
URDF/ROS-Industrial chains (the IRB1600) use ``A`` = origin, ``B`` = identity; standard DH
chains (LWR IV, iiwa) use ``A`` = identity, axis z, ``B`` = Tz(d) Tx(a) Rx(alpha). tool0 is a
fixed transform from link n. All lengths in metres, angles in radians, frames in the robot base.

Frames returned by :meth:`Chain.link_frames` are ``[base, link1, ..., linkn, tool0]``: the index
matches ``VertexModel.link`` (0 = base, n + 1 = tool0, which carries the tool).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kmovel.core.geometry import active_matrix_from_angle, matrix_from_euler_zyx, transform_from
from kmovel.errors import JointLimitError

#: The identity the joint model adds its rotation to (one constant: np.eye per joint and call
#: was a third of a single-q forward kinematics).
_EYE4 = np.eye(4)
_EYE4.setflags(write=False)


def _rot(basis: int, angle: float) -> np.ndarray:
    """4x4 rotation about base axis ``basis`` (0=x, 1=y, 2=z), no translation."""
    return transform_from(active_matrix_from_angle(basis, angle), np.zeros(3))


def _trans(x: float, y: float, z: float) -> np.ndarray:
    return transform_from(np.eye(3), (x, y, z))


def transform_from_xyz_rpy(xyz, rpy) -> np.ndarray:
    """URDF origin -> 4x4: translation ``xyz`` (m), then R = Rz(yaw) Ry(pitch) Rx(roll)."""
    roll, pitch, yaw = rpy
    return transform_from(matrix_from_euler_zyx(yaw, pitch, roll), xyz)


@dataclass(frozen=True)
class Chain:
    """A serial chain of revolute joints; see the module docstring for the joint model.

    Attributes
    ----------
    name : str
    pre : (n, 4, 4) fixed transforms ``A_i`` before each joint
    axes : (n, 3) unit joint axes in the frame after ``A_i``
    post : (n, 4, 4) fixed transforms ``B_i`` after each joint
    offsets : (n,) rad added to q before rotating
    tool : (4, 4) link n -> tool0
    limits : (n, 2) rad, lower and upper joint limits
    max_speed : (n,) rad/s
    joint_names, link_names : names, link_names has n + 2 entries (base, links, tool0)
    prismatic : per joint, True for a prismatic joint (q in metres, a translation along the
        axis instead of a rotation about it); empty means all revolute
    """

    name: str
    pre: np.ndarray
    axes: np.ndarray
    post: np.ndarray
    offsets: np.ndarray
    tool: np.ndarray
    limits: np.ndarray
    max_speed: np.ndarray
    joint_names: tuple[str, ...] = ()
    link_names: tuple[str, ...] = ()
    prismatic: tuple[bool, ...] = ()

    @property
    def n_joints(self) -> int:
        return int(self.axes.shape[0])

    @property
    def n_frames(self) -> int:
        return self.n_joints + 2

    def _q(self, q) -> np.ndarray:
        q = np.asarray(q, dtype=np.float64)
        if q.shape[-1:] != (self.n_joints,):
            raise ValueError(f"{self.name}: q must end in ({self.n_joints},), got {q.shape}")
        return q

    def joint_generators(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per joint, 4x4 K and K @ K of the axis cross-product matrix (Rodrigues) and L,
        the axis in the translation column; a revolute joint moves by I + sin K + (1-cos) K²,
        a prismatic one by I + q L (its K is zero, a revolute one's L). Cached."""
        cached = self.__dict__.get("_gen")
        if cached is None:
            K = np.zeros((self.n_joints, 4, 4))
            L = np.zeros((self.n_joints, 4, 4))
            for i, (x, y, z) in enumerate(self.axes):
                if self.is_prismatic(i):
                    L[i, :3, 3] = (x, y, z)
                else:
                    K[i, :3, :3] = [[0, -z, y], [z, 0, -x], [-y, x, 0.0]]
            cached = (K, K @ K, L)
            object.__setattr__(self, "_gen", cached)  # frozen dataclass: cache by hand
        return cached

    def is_prismatic(self, i: int) -> bool:
        return bool(self.prismatic[i]) if self.prismatic else False

    def _frames_and_joints(self, q: np.ndarray):
        """Link frames (..., n+2, 4, 4) and joint frames ``T_{i-1} A_i`` (..., n, 4, 4)."""
        batch = q.shape[:-1]
        if not batch:
            return self._frames_and_joints_one(q)
        n = self.n_joints
        K, K2, L = self.joint_generators()
        frames = np.empty(batch + (n + 2, 4, 4))
        joints = np.empty(batch + (n, 4, 4))
        T = np.broadcast_to(_EYE4, batch + (4, 4))
        frames[..., 0, :, :] = T
        angles = q + self.offsets
        s = np.sin(angles)[..., None, None]
        c1 = 1.0 - np.cos(angles)[..., None, None]
        for i in range(n):  # loop over joints (6-7), vectorised over the batch
            J = T @ self.pre[i]
            joints[..., i, :, :] = J
            rot = _EYE4 + s[..., i, :, :] * K[i] + c1[..., i, :, :] * K2[i]
            if self.prismatic and self.prismatic[i]:
                rot = rot + angles[..., i, None, None] * L[i]
            T = J @ rot @ self.post[i]
            frames[..., i + 1, :, :] = T
        frames[..., n + 1, :, :] = T @ self.tool
        return frames, joints

    def _frames_and_joints_one(self, q: np.ndarray):
        """:meth:`_frames_and_joints` of one q (n,): every joint's rotation in one vectorised
        expression, the chain's products as before (the same operations on the same
        operands, so the same bits; the batched form pays its broadcasting per joint)."""
        n = self.n_joints
        K, K2, L = self.joint_generators()
        frames = np.empty((n + 2, 4, 4))
        joints = np.empty((n, 4, 4))
        frames[0] = _EYE4
        angles = q + self.offsets
        s = np.sin(angles)[:, None, None]
        c1 = 1.0 - np.cos(angles)[:, None, None]
        rots = _EYE4 + s * K + c1 * K2
        if any(self.prismatic):
            for i in range(n):
                if self.prismatic[i]:
                    rots[i] = rots[i] + angles[i] * L[i]
        pre, post = self.pre, self.post
        T = _EYE4
        for i in range(n):
            J = T @ pre[i]
            joints[i] = J
            T = J @ rots[i] @ post[i]
            frames[i + 1] = T
        frames[n + 1] = T @ self.tool
        return frames, joints

    def link_frames(self, q) -> np.ndarray:
        """Frames of base, links 1..n and tool0 in the base frame.

        Parameters
        ----------
        q : (..., n) joint angles, rad

        Returns
        -------
        (..., n + 2, 4, 4) homogeneous transforms link -> base
        """
        return self._frames_and_joints(self._q(q))[0]

    def tool0(self, q) -> np.ndarray:
        """tool0 -> base, (..., 4, 4)."""
        return self.link_frames(q)[..., -1, :, :]

    def joint_axes(self, q) -> tuple[np.ndarray, np.ndarray]:
        """Joint axes and a point on each, both in base: (..., n, 3), (..., n, 3)."""
        q = self._q(q)
        _, J = self._frames_and_joints(q)
        axes = np.einsum("...ij,...j->...i", J[..., :3, :3], self.axes)
        return axes, J[..., :3, 3]

    def jacobian(self, q, frame_index: int, point) -> np.ndarray:
        """Geometric Jacobian of a point rigidly attached to frame ``frame_index``.

        Parameters
        ----------
        q : (..., n) rad
        frame_index : index into :meth:`link_frames` (0 = base, n + 1 = tool0)
        point : (..., 3) the point in base coordinates (m) at configuration q

        Returns
        -------
        (..., 6, n): rows 0-2 linear velocity (m/s per rad/s), rows 3-5 angular velocity,
        both in base. Joints beyond the frame (j > frame_index) give zero columns.
        """
        n = self.n_joints
        if not 0 <= frame_index <= n + 1:
            raise ValueError(f"frame_index must be in [0, {n + 1}], got {frame_index}")
        _, J = self._frames_and_joints(self._q(q))
        return self._jacobian_at(J, frame_index, point)

    def _jacobian_at(self, J: np.ndarray, frame_index: int, point) -> np.ndarray:
        """:meth:`jacobian` from the joint frames ``T_{i-1} A_i`` (..., n, 4, 4) at q."""
        n = self.n_joints
        if J.ndim == 3 and frame_index >= n and not any(self.prismatic):
            return self._full_jacobian_one(J, point)
        z = np.einsum("...ij,...j->...i", J[..., :3, :3], self.axes)
        p = J[..., :3, 3]
        point = np.asarray(point, dtype=np.float64)
        r = point[..., None, :] - p  # (..., n, 3)
        lin = np.cross(z, r)
        ang = z
        if any(self.prismatic):  # a prismatic joint moves the point along its axis, turns nothing
            slide = np.asarray(self.prismatic, dtype=bool)[:, None]
            lin, ang = np.where(slide, z, lin), np.where(slide, 0.0, z)
        active = (np.arange(n) < min(frame_index, n)).astype(np.float64)[:, None]
        Jac = np.concatenate([lin * active, ang * active], axis=-1)  # (..., n, 6)
        return np.swapaxes(Jac, -1, -2)

    def _full_jacobian_one(self, J: np.ndarray, point) -> np.ndarray:
        """:meth:`_jacobian_at` of one q where every joint moves the point (a revolute chain,
        frame n or the tool): the columns ``z × r`` written out as ``np.cross`` forms them
        (a1 b2 - a2 b1, ...), no mask (a product by 1 changes nothing), and the same (6, n)
        view of an (n, 6) array, so the same bits and the same memory layout."""
        z = np.einsum("...ij,...j->...i", J[..., :3, :3], self.axes)
        r = np.asarray(point, dtype=np.float64)[None, :] - J[:, :3, 3]
        out = np.empty((J.shape[0], 6))
        z0, z1, z2 = z[:, 0], z[:, 1], z[:, 2]
        r0, r1, r2 = r[:, 0], r[:, 1], r[:, 2]
        out[:, 0] = z1 * r2 - z2 * r1
        out[:, 1] = z2 * r0 - z0 * r2
        out[:, 2] = z0 * r1 - z1 * r0
        out[:, 3:] = z
        return out.T

    def link_frames_and_tool0_jacobian(self, q) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`link_frames` and :meth:`tool0_jacobian` at q from one forward kinematics."""
        frames, J = self._frames_and_joints(self._q(q))
        return frames, self._jacobian_at(J, self.n_joints + 1, frames[..., -1, :3, 3])

    def tool0_jacobian(self, q) -> np.ndarray:
        """Geometric Jacobian (..., 6, n) of the tool0 origin (one forward kinematics pass)."""
        frames, J = self._frames_and_joints(self._q(q))
        return self._jacobian_at(J, self.n_joints + 1, frames[..., -1, :3, 3])

    def within_limits(self, q, tol: float = 1e-9) -> np.ndarray:
        """(...) bool: every joint inside [lower - tol, upper + tol]."""
        q = self._q(q)
        return np.all((q >= self.limits[:, 0] - tol) & (q <= self.limits[:, 1] + tol), axis=-1)

    def check_limits(self, q, tol: float = 1e-9) -> None:
        """Raise :class:`JointLimitError` naming the first axis outside its limits (q (n,))."""
        q = self._q(q)
        for i, (v, (lo, hi)) in enumerate(zip(q, self.limits, strict=True)):
            if not lo - tol <= v <= hi + tol:
                raise JointLimitError(
                    f"{self.name}: axis {i + 1} at {np.degrees(v):.3f} deg is outside "
                    f"[{np.degrees(lo):.1f}, {np.degrees(hi):.1f}] deg"
                )


def chain_from_origins(
    name: str,
    origins,
    axes,
    tool: np.ndarray,
    limits_deg,
    speeds_deg,
    joint_names=(),
    link_names=(),
) -> Chain:
    """URDF-style chain: joint i = fixed origin (4x4 or xyz) then rotation about ``axes[i]``."""
    pre = []
    for o in origins:
        o = np.asarray(o, dtype=np.float64)
        pre.append(o if o.shape == (4, 4) else _trans(*o))
    n = len(pre)
    ax = np.asarray(axes, dtype=np.float64)
    ax = ax / np.linalg.norm(ax, axis=1, keepdims=True)
    return Chain(
        name=name,
        pre=np.array(pre),
        axes=ax,
        post=np.broadcast_to(np.eye(4), (n, 4, 4)).copy(),
        offsets=np.zeros(n),
        tool=np.asarray(tool, dtype=np.float64),
        limits=np.radians(np.asarray(limits_deg, dtype=np.float64)),
        max_speed=np.radians(np.asarray(speeds_deg, dtype=np.float64)),
        joint_names=tuple(joint_names) or tuple(f"joint_{i + 1}" for i in range(n)),
        link_names=tuple(link_names)
        or ("base_link",) + tuple(f"link_{i + 1}" for i in range(n)) + ("tool0",),
    )


def chain_from_dh(name: str, d, a, alpha, limits_deg, speeds_deg, theta=None) -> Chain:
    """Standard (distal) DH chain: T_i = Rz(q_i + theta_i) Tz(d_i) Tx(a_i) Rx(alpha_i).

    ``d``, ``a`` in metres, ``alpha``/``theta`` in radians. Link frame i is DH frame i;
    tool0 coincides with the last DH frame (the flange).
    """
    d, a, alpha = (np.asarray(v, dtype=np.float64) for v in (d, a, alpha))
    n = len(d)
    post = np.array([_trans(0, 0, d[i]) @ _trans(a[i], 0, 0) @ _rot(0, alpha[i]) for i in range(n)])
    return Chain(
        name=name,
        pre=np.broadcast_to(np.eye(4), (n, 4, 4)).copy(),
        axes=np.tile([0.0, 0.0, 1.0], (n, 1)),
        post=post,
        offsets=np.zeros(n) if theta is None else np.asarray(theta, dtype=np.float64),
        tool=np.eye(4),
        limits=np.radians(np.asarray(limits_deg, dtype=np.float64)),
        max_speed=np.radians(np.asarray(speeds_deg, dtype=np.float64)),
        joint_names=tuple(f"A{i + 1}" for i in range(n)),
        link_names=("base",) + tuple(f"link_{i + 1}" for i in range(n)) + ("tool0",),
    )


# --- the robots kmovel knows ----------------------------------------------------------------------

#: ABB IRB1600-8/1.45 joint origins (m), each in the previous link frame (ROS-Industrial URDF).
IRB1600_ORIGINS = (
    (0.0, 0.0, 0.0),
    (0.150, 0.0, 0.4865),
    (0.0, 0.0, 0.700),
    (0.300, 0.0, 0.0),
    (0.300, 0.0, 0.0),
    (0.065, 0.0, 0.0),
)
IRB1600_AXES = ((0, 0, 1), (0, 1, 0), (0, 1, 0), (1, 0, 0), (0, 1, 0), (1, 0, 0))
IRB1600_LIMITS_DEG = ((-180, 180), (-90, 120), (-245, 65), (-200, 200), (-115, 115), (-400, 400))
IRB1600_SPEEDS_DEG = (180, 180, 185, 385, 400, 460)

LWR_LIMITS_DEG = tuple((-v, v) for v in (170, 120, 170, 120, 170, 120, 170))
LWR_SPEEDS_DEG = (110, 110, 128, 128, 204, 184, 184)
IIWA14_LIMITS_DEG = tuple((-v, v) for v in (170, 120, 170, 120, 170, 120, 175))
IIWA14_SPEEDS_DEG = (85, 85, 100, 75, 130, 135, 135)


def irb1600() -> Chain:
    """ABB IRB1600-8/1.45 (also 10/1.45): tool0 = flange rotated +90 deg about y.

    q = 0 puts tool0 at (0.815, 0, 1.1865) m with its z axis along base +x.
    """
    return chain_from_origins(
        "irb1600",
        IRB1600_ORIGINS,
        IRB1600_AXES,
        tool=_rot(1, np.pi / 2),
        limits_deg=IRB1600_LIMITS_DEG,
        speeds_deg=IRB1600_SPEEDS_DEG,
    )


def lwr4() -> Chain:
    """KUKA LWR IV, standard DH (paper D): d = (310.5, 0, 400, 0, 390, 0, 78) mm, a = 0."""
    return chain_from_dh(
        "lwr4",
        d=np.array([310.5, 0, 400, 0, 390, 0, 78]) / 1000.0,
        a=np.zeros(7),
        alpha=np.radians([90, -90, -90, 90, 90, -90, 0]),
        limits_deg=LWR_LIMITS_DEG,
        speeds_deg=LWR_SPEEDS_DEG,
    )


def iiwa14() -> Chain:
    """KUKA LBR iiwa 14 R820, standard DH: d = (360, 0, 420, 0, 400, 0, 126) mm, a = 0."""
    return chain_from_dh(
        "iiwa14",
        d=np.array([360, 0, 420, 0, 400, 0, 126]) / 1000.0,
        a=np.zeros(7),
        alpha=np.radians([-90, 90, 90, -90, -90, 90, 0]),
        limits_deg=IIWA14_LIMITS_DEG,
        speeds_deg=IIWA14_SPEEDS_DEG,
    )


CHAINS = {"irb1600": irb1600, "lwr4": lwr4, "iiwa14": iiwa14}


def chain_by_name(name: str) -> Chain:
    """``"irb1600"``, ``"lwr4"`` or ``"iiwa14"`` -> :class:`Chain`."""
    try:
        return CHAINS[name]()
    except KeyError:
        raise ValueError(f"unknown robot model {name!r}; known: {sorted(CHAINS)}") from None
