"""Every error as an RFC 9457 problem (application/problem+json), with the fields named for 422."""

from __future__ import annotations

import logging
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from sqlalchemy.exc import DataError, DBAPIError, IntegrityError, InterfaceError, OperationalError
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.routing import Match

from solver.model import error_message

from ..filters import FilterError
from ..ids import AmbiguousId
from ..plot_kinds import PlotError
from ..study import StudyError
from ..study_statistics import StatisticsError

log = logging.getLogger("ttbi.api")
PROBLEM = "application/problem+json"
TITLES = {400: "Bad request", 401: "Unauthorized", 403: "Forbidden", 404: "Not found", 405: "Method not allowed",
          406: "Not acceptable", 409: "Conflict", 413: "Request too large", 422: "Invalid request",
          503: "Service unavailable"}
RETRY_AFTER_SECONDS = 2  # a lost database connection is usually back by then (pool_pre_ping reconnects)


def problem(status: int, title: str, detail: str, headers: dict[str, str] | None = None, **extra: Any) -> JSONResponse:
    return JSONResponse({"type": "about:blank", "title": title, "status": status, "detail": detail, **extra},
                        status_code=status, media_type=PROBLEM, headers=headers)


class ProblemError(Exception):
    """An error answer raised where no response can be returned (a dependency): answered as problem(...)."""

    def __init__(self, status: int, title: str, detail: str, **extra: Any):
        super().__init__(detail)
        self.status, self.title, self.detail, self.extra = status, title, detail, extra


REQUEST_PARTS = ("body", "query", "path", "header", "cookie")


def field_errors(errors: list[dict], request: bool = False) -> list[dict[str, str]]:
    """[{field, message}] from pydantic errors; for a request, without the part of the request (query, body...)."""
    out = []
    for e in errors:
        loc = list(e["loc"])
        if request and loc and loc[0] in REQUEST_PARTS:
            loc = loc[1:]
        out.append({"field": ".".join(str(p) for p in loc) or "body", "message": error_message(e)})
    return out


def install(app: FastAPI) -> None:
    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, exc: StarletteHTTPException):
        response = problem(exc.status_code, TITLES.get(exc.status_code, "Error"), str(exc.detail))
        response.headers.update(exc.headers or {})
        if exc.status_code == 405:  # Starlette names only the first matching route's methods
            allowed = set()
            for route in app.router.routes:
                if route.matches(request.scope)[0] != Match.NONE:
                    allowed |= set(getattr(route, "methods", None) or ())
            response.headers["Allow"] = ", ".join(sorted(allowed))
        return response

    @app.exception_handler(RequestValidationError)
    async def _validation(_: Request, exc: RequestValidationError):
        errors = field_errors(list(exc.errors()), request=True)
        return problem(422, "Invalid request", "; ".join(f"{e['field']}: {e['message']}" for e in errors),
                       errors=errors)

    @app.exception_handler(ProblemError)
    async def _problem(_: Request, exc: ProblemError):
        return problem(exc.status, exc.title, exc.detail, **exc.extra)

    @app.exception_handler(StudyError)
    async def _study(_: Request, exc: StudyError):
        return problem(422, "Invalid study", str(exc), errors=[{"field": exc.field, "message": exc.message}])

    @app.exception_handler(AmbiguousId)
    async def _ambiguous(_: Request, exc: AmbiguousId):
        return problem(422, "Ambiguous id", str(exc), errors=[{"field": exc.field, "message": str(exc)}],
                       matches=exc.matches)

    @app.exception_handler(FilterError)
    async def _filter(_: Request, exc: FilterError):
        return problem(422, "Invalid filter", str(exc), errors=[{"field": exc.field, "message": exc.message}],
                       valid=exc.valid)

    @app.exception_handler(PlotError)
    async def _plot(_: Request, exc: PlotError):
        return problem(422, "Cannot draw this plot", str(exc), errors=[{"field": exc.field, "message": exc.message}])

    @app.exception_handler(StatisticsError)
    async def _statistics(_: Request, exc: StatisticsError):
        return problem(422, "No statistics", str(exc), errors=[{"field": exc.field, "message": exc.message}])

    @app.exception_handler(DataError)
    async def _data(_: Request, exc: DataError):
        return problem(422, "Invalid filter", "a filter value does not fit the stored values (e.g. a numeric range "
                       "min./max. on an axis whose values are not numbers)")

    @app.exception_handler(IntegrityError)
    async def _integrity(_: Request, exc: IntegrityError):
        log.warning("integrity error: %s", exc.orig)
        return problem(409, "Conflict", "the store refused the change (a concurrent change to the same rows); "
                       "repeat the request")

    async def _unavailable(_: Request, exc: DBAPIError):
        log.warning("database unavailable: %s", type(exc.orig).__name__ if exc.orig else exc)
        return problem(503, "Service unavailable", "the database connection was lost during the request; repeat it "
                       f"in {RETRY_AFTER_SECONDS} s",
                       headers={"Retry-After": str(RETRY_AFTER_SECONDS)})

    app.add_exception_handler(OperationalError, _unavailable)
    app.add_exception_handler(InterfaceError, _unavailable)

    @app.exception_handler(DBAPIError)
    async def _dbapi(request: Request, exc: DBAPIError):
        if exc.connection_invalidated:
            return await _unavailable(request, exc)
        log.exception("database error")
        return problem(500, "Internal error", "an unexpected error occurred; it has been logged")

    @app.exception_handler(Exception)
    async def _unexpected(_: Request, exc: Exception):
        log.exception("unhandled error")
        return problem(500, "Internal error", "an unexpected error occurred; it has been logged")
