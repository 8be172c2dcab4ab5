"""The Warp kernels of the force core, one module per stage.

- :mod:`.common`: the counters, the argument structs and the small ``@wp.func`` helpers
  every stage shares (voxel and brick indexing, the brick hash table);
- :mod:`.maps`: frame insertion into the sparse brick map and into Map2.5;
- :mod:`.bins`: counting sort of points into a coarse grid and the radius query on it;
- :mod:`.removal`: robot self-removal and the outlier filters of both maps;
- :mod:`.forces`: placing vertices, forward kinematics, the force sum and the per-link
  reduction;
- :mod:`.sdf`: the signed distance of a link's primitives (self-collision pass and
  link-surface distances);
- :mod:`.surface`: the link-surface distance scan over the candidate obstacle voxels.

Conventions: positions are ``wp.vec3`` metres in the base frame unless named ``*_sensor``;
voxel grids are ``origin + index * voxel_size``; ``counts`` is the pipeline's small int32
counter array (indices ``C_*`` in :mod:`.common`). Kernels that walk a list whose length
lives on the device take the list's capacity as launch dimension and return early past the
count, so the same launches work with exact dimensions on the CPU and fixed ones on CUDA
(graph capture). Every kernel has a numpy reference (core/voxel_map.py, core/forces.py,
core/robot_model.py, core/kinematics.py) that the tests compare against.
"""
