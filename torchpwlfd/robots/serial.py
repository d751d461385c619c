"""Forward kinematics and geometric Jacobian of one serial chain of a URDF, joint by joint, float64.

The chain's static transforms are composed here in float64 from the parsed URDF text
(:mod:`torchpwlfd.robots.urdf_tree`), not read from pytorch-kinematics, which stores origins in
float32; so FK equals a float64 evaluation of the URDF to rounding.
"""

from __future__ import annotations

import math

import torch

from torchpwlfd.robots.urdf_tree import MOVABLE, URDFJoint, URDFTree, rpy_matrix

__all__ = ["SerialKinematics", "origin_matrix", "fixed_transform", "held_value", "link_attachments"]


def _skew(v: torch.Tensor) -> torch.Tensor:
    """`(..., 3)` -> `(..., 3, 3)` cross-product matrices: ``skew(a) b = a x b``."""
    zero = torch.zeros_like(v[..., 0])
    x, y, z = v.unbind(-1)
    return torch.stack(
        [torch.stack([zero, -z, y], -1), torch.stack([z, zero, -x], -1), torch.stack([-y, x, zero], -1)], -2
    )


def origin_matrix(joint: URDFJoint) -> torch.Tensor:
    """`(4, 4)` float64 CPU: the joint's ``<origin>``, ``[R(rpy) | xyz]``."""
    m = torch.eye(4, dtype=torch.float64, device="cpu")
    m[:3, :3] = torch.tensor(rpy_matrix(joint.rpy), dtype=torch.float64, device="cpu")
    m[:3, 3] = torch.tensor(joint.xyz, dtype=torch.float64, device="cpu")
    return m


def fixed_transform(joints: list[URDFJoint]) -> torch.Tensor:
    """`(4, 4)` float64 CPU: the product of the joints' origins (their motions at zero)."""
    m = torch.eye(4, dtype=torch.float64, device="cpu")
    for joint in joints:
        m = m @ origin_matrix(joint)
    return m


def held_value(joint: URDFJoint) -> float:
    """Where a joint outside the arm's chain is held: 0, or its nearest limit (as
    :func:`~torchpwlfd.sim.check_in_pybullet` holds it; a mimic joint there is held too)."""
    return min(max(0.0, joint.lower), joint.upper)


def joint_matrix(joint: URDFJoint, value: float) -> torch.Tensor:
    """`(4, 4)` float64 CPU: the joint's transform ``[R(rpy) | xyz] M(axis, value)`` (the module
    :mod:`~torchpwlfd.robots.urdf_tree`'s convention; fixed, floating and planar joints: the origin)."""
    m = origin_matrix(joint)
    if joint.type not in MOVABLE or value == 0.0:
        return m
    axis = torch.tensor(joint.axis, dtype=torch.float64, device="cpu")
    motion = torch.eye(4, dtype=torch.float64, device="cpu")
    if joint.type == "prismatic":
        motion[:3, 3] = axis * value
    else:
        k = _skew(axis)
        motion[:3, :3] += math.sin(value) * k + (1.0 - math.cos(value)) * (k @ k)
    return m @ motion


def _held_transform(joints: list[URDFJoint]) -> torch.Tensor:
    """`(4, 4)` float64 CPU: the product of the joints' transforms, each held (:func:`held_value`)."""
    m = torch.eye(4, dtype=torch.float64, device="cpu")
    for joint in joints:
        m = m @ joint_matrix(joint, held_value(joint))
    return m


def link_attachments(tree: URDFTree, base_link: str, chain_joint_names: list[str],
                     links: list[str]) -> tuple[list[int], torch.Tensor]:
    """Where each link of the URDF is rigidly attached while the joints outside the chain are held.

    Frame 0 is ``base_link``, frame ``i + 1`` the child frame of chain joint ``i`` (the frames of
    :meth:`SerialKinematics.joint_frames`). A link below a chain joint is attached to the deepest
    one above it, through the joints between them (none of the chain's); any other link (the base,
    the torso, another arm) does not move with the chain and is attached to the base.

    Returns:
        ``attach`` `(E,)` (``0`` or ``i + 1``) and each link's pose in its frame `(E, 4, 4)`, float64 CPU,
        composed from the URDF's float64 origins.
    """
    child_of = {tree.joint(name).child: index + 1 for index, name in enumerate(chain_joint_names)}
    root_base = None
    attach, local = [], []
    for link in links:
        path = tree.path_to_root(link)
        frame = next((link_above for link_above in path if link_above in child_of), None)
        if frame is not None:
            attach.append(child_of[frame])
            local.append(_held_transform(tree.joints_between(frame, link)))
            continue
        if root_base is None:
            root_base = _held_transform(tree.joints_between(tree.root, base_link))
        root_link = _held_transform(tree.joints_between(tree.root, link))
        rotation = root_base[:3, :3].transpose(0, 1)  # rigid inverse: exact transpose, no solve
        base_link_pose = torch.eye(4, dtype=torch.float64, device="cpu")
        base_link_pose[:3, :3] = rotation @ root_link[:3, :3]
        base_link_pose[:3, 3] = rotation @ (root_link[:3, 3] - root_base[:3, 3])
        attach.append(0)
        local.append(base_link_pose)
    return attach, torch.stack(local) if local else torch.zeros(0, 4, 4, dtype=torch.float64, device="cpu")


