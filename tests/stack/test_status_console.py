"""``laqa up``'s own screen: a live table on a terminal, plain lines otherwise.

No stack is needed to see the two renderings differ: on a data dir with nothing running the
snapshot still has its rows. The terminal console is rich's own, forced on, writing to a buffer.
"""

from __future__ import annotations

import io
import threading
from pathlib import Path

from rich.console import Console

from cli.status import monitor
from services.config import Settings


def _run_monitor(console: Console, settings: Settings, *, seconds: float) -> None:
    stop = threading.Event()
    t = threading.Thread(target=monitor, args=(settings, console, stop), kwargs={"every_s": 0.3})
    t.start()
    t.join(timeout=seconds)
    stop.set()
    t.join(timeout=30)
    assert not t.is_alive(), "the monitor did not stop when asked"


def test_a_terminal_gets_a_live_table_redrawn_in_place(tmp_path: Path) -> None:
    settings = Settings(data_dir=tmp_path / "data")
    buf = io.StringIO()
    console = Console(file=buf, force_terminal=True, width=100, color_system=None)
    _run_monitor(console, settings, seconds=2.5)
    out = buf.getvalue()
    assert "running" in out and "data_dir" in out and "LAQA" in out  # the table and its title
    assert "\x1b[" in out  # cursor control: the table is redrawn in place, not appended
    assert "status: " not in out  # not the plain-line form


def test_a_pipe_gets_one_plain_line_per_tick(tmp_path: Path) -> None:
    settings = Settings(data_dir=tmp_path / "data")
    buf = io.StringIO()
    console = Console(file=buf, force_terminal=False, width=100)
    _run_monitor(console, settings, seconds=2.5)
    lines = [ln for ln in buf.getvalue().splitlines() if ln]
    assert lines and all(ln.startswith("status: ") for ln in lines), lines
    assert "\x1b[" not in buf.getvalue()
    assert "services=-" in lines[0] and "round=-" in lines[0]
