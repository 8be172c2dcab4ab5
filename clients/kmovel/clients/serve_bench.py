"""``kmovel bench serve``: the real service under load from real KCA/1 clients and sensors.

One run per sensor count: ``kmovel serve`` starts as its own process (its own interpreter,
as in production), N controller clients (threads of this process, one TCP connection each)
send JOINTS at a fixed rate on an absolute schedule, and one publisher per sensor sends the
benchmark depth frame (640x480, the scene of ``kmovel bench``) at the sensor rate. Measured:
per-client achieved rate, reply latency (send -> reply, client side), the frame age the
replies report, the reply statuses, the service's RSS over time, and the ingest cost per
frame (the ``compute_s`` of cycles that rebuilt the map, from the service's status topic).

Cold start: the first replies of a fresh service (frames already flowing), and the replies
around a PATCH of every sensor's pose and around a PATCH to a new frame size (the
publishers switch to half the resolution), each probed by one client at the clients'
rate: the first reply, the worst reply and the statuses in the second after the event.

With ``netns`` the service runs in its own network namespace behind a veth pair (10.77.250.2,
private), so that KCA/1 and Zenoh cross a real link; otherwise everything is on loopback.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

NETNS_SERVICE_ADDR = "10.77.250.2"
NETNS_HOST_ADDR = "10.77.250.1"
BENCH_TOKEN = "kmovel-bench-serve"  # the PATCHes of the cold-start probes


@dataclass
class ClientStats:
    replies: int = 0
    errors: int = 0
    latencies: list = field(default_factory=list)
    ages: list = field(default_factory=list)
    statuses: dict = field(default_factory=dict)
    sent: list = field(default_factory=list)  # perf_counter at each request
    codes: list = field(default_factory=list)  # (status, reason) per reply


def _pct(v, qs=(50, 99)) -> dict:
    if not len(v):
        return {"n": 0}
    a = np.asarray(v, dtype=np.float64)
    out = {f"p{q}": float(np.percentile(a, q)) for q in qs}
    out.update(max=float(a.max()), n=int(len(a)))
    return out


def _rss_mb(pid: int) -> float | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


def _cpu_s(pid: int) -> float | None:
    """User + system CPU seconds of process ``pid`` so far (all its threads)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return None


def _service_pid(popen: subprocess.Popen) -> int:
    """The python process of ``kmovel serve`` (below ``ip netns exec`` when namespaced)."""
    try:
        kids = Path(f"/proc/{popen.pid}/task/{popen.pid}/children").read_text().split()
        return int(kids[0]) if kids else popen.pid
    except (OSError, ValueError):
        return popen.pid


class _Netns:
    """One namespace for the service, a veth pair to this one (private addresses only)."""

    def __init__(self):
        self.name = f"kmvbench{os.getpid()}"
        self.veth = f"kmvb{os.getpid() % 100000}"
        cmds = [
            ["ip", "netns", "add", self.name],
            ["ip", "link", "add", self.veth, "type", "veth", "peer", "name", "eth0", "netns",
             self.name],
            ["ip", "addr", "add", f"{NETNS_HOST_ADDR}/30", "dev", self.veth],
            ["ip", "link", "set", self.veth, "up"],
            ["ip", "-n", self.name, "addr", "add", f"{NETNS_SERVICE_ADDR}/30", "dev", "eth0"],
            ["ip", "-n", self.name, "link", "set", "eth0", "up"],
            ["ip", "-n", self.name, "link", "set", "lo", "up"],
        ]  # fmt: skip
        try:
            for c in cmds:
                subprocess.run(c, check=True, capture_output=True, text=True)
        except subprocess.CalledProcessError as e:
            self.close()
            raise RuntimeError(f"{' '.join(c)}: {e.stderr.strip()}") from None

    def close(self) -> None:
        subprocess.run(["ip", "link", "del", self.veth], capture_output=True)
        subprocess.run(["ip", "netns", "del", self.name], capture_output=True)


