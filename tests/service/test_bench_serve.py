"""`kmovel bench serve` runs the real service, real clients and sensors, and reports them.

Only the shape and the counts are checked: the numbers are for docs/benchmarks.md.
"""

from __future__ import annotations

import json

from kmovel.cli import app
from typer.testing import CliRunner


def test_bench_serve_reports_every_client_and_sensor_count(tmp_path):
    out = tmp_path / "serve.json"
    r = CliRunner().invoke(app, ["bench", "serve", "--clients", "2", "--rate", "20",
                                 "--seconds", "2", "--sensors", "1,2", "--sensor-rate", "5",
                                 "--json", str(out)])  # fmt: skip
    assert r.exit_code == 0, r.output
    doc = json.loads(out.read_text())
    assert doc["bench"] == "serve" and [x["sensors"] for x in doc["runs"]] == [1, 2]
    for run in doc["runs"]:
        assert run["where"] == "loopback" and run["clients"] == 2
        assert len(run["per_client_hz"]) == 2 and all(hz > 0 for hz in run["per_client_hz"])
        assert run["errors"] == 0
        assert run["statuses"].get("OK", 0) > 0  # fresh frames from every sensor
        assert run["reply_ms"]["n"] == sum(run["statuses"].values())
        assert run["reply_ms"]["p50"] <= run["reply_ms"]["p99"] <= run["reply_ms"]["max"]
        assert run["rss_mb"] and all(m is None or m > 0 for _, m in run["rss_mb"])
        assert run["service_cpu_ms_per_reply"] > 0 and run["service_cores"] > 0
    assert "sensors 2 clients 2x20 Hz" in r.output


def test_bench_serve_refuses_bad_sensor_counts():
    r = CliRunner().invoke(app, ["bench", "serve", "--sensors", "0"])
    assert r.exit_code != 0 and "--sensors" in r.output
