"""`oavat demo --json` as a user runs it: the last line is one JSON summary, the images exist."""
import json
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow


def test_demo_json_summary(tmp_path):
    out = subprocess.run([str(Path(sys.executable).parent / "oavat"), "demo", "--seconds", "10", "--fps", "10",
                          "--out", str(tmp_path), "--json"], capture_output=True, text=True, timeout=240)
    assert out.returncode == 0, out.stderr[-3000:]
    summary = json.loads(out.stdout.strip().splitlines()[-1])
    for key in ("frames", "commands_per_s", "track_fraction", "p99_ms", "phase_fractions"):
        assert key in summary
    assert summary["frames"] >= 50
    assert summary["commands_per_s"] >= 8  # one command per frame at 10 FPS (plus watchdog ticks)
    assert 0.0 <= summary["track_fraction"] <= 1.0
    assert summary["track_fraction"] > 0.2, summary  # the target was found and followed
    assert (tmp_path / "strip.png").stat().st_size > 1000
    assert (tmp_path / "trajectory.png").stat().st_size > 1000