def _settings_doc(n_sensors: int, config: str, device: str, host: str, zenoh_ep: str) -> dict:
    from kmovel.bench.force_bench import CONFIGS, bench_settings
    from kmovel.bench.scene import Scene

    n, vs = CONFIGS[config]
    s = bench_settings(n, vs).model_dump(mode="json")
    # the bench pose holds the tool ~18 mm (link surface) from the bottle: OK replies need a
    # stop distance below that
    s["safety"]["stop_distance"] = 0.010
    T = Scene().sensor_to_base.tolist()
    s["sensors"] = [{"id": f"s{i}", "sensor_to_base": T} for i in range(n_sensors)]
    s["device"] = device
    s["controller"] = {"host": host, "port": 0, "allow": ["127.0.0.1", f"{NETNS_HOST_ADDR}/32"],
                       "max_clients": 64}  # fmt: skip
    s["http"] = {"host": "127.0.0.1", "port": 0, "token": BENCH_TOKEN}
    s["zenoh"] = {"cell": "bench", "listen": [zenoh_ep]}
    return s


def _start_service(
    doc: dict, netns: _Netns | None, log, ingest: str = "worker"
) -> tuple[subprocess.Popen, int, str]:
    cfg = Path(tempfile.mkstemp(prefix="kmovel-bench-serve-", suffix=".yaml")[1])
    cfg.write_text(json.dumps(doc))  # JSON is YAML
    argv = [sys.executable, "-m", "kmovel.cli", "serve", "--config", str(cfg),
            "--log-level", "warning", "--ingest", ingest]  # fmt: skip
    if netns is not None:
        argv = ["ip", "netns", "exec", netns.name, *argv]
    p = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    for line in p.stdout:
        m = re.match(r"kmovel serve: controller \S+:(\d+) ", line)
        if m:
            threading.Thread(target=lambda: [None for _ in p.stdout], daemon=True).start()
            http = re.search(r" http (\S+) ", line)
            return p, int(m.group(1)), http.group(1) if http else None
    raise RuntimeError(f"kmovel serve exited ({p.wait()}) before it was ready")


def _client(host, port, rate, t_end, stats: ClientStats, q_deg, tcp, on_start=None) -> None:
    from kmovel.clients.controller import ControllerClient

    period = 1.0 / rate
    with ControllerClient(host, port, timeout=5.0) as c:
        c.hello()
        t_next = time.perf_counter()
        if on_start is not None:
            on_start()
        while t_next < t_end:
            now = time.perf_counter()
            if t_next > now:
                time.sleep(t_next - now)
            t0 = time.perf_counter()
            try:
                r = c.joints(q_deg, tcp)
            except OSError:
                stats.errors += 1
                return
            stats.latencies.append(time.perf_counter() - t0)
            stats.sent.append(t0)
            stats.replies += 1
            key = r.status.name if r.reason == 0 else f"{r.status.name} {r.reason.name}"
            stats.codes.append(key)
            stats.statuses[key] = stats.statuses.get(key, 0) + 1
            if r.frame_age_ms < 0xFFFFFFFF:
                stats.ages.append(r.frame_age_ms)
            # a late client sends at once but never bursts to catch up
            t_next = max(t_next + period, time.perf_counter() - period)


def _publishers(endpoint, n_sensors, rate, source: dict, stop: threading.Event) -> list:
    """``source["frame"]``, ``source["intr"]``: what is published (swapped by the probes)."""
    from kmovel.clients.sensor import SensorPublisher

    pubs = [SensorPublisher(endpoint, "bench", f"s{i}") for i in range(n_sensors)]
    for p in pubs:
        p.wait_for_subscriber(10.0)

    def loop():
        period, t_next = 1.0 / rate, time.perf_counter()
        n = 0
        while not stop.is_set():
            # a camera's noise: identical frames are what a frozen camera sends (rejected)
            n += 1
            frame, intr = source["frame"].copy(), source["intr"]
            frame[-1, n % frame.shape[1]] += 1
            for p in pubs:
                p.publish_depth(frame, intr)
            t_next += period
            stop.wait(max(0.0, t_next - time.perf_counter()))

    threading.Thread(target=loop, daemon=True, name="bench-sensors").start()
    return pubs


