"""What a user gives long generation: a clip (BVH or sample file) and joint groups of a skeleton.

:func:`read_clip` turns a ``.bvh`` (any frame rate; the dataset's hierarchy, with or without
Bandai-Namco's constant ``joint_Root``) or a ``.npz`` sample file into positions (T, J, 3)
in metres at the model's frame rate. :func:`joint_indices` resolves ``--keep`` words: named
groups derived from the skeleton's tree (so every BVH dataset has them) and joint names or
indices.

Groups (from the tree: the torso is the chain from the root along the largest subtree to
the first joint with three or more children; legs hang off the root, arms and the head off
that joint; left and right by the rest offsets' x sign, else by the joint names):
``legs`` (both leg subtrees and the root, which carries them), ``arms``, ``head``,
``torso``, ``upper`` (everything but the legs), ``left-leg``, ``right-leg``, ``left-arm``,
``right-arm``.

Example:
    >>> from flowkit_motion.data import get_skeleton
    >>> skel = get_skeleton("bandai-namco-2")
    >>> [skel.joint_names[j] for j in joint_indices(skel, "left-leg")]
    ['UpperLeg_L', 'LowerLeg_L', 'Foot_L', 'Toes_L']
    >>> joint_indices(skel, "legs,Head") == sorted(joint_indices(skel, "legs") + [4])
    True
"""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Union

import numpy as np

from flowkit_motion.data import load_samples
from flowkit_motion.data.bvh.parse import parse_bvh, read_bvh
from flowkit_motion.data.kinematics import resample_motion
from flowkit_motion.data.skeletons import Skeleton

JOINT_GROUPS = ("legs", "arms", "head", "torso", "upper", "left-leg", "right-leg", "left-arm", "right-arm")
_LEFT = re.compile(r"(^|[_\W])(l|left)([_\W]|$)|left|_l$", re.IGNORECASE)


def read_clip(path: Union[str, os.PathLike], skeleton: Skeleton, fps: float, arg: str = "clip") -> np.ndarray:
    """A clip as positions (T, J, 3) in metres at ``fps``, checked against ``skeleton``.

    Args:
        path: a ``.bvh`` file (centimetres, as the dataset's) or a ``.npz`` sample file
            (its first motion).
        skeleton: the model's skeleton; the clip must have its joints, in order.
        fps: the model's frame rate (a BVH is resampled in joint space to it).
        arg: the option name used in error messages (e.g. ``--start``).

    Returns:
        float32 positions (T, J, 3), T >= 1.

    Raises:
        ValueError: a missing or unreadable file, another skeleton or frame rate, or an
            empty clip (each naming ``arg`` and the file).
    """
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"{arg}: {p}: no such file")
    if p.suffix.lower() == ".npz":
        try:
            samples = load_samples(p)
        except (ValueError, FileNotFoundError) as exc:
            raise ValueError(f"{arg}: {exc}") from None
        if not samples.skeleton.same_joints(skeleton):
            raise ValueError(f"{arg}: {p} holds skeleton {samples.skeleton.name!r}, not the model's {skeleton.name!r}")
        if abs(float(samples.fps) - fps) > 1e-6:
            raise ValueError(f"{arg}: {p} is at {samples.fps:g} fps, the model at {fps:g}")
        x = np.asarray(samples.positions[0], dtype=np.float32)
    elif p.suffix.lower() == ".bvh":
        try:
            motion = read_bvh(p, scale=0.01)
        except (ValueError, OSError) as exc:
            raise ValueError(f"{arg}: {exc}") from None
        x = _bvh_positions(motion, skeleton, fps, arg, str(p))
    else:
        raise ValueError(f"{arg}: {p} is neither a .bvh nor a .npz sample file")
    if x.shape[0] < 1 or not np.isfinite(x).all():
        raise ValueError(f"{arg}: {p} holds no finite frame")
    return x


def parse_clip(text: str, skeleton: Skeleton, fps: float, arg: str = "clip") -> np.ndarray:
    """A clip given as BVH text (an upload) as positions (T, J, 3) in metres at ``fps``.

    Args:
        text: the BVH file's text (centimetres, as the dataset's).
        skeleton, fps, arg: as for :func:`read_clip`.

    Returns:
        float32 positions (T, J, 3), T >= 1.

    Raises:
        ValueError: malformed BVH (naming ``arg`` and the line), another skeleton, no finite frame.

    Example:
        >>> from flowkit_motion.data import get_skeleton
        >>> parse_clip("HIERARCHY", get_skeleton("bandai-namco-2"), 20.0, "start")  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ValueError: start: ...
    """
    try:
        motion = parse_bvh(text, source=arg, scale=0.01)
    except ValueError as exc:  # the parser names the source (``arg``) and the line
        line = str(exc).splitlines()[0]
        raise ValueError(line if line.startswith(f"{arg}:") else f"{arg}: {line}") from None
    x = _bvh_positions(motion, skeleton, fps, arg, "the clip")
    if x.shape[0] < 1 or not np.isfinite(x).all():
        raise ValueError(f"{arg}: the clip holds no finite frame")
    return x


