"""Python client for the MFBO REST API (``/api/v1``), used by the CLI and batch scripts.

Example:
    >>> client = MfboClient("http://127.0.0.1:8000")
    >>> study = client.submit("cases/two_turbines_mf.yaml")
    >>> summary = client.wait(study["id"])
    >>> summary["best"]["yaw_deg"]

Every method raises :class:`MfboError` carrying the server's message when the server answers
with an error, or a message naming the URL when the server cannot be reached.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import httpx

DEFAULT_URL = "http://127.0.0.1:8000"
API_PREFIX = "/api/v1"
TERMINAL_STATUSES = frozenset({"completed", "failed", "cancelled"})


def default_url() -> str:
    """The server URL to use when none is given: ``MFBO_URL``, else the local server."""
    return os.environ.get("MFBO_URL") or DEFAULT_URL


def default_api_key() -> str | None:
    """The API key to use when none is given: ``MFBO_API_KEY``, else the embedded default's
    local key file (``MFBO_LOCAL_KEY_PATH``, default ``var/api-key``), if there is one."""
    key = os.environ.get("MFBO_API_KEY")
    if key:
        return key.strip()
    path = Path(os.environ.get("MFBO_LOCAL_KEY_PATH") or "var/api-key")
    try:
        return path.read_text().strip() or None
    except OSError:
        return None


class MfboError(RuntimeError):
    """An error answered by the server (or no answer at all).

    Attributes:
        status_code: HTTP status of the answer, or ``None`` when the server was unreachable.
        message: what the server said was wrong.
        detail: the server's full JSON error body (may hold a list of ``problems``).
    """

    def __init__(
        self, message: str, status_code: int | None = None, detail: Any | None = None
    ) -> None:
        super().__init__(message if status_code is None else f"HTTP {status_code}: {message}")
        self.status_code = status_code
        self.message = message
        self.detail = detail


def _spec_payload(spec: dict[str, Any] | str | Path) -> tuple[bytes, str]:
    """Turn a spec (mapping, path to a YAML/JSON file, or YAML/JSON text) into a request body.

    Returns:
        The body and its content type (``application/json`` or ``application/yaml``).
    """
    if isinstance(spec, dict):
        return json.dumps(spec).encode(), "application/json"
    looks_like_text = isinstance(spec, str) and ("\n" in spec or spec.lstrip()[:1] == "{")
    if looks_like_text:
        text = str(spec)
    else:
        path = Path(spec)
        if not path.is_file():
            raise MfboError(f"spec file {str(path)!r} does not exist")
        text = path.read_text()
    content_type = "application/json" if text.lstrip()[:1] == "{" else "application/yaml"
    return text.encode(), content_type


class MfboClient:
    """A thin, synchronous client for the MFBO service.

    Args:
        url: server root, e.g. ``http://127.0.0.1:8000`` (default: ``MFBO_URL`` or the local
            server).
        timeout: per-request timeout [s].
        transport: optional httpx transport (e.g. for talking to an in-process ASGI app).
        api_key: the key sent with every request (``Authorization: Bearer``); default
            :func:`default_api_key`.
        retries: how often a request is tried again while the server answers 503 (its
            database unreachable) or cannot be connected to.
    """

    def __init__(
        self,
        url: str | None = None,
        timeout: float = 30.0,
        transport: httpx.BaseTransport | None = None,
        api_key: str | None = None,
        retries: int = 4,
    ) -> None:
        self.url = (url or default_url()).rstrip("/")
        self.retries = retries
        key = api_key or default_api_key()
        headers = {"Authorization": f"Bearer {key}"} if key else {}
        self._http = httpx.Client(
            base_url=self.url + API_PREFIX, timeout=timeout, transport=transport, headers=headers
        )

    def close(self) -> None:
        """Close the underlying HTTP connection pool."""
        self._http.close()

    def __enter__(self) -> MfboClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- plumbing -------------------------------------------------------------------------------
    def _request(self, method: str, path: str, **kwargs: Any) -> httpx.Response:
        """One request, tried again with a growing wait while the server says it is
        unavailable (503: nothing was changed), cannot be connected to, or drops the
        connection (a server restarting). Every endpoint is safe to repeat: reads change
        nothing, a repeated result is refused (409) with the first one kept, and a claim
        whose answer was lost only leaves a lease that runs out."""
        for attempt in range(self.retries + 1):
            wait = min(0.5 * 2**attempt, 8.0)
            try:
                response = self._http.request(method, path, **kwargs)
            except httpx.TransportError as exc:
                if attempt < self.retries:
                    time.sleep(wait)
                    continue
                what = (
                    "cannot reach"
                    if isinstance(exc, httpx.ConnectError)
                    else "lost the connection to"
                )
                raise MfboError(
                    f"{what} the MFBO server at {self.url} ({exc.__class__.__name__}: {exc}); "
                    "start it with `mfbo up` or `mfbo serve`, or pass --url / set MFBO_URL"
                ) from exc
            if response.status_code != 503 or attempt == self.retries:
                break
            time.sleep(float(response.headers.get("retry-after", wait)))
        if response.status_code >= 400:
            try:
                body = response.json()
            except ValueError:
                body = None
            message = body.get("message") if isinstance(body, dict) else None
            if not message and isinstance(body, dict) and "detail" in body:
                message = str(body["detail"])
            if response.status_code == 401:
                message = (
                    f"{message or 'unauthorized'}; give a key with MFBO_API_KEY (mfbo keys "
                    "create makes one) or run where the embedded server wrote var/api-key"
                )
            raise MfboError(
                message or response.text or response.reason_phrase,
                status_code=response.status_code,
                detail=body,
            )
        return response

    def _json(self, method: str, path: str, **kwargs: Any) -> Any:
        response = self._request(method, path, **kwargs)
        if response.status_code == 204 or not response.content:
            return None
        return response.json()

    # -- studies --------------------------------------------------------------------------------
    def submit(self, spec: dict[str, Any] | str | Path) -> dict[str, Any]:
        """Create a study.

        Args:
            spec: the study spec as a mapping, a path to a YAML/JSON file, or YAML/JSON text.

        Returns:
            The created study (``id``, ``status``, ...).
        """
        body, content_type = _spec_payload(spec)
        return self._json("POST", "/studies", content=body, headers={"Content-Type": content_type})

    def import_study(
        self, document: dict[str, Any] | str | Path, owner: str | None = None
    ) -> dict[str, Any]:
        """Import a study from an exported JSON document (``export(id, format="json")``, here
        or on another server): a new study with the same spec, seed, evaluations and engine
        state. An unfinished one comes back paused: :meth:`resume` runs it.

        Args:
            document: the document as a mapping, JSON text, or a path to a JSON file.
            owner: admin keys only: the user the study is for.
        """
        if isinstance(document, Path) or (
            isinstance(document, str) and not document.lstrip().startswith("{")
        ):
            document = Path(document).read_text()
        body = document if isinstance(document, str) else json.dumps(document)
        return self._json(
            "POST",
            "/studies/import",
            content=body.encode(),
            headers={"Content-Type": "application/json"},
            params={"owner": owner} if owner else None,
        )

    def get(self, study_id: int) -> dict[str, Any]:
        """The study's status, best yaw, efficiency and gain, counts and cost, convergence."""
        return self._json("GET", f"/studies/{study_id}")

    def list(self, status: str | None = None) -> list[dict[str, Any]]:
        """All studies (newest first), optionally only those with one ``status``."""
        params = {"status": status} if status else None
        return self._json("GET", "/studies", params=params)

    def pause(self, study_id: int) -> dict[str, Any]:
        """Pause a study: evaluations in flight finish, nothing new is proposed."""
        return self._json("POST", f"/studies/{study_id}/pause")

    def resume(self, study_id: int) -> dict[str, Any]:
        """Resume a paused study."""
        return self._json("POST", f"/studies/{study_id}/resume")

    def cancel(self, study_id: int) -> dict[str, Any]:
        """Cancel a study for good."""
        return self._json("POST", f"/studies/{study_id}/cancel")

    def delete(self, study_id: int) -> None:
        """Delete a study and everything stored for it."""
        self._json("DELETE", f"/studies/{study_id}")

    def evaluations(self, study_id: int, after: int = 0) -> list[dict[str, Any]]:
        """The study's evaluations with an id greater than ``after`` (incremental polling)."""
        return self._json("GET", f"/studies/{study_id}/evaluations", params={"after": after})

    def evaluation(self, evaluation_id: int) -> dict[str, Any]:
        """One evaluation."""
        return self._json("GET", f"/evaluations/{evaluation_id}")

    def recommendation(self, study_id: int) -> dict[str, Any] | None:
        """The yaw set to use (``GET /studies/{id}/recommendation``), or None before there
        is one: ``method``, ``x``, ``yaw_deg``, ``efficiency``, ``efficiency_std``, ..."""
        return self._request("GET", f"/studies/{study_id}/recommendation").json()

    def export(self, study_id: int, format: str = "json") -> str:
        """The study's evaluations as CSV or JSON text (``format`` is ``csv`` or ``json``)."""
        response = self._request("GET", f"/studies/{study_id}/export", params={"format": format})
        return response.text

    def wait(
        self,
        study_id: int,
        poll_s: float = 0.5,
        timeout_s: float | None = None,
        progress: Callable[[dict[str, Any]], None] | None = None,
    ) -> dict[str, Any]:
        """Poll a study until it is completed, failed or cancelled.

        Args:
            study_id: the study to follow.
            poll_s: seconds between polls.
            timeout_s: give up (``MfboError``) after this many seconds; ``None`` waits forever.
            progress: called with the study after every poll (e.g. to move a progress bar).

        Returns:
            The study in its final state.
        """
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        while True:
            study = self.get(study_id)
            if progress is not None:
                progress(study)
            if study["status"] in TERMINAL_STATUSES:
                return study
            if deadline is not None and time.monotonic() > deadline:
                raise MfboError(
                    f"study {study_id} is still {study['status']!r} after {timeout_s:g} s"
                )
            time.sleep(poll_s)

    # -- external evaluators (ask / tell) -------------------------------------------------------
    def claim(
        self, study_id: int, fidelity: str, worker: str, lease_s: float = 600.0
    ) -> dict[str, Any] | None:
        """Lease the next queued evaluation of ``fidelity``; ``None`` when none is queued."""
        response = self._request(
            "POST",
            f"/studies/{study_id}/claims",
            json={"fidelity": fidelity, "worker": worker, "lease_s": lease_s},
        )
        if response.status_code == 204:
            return None
        return response.json()

    def heartbeat(
        self,
        evaluation_id: int,
        worker: str,
        lease_s: float = 600.0,
        progress: dict[str, Any] | None = None,
    ) -> dict[str, Any]:
        """Extend the lease on a running evaluation; ``progress`` (JSON, e.g. ``{"fraction":
        0.4, "eta_s": 900}``) is kept as its progress and shown on the dashboard."""
        body: dict[str, Any] = {"worker": worker, "lease_s": lease_s}
        if progress is not None:
            body["progress"] = progress
        return self._json("POST", f"/evaluations/{evaluation_id}/heartbeat", json=body)

    def result(
        self,
        evaluation_id: int,
        worker: str,
        turbine_powers: Sequence[float],
        wall_time: float = 0.0,
        core_seconds: float = 0.0,
        extra: dict[str, Any] | None = None,
    ) -> dict[str, Any]:
        """Report a finished evaluation: per-turbine power [W], wall time [s], cost [core s]."""
        body: dict[str, Any] = {
            "worker": worker,
            "turbine_powers": [float(p) for p in turbine_powers],
            "wall_time": wall_time,
            "core_seconds": core_seconds,
            "extra": extra or {},
        }
        return self._json("POST", f"/evaluations/{evaluation_id}/result", json=body)

    def failure(self, evaluation_id: int, worker: str, error: str) -> dict[str, Any]:
        """Report that an evaluation failed, with the error text."""
        return self._json(
            "POST",
            f"/evaluations/{evaluation_id}/failure",
            json={"worker": worker, "error": error},
        )

    # -- operations -----------------------------------------------------------------------------
    def health(self) -> dict[str, Any]:
        """The server's health check (database and broker reachable)."""
        return self._json("GET", "/healthz")

    def metrics(self) -> str:
        """Prometheus text exposition of studies, evaluations and queue depth."""
        return self._request("GET", "/metrics").text