def _status_listener(endpoint, samples: list):
    import zenoh
    from kmovel.protocol.sensor_payload import status_key, zenoh_config

    session = zenoh.open(zenoh_config([], [endpoint]))

    def on_status(sample):
        raw = sample.payload.to_bytes()
        if b'"ingested": true' not in raw:  # most cycles only compute: skip their JSON
            return
        try:
            st = json.loads(raw)
        except ValueError:
            return
        m = st.get("map") or {}
        if st.get("ingested") and m.get("ingest_s") is not None:  # the map worker's ingest
            samples.append((m["ingest_s"], int(m.get("new_frames") or 1)))
        elif st.get("ingested") and st.get("compute_s") is not None:  # ingest on the reply
            samples.append((st["compute_s"], None))

    sub = session.declare_subscriber(status_key("bench"), on_status)
    return session, sub


def run_one(
    n_sensors, clients, rate, seconds, sensor_rate, config, device, netns, log, mode="worker"
) -> dict:
    from kmovel.bench.scene import Scene, bench_frame
    from kmovel.clients.controller import tcp_from_joints
    from kmovel.config import Settings
    from kmovel.core.kinematics import irb1600
    from kmovel.units import deg_from_rad

    chain = irb1600()
    depth, q, scene = bench_frame(chain, Settings().robot.tool, scene=Scene())
    q_deg = tuple(float(v) for v in deg_from_rad(q))
    tcp = tcp_from_joints(q_deg)
    ns = _Netns() if netns else None
    host = NETNS_SERVICE_ADDR if ns else "127.0.0.1"
    zport = 17000 + os.getpid() % 20000
    zenoh_ep = f"tcp/{host}:{zport}"
    proc = pubs = session = None
    stop = threading.Event()
    try:
        doc = _settings_doc(n_sensors, config, device, "0.0.0.0" if ns else host, zenoh_ep)
        proc, port, http = _start_service(doc, ns, log, mode)
        pid = _service_pid(proc)
        ingest: list = []
        session, _sub = _status_listener(zenoh_ep, ingest)
        source = {"frame": depth, "intr": tuple(scene.intrinsics)}
        pubs = _publishers(zenoh_ep, n_sensors, sensor_rate, source, stop)
        time.sleep(1.0)  # frames flowing before the first request
        # cold start: the first replies of the fresh service, then warm-up untimed
        probes = {"start": _probe(host, port, rate, q_deg, tcp, None, 1.0)}
        _client(host, port, 50.0, time.perf_counter() + 1.0, ClientStats(), q_deg, tcp)
        ingest.clear()
        stats = [ClientStats() for _ in range(clients)]
        cpu_start = _cpu_s(pid)
        t_start = time.perf_counter()
        t_end = t_start + seconds
        threads = [
            threading.Thread(target=_client, args=(host, port, rate, t_end, st, q_deg, tcp))
            for st in stats
        ]
        for t in threads:
            t.start()
        rss = []
        while any(t.is_alive() for t in threads):
            rss.append([round(time.perf_counter() - t_start, 2), _rss_mb(pid)])
            time.sleep(1.0)
        for t in threads:
            t.join()
        span = time.perf_counter() - t_start
        cpu_end = _cpu_s(pid)
        n_ingest = len(ingest)
        if http is not None and not ns:
            probes["patch_pose"] = _probe(
                host, port, rate, q_deg, tcp, lambda: _patch(http, _pose_patch(doc)), 0.5
            )
            probes["new_size"] = _probe(
                host, port, rate, q_deg, tcp, lambda: _new_size(http, doc, source), 0.5
            )
    finally:
        stop.set()
        for p in pubs or []:
            p.close()
        if session is not None:
            session.close()
        if proc is not None:
            proc.terminate()
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                proc.kill()
        if ns is not None:
            ns.close()
    lat = [x for s in stats for x in s.latencies]
    statuses: dict = {}
    for s in stats:
        for k, v in s.statuses.items():
            statuses[k] = statuses.get(k, 0) + v
    rec = {
        "where": "netns (veth)" if netns else "loopback",
        "ingest": mode,
        "sensors": n_sensors,
        "sensor_rate_hz": sensor_rate,
        "clients": clients,
        "rate_hz": rate,
        "seconds": round(span, 2),
        "per_client_hz": [round(s.replies / span, 1) for s in stats],
        "errors": sum(s.errors for s in stats),
        # the service's CPU per reply, every thread (map worker and sensors included): what
        # the neighbours' load moves least
        "service_cpu_ms_per_reply": (
            None
            if cpu_start is None or cpu_end is None or not sum(s.replies for s in stats)
            else round((cpu_end - cpu_start) * 1e3 / sum(s.replies for s in stats), 3)
        ),
        "service_cores": (
            None if cpu_start is None or cpu_end is None else round((cpu_end - cpu_start) / span, 2)
        ),
        "reply_ms": {k: (v * 1e3 if k != "n" else v) for k, v in _pct(lat).items()},
        "frame_age_ms": _pct([a for s in stats for a in s.ages]),
        "statuses": statuses,
        "ingest_ms": _ms(_pct([x for x, _ in ingest[:n_ingest]])),
        # the fused map is built from every sensor's latest frame: its cost per frame
        "ingest_per_frame_ms": _ms(_pct([x / n_sensors for x, _ in ingest[:n_ingest]])),
        "new_frames_per_update": (
            float(np.mean([k for _, k in ingest[:n_ingest] if k is not None]))
            if any(k is not None for _, k in ingest[:n_ingest])
            else None
        ),
        "rss_mb": rss,
        "cold": probes,
    }
    log(format_record(rec))
    log("  cold start: " + format_cold(rec))
    return rec


