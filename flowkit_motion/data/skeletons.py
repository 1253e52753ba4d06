"""Skeleton definitions: joint names, parents, kinematic chains (for plotting), rest pose.

Known skeletons: "bandai-namco-2" (21 joints; the constant ``joint_Root`` of the BVH files
is dropped, so ``Hips`` is the root, index 0), "smpl-24" (HumanAct12) and "humanml3d-22"
(the first 22 SMPL joints, as in HumanML3D's ``t2m`` skeleton). Consumers should read J
from ``len(skeleton.joint_names)``, never hard-code it.
"""

from __future__ import annotations

import hashlib
import json
import re
from dataclasses import dataclass
from typing import Any, Dict, List, Optional, Sequence, Tuple, Union

import numpy as np

__all__ = ["Skeleton", "foot_joints", "get_skeleton", "skeleton_names", "skeleton_from_hierarchy", "skeleton_ref"]


@dataclass(frozen=True)
class Skeleton:
    """A named joint hierarchy.

    Attributes:
        name: registry name ("bandai-namco-2", ...).
        joint_names: J names; parents: J parent indices (-1 root; parents come first).
        chains: lists of joint indices drawn as polylines (for stick figures).
        rest_offsets: optional (J, 3) rest-pose offsets in metres (BVH export directions).
        facing: (right_hip, left_hip, right_shoulder, left_shoulder) indices for the facing
            direction (forward = up x (right - left), Y up).
        root: index of the root joint (the one whose first-frame position is subtracted).
    """

    name: str
    joint_names: Tuple[str, ...]
    parents: Tuple[int, ...]
    chains: Tuple[Tuple[int, ...], ...]
    rest_offsets: Optional[Tuple[Tuple[float, float, float], ...]] = None
    facing: Tuple[int, int, int, int] = (0, 0, 0, 0)
    root: int = 0

    @property
    def num_joints(self) -> int:
        return len(self.joint_names)

    def index(self, joint: str) -> int:
        """Index of a joint by name (ValueError naming it when unknown)."""
        try:
            return self.joint_names.index(joint)
        except ValueError:
            raise ValueError(f"joint: {joint!r} is not in skeleton {self.name!r}") from None

    def same_joints(self, other: "Skeleton") -> bool:
        """Whether ``other`` has the same joints (names, in order) and parents: positions of
        one can be read as positions of the other, whatever the names, chains or rest offsets.

        Example:
            >>> get_skeleton("smpl-24").same_joints(get_skeleton("humanml3d-22"))
            False
        """
        return self.joint_names == other.joint_names and self.parents == other.parents

    def bones(self) -> List[Tuple[int, int]]:
        """(parent, child) pairs."""
        return [(p, j) for j, p in enumerate(self.parents) if p >= 0]

    def to_dict(self) -> Dict[str, Any]:
        """Plain JSON-able description; :func:`get_skeleton` rebuilds the skeleton from it.

        Example:
            >>> s = get_skeleton("smpl-24")
            >>> get_skeleton(s.to_dict()) == s
            True
        """
        return dict(
            name=self.name,
            joint_names=list(self.joint_names),
            parents=list(self.parents),
            chains=[list(c) for c in self.chains],
            rest_offsets=None if self.rest_offsets is None else [list(o) for o in self.rest_offsets],
            facing=list(self.facing),
            root=self.root,
        )


def _from_dict(d: Dict[str, Any]) -> Skeleton:
    try:
        names = tuple(str(n) for n in d["joint_names"])
        parents = tuple(int(p) for p in d["parents"])
        off = d.get("rest_offsets")
        skel = Skeleton(
            name=str(d["name"]),
            joint_names=names,
            parents=parents,
            chains=tuple(tuple(int(i) for i in c) for c in d.get("chains", ())),
            rest_offsets=None if off is None else tuple(tuple(float(v) for v in o) for o in off),
            facing=tuple(int(i) for i in d.get("facing", (0, 0, 0, 0))),
            root=int(d.get("root", 0)),
        )
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"skeleton: not a skeleton description ({type(exc).__name__}: {exc})") from None
    J = len(names)
    if len(parents) != J or any(not (-1 <= p < j) for j, p in enumerate(parents)):
        raise ValueError(f"skeleton: {skel.name!r} needs one parent per joint, each earlier in the list or -1")
    if skel.rest_offsets is not None and len(skel.rest_offsets) != J:
        raise ValueError(f"skeleton: {skel.name!r} has {len(skel.rest_offsets)} rest offsets for {J} joints")
    if any(not (0 <= i < J) for c in skel.chains for i in c) or any(not (0 <= i < J) for i in skel.facing):
        raise ValueError(f"skeleton: {skel.name!r} has a chain or facing index outside 0..{J - 1}")
    return skel


