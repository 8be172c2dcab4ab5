"""The map worker's warm-up: every kernel and code path of a map, and of a reply on it, run
once before the first real frame or request, so that the first ones cost what the next do.
Helpers of :mod:`kmovel.service.map_worker`."""

from __future__ import annotations

import logging

import numpy as np

from kmovel.core.types import SensorFrame
from kmovel.service.frame_intake import scene_consistent

log = logging.getLogger(__name__)


def warm_frames(settings) -> list[SensorFrame]:
    """One depth frame per configured sensor of its configured size that puts voxels in the
    map: a plane facing the sensor through the map's centre (range limits permitting)."""
    lo = np.asarray(settings.map.origin, dtype=np.float64)
    centre = lo + 0.5 * np.asarray(settings.map.size, dtype=np.float64)
    frames = []
    for c in settings.sensors:
        T = np.asarray(c.sensor_to_base, dtype=np.float64)
        z = float((centre - T[:3, 3]) @ T[:3, 2])  # the centre's depth along the optical axis
        z = min(max(z, c.min_range), c.max_range)
        i = c.intrinsics
        # a quarter of a plane (every kernel gets work, obstacles included, but little of
        # it): 16 x 16-pixel tiles of readings on every other tile row and column
        v, u = np.mgrid[0 : i.height, 0 : i.width]
        tiles = ((v // 16) % 2 == 0) & ((u // 16) % 2 == 0)
        depth = np.where(tiles, np.uint16(round(z * 1000.0)), np.uint16(0)).astype(np.uint16)
        frames.append(SensorFrame(c.id, 0.0, T, depth=depth, intrinsics=(i.fx, i.fy, i.cx, i.cy)))
    return frames


def warm_up(pipeline, settings, chain, beside=None) -> bool:
    """Run the map's whole path once on frames with content (:func:`warm_frames`), as a
    split ingest (twice), and the scene check (on ``beside``'s thread:
    ``beside(fn, *args) -> Future``, as the worker runs it), so that every kernel and code
    path a real map takes has run once, on the threads that run it (the first launch of a
    kernel with work to do records its command; a thread's first large numpy buffers cost
    page faults): the first real map then costs what the following ones do. The pipeline's
    map is not used afterwards: the next ingest rebuilds it from its own frames alone.
    False if it could not run (the pipeline has no split ingest, or it failed)."""
    if not hasattr(pipeline, "insert_frames") or not settings.sensors:
        return False
    q = np.asarray(chain.limits, dtype=np.float64).mean(axis=1)
    frames = warm_frames(settings)
    try:
        if beside is None:
            scene_consistent(pipeline, frames, settings.sensors, q)
        else:
            beside(scene_consistent, pipeline, frames, settings.sensors, q).result()
        # the split ingest launches what a one-shot ingest does, kernel for kernel; the
        # second empties the slots the first filled, as every real map does
        for _ in range(2):
            pipeline.finish_ingest(pipeline.insert_frames(frames), q)
        pipeline.export_obstacles()
    except Exception:  # a warm-up is an optimisation: the real frames decide
        log.exception("map warm-up failed (the first map may be slow)")
        return False
    finally:
        pipeline.reset_filter()
    return True


def warm_reply(pipeline, chain) -> None:
    """The reply pipeline's path once with work to do (call it before any cycle): a map
    just off the robot loaded, the forces summed twice (the first sum on a map and the
    ones after it differ), then an empty map and a reset filter, as at start."""
    if pipeline is None or not hasattr(pipeline, "load_obstacles"):
        return
    q = np.asarray(chain.limits, dtype=np.float64).mean(axis=1)
    try:
        near = pipeline.robot_points(q) + np.array([0.0, 0.0, 0.05])
        pipeline.load_obstacles(near.astype(np.float32))
        pipeline.compute(q, 0.0)
        pipeline.compute(q, 0.0)
        pipeline.load_obstacles(np.zeros((0, 3), np.float32))
        pipeline.compute(q, 0.0)
    except Exception:  # an optimisation: the first real map decides
        log.exception("reply warm-up failed (the first reply may be slow)")
    finally:
        pipeline.reset_filter()
