"""Motion data: BVH in and out, skeletons, datasets, sample files.

Public API (see docs/motion-data.md):
    load_dataset(name, split, root=None, **options) -> MotionClips
        (names: bandai-namco-2, bandai-namco-1, bvh-folder, humanact12, humanml3d)
    get_skeleton(name or description) -> Skeleton; skeleton_from_hierarchy(names, parents, offsets)
    read_bvh(path) -> Motion; write_bvh(path, positions, skeleton, fps)
    save_samples(path, positions, labels, label_names, skeleton, fps); load_samples(path)
    cache_dir()
"""

from flowkit_motion.data.bvh.parse import parse_bvh, read_bvh
from flowkit_motion.data.bvh.write import write_bvh
from flowkit_motion.data.cache import cache_dir
from flowkit_motion.data.clips import MotionClips, canonicalize_facing, resample_linear
from flowkit_motion.data.datasets import dataset_names, load_dataset, register_dataset
from flowkit_motion.data.kinematics import positions_to_rotations
from flowkit_motion.data.motion import Motion
from flowkit_motion.data.samples import MotionSamples, load_samples, save_samples
from flowkit_motion.data.skeletons import Skeleton, get_skeleton, skeleton_from_hierarchy, skeleton_names

__all__ = [
    "Motion",
    "read_bvh",
    "parse_bvh",
    "write_bvh",
    "positions_to_rotations",
    "cache_dir",
    "MotionClips",
    "canonicalize_facing",
    "resample_linear",
    "load_dataset",
    "dataset_names",
    "register_dataset",
    "MotionSamples",
    "load_samples",
    "save_samples",
    "Skeleton",
    "get_skeleton",
    "skeleton_names",
    "skeleton_from_hierarchy",
]