def _chains_of(parents: Sequence[int]) -> Tuple[Tuple[int, ...], ...]:
    """Polylines covering every bone: a chain starts at a root or a branching joint and
    follows single children to a leaf or the next branch."""
    kids: List[List[int]] = [[] for _ in parents]
    for j, p in enumerate(parents):
        if p >= 0:
            kids[p].append(j)
    chains = []
    for j, p in enumerate(parents):
        if p < 0 or len(kids[p]) > 1:
            chain = [j] if p < 0 else [p, j]
            while len(kids[chain[-1]]) == 1:
                chain.append(kids[chain[-1]][0])
            if len(chain) > 1:
                chains.append(tuple(chain))
    return tuple(chains)


_SIDE = {
    "L": re.compile(r"(^|[^a-z])(l|left)([^a-z]|$)|^left|left$|^l(?=[A-Z])"),
    "R": re.compile(r"(^|[^a-z])(r|right)([^a-z]|$)|^right|right$|^r(?=[A-Z])"),
}
_HIP_PARTS = ("upleg", "upperleg", "thigh", "hip")
_ARM_PARTS = ("upperarm", "arm", "shoulder", "collar", "clavicle")


def _side_joint(names: Sequence[str], side: str, parts: Sequence[str]) -> int:
    for part in parts:
        for i, n in enumerate(names):
            low = n.lower()
            spaced = re.sub(r"(?<=[a-z])(?=[A-Z])", "_", n).lower()  # LeftUpLeg -> left_up_leg
            if (
                part in low
                and "fore" not in low
                and "lower" not in low
                and (_SIDE[side].search(spaced) or _SIDE[side].search(n))
            ):
                return i
    return -1


def skeleton_from_hierarchy(
    joint_names: Sequence[str],
    parents: Sequence[int],
    offsets: Optional[Sequence[Sequence[float]]] = None,
    name: str = "",
) -> Skeleton:
    """A :class:`Skeleton` for any joint hierarchy (e.g. the first file of a BVH folder).

    Chains are derived from the tree; the facing joints are guessed from left/right hip
    and upper-arm names (``LeftUpLeg``, ``UpperLeg_L``, ``left_hip``, ...); when they cannot
    be found, ``facing`` is (0, 0, 0, 0) and facing canonicalisation leaves clips as they are.

    Args:
        joint_names: J names; parents: J parent indices (-1 root, parents first);
        offsets: optional (J, 3) rest offsets in metres; name: skeleton name (default: a
            hash of names and parents, so equal hierarchies get equal names).
    Returns:
        the Skeleton.

    Example:
        >>> s = skeleton_from_hierarchy(["Hips", "LeftUpLeg", "RightUpLeg", "Spine", "LeftArm", "RightArm"],
        ...                             [-1, 0, 0, 0, 3, 3])
        >>> s.facing, s.chains
        ((2, 1, 5, 4), ((0, 1), (0, 2), (0, 3), (3, 4), (3, 5)))
    """
    names = tuple(str(n) for n in joint_names)
    par = tuple(int(p) for p in parents)
    if not name:
        h = hashlib.sha256(json.dumps([names, par]).encode()).hexdigest()[:8]
        name = f"bvh-{len(names)}j-{h}"
    idx = [_side_joint(names, s, parts) for parts in (_HIP_PARTS, _ARM_PARTS) for s in ("R", "L")]
    facing = tuple(idx) if min(idx) >= 0 and len(set(idx)) == 4 else (0, 0, 0, 0)
    off = None if offsets is None else [list(map(float, o)) for o in offsets]
    return _from_dict(
        dict(name=name, joint_names=names, parents=par, chains=_chains_of(par), rest_offsets=off, facing=facing, root=0)
    )


def skeleton_ref(skeleton: Skeleton) -> Union[str, Dict[str, Any]]:
    """How a run or sample file refers to a skeleton: its name when registered (and
    unchanged), else its full :meth:`Skeleton.to_dict` description.

    Example:
        >>> skeleton_ref(get_skeleton("bandai-namco-2"))
        'bandai-namco-2'
    """
    known = _SKELETONS.get(skeleton.name)
    return skeleton.name if known == skeleton else skeleton.to_dict()


