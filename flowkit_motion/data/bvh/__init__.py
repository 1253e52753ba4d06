"""BVH files: :mod:`~flowkit_motion.data.bvh.parse` reads them (``read_bvh``, ``parse_bvh``),
:mod:`~flowkit_motion.data.bvh.write` writes them (``write_bvh``). What a clip holds is
:class:`flowkit_motion.data.motion.Motion`; the kinematics both use are in
:mod:`flowkit_motion.data.kinematics`."""