def _ms(d: dict) -> dict:
    return {k: (v * 1e3 if k != "n" else v) for k, v in d.items()}


def _probe(host, port, rate, q_deg, tcp, event, lead: float) -> dict:
    """One client at ``rate``; ``event()`` (a PATCH) ``lead`` s after its start (None: the
    event is the client's first request). The replies of the second after the event."""
    st = ClientStats()
    t_event: list = []

    def fire():
        time.sleep(lead)
        t_event.append(time.perf_counter())
        event()

    def on_start():
        if event is None:
            t_event.append(time.perf_counter())
        else:
            threading.Thread(target=fire, daemon=True).start()

    _client(host, port, rate, time.perf_counter() + lead + 1.0, st, q_deg, tcp, on_start)
    if not t_event:
        return {"n": 0}
    t0 = t_event[0]
    after = [i for i, t in enumerate(st.sent) if t >= t0 and t < t0 + 1.0]
    if not after:
        return {"n": 0}
    lat = [st.latencies[i] * 1e3 for i in after]
    codes = [st.codes[i] for i in after]
    counts: dict = {}
    for c in codes:
        counts[c] = counts.get(c, 0) + 1
    first_ok = next((i for i, c in zip(after, codes, strict=True) if c == "OK"), None)
    return {
        "n": len(after),
        "first_ms": lat[0],
        "first_status": codes[0],
        "max_ms": max(lat),
        "p50_ms": float(np.median(lat)),
        "first_ok_after_ms": None if first_ok is None else (st.sent[first_ok] - t0) * 1e3,
        "statuses": counts,
    }


def _patch(http: str, body: dict) -> None:
    import urllib.request

    req = urllib.request.Request(
        f"{http.rstrip('/')}/config",
        data=json.dumps(body).encode(),
        method="PATCH",
        headers={"Content-Type": "application/json", "Authorization": f"Bearer {BENCH_TOKEN}"},
    )
    with urllib.request.urlopen(req, timeout=10) as r:
        r.read()