def _chains_from(names: Sequence[str], chains: Sequence[Sequence[str]]) -> Tuple[Tuple[int, ...], ...]:
    idx = {n: i for i, n in enumerate(names)}
    return tuple(tuple(idx[n] for n in c) for c in chains)


_BANDAI = (
    ("Hips", -1, (0.0, 0.0, 0.0)),
    ("Spine", "Hips", (0.157357, 0, 0)),
    ("Chest", "Spine", (0.0898455, -0.00406207, 0)),
    ("Neck", "Chest", (0.163773, 0, 0)),
    ("Head", "Neck", (0.0645672, 0, 0)),
    ("Shoulder_L", "Chest", (0.129942, -0.00242716, 0.0498039)),
    ("UpperArm_L", "Shoulder_L", (0.0534809, 0, 0)),
    ("LowerArm_L", "UpperArm_L", (0.243286, 1.87007e-07, 0)),
    ("Hand_L", "LowerArm_L", (0.222916, 0, 0)),
    ("Shoulder_R", "Chest", (0.129945, -0.00242716, -0.0498039)),
    ("UpperArm_R", "Shoulder_R", (-0.0534813, 0, 0)),
    ("LowerArm_R", "UpperArm_R", (-0.243289, 3.22201e-06, 0)),
    ("Hand_R", "LowerArm_R", (-0.222915, -1.08084e-06, 0)),
    ("UpperLeg_L", "Hips", (-0.0219248, -0.0646944, 0)),
    ("LowerLeg_L", "UpperLeg_L", (0.390811, 0, -1.23785e-07)),
    ("Foot_L", "LowerLeg_L", (0.409854, 0, -1.26872e-07)),
    ("Toes_L", "Foot_L", (0.117543, 0, 0)),
    ("UpperLeg_R", "Hips", (-0.0219251, 0.0646944, 0)),
    ("LowerLeg_R", "UpperLeg_R", (-0.390811, -2.28153e-05, -0.000401928)),
    ("Foot_R", "LowerLeg_R", (-0.409854, 0, 0)),
    ("Toes_R", "Foot_R", (-0.117543, 0, 0)),
)

_SMPL = (
    "pelvis",
    "left_hip",
    "right_hip",
    "spine1",
    "left_knee",
    "right_knee",
    "spine2",
    "left_ankle",
    "right_ankle",
    "spine3",
    "left_foot",
    "right_foot",
    "neck",
    "left_collar",
    "right_collar",
    "head",
    "left_shoulder",
    "right_shoulder",
    "left_elbow",
    "right_elbow",
    "left_wrist",
    "right_wrist",
    "left_hand",
    "right_hand",
)
_SMPL_PARENTS = (-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 20, 21)
# HumanML3D's t2m_kinematic_chain (right leg, left leg, spine, right arm, left arm)
_T2M_CHAINS = ((0, 2, 5, 8, 11), (0, 1, 4, 7, 10), (0, 3, 6, 9, 12, 15), (9, 14, 17, 19, 21), (9, 13, 16, 18, 20))


def _build() -> Dict[str, Skeleton]:
    names = tuple(n for n, _, _ in _BANDAI)
    idx = {n: i for i, n in enumerate(names)}
    bandai = Skeleton(
        name="bandai-namco-2",
        joint_names=names,
        parents=tuple(-1 if p == -1 else idx[p] for _, p, _ in _BANDAI),
        chains=_chains_from(
            names,
            [
                ["Hips", "Spine", "Chest", "Neck", "Head"],
                ["Chest", "Shoulder_L", "UpperArm_L", "LowerArm_L", "Hand_L"],
                ["Chest", "Shoulder_R", "UpperArm_R", "LowerArm_R", "Hand_R"],
                ["Hips", "UpperLeg_L", "LowerLeg_L", "Foot_L", "Toes_L"],
                ["Hips", "UpperLeg_R", "LowerLeg_R", "Foot_R", "Toes_R"],
            ],
        ),
        rest_offsets=tuple(o for _, _, o in _BANDAI),
        facing=(idx["UpperLeg_R"], idx["UpperLeg_L"], idx["UpperArm_R"], idx["UpperArm_L"]),
    )
    smpl = Skeleton(
        name="smpl-24",
        joint_names=_SMPL,
        parents=_SMPL_PARENTS,
        chains=_T2M_CHAINS[:3] + ((9, 14, 17, 19, 21, 23), (9, 13, 16, 18, 20, 22)),
        facing=(2, 1, 17, 16),
    )
    t2m = Skeleton(
        name="humanml3d-22",
        joint_names=_SMPL[:22],
        parents=_SMPL_PARENTS[:22],
        chains=_T2M_CHAINS,
        facing=(2, 1, 17, 16),
    )
    return {s.name: s for s in (bandai, smpl, t2m)}


