"""What the CLI reads and does, on the local store (SQL through service/db/queries.py and service/studies.py) or on a
server (the REST API), with the same answers: the CLI's commands print the same thing whichever it talks to."""

from __future__ import annotations

from collections import Counter
from datetime import UTC, datetime
from typing import TYPE_CHECKING, Any, Protocol

from .config import safe_url

if TYPE_CHECKING:
    from .config import Settings
    from .db.models import Study


def session_scope(url: str):
    from .db.session import session_scope  # SQLAlchemy is imported only when the local store is read

    return session_scope(url)


class NotFound(LookupError):
    """No such study (or case) where the CLI looked; the message says where."""


class Backend(Protocol):
    where: str  # the store or server, for messages

    def studies(self, name: str | None = None, limit: int = 50) -> list[dict]: ...
    def study(self, study_id: str) -> dict: ...
    def cases(self, study_id: str, state: str | None = None) -> list[dict]: ...
    def peaks(self, study_id: str, metrics: list[str] | None = None) -> dict[str, dict[str, float]]: ...
    def amplification(self, study_id: str, metric: str) -> list[dict]: ...
    def amplification_summary(self, study_id: str) -> dict: ...
    def amplification_reason(self, study_id: str, metric: str) -> str: ...
    def warnings(self, study_id: str) -> Counter: ...
    def cancel(self, study_id: str) -> None: ...
    def statistics(self, study_id: str, metric: str, of: str, percentiles: str | None, threshold: float | None,
                   confidence: float) -> dict: ...
    def sensitivity(self, study_id: str, metric: str, of: str, confidence: float) -> dict: ...
    def convergence(self, study_id: str, metric: str, of: str, percentiles: str | None, threshold: float | None,
                    confidence: float) -> dict: ...


def as_time(value: Any) -> datetime | None:
    """A UTC datetime from the store (naive in SQLite) or from the API (ISO 8601 text)."""
    if value is None or value == "":
        return None
    if isinstance(value, str):
        value = datetime.fromisoformat(value.replace("Z", "+00:00"))
    return value if value.tzinfo else value.replace(tzinfo=UTC)


def _warnings_of(cases: list[dict]) -> Counter:
    """Warning text -> number of cases whose result carries it (case rows list their result's warnings)."""
    found: Counter = Counter()
    for case in cases:
        for warning in case.get("warnings") or []:
            found[warning if isinstance(warning, str) else str(warning.get("message", warning))] += 1
    return found


