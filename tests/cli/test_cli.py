"""The ``mfbo`` CLI: every command documents itself, and docker-compose only runs real ones."""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from service.cli import build_parser, main
from service.dispatch import queues
from workers.__main__ import default_pool

pytestmark = pytest.mark.unit

ROOT = Path(__file__).resolve().parents[2]
COMMANDS = (
    "migrate",
    "serve",
    "worker",
    "keys",
    "up",
    "submit",
    "status",
    "recommend",
    "export",
    "import",
    "pause",
    "resume",
    "cancel",
    "run-local",
    "demo",
)


def _subcommands() -> dict[str, argparse.ArgumentParser]:
    parser = build_parser()
    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(action.choices)


def test_parser_has_exactly_the_documented_commands() -> None:
    assert set(_subcommands()) == set(COMMANDS)


@pytest.mark.parametrize("command", COMMANDS)
def test_every_command_has_help(command: str, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_info:
        main([command, "--help"])
    assert exit_info.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith(f"usage: mfbo {command}")
    sub = _subcommands()[command]
    assert sub.description, f"`mfbo {command}` has no description"
    for action in sub._actions:
        if action.dest != "help":
            assert action.help, f"`mfbo {command}`: option {action.dest!r} has no help text"
            for flag in action.option_strings:
                assert flag in out


def test_top_level_help_lists_every_command_through_the_entry_point() -> None:
    # The installed console script and `python -m service` are the same entry point.
    out = subprocess.run(
        [sys.executable, "-m", "service", "--help"],
        capture_output=True,
        text=True,
        check=True,
        cwd=ROOT,
    ).stdout
    for command in COMMANDS:
        assert command in out


def test_client_commands_default_to_mfbo_url(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("MFBO_URL", "http://10.0.0.1:9999")
    for command in ("status", "export 3", "submit x.yaml"):
        args = build_parser().parse_args(command.split())
        assert args.url is None  # resolved by MfboClient from MFBO_URL at call time
    from service.client import MfboClient

    assert MfboClient().url == "http://10.0.0.1:9999"
    monkeypatch.delenv("MFBO_URL")
    assert MfboClient().url == "http://127.0.0.1:8000"


def test_unreachable_server_is_one_clear_line(capsys: pytest.CaptureFixture[str]) -> None:
    # Port 9 (discard) on localhost: nothing listens there.
    code = main(["status", "--url", "http://127.0.0.1:9"])
    err = capsys.readouterr().err
    assert code == 1
    assert "cannot reach the MFBO server at http://127.0.0.1:9" in err
    assert "--url" in err


def test_docker_compose_runs_only_real_commands() -> None:
    compose = yaml.safe_load((ROOT / "docker-compose.yml").read_text())
    services = compose["services"]
    assert {"postgres", "redis", "api", "worker-floris", "worker-les", "worker-scheduler"} <= set(
        services
    )
    mfbo_services = {name: s for name, s in services.items() if "build" in s}
    assert mfbo_services, "no service is built from this repository"
    seen_queues = set()
    for name, service in mfbo_services.items():
        command = service["command"]
        assert command[0] == "mfbo", f"{name}: command {command} does not start with mfbo"
        args = build_parser().parse_args(command[1:])  # SystemExit(2) on an unknown command
        if args.command == "worker":
            seen_queues.add(args.queue)
        env = service["environment"]
        assert env["DATABASE_URL"].startswith("postgresql+psycopg://")
        assert env["BROKER_URL"].startswith("redis://")
    # ... and those are exactly the scheduler's and the registered evaluators' queues.
    assert seen_queues == set(queues())
    # The entry point the compose commands call is the one pyproject installs.
    pyproject = (ROOT / "pyproject.toml").read_text()
    assert 'mfbo = "service.cli:main"' in pyproject
    dockerfile = (ROOT / "Dockerfile").read_text()
    assert "pip install ." in dockerfile


@pytest.mark.parametrize(
    ("queue", "concurrency", "pool"),
    [
        ("scheduler", 1, "solo"),
        ("floris", 1, "solo"),
        ("floris", 4, "prefork"),
        ("scheduler", 2, "prefork"),
        ("les", 1, "prefork"),
    ],
)
def test_worker_pool_default_follows_queue_and_concurrency(
    queue: str, concurrency: int, pool: str
) -> None:
    """One scheduler or FLORIS process runs its tasks in-process (no prefork hand-off);
    asking for more processes, or the LES queue, gets prefork."""
    assert default_pool(queue, concurrency) == pool


def test_worker_refuses_a_concurrency_below_one(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["worker", "--queue", "floris", "--concurrency", "0"]) != 0
    assert "--concurrency must be at least 1" in capsys.readouterr().err


def test_worker_refuses_an_unknown_queue(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["worker", "--queue", "gpu"]) != 0
    assert "--queue 'gpu': expected one of scheduler, floris, les" in capsys.readouterr().err


def test_keys_create_list_revoke(tmp_path, monkeypatch, capsys: pytest.CaptureFixture[str]) -> None:
    """The key is printed once and works until revoked; the database keeps only a digest."""
    from service.auth import authenticate, digest
    from service.db import session_scope, upgrade_database
    from service.settings import get_settings

    url = f"sqlite:///{tmp_path / 'mfbo.sqlite3'}"
    monkeypatch.setenv("MFBO_DATABASE_URL", url)
    get_settings.cache_clear()
    try:
        upgrade_database(url)
        assert main(["keys", "create", "--scope", "worker", "--owner", "alice"]) == 0
        key = capsys.readouterr().out.strip().splitlines()[-1]
        assert key.startswith("mfbo_") and len(key) > 40
        with session_scope(url) as session:
            principal = authenticate(session, key)
            assert (principal.owner, principal.scope) == ("alice", "worker")
        stored = b"".join(p.read_bytes() for p in tmp_path.glob("mfbo.sqlite3*"))  # + WAL
        assert digest(key).encode() in stored and key.encode() not in stored
        assert main(["keys", "list"]) == 0
        assert "worker  alice" in capsys.readouterr().out
        assert main(["keys", "revoke", str(principal.key_id)]) == 0
        with session_scope(url) as session:
            assert authenticate(session, key) is None
        assert main(["keys", "create"]) == 1  # no --owner
        assert "needs --owner" in capsys.readouterr().err
    finally:
        get_settings.cache_clear()


def test_progress_text_says_phase_time_left_and_se() -> None:
    from service.cli import progress_text

    assert progress_text(None) == "" and progress_text({}) == ""
    full = {
        "phase": "averaging",
        "fraction": 0.4,
        "eta_s": 1200.0,
        "eta_is_upper_bound": True,
        "worst_gain_se_relative": 0.0031,
        "target_se": 0.0025,
    }
    assert progress_text(full) == (
        "averaging 40 %, at most 20 min left, gain SE 0.31 % (target 0.25 %)"
    )
    assert progress_text({"phase": "precursor", "eta_s": 7200.0}) == "precursor, 2.0 h left"
