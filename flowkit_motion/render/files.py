"""What the renderer draws: the motions of a sample file or a BVH file, with their skeleton.

Example:
    >>> import tempfile, numpy as np
    >>> from flowkit_motion.data import get_skeleton, save_samples
    >>> path = save_samples(Path(tempfile.mkdtemp()) / "s.npz", np.zeros((2, 8, 21, 3), np.float32),
    ...                     np.array([0, 1]), ["walk", "run"], get_skeleton("bandai-namco-2"), 20.0)
    >>> motions, skeleton, titles, fps = load_for_render(path)
    >>> len(motions), skeleton.num_joints, titles, fps
    (2, 21, ['walk', 'run'], 20.0)
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from flowkit_motion.data import get_skeleton, load_samples, read_bvh, skeleton_names


def load_for_render(file: Path):
    """The motions of a sample ``.npz`` or a ``.bvh`` file, ready for the stick-figure renderer.

    A BVH whose skeleton matches a known one by joint names gets that skeleton (a constant
    placeholder root joint, as in Bandai-Namco's files, is dropped first).

    Args:
        file: a sample file (:func:`flowkit_motion.data.save_samples`) or a BVH file.

    Returns:
        ``(motions, skeleton, titles, fps)``: a list of (T, J, 3) arrays, their
        :class:`~flowkit_motion.data.Skeleton`, one title per motion and the frame rate.
    """
    if file.suffix.lower() == ".bvh":
        m = read_bvh(file)
        pos, names = m.positions, tuple(m.joint_names)
        if len(names) > 1 and m.parents[1] == 0 and np.abs(pos[:, 0]).max() < 1e-9:
            pos, names = pos[:, 1:], names[1:]  # a constant placeholder root (Bandai's joint_Root)
        for known in skeleton_names():
            if get_skeleton(known).joint_names == names:
                return [pos], get_skeleton(known), [file.stem], m.fps
        return [m.positions], m.skeleton(), [file.stem], m.fps
    s = load_samples(file)
    titles = [s.label_name(i) or f"#{i}" for i in range(len(s))]
    return list(s.positions), s.skeleton, titles, s.fps


__all__ = ["load_for_render"]