class LocalBackend:
    """The SQL store on this machine (SQLite `./ttbi.db` of `ttbi run` by default, or any SQLAlchemy URL)."""

    def __init__(self, settings: Settings):
        self.settings = settings
        self.url = settings.database_url
        self.where = safe_url(self.url)

    def _study(self, session, study_id: str) -> Study:
        from .db.models import Study
        from .ids import MIN_PREFIX, AmbiguousId, study_id_of

        try:
            found = study_id_of(session, study_id)
        except AmbiguousId as error:
            raise NotFound(str(error)) from None
        if found is None:
            short = f" (give the whole id or at least {MIN_PREFIX} characters of it)" if len(study_id) < MIN_PREFIX else ""
            raise NotFound(f"no study {study_id} in {self.where}{short} (list them with 'ttbi studies')")
        return session.get(Study, found)

    def resolve(self, study_id: str) -> str:
        with session_scope(self.url) as session:
            return self._study(session, study_id).id

    def studies(self, name: str | None = None, limit: int = 50) -> list[dict]:
        from .db.queries import list_studies, study_summary

        with session_scope(self.url) as session:
            return [study_summary(session, s) for s in list_studies(session, name, limit)]

    def study(self, study_id: str) -> dict:
        from .db.queries import study_summary

        with session_scope(self.url) as session:
            study = self._study(session, study_id)
            return {**study_summary(session, study), "definition": study.definition}

    def cases(self, study_id: str, state: str | None = None) -> list[dict]:
        from .db.queries import case_row, study_cases

        with session_scope(self.url) as session:
            return [case_row(c) for c in study_cases(session, self._study(session, study_id).id, state)]

    def peaks(self, study_id: str, metrics: list[str] | None = None) -> dict[str, dict[str, float]]:
        from .db.queries import study_peaks

        with session_scope(self.url) as session:
            return study_peaks(session, self._study(session, study_id).id, metrics)

    def amplification(self, study_id: str, metric: str) -> list[dict]:
        from .db.queries import amplification

        with session_scope(self.url) as session:
            return amplification(session, self._study(session, study_id).id, metric)

    def amplification_summary(self, study_id: str) -> dict:
        from .db.queries import amplification_summary

        with session_scope(self.url) as session:
            return amplification_summary(session, self._study(session, study_id).id)

    def amplification_reason(self, study_id: str, metric: str) -> str:
        """Why the study has no amplification of `metric`, in one sentence."""
        from .db.queries import amplification_unavailable

        with session_scope(self.url) as session:
            return amplification_unavailable(session, self._study(session, study_id).id, metric)

    def warnings(self, study_id: str) -> Counter:
        return _warnings_of(self.cases(study_id))

    def statistics(self, study_id: str, metric: str, of: str, percentiles: str | None, threshold: float | None,
                   confidence: float) -> dict:
        """The statistics of a sampled study's metric (service/study_statistics.py): the body the API sends;
        StatisticsError names the parameter it cannot take."""
        from .study_statistics import parse_percentiles, study_statistics

        with session_scope(self.url) as session:
            return study_statistics(session, self._study(session, study_id), metric, of,
                                    parse_percentiles(percentiles), threshold, confidence)

    def sensitivity(self, study_id: str, metric: str, of: str, confidence: float) -> dict:
        from .study_statistics import study_sensitivity

        with session_scope(self.url) as session:
            return study_sensitivity(session, self._study(session, study_id), metric, of, confidence)

    def convergence(self, study_id: str, metric: str, of: str, percentiles: str | None, threshold: float | None,
                    confidence: float) -> dict:
        from .study_statistics import parse_percentiles, study_convergence

        with session_scope(self.url) as session:
            return study_convergence(session, self._study(session, study_id), metric, of,
                                     parse_percentiles(percentiles), threshold, confidence)

    def cancel(self, study_id: str) -> None:
        from .studies import cancel_study

        with session_scope(self.url) as session:
            cancel_study(session, self.settings, self._study(session, study_id).id)

    def delete(self, study_id: str) -> dict[str, int]:
        """Delete the study with this whole id (see service.studies.delete_study)."""
        from .studies import StudyNotFound, delete_study

        with session_scope(self.url) as session:
            try:
                return delete_study(session, study_id)
            except StudyNotFound:
                raise NotFound(f"no study {study_id} in {self.where} (list them with 'ttbi studies')") from None


class ServerError(RuntimeError):
    """An error answer of the API, as one line (status, title, detail); `errors` the fields a 422 names."""

    def __init__(self, message: str, status: int = 0, errors: list[dict] | None = None):
        super().__init__(message)
        self.status, self.errors = status, errors or []


