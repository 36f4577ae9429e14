"""``mfbo up``'s supervisor: the API server and one worker per queue as child processes.

Used by ``mfbo up`` and ``mfbo demo`` (and the end-to-end tests), on one machine; in
production each process is started on its own (README, docker-compose.yml).
"""

from __future__ import annotations

import ctypes
import functools
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from service.client import MfboClient, MfboError


def _mpi_env() -> dict[str, str]:
    """OpenMPI refuses to start as root unless told it may: the LES worker's ``mpirun``
    would fail under ``mfbo up`` in a container or CI where everything runs as root."""
    if os.geteuid() != 0:
        return {}
    return {"OMPI_ALLOW_RUN_AS_ROOT": "1", "OMPI_ALLOW_RUN_AS_ROOT_CONFIRM": "1"}


PR_SET_PDEATHSIG = 1  # prctl(2)
#: looked up here, not in the forked child: a child of a process with threads must not import
_PRCTL = ctypes.CDLL(None, use_errno=True).prctl if sys.platform.startswith("linux") else None


def _die_with_parent(parent: int) -> None:
    """In a child, before it runs its program: SIGTERM it when the supervisor dies.

    The children run in sessions of their own (a Ctrl-C in the terminal reaches the
    supervisor alone, which stops them in order), so nothing else would stop them when the
    supervisor itself is killed (SIGKILL, the OOM killer): the workers would go on running
    studies with no ``mfbo up`` left to stop them. Linux only (``prctl``); elsewhere a no-op.
    The signal comes when the thread that started the child ends: start a `Cluster` from a
    thread that outlives it (the main thread, as ``mfbo up`` does).
    """
    if _PRCTL is None:
        return
    _PRCTL(PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
    if os.getppid() != parent:  # it died before the prctl took hold
        os.kill(os.getpid(), signal.SIGTERM)


def free_port(host: str) -> int:
    """A TCP port that is free on ``host`` right now."""
    with socket.socket() as sock:
        sock.bind((host, 0))
        return int(sock.getsockname()[1])


def _wait_for_server(url: str, processes: Sequence[subprocess.Popen], timeout_s: float) -> None:
    """Poll ``/healthz`` until the server answers; fail early if a child process died."""
    deadline = time.monotonic() + timeout_s
    with MfboClient(url, timeout=2.0, retries=0) as client:
        while True:
            for proc in processes:
                if proc.poll() is not None:
                    raise MfboError(f"`{' '.join(proc.args)}` exited with code {proc.returncode}")
            try:
                client.health()
                return
            except MfboError:
                if time.monotonic() > deadline:
                    raise MfboError(
                        f"server at {url} did not answer within {timeout_s:g} s"
                    ) from None
                time.sleep(0.2)


class Cluster:
    """The server and one worker per queue as child processes (what ``mfbo up`` runs).

    The children stop when the supervisor does: `stop` (or leaving the ``with`` block) asks
    them to; should the supervisor be killed instead, the kernel sends each of them SIGTERM
    (`_die_with_parent`), and a worker shuts down as it would on `stop` (an LES run it
    launched goes on, detached, and a later worker harvests it).

    Args:
        host, port: where the API listens.
        env: environment overrides for the children (e.g. database and broker URLs).
        log_dir: where each child's output goes (``None``: inherit this terminal).
        queues: which queues get a worker (the scheduler's also runs the periodic passes).
    """

    def __init__(
        self,
        host: str,
        port: int,
        env: dict[str, str] | None = None,
        log_dir: Path | None = None,
        queues: Sequence[str] | None = None,
    ) -> None:
        if queues is None:
            from service.dispatch import queues as all_queues

            queues = all_queues()
        self.url = f"http://{host}:{port}"
        self.env = {**os.environ, **_mpi_env(), **(env or {})}
        self.log_dir = log_dir
        self.commands = [
            ["serve", "--host", host, "--port", str(port), "--no-migrate"],
            *(
                ["worker", "--queue", queue, *(["--beat"] if queue == "scheduler" else [])]
                for queue in queues
            ),
        ]
        self.processes: list[subprocess.Popen] = []

    def start(self, timeout_s: float = 60.0) -> None:
        """Upgrade the schema, start every child and wait until the API answers."""
        migrate = subprocess.run(
            [sys.executable, "-m", "service", "migrate"],
            env=self.env,
            capture_output=True,
            text=True,
        )
        if migrate.returncode != 0:
            raise MfboError(f"`mfbo migrate` failed:\n{migrate.stdout}{migrate.stderr}")
        for args in self.commands:
            out = None
            if self.log_dir is not None:
                self.log_dir.mkdir(parents=True, exist_ok=True)
                name = "-".join(a for a in args if not a.startswith("-"))[:40]
                out = open(self.log_dir / f"{name}.log", "w")  # noqa: SIM115 - owned by child
            self.processes.append(
                subprocess.Popen(
                    [sys.executable, "-m", "service", *args],
                    env=self.env,
                    stdout=out,
                    stderr=subprocess.STDOUT if out else None,
                    start_new_session=True,
                    preexec_fn=functools.partial(_die_with_parent, os.getpid()),
                )
            )
        _wait_for_server(self.url, self.processes, timeout_s)

    def stop(self, grace_s: float = 10.0) -> None:
        """Ask every child to stop (SIGTERM to its process group), then kill stragglers."""
        for proc in self.processes:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGTERM)
        deadline = time.monotonic() + grace_s
        for proc in self.processes:
            try:
                proc.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
        self.processes.clear()

    def __enter__(self) -> Cluster:
        try:
            self.start()
        except BaseException:
            self.stop()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
