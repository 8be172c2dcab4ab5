"""rapid/KMoveL.sys run by the interpreter against InstantBackend and a real KCA/1 server."""

from __future__ import annotations

import math
import socket
import threading

import pytest
from kmovel.emulator.controller.backend import InstantBackend
from kmovel.emulator.controller.program import check_files, load_program
from kmovel.protocol import codec
from kmovel.protocol.messages import (
    Bye,
    Goal,
    GoalAck,
    Hello,
    HelloAck,
    Joints,
    Offset,
    Reason,
    Status,
)
from kmovel.rapid_modules import rapid_dir

RAPID = rapid_dir()  # the shipped modules (kmovel.rapid_modules)
KMOVEL = RAPID / "KMoveL.sys"


class KcaServer:
    """A tiny KCA/1 service: HELLO -> HELLO_ACK; JOINTS -> ``reply(joints, n)`` as Offset."""

    def __init__(self, reply, cycle_timeout_ms=300.0, max_step_mm=5.0):
        self.reply = reply
        self.cycle_timeout_ms = cycle_timeout_ms
        self.max_step_mm = max_step_mm
        self.requests: list = []
        self.connections = 0
        # Set once a BYE was read: KMoveLClose sends it and closes without waiting for the echo,
        # so the program can finish before this thread has read it.
        self.said_bye = threading.Event()
        self.sock = socket.socket()
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.listen(4)
        self.port = self.sock.getsockname()[1]
        self._stop = False
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self.thread.start()

    def _read(self, conn, n):
        buf = b""
        while len(buf) < n:
            chunk = conn.recv(n - len(buf))
            if not chunk:
                return None
            buf += chunk
        return buf

    def _serve(self):
        while not self._stop:
            try:
                conn, _ = self.sock.accept()
            except OSError:
                return
            self.connections += 1
            with conn:
                while True:
                    head = self._read(conn, 4)
                    if head is None:
                        break
                    body = self._read(conn, int.from_bytes(head, "little"))
                    if body is None:
                        break
                    msg = codec.decode(head + body)
                    self.requests.append(msg)
                    if isinstance(msg, Hello):
                        out = HelloAck(
                            msg.seq, Status.OK, Reason.NONE, self.max_step_mm, self.cycle_timeout_ms
                        )
                    elif isinstance(msg, Joints):
                        n = sum(isinstance(r, Joints) for r in self.requests)
                        out = self.reply(msg, n)
                        if out == "close":
                            break
                        if out is None:  # never answer (timeout)
                            continue
                    elif isinstance(msg, Goal):
                        out = GoalAck(msg.seq, Status.OK, Reason.NONE)
                    elif isinstance(msg, Bye):
                        self.said_bye.set()
                        try:
                            conn.sendall(codec.encode(Bye(msg.seq)))
                        except OSError:
                            pass  # the controller closed right after its BYE
                        break
                    conn.sendall(codec.encode(out))

    def close(self):
        self._stop = True
        self.sock.close()


def offset(msg, status=Status.OK, reason=Reason.NONE, d=(0.0, 0.0, 0.0)):
    return Offset(msg.seq, status, reason, *d, 500.0, 0.0, 10)


PROGRAM = """MODULE TestProg
  CONST robtarget pA := [[700,-100,450],[0,0,1,0],[0,0,0,0],[9E9,9E9,9E9,9E9,9E9,9E9]];
  CONST robtarget pB := [[700,100,450],[0,0,1,0],[0,0,0,0],[9E9,9E9,9E9,9E9,9E9,9E9]];
  VAR num caught := 0;
  PROC main()
    MoveJ pA, v500, fine, tool0;
    KMoveL pB, v100, z10, tool0;
  ENDPROC
  PROC again()
    KMoveL pB, v100, z10, tool0;
  ENDPROC
  PROC twice()
    MoveJ pA, v500, fine, tool0;
    KMoveL pB, v100, z10, tool0;
    KMoveL pA, v100, fine, tool0;
  ERROR
    caught := ERRNO;
    TPWrite "caught " \\Num:=ERRNO;
    RAISE;
  ENDPROC
ENDMODULE
"""


