"""One controller cycle handed from the socket thread to the runtime's worker, and the
first-come-first-served queue of those cycles.

The socket thread queues its job and waits for it until the deadline. The worker takes the
jobs in arrival order; when a job's reply is decided in time, the worker claims the job and,
once the cycle's record is complete (state, listeners, recording), hands the reply to the
job's ``deliver`` itself (the socket's sender), so the reply leaves without waking the
socket thread first. When the deadline passes first, the socket thread
claims the job and sends ``late`` (HOLD 8): a queued job is then taken out of the queue and
never computed, a started one finishes in the background and its reply is dropped (the
worker records the HOLD 8 that was sent instead). Exactly one of the two sends: the claim
is taken under the job's lock.
"""

from __future__ import annotations

import threading
from collections import deque

#: ``CycleJob.abandon``: the worker claimed the job and delivers (or delivered) the reply
DELIVERING = None


class CycleJob:
    """``late`` is the reply sent when the deadline passes first (HOLD 8); ``deliver``,
    when given, sends a reply the worker decided in time (called on the worker's thread)."""

    def __init__(self, req, t_recv: float, late, deliver=None):
        self.req, self.t_recv, self.late = req, t_recv, late
        self.deliver = deliver
        self.done = threading.Event()
        self.reply = None
        self._lock = threading.Lock()
        self._abandoned = False
        self._started = False
        self._delivered = False
        self._queue: CycleQueue | None = None

    @property
    def started(self) -> bool:
        """The worker began the cycle (its map and filter state count from here on)."""
        return self._started

    def begin(self) -> bool:
        """The worker's claim to compute: False when the deadline passed before it."""
        with self._lock:
            if self._abandoned:
                return False
            self._started = True
            return True

    def claim(self, reply):
        """The worker's reply; returns the one actually sent (``late`` when too late).

        A reply claimed in time is the job's: the deadline can no longer send HOLD 8. It is
        handed to ``deliver`` by :meth:`finish`, after the cycle's bookkeeping.
        """
        with self._lock:
            if self._abandoned:
                return self.late
            if self.reply is None:
                self.reply = reply
            return self.reply  # claimed once: a failure after the claim sends nothing new

    def finish(self) -> None:
        """Send the claimed reply (``deliver``, once) and wake the waiting caller."""
        try:
            with self._lock:
                send = self.reply is not None and not self._delivered
                self._delivered = True
            if send and self.deliver is not None:
                self.deliver(self.reply)
        finally:
            self.done.set()

    def offer(self, reply):
        """:meth:`claim` and :meth:`finish` at once; returns the reply actually sent."""
        sent = self.claim(reply)
        self.finish()
        return sent

    def abandon(self):
        """The deadline passed: ``late`` for the caller to send, or ``DELIVERING`` when the
        worker claimed the reply just in time (it sends it; wait for ``done``)."""
        with self._lock:
            if self.reply is not None:
                return DELIVERING
            self._abandoned = True
            queue = self._queue
        if queue is not None:
            queue.discard(self)
        return self.late


class CycleQueue:
    """Jobs in arrival order for one worker thread (``put``, ``take``).

    A job abandoned while queued is removed (``discard``), so a stalled worker holds at
    most one queued job per waiting connection.
    """

    def __init__(self):
        self._jobs: deque[CycleJob] = deque()
        self._cond = threading.Condition(threading.Lock())

    def put(self, job: CycleJob) -> None:
        with self._cond:
            job._queue = self
            self._jobs.append(job)
            self._cond.notify()

    def take(self) -> CycleJob:
        """The oldest job (blocks while there is none)."""
        with self._cond:
            while not self._jobs:
                self._cond.wait()
            job = self._jobs.popleft()
            job._queue = None
            return job

    def discard(self, job: CycleJob) -> None:
        with self._cond:
            try:
                self._jobs.remove(job)
            except ValueError:
                pass  # taken by the worker meanwhile: its begin() sees the abandon
            job._queue = None

    def __len__(self) -> int:
        return len(self._jobs)
