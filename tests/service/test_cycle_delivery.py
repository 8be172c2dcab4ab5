"""The reply of a TCP cycle is sent exactly once: by the worker when it decided in time, or
HOLD 8 by the connection's thread when the deadline passed first, never both.

The deadline is an injected wait (``Runtime._wait``) and slow work is the real pipeline
behind a gate: every outcome below is decided by events, not by how fast this machine is.
"""

from __future__ import annotations

import socket
import threading

import numpy as np
from kmovel.clients.controller import tcp_from_joints
from kmovel.core.types import SensorFrame
from kmovel.protocol import codec
from kmovel.protocol.messages import Joints, Offset, Reason, Status
from kmovel.service.cycle_job import DELIVERING, CycleJob, CycleQueue
from kmovel.service.runtime import Runtime
from kmovel.service.server import _Delivery


class FrozenClock:
    def __call__(self):
        return 100.0


class GatedPipeline:
    """The real pipeline; ``compute`` and ``cycle`` wait at a gate while it is closed."""

    def __init__(self, inner):
        self._inner = inner
        self.entered = threading.Event()
        self.gate = threading.Event()
        self.gate.set()
        self.calls = 0

    def _through_gate(self):
        self.calls += 1
        self.entered.set()
        assert self.gate.wait(60.0)

    def cycle(self, frames, q, dt=None):
        self._through_gate()
        return self._inner.cycle(frames, q, dt)

    def compute(self, q, dt=None):
        self._through_gate()
        return self._inner.compute(q, dt)

    def __getattr__(self, name):
        return getattr(self._inner, name)


class Sent:
    """A ``deliver`` that records what the worker sent (optionally held at a gate)."""

    def __init__(self):
        self.replies = []
        self.entered = threading.Event()
        self.gate = threading.Event()
        self.gate.set()

    def __call__(self, reply):
        self.entered.set()
        assert self.gate.wait(60.0)
        self.replies.append(reply)


def _joints(seq, q_deg):
    return Joints(seq, tuple(float(v) for v in q_deg), tuple(tcp_from_joints(q_deg)))


def _runtime(make_settings, pipeline, obstacle):
    s = make_settings(controller={"cycle_timeout": 0.2})
    pipeline.update_settings(s)
    gated = GatedPipeline(pipeline)
    rt = Runtime(s, pipeline=gated, clock=FrozenClock(), wall_clock=lambda: 0.0)
    rt.submit_frame(SensorFrame("kinect0", 0.0, np.eye(4), points=obstacle()))
    cycled = threading.Semaphore(0)
    rt.add_cycle_listener(lambda state: cycled.release())
    return rt, gated, cycled


def _holds_8(rt) -> float:
    return rt.metrics.replies.labels("HOLD", "OVERLOADED")._value.get()


def test_a_reply_decided_in_time_is_sent_by_the_worker_alone(
    make_settings, pipeline, obstacle, q_deg
):
    rt, gated, cycled = _runtime(make_settings, pipeline, obstacle)
    rt._wait = lambda ev, t: ev.wait(60.0)  # the deadline never comes first
    sent = Sent()
    r = rt.cycle_within(_joints(1, q_deg), 100.0, sent)
    assert r.status == Status.OK
    assert sent.replies == [r]  # the worker sent it; the caller has nothing left to send
    assert cycled.acquire(timeout=60.0)
    assert rt.latest["status"] == "OK" and _holds_8(rt) == 0


def test_the_deadline_first_sends_hold_8_and_the_late_reply_never(
    make_settings, pipeline, obstacle, q_deg
):
    rt, gated, cycled = _runtime(make_settings, pipeline, obstacle)
    gated.gate.clear()
    # the deadline passes once the worker is stuck inside the pipeline
    rt._wait = lambda ev, t: not gated.entered.wait(60.0)
    sent = Sent()
    r = rt.cycle_within(_joints(1, q_deg), 100.0, sent)
    assert (r.seq, r.status, r.reason) == (1, Status.HOLD, Reason.OVERLOADED)
    gated.gate.set()  # the cycle finishes behind ...
    assert cycled.acquire(timeout=60.0)
    assert sent.replies == []  # ... and its reply is dropped
    assert rt.latest["status"] == "HOLD" and rt.latest["reason"] == "OVERLOADED"
    assert _holds_8(rt) == 1  # the HOLD 8 that was sent, counted once


