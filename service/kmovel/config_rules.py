"""Rules that tie several settings fields together (the config model calls them).

Each rule names the field a deployer has to change: :class:`CrossFieldError` carries its
location, which the HTTP layer reports as the 422's ``loc``.
"""

from __future__ import annotations

import itertools

import numpy as np

#: Self-removal must cover this many sigmas of depth noise at the map's far edge. The far
#: edge is the worst case (the robot's surfaces are nearer the camera and covered by more
#: sigmas: Kinect at 2.5 m, 30 mm is 3.4 sigma); what survives is dropped by the outlier
#: filter and can never STOP the robot, as the padding is at least the stop distance.
PADDING_NOISE_SIGMAS = 1.0

#: Up to this many occupied neighbours a voxel can collect from its own row of samples (one
#: each side), so the outlier filter keeps a surface sampled in rows however far apart the
#: rows are. Above it a voxel needs samples from neighbouring rows: a camera whose pixels
#: land more than one voxel apart deletes real surfaces, and the service would then reply OK
#: beside an obstacle it has filtered out of its map.
ROW_NEIGHBOURS = 2


class CrossFieldError(ValueError):
    """A value that contradicts another field; ``loc`` is the field to change."""

    def __init__(self, loc: tuple, message: str):
        super().__init__(f"{'.'.join(str(p) for p in loc)}: {message}")
        self.loc = tuple(loc)


def far_edge_distance(sensor, map_cfg) -> float:
    """Distance (m) from the sensor to the farthest corner of the map, capped at its range."""
    origin = np.asarray(sensor.sensor_to_base, dtype=np.float64)[:3, 3]
    lo = np.asarray(map_cfg.origin, dtype=np.float64)
    hi = lo + np.asarray(map_cfg.size, dtype=np.float64)
    corners = np.array(list(itertools.product(*zip(lo, hi, strict=True))))
    far = float(np.linalg.norm(corners - origin, axis=1).max())
    return min(far, float(sensor.max_range))


def pixel_spacing(sensor, distance: float) -> float:
    """Distance (m) between neighbouring pixels' points on a surface facing the sensor."""
    return distance / min(sensor.intrinsics.fx, sensor.intrinsics.fy)


def check_cross_fields(settings) -> None:
    """Raise :class:`CrossFieldError` on the first rule ``settings`` breaks."""
    pad = settings.robot.padding
    stop = settings.safety.stop_distance
    if pad < stop:
        # Points of the robot's own surface that survive removal sit just beyond the
        # padding: below the stop distance they would STOP the robot with nothing near.
        raise CrossFieldError(
            ("robot", "padding"), f"padding {pad} m must be at least safety.stop_distance {stop} m"
        )
    if stop >= settings.forces.r_max:
        raise CrossFieldError(
            ("safety", "stop_distance"),
            f"stop_distance {stop} m must be below forces.r_max {settings.forces.r_max} m",
        )
    for i, s in enumerate(settings.sensors):
        d = far_edge_distance(s, settings.map)
        need = PADDING_NOISE_SIGMAS * s.noise_coefficient * d * d
        if pad < need:
            raise CrossFieldError(
                ("robot", "padding"),
                f"padding {pad} m is below {PADDING_NOISE_SIGMAS:g} sigma of sensor {s.id}'s "
                f"depth noise at the map's far edge ({d:.2f} m away): at least {need:.4f} m",
            )
        _check_outlier_filter(i, s, settings.map, d)
        region = s.scene_check.reference_region
        if region is not None and (
            region.u1 > s.intrinsics.width or region.v1 > s.intrinsics.height
        ):
            raise CrossFieldError(
                ("sensors", i, "scene_check", "reference_region"),
                "reference_region lies outside the sensor's image",
            )


def _check_outlier_filter(i: int, sensor, map_cfg, far: float) -> None:
    """A neighbour count above a row's needs the sensor's points within a voxel of each other
    wherever the map reaches (its far edge is where they lie farthest apart)."""
    need = map_cfg.min_neighbours
    spacing = pixel_spacing(sensor, far)
    if need > ROW_NEIGHBOURS and spacing > map_cfg.voxel_size:
        raise CrossFieldError(
            ("map", "min_neighbours"),
            f"min_neighbours {need} filters out real surfaces seen by sensor {sensor.id}: its "
            f"pixels land {spacing * 1e3:.1f} mm apart at the map's far edge ({far:.2f} m away), "
            f"more than a voxel ({map_cfg.voxel_size * 1e3:g} mm); use at most "
            f"{ROW_NEIGHBOURS}, or a finer camera, larger voxels or a smaller map",
        )