def run(server, proc="main", **settings):
    prog = load_program([KMOVEL], sources={"test.mod": PROGRAM})
    backend = InstantBackend()
    out: list[tuple[str, str]] = []
    # point the PERS settings at the test server before running
    for m in prog.modules:
        for d in m.decls:
            if d.name == "kmv_port":
                d.init.value = float(server.port)
            if d.name in settings:
                v = settings[d.name]
                d.init.value = v if isinstance(v, bool) else float(v)
    res = prog.run(proc, backend, lambda k, t: out.append((k, t)))
    return res, backend, out, prog


@pytest.fixture
def server_factory():
    servers = []

    def make(reply, **kw):
        s = KcaServer(reply, **kw)
        servers.append(s)
        return s

    yield make
    for s in servers:
        s.close()


def test_kmovel_sys_passes_the_checker():
    errors, _ = check_files([KMOVEL, RAPID / "ValveDemo.mod"])
    assert [str(e) for e in errors] == []


def test_steps_without_offset_follow_the_straight_line(server_factory):
    srv = server_factory(lambda m, n: offset(m))
    res, backend, out, prog = run(srv)
    assert res.status == "completed", res
    path = backend.path
    # MoveJ pA, then 200 mm in 10 mm steps: steps while more than one step is left, then pB
    steps = path[1:]
    assert steps[-1] == pytest.approx((700, 100, 450))
    ys = [p[1] for p in steps]
    assert all(
        b - a == pytest.approx(10.0, abs=1e-3) for a, b in zip(ys[:-2], ys[1:-1], strict=True)
    )
    assert all(p[0] == pytest.approx(700) and p[2] == pytest.approx(450) for p in steps)
    joints = [r for r in srv.requests if isinstance(r, Joints)]
    assert len(joints) == len(steps) - 1  # one exchange per step, none for the final move
    assert isinstance(srv.requests[0], Hello) and srv.requests[0].robot_name == "IRB1600"
    # the reported flange is CRobT(\Tool:=tool0 \WObj:=wobj0): the previous target here
    assert joints[0].tcp[:3] == pytest.approx((700, -100, 450))
    assert [r.seq for r in srv.requests] == list(range(1, len(srv.requests) + 1))
    # intermediate steps use the module's step zone, the final one the caller's zone
    assert backend.moves[-1][3].pzone_tcp == pytest.approx(10)
    assert backend.moves[-2][3].pzone_tcp == pytest.approx(3)
    assert prog.data("kmv_exchanges") == len(joints)


def test_offsets_are_added_to_each_step(server_factory):
    srv = server_factory(lambda m, n: offset(m, d=(0.0, 0.0, 2.0)))
    res, backend, _, _ = run(srv)
    assert res.status == "completed"
    # d_next = d + v * s + x_in, v the unit vector from d to the target
    goal = (700.0, 100.0, 450.0)
    d = backend.path[0]
    for got in backend.path[1:-1]:
        v = [g - a for g, a in zip(goal, d, strict=True)]
        norm = math.sqrt(sum(x * x for x in v))
        d = tuple(a + 10.0 * x / norm + o for a, x, o in zip(d, v, (0.0, 0.0, 2.0), strict=True))
        assert got == pytest.approx(d, abs=1e-3)
    assert max(p[2] for p in backend.path) > 455  # the offsets lifted the path
    assert backend.path[-1] == pytest.approx(goal)


def test_stop_raises_to_the_caller_after_stopmove(server_factory):
    srv = server_factory(
        lambda m, n: offset(m) if n < 4 else offset(m, Status.STOP, Reason.OBSTACLE_TOO_CLOSE)
    )
    res, backend, out, prog = run(srv, "twice")
    assert res.status == "error" and res.errno_name == "ERR_KMV_STOP"
    assert backend.stops == 1
    assert len([m for m in backend.moves if m[0] == "L"]) == 3  # no move after the STOP
    assert any(
        "service STOP" in t and "obstacle inside stop distance" in t for k, t in out if k == "ERR"
    )
    assert prog.data("caught") == prog.data("ERR_KMV_STOP")


