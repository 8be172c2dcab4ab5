"""Fixtures of the core tests."""

from __future__ import annotations

import numpy as np
import pytest
from kmovel.core import forces as F
from kmovel.core.robot_model import place_vertices


def pipeline_reference(p, q, obstacles) -> dict:
    """The numpy reference cycle (kmovel.core.forces.reference_cycle) for pipeline ``p``'s
    own model and settings, at joints ``q`` against obstacle voxel centres ``obstacles``."""
    fc = p.settings.forces
    frames = p.chain.link_frames(q)
    ref = F.reference_cycle(
        place_vertices(frames, p.model),
        p.model.link,
        frames[:, :3, 3],
        obstacles,
        r_max=fc.r_max,
        gain=fc.gain,
        law=fc.law,
        scale=F.link_scale(
            fc.mode,
            np.bincount(p.model.link, minlength=p.model.n_frames),
            p.bounds.voxel_size,
            fc.r_max,
        ),
        tcp_links=p.model.tcp_links,
        compliance=np.asarray(fc.compliance),
        max_step=fc.max_step,
    )
    return surface_reference(p, frames, obstacles, ref)


def surface_reference(p, frames, obstacles, ref: dict) -> dict:
    """``ref`` with the closest pair of pipeline ``p``'s surface-distance stage (when it has
    one): the least link distance of :func:`surface_distances_numpy`, its link, and that
    link's closest vertex."""
    from kmovel.core.surface_distance import surface_distances_numpy

    st = getattr(p, "surface", None)
    if st is None:
        return ref
    per_link = surface_distances_numpy(
        frames,
        p.model,
        st.prims,
        obstacles,
        p.bounds.voxel_size,
        p.settings.forces.r_max,
        None if st.all_links else st.rho,
    )
    has = per_link >= 0
    if not has.any():
        return ref
    n = int(np.argmin(np.where(has, per_link, np.inf)))
    if "dmin" in ref:
        dmin = ref["dmin"]
    else:
        from scipy.spatial import cKDTree

        dmin = cKDTree(np.asarray(obstacles, np.float64)).query(place_vertices(frames, p.model))[0]
    dmin = np.where(p.model.link == n, dmin, np.inf)
    return {
        **ref,
        "min_distance": float(per_link[n]),
        "min_link": n,
        "min_vertex": int(np.argmin(dmin)),
    }


@pytest.fixture
def surface_ref():
    """``surface_ref(pipeline, frames, obstacles, ref)``: :func:`surface_reference`."""
    return surface_reference


@pytest.fixture
def reference():
    """``reference(pipeline, q, obstacles)`` -> the numpy reference cycle as a dict."""
    return pipeline_reference
