"""Prometheus metrics of one service instance (own registry: several services may share a
process, e.g. in tests and in ``kmovel demo``)."""

from __future__ import annotations

from collections.abc import Callable

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram, generate_latest
from prometheus_client.core import GaugeMetricFamily

from kmovel.protocol.messages import Reason, Status

#: Cycle latency buckets (s): the controller cycle is tens of milliseconds.
LATENCY_BUCKETS = (0.0005, 0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0)

CONTENT_TYPE = "text/plain; version=0.0.4; charset=utf-8"

#: Every reason an input can be rejected for, by source: listed from the start (at zero)
#: so that dashboards and alerts see each fault class before it first happens.
REJECT_REASONS = {
    "sensor": (
        # decoder (kmovel.protocol.sensor_payload, kmovel.service.zenoh_io)
        "malformed",
        "empty",
        "oversized",
        "non_finite",
        "magic",
        "version",
        "key",
        "size_mismatch",
        "kind",
        "bad_trailer",
        "internal",
        # trust (kmovel.service.trust)
        "unknown_sensor",
        "unsigned",
        "bad_signature",
        "replay",
        "source_conflict",
        # plausibility (kmovel.service.plausibility) and the runtime
        "bad_pose",
        "too_few_points",
        "too_many_points",
        "wrong_resolution",
        "wrong_intrinsics",
        "frozen",
        "stamp_not_advancing",
        "scene_inconsistent",
        "scene_check_failed",
        "detector_failed",
    ),
    "controller": (
        "malformed",
        "unsupported_version",
        "timeout",
        "truncated",
        "unexpected_type",
        "joint_count",
        "joint_limits",
        "tcp_quaternion",
        "not_allowed",
        "too_many_clients",
        "evicted",
        "over_quota",
    ),
    "http": ("bad_token", "invalid_config", "malformed_body", "body_too_large"),
    "egm": ("malformed",),
}


class _FrameAgeCollector:
    """Reads frame ages at scrape time, so the gauge keeps growing while no frame arrives."""

    def __init__(self, ages: Callable[[], dict[str, float | None]]):
        self._ages = ages

    def describe(self):
        yield self._family()

    def collect(self):
        g = self._family()
        for sensor, age in self._ages().items():
            g.add_metric([sensor], float("nan") if age is None else age)
        yield g

    @staticmethod
    def _family():
        return GaugeMetricFamily(
            "kmovel_frame_age_seconds",
            "Age of the latest accepted frame per configured sensor (NaN: none yet).",
            labels=["sensor"],
        )


class Metrics:
    """All counters of a service. ``bind_frame_ages`` connects the scrape-time frame ages."""

    def __init__(self):
        self.registry = CollectorRegistry(auto_describe=True)
        r = self.registry
        self.cycle_latency = Histogram(
            "kmovel_cycle_latency_seconds",
            "Time from a JOINTS request's arrival to its reply being ready.",
            buckets=LATENCY_BUCKETS,
            registry=r,
        )
        self.compute_latency = Histogram(
            "kmovel_compute_seconds",
            "Time spent in the force pipeline (ingest + compute) per cycle.",
            buckets=LATENCY_BUCKETS,
            registry=r,
        )
        self.replies = Counter(
            "kmovel_replies",
            "Replies sent, by status and reason.",
            ["status", "reason"],
            registry=r,
        )
        self.rejected = Counter(
            "kmovel_rejected_inputs",
            "Inputs rejected, by source (controller, sensor) and reason.",
            ["source", "reason"],
            registry=r,
        )
        self.frames = Counter(
            "kmovel_frames_accepted", "Sensor frames accepted, by sensor.", ["sensor"], registry=r
        )
        self.ingests = Counter("kmovel_ingests", "Map rebuilds from new frames.", registry=r)
        self.connections = Gauge(
            "kmovel_controller_connections", "Open controller connections.", registry=r
        )
        self.config_changes = Counter(
            "kmovel_config_changes", "Settings swaps applied between cycles.", registry=r
        )
        self.detections = Counter(
            "kmovel_detections",
            "Collision detector firings (STOP 4), by method.",
            ["method"],
            registry=r,
        )
        # Every status/reason pair exists from the start so dashboards see zeros; the
        # children are kept by code, so that a reply counts without a label lookup.
        self._reply_counters = {
            (int(s), int(q)): self.replies.labels(s.name, q.name) for s in Status for q in Reason
        }
        for source, reasons in REJECT_REASONS.items():
            for reason in reasons:
                self.rejected.labels(source, reason)

    def bind_frame_ages(self, ages: Callable[[], dict[str, float | None]]) -> None:
        self.registry.register(_FrameAgeCollector(ages))

    def count_reply(self, status, reason) -> None:
        child = self._reply_counters.get((int(status), int(reason)))
        if child is None:  # not a known code: refused by the enums as before
            child = self.replies.labels(Status(status).name, Reason(reason).name)
        child.inc()

    def count_rejected(self, source: str, reason: str) -> None:
        self.rejected.labels(source, reason).inc()

    def text(self) -> bytes:
        return generate_latest(self.registry)