def test_a_reply_claimed_as_the_deadline_passes_is_the_only_one_sent(
    make_settings, pipeline, obstacle, q_deg
):
    rt, gated, cycled = _runtime(make_settings, pipeline, obstacle)
    sent = Sent()
    sent.gate.clear()  # the worker has claimed the reply and is inside deliver ...
    rt._wait = lambda ev, t: not sent.entered.wait(60.0)  # ... when the deadline passes
    out = []
    caller = threading.Thread(
        target=lambda: out.append(rt.cycle_within(_joints(1, q_deg), 100.0, sent))
    )
    caller.start()
    assert sent.entered.wait(60.0)
    sent.gate.set()
    caller.join(60.0)
    assert out and out[0].status == Status.OK  # the worker's reply, not HOLD 8
    assert sent.replies == out  # sent once, by the worker
    assert cycled.acquire(timeout=60.0)
    assert _holds_8(rt) == 0


def test_a_cycle_still_queued_at_its_deadline_is_never_computed(
    make_settings, pipeline, obstacle, q_deg
):
    rt, gated, cycled = _runtime(make_settings, pipeline, obstacle)
    gated.gate.clear()
    waits = iter([
        lambda ev, t: not gated.entered.wait(60.0),  # 1: late, the worker stuck in it
        lambda ev, t: False,  # 2: its deadline passes while 1 still computes
        lambda ev, t: ev.wait(60.0),  # 3: in time
    ])  # fmt: skip
    rt._wait = lambda ev, t: next(waits)(ev, t)
    first, second = Sent(), Sent()
    r1 = rt.cycle_within(_joints(1, q_deg), 100.0, first)
    r2 = rt.cycle_within(_joints(2, q_deg), 100.0, second)
    assert (r1.status, r1.reason) == (r2.status, r2.reason) == (Status.HOLD, Reason.OVERLOADED)
    assert len(rt._jobs) == 0  # the abandoned job left the queue
    gated.gate.set()
    assert cycled.acquire(timeout=60.0)  # 1 finishes behind
    third = Sent()
    r3 = rt.cycle_within(_joints(3, q_deg), 100.0, third)  # queued behind 2, had it stayed
    assert r3.status == Status.OK and third.replies == [r3]
    assert cycled.acquire(timeout=60.0)
    assert first.replies == second.replies == []
    assert rt.n_cycles == 2 and gated.calls == 2  # 1 and 3: 2 was never computed
    assert _holds_8(rt) == 2  # each HOLD 8 counted once (1 by the worker, 2 by the caller)


def test_job_claims_are_exclusive():
    job = CycleJob("req", 0.0, "late", deliver=None)
    assert job.begin()
    assert job.offer("reply") == "reply"
    assert job.abandon() is DELIVERING  # claimed by the worker: the caller sends nothing
    assert job.offer("again") == "reply"  # a second offer sends nothing new
    late = CycleJob("req", 0.0, "late")
    q = CycleQueue()
    q.put(late)
    assert late.abandon() == "late" and len(q) == 0 and not late.started
    assert not late.begin()  # a worker that took it anyway must not compute it
    assert late.offer("reply") == "late"


def test_the_worker_never_blocks_on_a_peer_that_stopped_reading():
    a, b = socket.socketpair()
    try:
        a.setblocking(False)
        chunk = b"x" * 65536
        while True:  # fill both socket buffers: b never reads
            try:
                a.send(chunk)
            except BlockingIOError:
                break
        a.setblocking(True)
        out = _Delivery(a)
        offset = Offset(5, Status.HOLD, Reason.OVERLOADED, 0.0, 0.0, 0.0, -1.0, 0.0, 0)
        out(offset)  # returns at once: the reply is left to the connection's thread
        assert out.called and not out.failed and out.rest == codec.encode(offset)
    finally:
        a.close()
        b.close()


def test_a_reply_seen_on_the_socket_has_its_cycle_recorded(
    make_settings, pipeline, obstacle, q_deg
):
    from kmovel.clients.controller import ControllerClient
    from kmovel.service.server import ControllerServer

    rt, gated, cycled = _runtime(make_settings, pipeline, obstacle)
    rt._wait = lambda ev, t: ev.wait(60.0)
    with ControllerServer(rt, port=0) as srv, ControllerClient(port=srv.port, timeout=60) as c:
        for i in range(5):
            r = c.joints(q_deg)
            # the state, listeners and recording of a cycle are done before its reply leaves
            assert rt.latest["seq"] == r.seq and rt.n_cycles == i + 1
            assert r.status == Status.OK
