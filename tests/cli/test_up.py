"""``mfbo up`` starts the server and a worker per queue, and a signal stops every one."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from service.cli import free_port
from service.client import MfboClient, MfboError

pytestmark = [pytest.mark.integration, pytest.mark.timeout(180)]

ROOT = Path(__file__).resolve().parents[2]


def _descendants(pid: int) -> set[int]:
    """Live descendants of ``pid`` (from /proc)."""
    parent = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if fields[0] != "Z":
                parent[int(entry.name)] = int(fields[1])
    found, frontier = set(), {pid}
    while frontier:
        frontier = {p for p, pp in parent.items() if pp in frontier} - found
        found |= frontier
    return found


def test_up_serves_and_ctrl_c_stops_everything(tmp_path: Path) -> None:
    port = free_port("127.0.0.1")
    env = {
        **os.environ,
        "MFBO_DATABASE_URL": f"sqlite:///{tmp_path / 'mfbo.sqlite3'}",
        "MFBO_BROKER_URL": f"sqla+sqlite:///{tmp_path / 'broker.sqlite3'}",
        "MFBO_BEAT_SCHEDULE_PATH": str(tmp_path / "celerybeat-schedule"),
        "MFBO_LOCAL_KEY_PATH": str(tmp_path / "api-key"),
    }
    # Its output (and its children's: they inherit it) goes to a file, not a pipe: a pipe
    # nobody reads until the end fills up under load, and then `mfbo up` blocks on flushing
    # its own output at exit, which reads as "does not stop" (seen in a CI run).
    log = tmp_path / "up.log"
    output = open(log, "w")  # noqa: SIM115 - closed in finally
    proc = subprocess.Popen(
        [sys.executable, "-m", "service", "up", "--port", str(port)],
        env=env,
        cwd=ROOT,
        stdout=output,
        stderr=subprocess.STDOUT,
        text=True,
    )

    def tail() -> str:
        text = log.read_text()
        return text if len(text) < 8000 else f"{text[:3000]}\n[...]\n{text[-5000:]}"

    try:
        with MfboClient(f"http://127.0.0.1:{port}", timeout=5, retries=0) as client:
            deadline = time.monotonic() + 120
            while True:
                try:
                    assert client.health()["database"] == "sqlite"
                    break
                except MfboError:
                    assert proc.poll() is None, tail()
                    assert time.monotonic() < deadline, "mfbo up did not serve in 120 s"
                    time.sleep(0.3)
        # The embedded default's first start made the local admin key, readable by us only.
        key_file = tmp_path / "api-key"
        assert key_file.stat().st_mode & 0o777 == 0o600
        with MfboClient(f"http://127.0.0.1:{port}", timeout=5, api_key="mfbo_wrong") as stranger:
            with pytest.raises(MfboError) as info:
                stranger.list()
            assert info.value.status_code == 401
        key = key_file.read_text().strip()
        with MfboClient(f"http://127.0.0.1:{port}", timeout=5, api_key=key) as local:
            assert local.list() == []
        children = _descendants(proc.pid)
        # the server and three workers, each with its pool process(es)
        assert len(children) >= 4, children
        proc.send_signal(signal.SIGINT)  # what Ctrl-C sends (SIGTERM is handled the same)
        try:
            code = proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            proc.send_signal(signal.SIGUSR1)  # mfbo up prints where each of its threads is
            time.sleep(2)
            raise AssertionError(f"mfbo up did not stop in 60 s; its output:\n{tail()}") from None
        assert code == 0, tail()
        assert "mfbo up: stopped" in log.read_text()
        time.sleep(0.5)
        assert not (children & _descendants(1) - {proc.pid}), "children outlived mfbo up"
    finally:
        if proc.poll() is None:
            proc.kill()
        output.close()