def _bvh_positions(motion, skeleton: Skeleton, fps: float, arg: str, what: str) -> np.ndarray:
    names = tuple(motion.joint_names)
    drop = len(names) == skeleton.num_joints + 1 and names[1:] == skeleton.joint_names
    if not drop and names != skeleton.joint_names:
        raise ValueError(
            f"{arg}: {what} has {len(names)} joints ({', '.join(names[:4])}, ...), not the model's skeleton "
            f"{skeleton.name!r} ({skeleton.num_joints} joints)"
        )
    x = resample_motion(motion, fps).positions
    return np.asarray(x[:, 1:] if drop else x, dtype=np.float32)


def _subtree(parents: tuple[int, ...], j: int) -> list[int]:
    out = [j]
    for k in range(j + 1, len(parents)):
        if parents[k] in out:
            out.append(k)
    return out


def _is_left(skeleton: Skeleton, chain: list[int]) -> bool:
    if skeleton.rest_offsets is not None:
        x = sum(skeleton.rest_offsets[j][0] for j in chain)
        if abs(x) > 1e-9:
            return x > 0  # Y up, facing +Z: the character's left is +X
    return bool(_LEFT.search(skeleton.joint_names[chain[0]]))


def joint_groups(skeleton: Skeleton) -> dict[str, list[int]]:
    """The named groups of ``skeleton`` (see the module docstring), each a sorted index list."""
    parents = skeleton.parents
    kids = [[k for k, p in enumerate(parents) if p == j] for j in range(len(parents))]
    root = skeleton.root
    size = [len(_subtree(parents, j)) for j in range(len(parents))]
    torso, j = [root], root
    while kids[j]:
        j = max(kids[j], key=lambda k: size[k])
        torso.append(j)
        if len(kids[j]) >= 3:
            break
    chest = torso[-1]
    legs = [_subtree(parents, k) for k in kids[root] if k not in torso]
    branches = sorted((_subtree(parents, k) for k in kids[chest]), key=len)
    arms, head = branches[-2:] if len(branches) >= 3 else [], branches[:-2] if len(branches) >= 3 else branches
    groups = {
        "legs": sorted({root, *[j for leg in legs for j in leg]}),
        "arms": sorted(j for arm in arms for j in arm),
        "head": sorted(j for h in head for j in h),
        "torso": sorted(torso),
    }
    groups["upper"] = sorted(set(range(len(parents))) - set(groups["legs"]))
    for name, parts in (("leg", legs), ("arm", arms)):
        for part in parts:
            groups[f"{'left' if _is_left(skeleton, part) else 'right'}-{name}"] = sorted(part)
    return groups


def joint_indices(skeleton: Skeleton, spec: str, arg: str = "--keep") -> list[int]:
    """Joint indices of a comma-separated list of group names, joint names and indices.

    Raises:
        ValueError: an empty list or group, or an unknown word (the message names it and
            lists the groups).
    """
    groups = joint_groups(skeleton)
    out: set[int] = set()
    words = [w.strip() for w in str(spec).split(",") if w.strip()]
    if not words:
        raise ValueError(f"{arg}: no joint given (groups: {', '.join(JOINT_GROUPS)}; or joint names)")
    for word in words:
        if word in JOINT_GROUPS:
            if not groups.get(word):
                raise ValueError(f"{arg}: group {word!r} is empty on skeleton {skeleton.name!r}")
            out.update(groups[word])
        elif word.isdigit() and int(word) < skeleton.num_joints:
            out.add(int(word))
        elif word in skeleton.joint_names:
            out.add(skeleton.joint_names.index(word))
        else:
            raise ValueError(
                f"{arg}: {word!r} is neither a group ({', '.join(JOINT_GROUPS)}) nor a joint of {skeleton.name!r}"
            )
    return sorted(out)


__all__ = ["JOINT_GROUPS", "joint_groups", "joint_indices", "parse_clip", "read_clip"]