def test_hold_waits_and_gives_up_after_the_hold_timeout(server_factory):
    srv = server_factory(
        lambda m, n: offset(m) if n < 3 else offset(m, Status.HOLD, Reason.STALE_SENSOR_DATA)
    )
    res, backend, out, prog = run(srv, kmv_hold_timeout_s=0.5)
    assert res.errno_name == "ERR_KMV_HOLD"
    assert len([m for m in backend.moves if m[0] == "L"]) == 2
    # WaitTime 0.05 between asks: about 0.5 / 0.05 asks before giving up (virtual time)
    assert 8 <= prog.data("kmv_holds") <= 12
    assert any("HOLD too long" in t for _, t in out)


def test_hold_then_ok_continues(server_factory):
    srv = server_factory(
        lambda m, n: offset(m, Status.HOLD, Reason.NO_SENSOR_DATA) if n <= 3 else offset(m)
    )
    res, backend, _, prog = run(srv)
    assert res.status == "completed"
    assert prog.data("kmv_holds") == 3
    assert backend.path[-1] == pytest.approx((700, 100, 450))


def test_timeout_stops_without_moving_and_reconnects_once_next_call(server_factory):
    srv = server_factory(lambda m, n: offset(m) if n != 5 else None, cycle_timeout_ms=100.0)
    prog = load_program([KMOVEL], sources={"test.mod": PROGRAM})
    for m in prog.modules:
        for d in m.decls:
            if d.name == "kmv_port":
                d.init.value = float(srv.port)
    backend = InstantBackend()
    res = prog.run("main", backend)
    assert res.errno_name == "ERR_KMV_LINK"
    assert backend.stops == 1
    assert len([m for m in backend.moves if m[0] == "L"]) == 4  # steps 1-4 only
    ev = prog.evaluator
    assert any("timeout" in e[1] for e in ev.event_log)
    # the next call on the same controller state reconnects once and goes on
    ev.run("again")
    assert srv.connections == 2
    assert backend.cleared == 1 and not backend.stopped  # ClearPath + StartMove first
    assert backend.path[-1] == pytest.approx((700, 100, 450))


def test_closed_service_is_err_kmv_link(server_factory):
    srv = server_factory(lambda m, n: offset(m) if n < 3 else "close")
    res, backend, out, _ = run(srv)
    assert res.errno_name == "ERR_KMV_LINK"
    assert any("closed" in t for _, t in out)
    assert len([m for m in backend.moves if m[0] == "L"]) == 2


def test_no_service_is_err_kmv_link(port):
    class Dead:
        pass

    dead = Dead()
    dead.port = port  # nothing listens there
    res, backend, out, _ = run(dead)
    assert res.errno_name == "ERR_KMV_LINK"
    assert any("No connection" in t for _, t in out)
    assert [m[0] for m in backend.moves] == ["J"]


def test_orientation_is_interpolated_over_the_steps(server_factory):
    srv = server_factory(lambda m, n: offset(m))
    src = PROGRAM.replace(
        "pB := [[700,100,450],[0,0,1,0]", "pB := [[700,100,450],[0,0.7071068,0.7071068,0]"
    )
    prog = load_program([KMOVEL], sources={"test.mod": src})
    for m in prog.modules:
        for d in m.decls:
            if d.name == "kmv_port":
                d.init.value = float(srv.port)
    backend = InstantBackend()
    assert prog.run("main", backend).status == "completed"
    rots = [m[1].rot for m in backend.moves[1:]]
    angles = []
    for r in rots:  # angle from the start orientation [0,0,1,0]
        angles.append(math.degrees(2 * math.acos(min(1.0, abs(r.q3)))))
    assert angles[-1] == pytest.approx(90, abs=0.01)
    diffs = [b - a for a, b in zip(angles[:-1], angles[1:], strict=True)]
    assert all(0 <= x <= 5.01 for x in diffs)  # never more than kmv_ori_step_deg per step
    assert all(abs(math.sqrt(r.q1**2 + r.q2**2 + r.q3**2 + r.q4**2) - 1) < 1e-5 for r in rots)


