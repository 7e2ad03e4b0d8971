"""Probes: /healthz (the process answers) and /readyz (database and broker reachable). Open without a token."""

from __future__ import annotations

import asyncio

from fastapi import APIRouter
from starlette.types import ASGIApp, Receive, Scope, Send

from ...config import Settings
from ...db.queries import database_reachable
from ...db.session import session_scope
from ..deps import SettingsDep
from ..errors import problem
from ..schemas import Health, Problem, Ready

router = APIRouter(tags=["health"])


@router.get("/healthz", operation_id="healthz", response_model=Health)
async def healthz() -> Health:
    # async and without I/O: answers even when every worker thread is busy (HealthProbe answers it first)
    return Health(status="ok")


class HealthProbe:
    """Answers GET /healthz before routing and dependency resolution: the probe of a load balancer costs the event
    loop a few microseconds, so it does not wait behind the requests and event streams the process is busy with.
    The same answer as the route above, which documents it in the OpenAPI; installed inside the request-id and
    latency middleware."""

    BODY = Health(status="ok").model_dump_json().encode()
    ROUTE = next(r for r in router.routes if getattr(r, "path", None) == "/healthz")  # the metrics' route label

    def __init__(self, app: ASGIApp):
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] == "http" and scope["path"] == "/healthz" and scope["method"] in ("GET", "HEAD"):
            scope["route"] = self.ROUTE
            await send({"type": "http.response.start", "status": 200,
                        "headers": [(b"content-type", b"application/json"),
                                    (b"content-length", str(len(self.BODY)).encode())]})
            await send({"type": "http.response.body", "body": self.BODY if scope["method"] == "GET" else b""})
            return
        await self.app(scope, receive, send)


def _checks(settings: Settings) -> dict[str, str]:
    checks: dict[str, str] = {}
    try:
        with session_scope(settings.database_url) as session:
            database_reachable(session)
        checks["database"] = "ok"
    except Exception as error:  # report, do not crash
        checks["database"] = f"error: {type(error).__name__}"
    if settings.executor == "celery":
        try:
            import redis

            redis.Redis.from_url(settings.broker_url, socket_timeout=2, socket_connect_timeout=2).ping()
            checks["broker"] = "ok"
        except Exception as error:
            checks["broker"] = f"error: {type(error).__name__}"
    return checks


@router.get("/readyz", operation_id="readyz", response_model=Ready,
            responses={503: {"model": Problem, "description": "A dependency is unreachable"}})
async def readyz(settings: SettingsDep):
    checks = await asyncio.to_thread(_checks, settings)
    if not all(v == "ok" for v in checks.values()):
        return problem(503, "Not ready", ", ".join(f"{k}: {v}" for k, v in checks.items()), checks=checks)
    return Ready(status="ready", checks=checks)


# HEAD as well (load balancers and uptime checks use it): the same answer without a body, outside the OpenAPI (one
# operation per probe). HEAD /healthz is answered by HealthProbe before routing; this route documents nothing.
router.add_api_route("/healthz", healthz, methods=["HEAD"], include_in_schema=False)
router.add_api_route("/readyz", readyz, methods=["HEAD"], include_in_schema=False,
                     responses={503: {"model": Problem}})
