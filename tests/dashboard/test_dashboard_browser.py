"""The dashboard page rendered by a real headless Chromium against a live, seeded stack: the JS
must fetch the JSON and draw the seeded round and question, and the screenshot must not be blank.

Needs Debian's ``chromium`` package (``apt-get install -y chromium``); skipped only without it.
"""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest

from tests.dashboard.conftest import Seeded

CHROMIUM = "/usr/bin/chromium"
FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--disable-dev-shm-usage",
    "--hide-scrollbars",
]

pytestmark = pytest.mark.skipif(
    not Path(CHROMIUM).exists(),
    reason="headless Chromium missing: install Debian's package (apt-get install -y chromium)",
)


def _chromium(args: list[str], profile: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [CHROMIUM, *FLAGS, f"--user-data-dir={profile}", *args],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )


def test_dom_shows_the_seeded_round_question_and_jobs(seeded_stack: Seeded, tmp_path: Path) -> None:
    run = _chromium(
        ["--virtual-time-budget=5000", "--dump-dom", seeded_stack.url + "/dashboard"],
        tmp_path / "profile",
    )
    dom = run.stdout
    assert run.returncode == 0, run.stderr[-2000:]
    assert f'<span id="round-id">{seeded_stack.round_id}</span>' in dom
    assert seeded_stack.question in dom and seeded_stack.answer.split(":")[0] in dom
    assert 'data-uav="uav-c"' in dom and 'data-job="job-1"' in dom
    assert f"/dashboard/api/frames/{seeded_stack.frame_with_image}/thumbnail" in dom
    status = re.search(r'<div id="status"[^>]*>([^<]*)</div>', dom)
    assert status is not None and status.group(1).startswith("updated "), status


def test_screenshot_is_a_non_blank_png(seeded_stack: Seeded, tmp_path: Path) -> None:
    from PIL import Image

    shot = tmp_path / "dashboard.png"
    run = _chromium(
        [
            "--virtual-time-budget=5000",
            f"--screenshot={shot}",
            "--window-size=1280,900",
            seeded_stack.url + "/dashboard",
        ],
        tmp_path / "profile",
    )
    assert run.returncode == 0 and shot.exists(), run.stderr[-2000:]
    img = Image.open(shot).convert("RGB")
    assert img.size == (1280, 900)
    assert shot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    colors = img.getcolors(maxcolors=1 << 20) or []
    assert len(colors) > 50  # text, bars, route lines: far from a single background colour
    # The map canvas (top-left panel) holds route strokes in the palette, not only background.
    crop = img.crop((30, 80, 660, 520))
    extrema = crop.getextrema()
    assert max(hi - lo for lo, hi in extrema) > 100
    keep = shutil.copy(shot, seeded_stack.data_dir.parent / "dashboard.png")
    assert Path(keep).stat().st_size > 10_000