class ServerBackend:
    """A running ttbi API (`ttbi serve` or a deployment), through its /api/v1 routes."""

    def __init__(self, server: str, token: str | None):
        import httpx

        headers = {"Authorization": f"Bearer {token}"} if token else {}
        self.where = server.rstrip("/")
        self.client = httpx.Client(base_url=self.where, headers=headers, timeout=30)

    def close(self) -> None:
        self.client.close()

    def _get(self, path: str, **params: Any) -> Any:
        return self._check(self.client.get(path, params={k: v for k, v in params.items() if v is not None}), path)

    def _check(self, response, path: str) -> Any:
        if response.status_code == 404 and "/studies/" in path:
            raise NotFound(f"no study {path.split('/studies/')[1].split('/')[0]} on {self.where}")
        if response.status_code >= 400:
            try:
                body = response.json()
            except ValueError:
                raise ServerError(f"{response.status_code}: {response.text[:200]}", response.status_code) from None
            raise ServerError(f"{response.status_code} {body.get('title', '')}: {body.get('detail', '')}",
                              response.status_code, body.get("errors") if isinstance(body, dict) else None)
        return response.json()

    def _pages(self, path: str, **params: Any) -> list[dict]:
        items: list[dict] = []
        cursor = None
        while True:
            body = self._get(path, **params, cursor=cursor)
            items += body["items"]
            cursor = body.get("next_cursor")
            if cursor is None:
                return items

    def resolve(self, study_id: str) -> str:
        return study_id

    def studies(self, name: str | None = None, limit: int = 50) -> list[dict]:
        return self._get("/api/v1/studies", name=name, limit=limit)["items"]

    def study(self, study_id: str) -> dict:
        return self._get(f"/api/v1/studies/{study_id}")

    def cases(self, study_id: str, state: str | None = None) -> list[dict]:
        return self._pages(f"/api/v1/studies/{study_id}/cases", state=state, limit=1000)

    def peaks(self, study_id: str, metrics: list[str] | None = None) -> dict[str, dict[str, float]]:
        self.study(study_id)  # 404 for an unknown study, not an empty table
        out: dict[str, dict[str, float]] = {}
        for row in self._pages("/api/v1/results", study_id=study_id, metric=",".join(metrics) if metrics else None,
                               limit=10000):
            out.setdefault(row["case_id"], {})[row["metric"]] = row["value"]
        return out

    def amplification(self, study_id: str, metric: str) -> list[dict]:
        return self._get(f"/api/v1/studies/{study_id}/amplification", metric=metric)["items"]

    def amplification_summary(self, study_id: str) -> dict:
        return self._get(f"/api/v1/studies/{study_id}/amplification-summary")

    def amplification_reason(self, study_id: str, metric: str) -> str:
        body = self._get(f"/api/v1/studies/{study_id}/amplification", metric=metric)
        return body.get("reason") or "the server gave no reason"

    def warnings(self, study_id: str) -> Counter:
        return _warnings_of(self.cases(study_id))

    def _refusal(self, path: str, **params: Any) -> Any:
        """GET, with a 422 that names a parameter raised as StatisticsError (as the local store raises it)."""
        from .study_statistics import StatisticsError

        try:
            return self._get(path, **params)
        except ServerError as error:
            if error.status == 422 and error.errors:
                raise StatisticsError(error.errors[0]["field"], error.errors[0]["message"]) from None
            raise

    def statistics(self, study_id: str, metric: str, of: str, percentiles: str | None, threshold: float | None,
                   confidence: float) -> dict:
        return self._refusal(f"/api/v1/studies/{study_id}/statistics", metric=metric, of=of,
                             percentiles=percentiles or None, threshold=threshold, confidence=confidence)

    def sensitivity(self, study_id: str, metric: str, of: str, confidence: float) -> dict:
        return self._refusal(f"/api/v1/studies/{study_id}/sensitivity", metric=metric, of=of, confidence=confidence)

    def convergence(self, study_id: str, metric: str, of: str, percentiles: str | None, threshold: float | None,
                    confidence: float) -> dict:
        return self._refusal(f"/api/v1/studies/{study_id}/convergence", metric=metric, of=of,
                             percentiles=percentiles or None, threshold=threshold, confidence=confidence)

    def cancel(self, study_id: str) -> None:
        self._check(self.client.post(f"/api/v1/studies/{study_id}/cancel"), f"/studies/{study_id}")

    def retry(self, study_id: str) -> int:
        return self._check(self.client.post(f"/api/v1/studies/{study_id}/retry"), f"/studies/{study_id}")["requeued"]

    def extend(self, study_id: str, samples: int) -> str:
        """The id of a new study of `study_id` with `samples` samples (POST /studies/{id}/extend); StudyError naming
        the field the server refused."""
        from .study import StudyError

        try:
            return self._check(self.client.post(f"/api/v1/studies/{study_id}/extend", json={"samples": samples}),
                               f"/studies/{study_id}")["id"]
        except ServerError as error:
            if error.status == 422 and error.errors:
                raise StudyError(error.errors[0]["field"], error.errors[0]["message"]) from None
            raise