WOBJ_PROGRAM = """MODULE TestWobj
  PERS wobjdata wRot := [FALSE,TRUE,"",[[0,0,0],[0.7071068,0,0,0.7071068]],[[0,0,0],[1,0,0,0]]];
  CONST robtarget pA := [[-100,-700,450],[0,0,1,0],[0,0,0,0],[9E9,9E9,9E9,9E9,9E9,9E9]];
  CONST robtarget pB := [[100,-700,450],[0,0,1,0],[0,0,0,0],[9E9,9E9,9E9,9E9,9E9,9E9]];
  PROC main()
    MoveJ pA, v500, fine, tool0 \\WObj:=wRot;
    KMoveL pB, v100 \\V:=55, z10, tool0 \\WObj:=wRot;
    KMoveLClose;
  ENDPROC
  PROC plain()
    kmv_enabled := FALSE;
    MoveJ pA, v500, fine, tool0;
    KMoveL pB, v100 \\T:=4, fine, tool0;
    kmv_enabled := TRUE;
  ENDPROC
ENDMODULE
"""


def _load(src: str, port: int):
    prog = load_program([KMOVEL], sources={"wobj.mod": src})
    for m in prog.modules:
        for d in m.decls:
            if d.name == "kmv_port":
                d.init.value = float(port)
    return prog


def test_offsets_are_rotated_into_the_work_object_and_v_is_used(server_factory):
    # wobj rotated +90 deg about z: a base +x offset is -y in the work object
    srv = server_factory(lambda m, n: offset(m, d=(2.0, 0.0, 0.0)) if n == 1 else offset(m))
    prog = _load(WOBJ_PROGRAM, srv.port)
    backend = InstantBackend()
    res = prog.run("main", backend)
    assert res.status == "completed", str(res)
    first_step = backend.moves[1][1].trans
    assert (first_step.x, first_step.y, first_step.z) == pytest.approx((-90, -702, 450), abs=1e-3)
    assert all(m[2].v_tcp == 55 for m in backend.moves[1:])  # \V replaces v_tcp
    assert backend.moves[1][5].uframe.rot.q4 == pytest.approx(0.7071068)
    assert srv.said_bye.wait(10.0)  # KMoveLClose says BYE (and does not wait for the echo)
    assert isinstance(srv.requests[-1], Bye)


def test_disabled_kmovel_is_a_plain_movel_with_t(server_factory):
    srv = server_factory(lambda m, n: offset(m))
    prog = _load(WOBJ_PROGRAM, srv.port)
    backend = InstantBackend()
    assert prog.run("plain", backend).status == "completed"
    assert [m[0] for m in backend.moves] == ["J", "L"]
    assert backend.moves[1][2].v_tcp == pytest.approx(50)  # 200 mm in \T:=4 s
    assert srv.requests == []


@pytest.mark.parametrize(
    "reply,expected,text",
    [
        (
            lambda m, n: Offset(m.seq, Status.ERROR, Reason.MALFORMED_REQUEST, 0, 0, 0, -1, 0, 0),
            "ERR_KMV_PROTO",
            "service ERROR",
        ),
        (lambda m, n: offset(m, d=(0.0, 9.0, 0.0)), "ERR_KMV_PROTO", "exceeds max_step"),
        (
            lambda m, n: Offset(m.seq + 7, Status.OK, Reason.NONE, 0, 0, 0, 1, 0, 0),
            "ERR_KMV_PROTO",
            "seq",
        ),
    ],
)
def test_bad_replies_stop_and_raise_err_kmv_proto(server_factory, reply, expected, text):
    srv = server_factory(reply)
    res, backend, out, prog = run(srv)
    assert res.errno_name == expected
    assert backend.stops == 1
    assert [m[0] for m in backend.moves] == ["J"]
    assert any(text in t for k, t in out if k == "ERR"), out
    assert prog.data("kmv_connected") is False


def test_min_step_time_lengthens_the_steps(server_factory):
    srv = server_factory(lambda m, n: offset(m))
    res, backend, _, prog = run(srv, kmv_min_step_s=0.25)  # v100: 25 mm steps
    assert res.status == "completed"
    ys = [p[1] for p in backend.path[1:]]
    assert ys == pytest.approx([-100 + 25 * (i + 1) for i in range(8)], abs=1e-3)
    assert prog.data("kmv_exchanges") == 7


# --- the robot's own guards: GOAL, HOLD 17 / 18, STOP 16 ---------------------------------

