"""The dashboard in headless Chromium while a real study runs through real workers.

The stack is what ``mfbo up`` starts (the server and one worker per queue, on a temporary
SQLite file and the embedded broker). Every request the pages make to anything but this
server is refused and counted, so the pages must work offline. Screenshots of each page go
to the test's output folder.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from playwright.sync_api import Browser, Page, sync_playwright

from service.cli import Cluster, free_port
from service.client import MfboClient
from tests.dashboard.conftest import case, chromium_or_skip

pytestmark = [pytest.mark.integration, pytest.mark.timeout(120)]

POLL_MS = 500
#: Ten turbines, sequential: each BO step is a 10-d GP fit, so the study runs for a while.
LIVE_SPEC = {
    **case(
        "horns_rev_row.yaml",
        max_evaluations={"gch": 400},
        tolerance_deg=0.001,  # no convergence within the test: it is paused and cancelled
        finish={"evaluations": 0},
    ),
    "name": "row-live",
}
LIVE_SPEC["fidelities"] = [{**LIVE_SPEC["fidelities"][0], "initial_points": 20}]

CONVERGENCE_POINTS = """() => {
  const div = document.getElementById('plot-convergence');
  return div && div.data ? div.data.filter(t => t.mode === 'markers')
    .reduce((n, t) => n + t.x.length, 0) : 0;
}"""


@pytest.fixture(scope="module")
def stack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[str, str]]:
    """``(url, admin key)`` of the stack (the key its server's first start wrote)."""
    state = tmp_path_factory.mktemp("dashboard-stack")
    env = {
        "MFBO_DATABASE_URL": f"sqlite:///{state / 'mfbo.sqlite3'}",
        "MFBO_BROKER_URL": f"sqla+sqlite:///{state / 'broker.sqlite3'}",
        "MFBO_BEAT_SCHEDULE_PATH": str(state / "celerybeat-schedule"),
        "MFBO_LOCAL_KEY_PATH": str(state / "api-key"),
    }
    with Cluster("127.0.0.1", free_port("127.0.0.1"), env=env, log_dir=state / "logs") as c:
        yield c.url, (state / "api-key").read_text().strip()


@pytest.fixture(scope="module")
def browser() -> Iterator[Browser]:
    path = chromium_or_skip()
    with sync_playwright() as playwright:
        browser = playwright.chromium.launch(executable_path=path, args=["--no-sandbox"])
        yield browser
        browser.close()


@pytest.fixture
def page(browser: Browser, stack: tuple[str, str]) -> Iterator[tuple[Page, list[str], list[str]]]:
    """A page that may only talk to the stack, with the API key typed into its field (as a
    user would): ``(page, refused_urls, console_errors)``. No URL it asks for holds the key."""
    url, key = stack
    context = browser.new_context(viewport={"width": 1400, "height": 1000})
    page = context.new_page()
    refused: list[str] = []
    errors: list[str] = []
    asked: list[str] = []

    def only_local(route: Any) -> None:
        asked.append(route.request.url)
        if route.request.url.startswith(url):
            route.continue_()
        else:
            refused.append(route.request.url)
            route.abort()

    def console(message: Any) -> None:
        # a 4xx answer the page shows to the user (no key yet, a refused spec) is no page error
        if message.type == "error" and "responded with a status of 4" not in message.text:
            errors.append(message.text)

    page.route("**/*", only_local)
    page.on("console", console)
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(f"{url}/?poll_ms={POLL_MS}#/")
    page.wait_for_selector("#message:has-text('API key')")  # without a key: told what to do
    page.fill("#api-key", key)
    page.click("#key-form button")
    page.wait_for_selector("#case-select option", state="attached")
    assert page.is_hidden("#message")
    yield page, refused, errors
    assert not any(key in u for u in asked), "the API key went into a URL"
    context.close()


def shot(page: Page, tmp_path: Path, name: str, full_page: bool = True) -> None:
    page.screenshot(path=str(tmp_path / f"{name}.png"), full_page=full_page)


def test_study_list_creates_a_study_and_shows_it(
    page: tuple[Page, list[str], list[str]], tmp_path: Path
) -> None:
    page, refused, errors = page
    page.wait_for_selector("#case-select option[value='two_turbines_mf.yaml']", state="attached")
    page.select_option("#case-select", "two_turbines_mf.yaml")
    page.fill("#f-name", "from-the-form")
    page.click("#create-button")
    page.wait_for_selector("#create-result a")
    row = page.locator("tr.study-row", has_text="from-the-form")
    row.wait_for()
    # it runs through the workers to the end; the list follows it without a reload
    row.locator(".c-status", has_text="completed").wait_for(timeout=90_000)
    gain = float(row.locator(".c-gain").inner_text().split()[0])
    assert 0.3 < gain < 3.0  # two turbines 7D apart: the gain of steering the first one
    assert "gauss:" in row.locator(".c-fidelities").inner_text()
    assert row.locator("button.action-pause").is_disabled()
    # a bad spec is refused with the server's message where it was typed
    page.click("#create-form summary")
    spec = page.input_value("#f-spec").replace('"wake_model": "gauss"', '"wake_model": "gausss"')
    page.fill("#f-spec", spec)
    page.click("#create-button")
    page.wait_for_selector("#create-result.err")
    assert "unknown" in page.inner_text("#create-result")
    assert "fidelities[0].wake_model" in page.inner_text("#create-result")
    shot(page, tmp_path, "study-list")
    # its page: both fidelities in the surrogate (mean, band and data each) and the turbine
    # efficiencies, the paper's two-turbine figures
    row.locator(".c-name a").click()
    page.wait_for_selector("#s-status.completed")
    page.wait_for_function(
        "() => document.getElementById('plot-surrogate').data?.filter("
        "t => (t.name || '').endsWith(' mean')).length === 2",
        timeout=30_000,
    )
    page.wait_for_function(
        "() => document.getElementById('plot-turbines').data?.length === 2", timeout=30_000
    )
    page.wait_for_function(
        "() => document.getElementById('plot-flow').data?.[0]?.type === 'heatmap'",
        timeout=30_000,
    )
    shot(page, tmp_path, "study-page-mf")
    assert not refused and not errors, (refused, errors)


def test_study_page_grows_while_running_and_pauses_and_resumes(
    page: tuple[Page, list[str], list[str]], stack: tuple[str, str], tmp_path: Path
) -> None:
    page, refused, errors = page
    url, key = stack
    with MfboClient(url, api_key=key) as client:
        study = client.submit(LIVE_SPEC)
        # the list's buttons steer it too
        row = page.locator(f"tr.study-row[data-id='{study['id']}']")
        row.locator("button.action-pause:enabled").click()
        row.locator(".c-status", has_text="paused").wait_for()
        assert client.get(study["id"])["status"] == "paused"
        row.locator("button.action-resume:enabled").click()
        row.locator(".c-status", has_text="running").wait_for()
        row.locator(".c-name a").click()
        page.wait_for_selector("#s-name")
        # the initial design (20 + baseline) is plotted, then the BO steps add points
        page.wait_for_function(f"({CONVERGENCE_POINTS})() >= 21", timeout=60_000)
        first = page.evaluate(CONVERGENCE_POINTS)
        # the initial design is plotted from the first evaluation on (once the baseline is in)
        assert (
            page.evaluate("Math.min(...document.getElementById('plot-convergence').data[0].x)") == 1
        )
        page.wait_for_function(f"({CONVERGENCE_POINTS})() > {first}", timeout=60_000)
        rows = page.locator("#evaluations tbody tr").count()
        assert rows >= first + 1
        # the surrogate slice and the flow field appear (computed once per state)
        page.wait_for_function(
            "() => document.getElementById('plot-surrogate').data?.length > 3", timeout=60_000
        )
        page.wait_for_function(
            "() => document.getElementById('plot-flow').data?.[0]?.type === 'heatmap'",
            timeout=60_000,
        )
        page.wait_for_function(
            "() => document.getElementById('plot-layout').data?.length === 11", timeout=30_000
        )
        # pause: the page says so, and once in-flight work is in, nothing more is added. A
        # proposal written just before the pause and not claimed yet stays queued (resume
        # sends it again): only the running ones have to finish.
        page.click("#s-actions button.action-pause")
        page.wait_for_selector("#s-status.paused")
        assert client.get(study["id"])["status"] == "paused"
        page.wait_for_function(
            "() => !document.querySelector('#evaluations tbody tr.ev-running')",
            timeout=30_000,
        )
        polls = int(page.evaluate("document.body.dataset.polls"))
        paused_at = page.evaluate(CONVERGENCE_POINTS)
        page.wait_for_function(f"Number(document.body.dataset.polls) >= {polls + 3}")
        assert page.evaluate(CONVERGENCE_POINTS) == paused_at
        shot(page, tmp_path, "study-page")
        # resume: it grows again
        page.click("#s-actions button.action-resume")
        page.wait_for_selector("#s-status.running")
        page.wait_for_function(f"({CONVERGENCE_POINTS})() > {paused_at}", timeout=60_000)
        client.cancel(study["id"])
        page.wait_for_selector("#s-status.cancelled")
    assert not refused and not errors, (refused, errors)


def test_a_running_evaluation_shows_the_progress_it_reports(
    page: tuple[Page, list[str], list[str]], stack: tuple[str, str], tmp_path: Path
) -> None:
    """An evaluation's heartbeats carry its progress (what the LES worker reads from a run's
    status.json, or what an external evaluator sends): the study page shows it by the run."""
    page, refused, errors = page
    url, key = stack
    spec = case("two_turbines.yaml")
    spec["name"] = "progress-shown"
    spec["fidelities"] = [{"name": "ext", "evaluator": "external", "initial_points": 2}]
    spec["optimizer"]["max_evaluations"] = {"ext": 10}
    with MfboClient(url, api_key=key) as client:
        study = client.submit(spec)
        claimed = client.claim(study["id"], "ext", "cluster-a", lease_s=600)
        client.heartbeat(
            claimed["id"],
            "cluster-a",
            lease_s=600,
            progress={
                "phase": "averaging",
                "fraction": 0.4,
                "eta_s": 1200.0,
                "eta_is_upper_bound": True,
                "worst_gain_se_relative": 0.0031,
                "target_se": 0.0025,
            },
        )
        page.goto(f"{url}/?poll_ms={POLL_MS}#/study/{study['id']}")
        item = page.locator("#workers li.worker-run", has_text=f"evaluation {claimed['id']}")
        item.wait_for(timeout=30_000)
        text = item.inner_text()
        assert "averaging 40 %" in text and "at most 20 min left" in text, text
        assert "gain SE 0.31 % (target 0.25 %)" in text, text
        # a later heartbeat's progress replaces it on the page
        client.heartbeat(
            claimed["id"],
            "cluster-a",
            lease_s=600,
            progress={"phase": "averaging", "fraction": 0.9},
        )
        page.locator("#workers li.worker-run", has_text="averaging 90 %").wait_for(timeout=30_000)
        shot(page, tmp_path, "progress", full_page=False)
        client.cancel(study["id"])
    assert not refused and not errors, (refused, errors)


def test_a_study_exported_from_its_page_imports_from_the_list(
    page: tuple[Page, list[str], list[str]], stack: tuple[str, str], tmp_path: Path
) -> None:
    """The study page's "export JSON" saves the study's document; the list page's Import
    reads it back as a new, paused study with the same evaluations; a file that is no study
    document is refused with the server's message by the form."""
    page, refused, errors = page
    url, key = stack
    spec = case("two_turbines.yaml")
    spec["name"] = "moved-between-servers"
    spec["fidelities"] = [{"name": "ext", "evaluator": "external", "initial_points": 2}]
    spec["optimizer"]["max_evaluations"] = {"ext": 10}
    with MfboClient(url, api_key=key) as client:
        study = client.submit(spec)
        for powers in ([2.0e6, 1.1e6], [1.9e6, 1.3e6]):
            claimed = client.claim(study["id"], "ext", "cluster-a", lease_s=600)
            client.result(claimed["id"], "cluster-a", powers)
        page.goto(f"{url}/?poll_ms={POLL_MS}#/study/{study['id']}")
        page.wait_for_selector("#s-status.running")
        with page.expect_download() as download:
            page.click("#s-actions button.action-export")
        saved = tmp_path / download.value.suggested_filename
        download.value.save_as(saved)
        assert saved.name == f"study-{study['id']}.json"
        document = json.loads(saved.read_text())
        assert document["format"] == "mfbo-study" and len(document["evaluations"]) == 3

        page.goto(f"{url}/?poll_ms={POLL_MS}#/")
        page.set_input_files("#import-file", str(saved))
        page.click("#import-button")
        page.wait_for_selector("#import-result a")
        assert "(paused: resume it to go on)" in page.inner_text("#import-result")
        new_id = int(page.inner_text("#import-result a").split()[-1])
        row = page.locator(f"tr.study-row[data-id='{new_id}']")
        row.locator(".c-status", has_text="paused").wait_for(timeout=30_000)
        assert row.locator("button.action-resume").is_enabled()
        imported = client.evaluations(new_id)
        assert [e["farm_power"] for e in imported] == [
            e["farm_power"] for e in client.evaluations(study["id"])
        ]
        shot(page, tmp_path, "imported", full_page=False)

        bad = tmp_path / "not-a-study.json"
        bad.write_text(json.dumps({"study": {"name": "x"}, "evaluations": []}))
        page.set_input_files("#import-file", str(bad))
        page.click("#import-button")
        page.wait_for_selector("#import-result.err")
        assert "study.spec" in page.inner_text("#import-result")
        client.cancel(study["id"])
        client.cancel(new_id)
    assert not refused and not errors, (refused, errors)


def test_a_noisy_study_shows_the_surrogates_pick(
    page: tuple[Page, list[str], list[str]], stack: tuple[str, str], tmp_path: Path
) -> None:
    """The D/8 SF arm's record, imported: its page names the surrogate's pick among the LES
    runs (15.51 deg) beside its largest run (14.85 deg), as ``mfbo recommend`` does."""
    page, refused, errors = page
    url, key = stack
    record = Path(__file__).resolve().parents[2] / "bench" / "records" / "study_sf_session10.json"
    with MfboClient(url, api_key=key) as client:
        study = client.import_study(json.loads(record.read_text()))
        page.goto(f"{url}/?poll_ms={POLL_MS}#/study/{study['id']}")
        page.wait_for_selector("#s-status.paused")
        page.wait_for_selector("#s-recommend:has-text('recommended [15.51]°')", timeout=60_000)
        text = page.inner_text("#s-recommend")
        assert "surrogate η 1.002" in text and "the largest run, [14.85]°" in text, text
        shot(page, tmp_path, "recommendation", full_page=False)
        client.cancel(study["id"])
    assert not refused and not errors, (refused, errors)


def test_docs_and_redoc_render_offline(
    page: tuple[Page, list[str], list[str]], stack: tuple[str, str], tmp_path: Path
) -> None:
    page, refused, errors = page
    url, _ = stack
    page.goto(f"{url}/docs")
    page.wait_for_selector(".swagger-ui .info .title", timeout=30_000)
    assert "windfarm-mfbo" in page.inner_text(".swagger-ui .info .title")
    page.get_by_text("/api/v1/studies/{study_id}/pause").first.wait_for()
    shot(page, tmp_path, "docs", full_page=False)
    page.goto(f"{url}/redoc")
    page.wait_for_selector("h1:has-text('windfarm-mfbo')", timeout=30_000)
    shot(page, tmp_path, "redoc", full_page=False)
    assert not refused, refused
    assert not errors, errors