def _pose_patch(doc: dict) -> dict:
    """Every sensor's pose moved by 5 mm (a recalibration)."""
    sensors = []
    for s in doc["sensors"]:
        T = np.asarray(s["sensor_to_base"], dtype=np.float64).copy()
        T[0, 3] += 0.005
        sensors.append({**s, "sensor_to_base": T.tolist()})
    doc["sensors"] = sensors
    return {"sensors": sensors}


def _new_size(http: str, doc: dict, source: dict) -> None:
    """Every sensor to half the resolution, then the publishers too."""
    from kmovel.config import Settings

    intr = Settings.from_dict(doc).sensors[0].intrinsics
    half = {"width": intr.width // 2, "height": intr.height // 2, "fx": intr.fx / 2,
            "fy": intr.fy / 2, "cx": intr.cx / 2, "cy": intr.cy / 2}  # fmt: skip
    sensors = [{**s, "intrinsics": half} for s in doc["sensors"]]
    doc["sensors"] = sensors
    _patch(http, {"sensors": sensors})
    fx, fy, cx, cy = source["intr"]
    source["frame"] = np.ascontiguousarray(source["frame"][::2, ::2])
    source["intr"] = (fx / 2, fy / 2, cx / 2, cy / 2)


def format_cold(r: dict) -> str:
    out = []
    for k, v in (r.get("cold") or {}).items():
        if not v.get("n"):
            out.append(f"{k}: no replies")
            continue
        ok = v["first_ok_after_ms"]
        out.append(
            f"{k}: first {v['first_ms']:.1f} ms ({v['first_status']}), worst "
            f"{v['max_ms']:.1f} ms, first OK after "
            f"{'never' if ok is None else f'{ok:.0f} ms'}, {v['statuses']}"
        )
    return "; ".join(out)


def format_record(r: dict) -> str:
    nan = float("nan")
    rep, age, ing = r["reply_ms"], r["frame_age_ms"], r["ingest_ms"]
    rss = [m for _, m in r["rss_mb"] if m is not None]
    hz = r["per_client_hz"] or [0.0]
    return (
        f"{r['where']:13s} {r.get('ingest', 'inline'):6s} sensors {r['sensors']} "
        f"clients {r['clients']}x{r['rate_hz']:g} Hz: "
        f"per client {min(hz):.1f}..{max(hz):.1f} Hz, "
        f"reply p50 {rep.get('p50', nan):.2f} p99 {rep.get('p99', nan):.2f} "
        f"max {rep.get('max', nan):.1f} ms, "
        f"frame age p50 {age.get('p50', nan):.0f} p99 {age.get('p99', nan):.0f} ms, "
        f"ingest p50 {ing.get('p50', nan):.1f} ms (n={ing.get('n', 0)}, per frame "
        f"{r.get('ingest_per_frame_ms', {}).get('p50', nan):.1f}), "
        f"RSS {min(rss, default=0):.0f}..{max(rss, default=0):.0f} MB, "
        f"service CPU {r.get('service_cpu_ms_per_reply') or nan:.2f} ms/reply "
        f"({r.get('service_cores') or nan:.2f} cores), {r['statuses']}"
    )


def run(
    sensors=(1, 2, 4),
    clients=4,
    rate=250.0,
    seconds=20.0,
    sensor_rate=30.0,
    config="2468v-10mm",
    device="cpu",
    netns=False,
    log=print,
    ingest=("worker",),
) -> dict:
    """Every sensor count on loopback (and across a namespace with ``netns``), for each
    ingest mode of the service (``worker``: off the reply path; ``inline``: on it)."""
    from kmovel.bench.force_bench import machine_info

    doc = {
        "bench": "serve",
        "date": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "config": config,
        "device": device,
        "machine": machine_info([device]),
        "load_avg_start": os.getloadavg(),
        "runs": [],
    }
    wheres = [False, True] if netns else [False]
    for k in sensors:
        for mode in ingest:
            for ns in wheres:
                doc["runs"].append(
                    run_one(k, clients, rate, seconds, sensor_rate, config, device, ns, log, mode)
                )
    doc["load_avg_end"] = os.getloadavg()
    return doc
