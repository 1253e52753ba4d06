"""Sampled motions as a folder of BVH files (``flowkit-motion sample --bvh``, ``export-bvh``)."""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Any, Union

import numpy as np

from flowkit.outputs import write_folder
from flowkit_motion.data import write_bvh


def write_bvh_files(
    samples: Any,
    folder: Union[str, os.PathLike],
    prefix: str = "",
    order: str = "ZXY",
    unlabelled: str = "sample",
    overwrite: bool = False,
    option: str = "BVH folder",
) -> list[Path]:
    """Write every motion of ``samples`` as ``folder/<prefix><index>_<label>.bvh``.

    Args:
        samples: :class:`flowkit_motion.data.MotionSamples`.
        folder: output folder (created).
        prefix: file name prefix.
        order: rotation channel order of the BVH files.
        unlabelled: the name used for a motion without a label.
        overwrite: replace the BVH files of a non-empty ``folder`` (refused otherwise, and
            always when it holds anything but ``.bvh`` files).
        option: how messages name ``folder`` (e.g. ``--bvh``).

    The set is written into a temporary folder beside ``folder`` and renamed into place
    when complete (:func:`flowkit.outputs.write_folder`): an interrupted export leaves the
    previous set (or no folder), never a partial or mixed one.

    The files carry the skeleton's rest offsets (a dataset's BVH OFFSETs) when it has them:
    every file has the source hierarchy, and each motion is made rigid at those lengths.
    Samples that carry rotations (a body decoder's, :class:`~flowkit_motion.data.MotionSamples`
    ``rotations``) are written with those rotations on their own rest offsets, no inverse
    kinematics in between.

    Returns:
        The written paths, in sample order.

    Raises:
        OutputExistsError: ``folder`` is not empty and not ``overwrite``, or holds other files.
    """

    folder = Path(folder)
    # the source skeleton's own OFFSETs (they travel with the run and the sample file), so
    # the files share the source files' hierarchy instead of each motion's mean bone lengths
    rest = samples.skeleton.rest_offsets
    offsets = None if rest is None else np.asarray(rest, dtype=np.float64)
    rotations = getattr(samples, "rotations", None)
    if rotations is not None:
        offsets = np.asarray(samples.rest_offsets, dtype=np.float64)
    names = []
    with write_folder(folder, overwrite, owns=is_bvh_file, option=option, what="BVH files") as tmp:
        for i in range(len(samples.positions)):
            label = re.sub(r"[^A-Za-z0-9_.-]+", "-", samples.label_name(i) or "") or unlabelled
            name = f"{prefix}{i:04d}_{label}.bvh"
            own = None if rotations is None else rotations[i]
            write_bvh(
                tmp / name, samples.positions[i], samples.skeleton, fps=samples.fps, offsets=offsets, order=order,
                rotations=own,
            )  # fmt: skip
            names.append(name)
    return [folder / name for name in names]


def is_bvh_file(path: Path) -> bool:
    """True for a ``.bvh`` file: what a BVH output folder may hold to be overwritten."""
    return path.suffix.lower() == ".bvh" and path.is_file() and not path.is_symlink()


__all__ = ["is_bvh_file", "write_bvh_files"]
