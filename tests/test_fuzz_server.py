"""The fuzz campaign of benchmarks/fuzz_server.py, bounded and seeded, against a real ``rover drive``."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent


def test_a_seeded_500_case_fuzz_campaign_finds_nothing(dataset_dir):
    result = subprocess.run([sys.executable, str(REPO / "benchmarks" / "fuzz_server.py"), "--cases", "500",
                             "--seed", "12", "--data", str(dataset_dir), "--json"],
                            capture_output=True, text=True, timeout=600)
    figures = json.loads(result.stdout.strip().splitlines()[-1])
    assert result.returncode == 0, figures["problems"]
    assert figures["cases"] == 500 and all(figures["families"].values())
    assert figures["replies"] >= figures["telemetry_shaped"] > 500
    for key in ("missing_replies", "malformed_replies", "wrong_close_status", "wrong_http_status",
                "unexpected_closes", "crashes", "bystander_missed", "tracebacks"):
        assert figures[key] == 0, (key, figures["problems"])
    assert figures["bystander_answered"] == 20
    assert figures["rss_mb"]["peak"] < 300
    assert figures["log_lines"] < 200  # one line per kind of bad packet per warning_interval, not per packet
