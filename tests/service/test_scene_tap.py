"""SceneTap in-process: one cycle of a real runtime -> every scene topic, decoded with the
schema each message is registered under, and no publishing error."""

from __future__ import annotations

import time

import numpy as np


class ListSink:
    def __init__(self):
        self.messages: list[tuple[str, str, float, bytes]] = []

    def emit(self, topic, schema, t, data):
        self.messages.append((topic, schema, t, data))


def _decode(schema: str, data: bytes):
    from kmovel.protocol.mcap_schemas import foxglove_schema, protobuf_class

    name, fds = foxglove_schema(schema)
    return protobuf_class(name, fds).FromString(data)


def test_one_cycle_gives_every_scene_topic(make_settings, pipeline, obstacle, q_deg):
    from kmovel.clients.controller import tcp_from_joints
    from kmovel.core.types import SensorFrame
    from kmovel.protocol.messages import Joints
    from kmovel.service.foxglove_live import SceneTap
    from kmovel.service.runtime import Runtime

    runtime = Runtime(make_settings(safety={"max_frame_age": 5.0}), pipeline=pipeline)
    sink = ListSink()
    tap = SceneTap(runtime, sink, rate=1000.0, raw_decimation=3)
    runtime.add_cycle_listener(tap)
    points = obstacle()
    runtime.submit_frame(SensorFrame("kinect0", time.time(), np.eye(4), points=points))
    reply = runtime.cycle(Joints(1, q_deg, tcp_from_joints(q_deg)))
    tap.close()
    assert reply.status == 0 and tap.errors == 0
    by_topic = {}
    for topic, schema, _t, data in sink.messages:
        by_topic.setdefault(topic, []).append(_decode(schema, data))
    assert set(by_topic) == {
        "/tf", "/kmovel/forces", "/kmovel/obstacles", "/kmovel/raw_points",
        "/kmovel/robot_model", "/kmovel/closest", "/kmovel/events",
    }  # fmt: skip
    raw = np.frombuffer(by_topic["/kmovel/raw_points"][0].data, "<f4").reshape(-1, 3)
    np.testing.assert_array_equal(raw, points[::3])
    (event,) = by_topic["/kmovel/events"]
    assert event.message == "OK NONE"
    (pair,) = by_topic["/kmovel/closest"]
    a, b = (np.array([p.x, p.y, p.z]) for p in pair.entities[0].lines[0].points)
    # the line joins the closest vertex and its voxel; the reply's distance is the link
    # surface's (kmovel.core.surface_distance): never longer, shorter by at most the vertex
    # covering radius plus a voxel
    length = np.linalg.norm(a - b) * 1000
    assert reply.min_distance_mm <= length + 1e-3
    slack = pipeline.surface.rho.max() + pipeline.bounds.voxel_size
    assert length - reply.min_distance_mm <= 1000 * slack
    obstacles = np.frombuffer(by_topic["/kmovel/obstacles"][0].data, "<f4").reshape(-1, 3)
    assert np.isclose(np.linalg.norm(obstacles - b, axis=1).min(), 0.0)  # b is a map voxel