GUARDED = """MODULE GuardProg
  CONST robtarget pA := [[600,-100,400],[0,0,1,0],[0,0,0,0],[9E9,9E9,9E9,9E9,9E9,9E9]];
  CONST robtarget pB := [[600,100,400],[0,0,1,0],[0,0,0,0],[9E9,9E9,9E9,9E9,9E9,9E9]];
  PERS wobjdata wTable := [FALSE,TRUE,"",[[100,-50,0],[1,0,0,0]],[[0,0,50],[1,0,0,0]]];
  PERS tooldata tPen := [TRUE,[[0,0,120],[1,0,0,0]],[1,[0,0,50],[1,0,0,0],0,0,0]];
  VAR num caught := 0;
  PROC main()
    MoveJ pA, v500, fine, tPen \\WObj:=wTable;
    KMoveL pB, v100, fine, tPen \\WObj:=wTable;
  ERROR
    caught := ERRNO;
    RAISE;
  ENDPROC
ENDMODULE
"""


def run_guarded(server, **settings):
    prog = load_program([KMOVEL], sources={"guard.mod": GUARDED})
    backend = InstantBackend()
    out: list[tuple[str, str]] = []
    for m in prog.modules:
        for d in m.decls:
            if d.name == "kmv_port":
                d.init.value = float(server.port)
            if d.name in settings:
                v = settings[d.name]
                d.init.value = v if isinstance(v, bool) else float(v)
    res = prog.run("main", backend, lambda k, t: out.append((k, t)))
    return res, backend, out, prog


def test_goal_tells_the_target_in_the_base_frame_and_the_tcp_on_the_flange(server_factory):
    srv = server_factory(lambda m, n: offset(m))
    res, _, _, _ = run_guarded(srv)
    assert res.status == "completed", res
    goals = [r for r in srv.requests if isinstance(r, Goal)]
    assert len(goals) == 1
    # before the first JOINTS of the move, right after HELLO
    kinds = [type(r).__name__ for r in srv.requests]
    assert kinds[:3] == ["Hello", "Goal", "Joints"]
    # pB through wTable (uframe (100, -50, 0), oframe (0, 0, 50)) and tPen's TCP
    assert goals[0].goal_mm == pytest.approx((700.0, 50.0, 450.0))
    assert goals[0].tool_mm == pytest.approx((0.0, 0.0, 120.0))


def test_no_goal_for_an_older_service(server_factory):
    srv = server_factory(lambda m, n: offset(m))
    res, _, _, _ = run_guarded(srv, kmv_send_goal=False)
    assert res.status == "completed"
    assert not any(isinstance(r, Goal) for r in srv.requests)


@pytest.mark.parametrize(
    ("reason", "errno", "text"),
    [
        (Reason.WRIST_SINGULARITY, "ERR_KMV_SINGULAR", "wrist singularity"),
        (Reason.STUCK_LOCAL_MINIMUM, "ERR_KMV_STUCK", "stuck"),
    ],
)
def test_hold_17_and_18_raise_at_once_instead_of_waiting(server_factory, reason, errno, text):
    srv = server_factory(lambda m, n: offset(m) if n < 3 else offset(m, Status.HOLD, reason))
    # a long hold timeout: the error must come from the reason, not from waiting
    res, backend, out, prog = run_guarded(srv, kmv_hold_timeout_s=60)
    assert res.status == "error" and res.errno_name == errno, res
    assert prog.data("caught") == prog.data(errno)
    assert backend.stops == 1
    holds = [r for r in srv.requests if isinstance(r, Joints)][2:]
    assert len(holds) == 1  # asked once, not again
    assert any(k == "ERR" and text in t for k, t in out)


def test_stop_16_is_a_stop_with_its_reason(server_factory):
    srv = server_factory(
        lambda m, n: offset(m) if n < 3 else offset(m, Status.STOP, Reason.SELF_COLLISION)
    )
    res, _, out, prog = run_guarded(srv)
    assert res.status == "error" and res.errno_name == "ERR_KMV_STOP"
    assert prog.data("kmv_reason") == 16
    assert any(k == "ERR" and "self-collision" in t for k, t in out)