_SKELETONS = _build()


def skeleton_names() -> List[str]:
    """Names accepted by :func:`get_skeleton`."""
    return sorted(_SKELETONS)


def get_skeleton(name: Union[str, Dict[str, Any], Skeleton]) -> Skeleton:
    """A known skeleton by name, or one rebuilt from its :meth:`Skeleton.to_dict`
    description (a dict or its JSON text), as runs and sample files of custom skeletons
    store it.

    Example:
        >>> get_skeleton("bandai-namco-2").num_joints
        21
    """
    if isinstance(name, Skeleton):
        return name
    if isinstance(name, dict):
        return _from_dict(name)
    if isinstance(name, str) and name.lstrip().startswith("{"):
        try:
            return _from_dict(json.loads(name))
        except json.JSONDecodeError as exc:
            raise ValueError(f"skeleton: unreadable description ({exc})") from None
    try:
        return _SKELETONS[name]
    except KeyError:
        raise ValueError(f"skeleton: unknown name {name!r}; known: {', '.join(skeleton_names())}") from None


_FOOT_WORDS = ("toe", "foot", "ankle")  # tried in turn: the lowest joints of a leg come first
FOOT_END_SPAN = 0.05  # m: rest-pose end joints this close to the lowest one are feet


def foot_joints(skeleton: Skeleton, feet: Optional[Sequence[str]] = None) -> tuple[int, ...]:
    """Indices of the joints that touch the floor.

    By name unless ``feet`` names them: the joints whose name holds "toe", else "foot",
    else "ankle" (case-insensitive), keeping only the last such joint of each chain (a
    ``LeftToe_End`` below a ``LeftToeBase``). Bandai-Namco: Toes_L, Toes_R; SMPL:
    left_foot, right_foot. A skeleton with none of these names: the end joints of its rest
    pose within 5 cm of the lowest one (Y up).

    Args:
        skeleton: the motions' skeleton.
        feet: joint names to use instead (``--feet``).
    Returns:
        joint indices.
    Raises:
        ValueError: an unknown name in ``feet``, or none found by name nor by rest pose.

    Example:
        >>> [get_skeleton("bandai-namco-2").joint_names[j] for j in foot_joints(get_skeleton("bandai-namco-2"))]
        ['Toes_L', 'Toes_R']
    """
    if feet is not None:
        names = [str(f) for f in feet]
        if not names:
            raise ValueError("feet: expected at least one joint name")
        try:
            return tuple(skeleton.index(n) for n in names)
        except ValueError as exc:
            raise ValueError(f"feet: {exc}") from None
    for word in _FOOT_WORDS:
        found = [j for j, n in enumerate(skeleton.joint_names) if word in n.lower()]
        # drop a joint when one of its descendants was found too
        keep = [j for j in found if not any(_descends(k, j, skeleton.parents) for k in found if k != j)]
        if keep:
            return tuple(keep)
    lowest = _lowest_ends(skeleton)
    if lowest:
        return lowest
    raise ValueError(
        f"feet: no toe, foot or ankle joint by name and no rest pose in skeleton {skeleton.name!r}; name the "
        "joints that touch the floor (feet=[...] or --feet)"
    )


def _lowest_ends(skeleton: Skeleton) -> tuple[int, ...]:
    """End joints (no child) of the rest pose within FOOT_END_SPAN of the lowest one."""
    if skeleton.rest_offsets is None:
        return ()
    offsets = np.asarray(skeleton.rest_offsets, dtype=np.float64)
    height = np.zeros(len(offsets))
    for j in range(len(offsets)):
        k = j
        while k >= 0:  # a joint's rest position: the sum of the offsets up to the root
            height[j] += offsets[k, 1]
            k = skeleton.parents[k]
    ends = [j for j in range(len(offsets)) if j not in skeleton.parents]
    low = min(height[j] for j in ends)
    return tuple(j for j in ends if height[j] < low + FOOT_END_SPAN)


def _descends(j: int, ancestor: int, parents: Sequence[int]) -> bool:
    while j >= 0:
        j = parents[j]
        if j == ancestor:
            return True
    return False