class SerialKinematics:
    """FK and geometric Jacobian of the chain ``base_link`` -> ``end_link`` of a URDF tree.

    Each movable joint ``i`` of the chain is the static transform ``(S_i, s_i)`` from the previous
    movable joint's child frame (fixed joints folded in, float64) followed by its motion:

        R_i = R_{i-1} S_i Rot(a_i, q_i),   p_i = p_{i-1} + R_{i-1} (s_i + S_i a_i d_i)

    with ``Rot(a, q) = I + sin q [a]x + (1 - cos q) [a]x^2`` (revolute; identity for prismatic) and
    ``d_i = q_i`` for a prismatic joint (0 else), then the fixed transform to the end frame.
    Jacobian columns: ``(a_w x (p_e - p_i), a_w)`` for a revolute joint, ``(a_w, 0)`` for a
    prismatic one, ``a_w = R_i a_i``. Hand-written rather than pytorch-kinematics'
    ``forward_kinematics_tensor`` / ``jacobian_tensor``, which compose every frame, fixed ones
    included, and dominate a control tick's time.

    Mimic joints of the chain follow their master: the chain's joint values are
    ``q_chain = A q + b`` (``A (Jc, J)``: 1 for an independent joint, the multiplier for a mimic
    joint in its master's column; ``b`` the offsets), and the arm's Jacobian is ``J_chain A`` (the
    mimic joint's column added to its master's, times the multiplier).

    Args:
        tree: the parsed URDF.
        base_link, end_link: the chain's ends (``base_link`` an ancestor of ``end_link``).
        dtype, device: of the tensors (composed in float64, then converted).

    Attributes:
        joint_names: `(J,)` the independent joints (the arm's), base to end.
        chain_joint_names: `(Jc,)` every movable joint of the chain, mimic ones included.
        axis: `(Jc, 3)` unit joint axes, each in its joint's frame.

    Raises:
        ValueError: a floating or planar joint in the chain; a mimic joint of the chain whose master
            is not in the chain (both named).
    """

    def __init__(self, tree: URDFTree, base_link: str, end_link: str, dtype: torch.dtype = torch.float64,
                 device: torch.device | str = "cpu"):
        chain = tree.joints_between(base_link, end_link)
        for joint in chain:
            if joint.type not in MOVABLE + ("fixed",):
                raise ValueError(
                    f"joint {joint.name!r} between {base_link!r} and {end_link!r} is {joint.type}; an arm's chain "
                    "has revolute, continuous, prismatic and fixed joints only: choose a base_link below it"
                )
        movable = [joint for joint in chain if joint.type in MOVABLE]
        self.chain_joint_names = [joint.name for joint in movable]
        self._mimic_map(tree, movable, base_link, end_link)
        static, end = [], torch.eye(4, dtype=torch.float64, device="cpu")
        for joint in chain:
            end = end @ origin_matrix(joint)
            if joint.type in MOVABLE:
                static.append(end)
                end = torch.eye(4, dtype=torch.float64, device="cpu")
        kw = dict(dtype=dtype, device=device)
        static = torch.stack(static) if static else torch.zeros(0, 4, 4, dtype=torch.float64, device="cpu")
        axis = torch.tensor([joint.axis for joint in movable], dtype=torch.float64, device="cpu").reshape(-1, 3)
        self.prismatic = torch.tensor([joint.type == "prismatic" for joint in movable], dtype=torch.bool, device=device)
        self.revolute_factor = (~self.prismatic).to(dtype)
        self.static_rotation, self.static_translation = static[:, :3, :3].to(**kw), static[:, :3, 3].to(**kw)
        self.static_axis = (static[:, :3, :3] @ axis.unsqueeze(-1)).squeeze(-1).to(**kw)  # S_i a_i, (Jc, 3)
        self.axis = axis.to(**kw)
        cross = _skew(axis)
        self.cross, self.cross2 = cross.to(**kw), (cross @ cross).to(**kw)
        self.end_rotation, self.end_translation = end[:3, :3].to(**kw), end[:3, 3].to(**kw)
        self.selection, self.mimic_offset = self.selection.to(**kw), self.mimic_offset.to(**kw)

    def _mimic_map(self, tree: URDFTree, movable: list[URDFJoint], base_link: str, end_link: str) -> None:
        """``joint_names``, ``selection`` `A (Jc, J)`, ``mimic_offset`` `b (Jc,)` and ``mimics``
        ``{mimic joint: (master, multiplier, offset)}``."""
        self.joint_names = [joint.name for joint in movable if joint.mimic is None]
        self.mimics = {}
        selection = torch.zeros(len(movable), len(self.joint_names), dtype=torch.float64, device="cpu")
        offset = torch.zeros(len(movable), dtype=torch.float64, device="cpu")
        for row, joint in enumerate(movable):
            if joint.mimic is None:
                selection[row, self.joint_names.index(joint.name)] = 1.0
                continue
            master, multiplier, shift = tree.resolve_mimic(joint)
            if master not in self.joint_names:
                raise ValueError(
                    f"joint {joint.name!r} of the chain {base_link!r} -> {end_link!r} mimics {master!r}, which is "
                    "not in the chain, so the chain's pose depends on a joint the arm does not drive: choose an "
                    "end_link before the mimic joint or a base_link above its master"
                )
            selection[row, self.joint_names.index(master)] = multiplier
            offset[row] = shift
            self.mimics[joint.name] = (master, multiplier, shift)
        self.selection, self.mimic_offset = selection, offset

    def chain_positions(self, q: torch.Tensor) -> torch.Tensor:
        """``q (N, J)`` (the arm's joints) -> ``(N, Jc)`` every chain joint, mimic joints following their masters."""
        if not self.mimics:
            return q
        return q @ self.selection.transpose(0, 1) + self.mimic_offset

    def _chained(self, q: torch.Tensor) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
        """``q (N, Jc)`` -> the joint frames ``R_i`` `(N, 3, 3)` and ``p_i`` `(N, 3)`, one per chain joint."""
        angle = (q * self.revolute_factor).unsqueeze(-1).unsqueeze(-1)
        motion = self.cross * torch.sin(angle) + self.cross2 * (1 - torch.cos(angle))
        local_rotation = self.static_rotation + self.static_rotation @ motion  # S_i Rot(a_i, q_i), (N, Jc, 3, 3)
        local_translation = self.static_translation + self.static_axis * (q * (1 - self.revolute_factor)).unsqueeze(-1)
        rotations, positions = [local_rotation[:, 0]], [local_translation[:, 0]]
        for i in range(1, q.shape[-1]):
            previous = rotations[-1]
            positions.append(positions[-1] + (previous @ local_translation[:, i].unsqueeze(-1)).squeeze(-1))
            rotations.append(previous @ local_rotation[:, i])
        return rotations, positions

    def joint_frames(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``q (N, J)`` -> every chain joint's child frame in the chain's base frame: rotations
        `(N, Jc, 3, 3)` and origins `(N, Jc, 3)` (a link rigidly attached to one is one fixed
        transform away, which is how every link of the arm is placed without the FK of every frame)."""
        rotations, positions = self._chained(self.chain_positions(q))
        return torch.stack(rotations, 1), torch.stack(positions, 1)

    def __call__(self, q: torch.Tensor, with_jacobian: bool = True):
        """``q (N, J)`` -> end-frame rotation `(N, 3, 3)`, position `(N, 3)` in the chain's base frame
        and, ``with_jacobian``, the Jacobian `(N, 6, J)` of the end frame's origin (else None)."""
        rotations, positions = self._chained(self.chain_positions(q))
        R_last, p_last = rotations[-1], positions[-1]
        R = R_last @ self.end_rotation
        p = p_last + (R_last @ self.end_translation.unsqueeze(-1)).squeeze(-1)
        if not with_jacobian:
            return R, p, None
        axes = (torch.stack(rotations, 1) @ self.axis.unsqueeze(-1)).squeeze(-1)  # (N, Jc, 3) world axes
        lever = p.unsqueeze(1) - torch.stack(positions, 1)
        linear = torch.where(self.prismatic.unsqueeze(-1), axes, torch.linalg.cross(axes, lever))
        angular = axes * self.revolute_factor.unsqueeze(-1)
        jacobian = torch.cat([linear, angular], -1).transpose(-1, -2)
        if self.mimics:
            jacobian = jacobian @ self.selection
        return R, p, jacobian
