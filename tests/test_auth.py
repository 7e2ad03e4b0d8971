"""Bearer tokens: hashed storage, 401/403 problems, per-owner visibility (404 for others, lists too), admins."""

from __future__ import annotations

import subprocess
import sys
import time
from datetime import timedelta

import httpx
import pytest
from fastapi.testclient import TestClient
from sqlalchemy import select, update

import migrations
from service.api.app import create_app
from service.auth import create_token
from service.config import Settings
from service.db.models import ApiToken, Case, utcnow
from service.db.queries import refresh_study_state
from service.db.session import session_scope

from .conftest import ROOT, SMALL_STUDY, free_port
from .test_service_api import NoExecutor


@pytest.fixture
def secured(sqlite_url):
    migrations.upgrade(sqlite_url)
    with session_scope(sqlite_url) as session:
        tokens = {name: create_token(session, name, admin=name == "root") for name in ("alice", "bob", "root")}
    settings = Settings(database_url=sqlite_url, executor="local", auth_required=True)
    with TestClient(create_app(settings, NoExecutor())) as client:
        client.tokens, client.url = tokens, sqlite_url
        yield client


def _as(client, who: str) -> dict:
    return {"Authorization": f"Bearer {client.tokens[who]}"}


def test_every_api_route_needs_a_token(secured) -> None:
    for method, path in (("GET", "/api/v1/studies"), ("POST", "/api/v1/studies"), ("GET", "/api/v1/results"),
                         ("GET", "/api/v1/studies/x"), ("GET", "/api/v1/cases/x"), ("GET", "/api/v1/tokens"),
                         ("POST", "/api/v1/studies/x/cancel"), ("GET", "/api/v1/studies/x/events")):
        r = secured.request(method, path, json=SMALL_STUDY if method == "POST" else None)
        assert r.status_code == 401, (method, path, r.status_code)
        assert r.headers["content-type"].startswith("application/problem+json")
        assert r.headers["www-authenticate"] == "Bearer"
    bad = secured.get("/api/v1/studies", headers={"Authorization": "Bearer ttbi_not-a-token"})
    assert bad.status_code == 401 and "unknown or revoked" in bad.json()["detail"]
    assert secured.get("/healthz").status_code == 200  # probes stay open


def test_studies_belong_to_their_owner(secured) -> None:
    alice = secured.post("/api/v1/studies", json=SMALL_STUDY, headers=_as(secured, "alice")).json()["id"]
    bob = secured.post("/api/v1/studies", json={**SMALL_STUDY, "name": "bob's"}, headers=_as(secured, "bob")).json()["id"]
    with session_scope(secured.url) as session:
        alice_case = session.execute(select(Case.id).where(Case.study_id == alice)).scalars().first()
    # Another owner: 404 for the study, its cases, its actions, and absent from lists.
    for method, path in (("GET", f"/api/v1/studies/{alice}"), ("GET", f"/api/v1/studies/{alice}/cases"),
                         ("GET", f"/api/v1/cases/{alice_case}"), ("GET", f"/api/v1/cases/{alice_case}/series"),
                         ("POST", f"/api/v1/studies/{alice}/cancel"), ("POST", f"/api/v1/studies/{alice}/retry"),
                         ("GET", f"/api/v1/studies/{alice}/amplification?metric=x"),
                         ("GET", f"/api/v1/studies/{alice}/plots/speed"), ("GET", f"/api/v1/studies/{alice}/events")):
        assert secured.request(method, path, headers=_as(secured, "bob")).status_code == 404, path
    listed = {s["id"] for s in secured.get("/api/v1/studies", headers=_as(secured, "bob")).json()["items"]}
    assert listed == {bob}
    owner = secured.get(f"/api/v1/studies/{alice}", headers=_as(secured, "alice")).json()
    assert owner["owner"] == "alice"
    # The admin sees everything.
    everything = {s["id"] for s in secured.get("/api/v1/studies", headers=_as(secured, "root")).json()["items"]}
    assert everything == {alice, bob}
    assert secured.get(f"/api/v1/cases/{alice_case}", headers=_as(secured, "root")).status_code == 200
    # Token listing is for admins: 403 otherwise, and never shows a secret.
    assert secured.get("/api/v1/tokens", headers=_as(secured, "bob")).status_code == 403
    names = secured.get("/api/v1/tokens", headers=_as(secured, "root")).json()["items"]
    assert {t["name"] for t in names} == {"alice", "bob", "root"}
    assert not any(secret in str(names) for secret in secured.tokens.values())


def test_cli_tokens_are_stored_hashed_and_revocable(secured) -> None:
    database = secured.url.removeprefix("sqlite:///")
    cli = [sys.executable, "-m", "service.cli", "token"]
    made = subprocess.run([*cli, "create", "--name", "carol", "--database", database], capture_output=True,
                          text=True, timeout=60)
    assert made.returncode == 0, made.stderr
    secret = made.stdout.strip()
    assert secret.startswith("ttbi_") and len(secret) > 40
    with session_scope(secured.url) as session:
        stored = session.execute(select(ApiToken).where(ApiToken.name == "carol")).scalar_one()
        assert secret not in (stored.token_hash, stored.prefix) and len(stored.token_hash) == 64
    again = subprocess.run([*cli, "create", "--name", "carol", "--database", database], capture_output=True,
                           text=True, timeout=60)
    assert again.returncode != 0 and "exists already" in again.stderr
    headers = {"Authorization": f"Bearer {secret}"}
    assert secured.get("/api/v1/studies", headers=headers).status_code == 200
    gone = subprocess.run([*cli, "revoke", "carol", "--database", database], capture_output=True, text=True,
                          timeout=60)
    assert gone.returncode == 0, gone.stderr
    assert secured.get("/api/v1/studies", headers=headers).status_code == 401


def test_serve_on_a_public_address_requires_tokens(tmp_path) -> None:
    port = free_port()
    env = {"TTBI_DATABASE_URL": f"sqlite:///{tmp_path / 'ttbi.db'}", "PATH": "/usr/bin:/bin"}
    proc = subprocess.Popen([sys.executable, "-m", "service.cli", "serve", "--host", "0.0.0.0", "--port", str(port)],
                            cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.time() + 30
        while time.time() < deadline:
            try:
                r = httpx.get(f"http://127.0.0.1:{port}/api/v1/studies", timeout=1)
                break
            except httpx.HTTPError:
                time.sleep(0.2)
        else:
            raise AssertionError("server did not start")
        assert r.status_code == 401
        secret = "ttbi_" + "s3cr3t" * 8
        assert httpx.get(f"http://127.0.0.1:{port}/api/v1/studies", timeout=5,
                         headers={"Authorization": f"Bearer {secret}"}).status_code == 401
    finally:
        proc.terminate()
        output = proc.communicate(timeout=15)[0]
    assert "authentication: on" in output
    assert "GET /api/v1/studies" in output and secret not in output  # requests are logged, secrets never


def test_revoking_a_token_ends_its_open_streams_within_one_heartbeat(secured, monkeypatch) -> None:
    import threading

    from service.auth import revoke_token

    heartbeat = 1.0
    monkeypatch.setattr(secured.app.state.watchers.revocations, "interval", heartbeat)
    studies = {who: secured.post("/api/v1/studies", json=SMALL_STUDY, headers=_as(secured, who)).json()["id"]
               for who in ("alice", "bob")}
    ended: dict[str, float] = {}
    seen: dict[str, list[str]] = {"alice": [], "bob": []}

    def follow(who: str) -> None:
        with secured.stream("GET", f"/api/v1/studies/{studies[who]}/events", headers=_as(secured, who)) as stream:
            for line in stream.iter_lines():
                seen[who].append(line)
        ended[who] = time.monotonic()

    threads = {who: threading.Thread(target=follow, args=(who,), daemon=True) for who in studies}
    for thread in threads.values():
        thread.start()
    deadline = time.monotonic() + 30
    while not all(any(line.startswith("data:") for line in lines) for lines in seen.values()):
        assert time.monotonic() < deadline, seen
        time.sleep(0.05)
    with session_scope(secured.url) as session:
        revoke_token(session, "alice")
    revoked_at = time.monotonic()
    threads["alice"].join(timeout=30)
    assert "alice" in ended, "the revoked token's stream is still open"
    # One heartbeat, plus the time the revocation query and the closing take on a busy machine.
    assert ended["alice"] - revoked_at < heartbeat + 3, ended["alice"] - revoked_at
    progress_lines = [line for line in seen["alice"] if line.startswith("event:")]
    assert progress_lines == ["event: progress"], seen["alice"]  # no end event: the stream is cut, not finished
    # Another token's stream goes on, and the revoked token cannot open a new one.
    time.sleep(heartbeat * 1.5)
    assert threads["bob"].is_alive() and "bob" not in ended
    again = secured.get(f"/api/v1/studies/{studies['alice']}/events", headers=_as(secured, "alice"))
    assert again.status_code == 401
    with session_scope(secured.url) as session:  # bob's study ends: his stream sees the end and closes
        session.execute(update(Case).where(Case.study_id == studies["bob"]).values(state="succeeded", progress=1.0))
        refresh_study_state(session, studies["bob"])
    threads["bob"].join(timeout=30)
    assert "bob" in ended and "event: end" in seen["bob"], seen["bob"]


def _ticket(client, study_id: str, who: str) -> dict:
    answer = client.post(f"/api/v1/studies/{study_id}/event-ticket", headers=_as(client, who))
    assert answer.status_code == 200, answer.text
    return answer.json()


def test_an_event_ticket_opens_one_stream_of_one_study_once(secured) -> None:
    from service.db.models import EventTicket

    alice = secured.post("/api/v1/studies", json=SMALL_STUDY, headers=_as(secured, "alice")).json()["id"]
    other = secured.post("/api/v1/studies", json={**SMALL_STUDY, "name": "other"},
                         headers=_as(secured, "alice")).json()["id"]
    made = _ticket(secured, alice, "alice")
    ticket = made["ticket"]
    assert made["url"] == f"/api/v1/studies/{alice}/events?ticket={ticket}"
    # The ticket reveals nothing: random, not the study, the owner, the token or its prefix; stored as a hash only.
    assert len(ticket) == 43 and alice not in ticket and "alice" not in ticket
    assert not set(secured.tokens.values()) & {ticket} and secured.tokens["alice"][:10] not in ticket
    with session_scope(secured.url) as session:
        (stored,) = session.execute(select(EventTicket)).scalars().all()
        assert stored.ticket_hash != ticket and len(stored.ticket_hash) == 64 and stored.study_id == alice
    with secured.stream("GET", made["url"]) as stream:  # no bearer header: the ticket is the credential
        assert stream.status_code == 200
        assert any(line.startswith("data:") for line in _head(stream.iter_lines()))
    # Used: a second opening is refused, as is a ticket of another study, and the ticket works on no other route.
    again = secured.get(made["url"])
    assert again.status_code == 401 and "event ticket" in again.json()["detail"]
    assert again.headers["content-type"].startswith("application/problem+json")
    wrong = _ticket(secured, alice, "alice")["ticket"]
    assert secured.get(f"/api/v1/studies/{other}/events", params={"ticket": wrong}).status_code == 401
    assert secured.get(f"/api/v1/studies/{alice}", params={"ticket": _ticket(secured, alice, "alice")["ticket"]}
                       ).status_code == 401
    # Another owner gets no ticket for the study; an expired ticket opens nothing.
    assert secured.post(f"/api/v1/studies/{alice}/event-ticket", headers=_as(secured, "bob")).status_code == 404
    late = _ticket(secured, alice, "alice")
    with session_scope(secured.url) as session:
        session.execute(update(EventTicket).values(expires_at=utcnow() - timedelta(seconds=1)))
    assert secured.get(late["url"]).status_code == 401
    # Expired tickets are deleted when the next one is made.
    _ticket(secured, alice, "alice")
    with session_scope(secured.url) as session:
        assert len(session.execute(select(EventTicket)).scalars().all()) == 1


def _head(lines) -> list[str]:
    out = []
    for line in lines:
        out.append(line)
        if line.startswith("data:"):
            return out
    return out


def test_revoking_a_token_ends_the_streams_its_tickets_opened(secured, monkeypatch) -> None:
    import threading

    from service.auth import revoke_token

    monkeypatch.setattr(secured.app.state.watchers.revocations, "interval", 1.0)
    study_id = secured.post("/api/v1/studies", json=SMALL_STUDY, headers=_as(secured, "alice")).json()["id"]
    unused = _ticket(secured, study_id, "alice")
    opened = _ticket(secured, study_id, "alice")
    seen: list[str] = []
    ended = threading.Event()

    def follow() -> None:
        with secured.stream("GET", opened["url"]) as stream:
            for line in stream.iter_lines():
                seen.append(line)
        ended.set()

    thread = threading.Thread(target=follow, daemon=True)
    thread.start()
    deadline = time.monotonic() + 30
    while not any(line.startswith("data:") for line in seen):
        assert time.monotonic() < deadline, seen
        time.sleep(0.05)
    with session_scope(secured.url) as session:
        revoke_token(session, "alice")
    assert ended.wait(timeout=10), "the stream a ticket opened outlives the revocation of its token"
    assert "event: end" not in seen
    assert secured.get(unused["url"]).status_code == 401  # a ticket of a revoked token opens nothing either
    assert secured.post(f"/api/v1/studies/{study_id}/event-ticket", headers=_as(secured, "alice")).status_code == 401


def test_without_tokens_the_ticket_is_none_and_the_stream_open(sqlite_url) -> None:
    migrations.upgrade(sqlite_url)
    with TestClient(create_app(Settings(database_url=sqlite_url, executor="local"), NoExecutor())) as client:
        study_id = client.post("/api/v1/studies", json=SMALL_STUDY).json()["id"]
        made = client.post(f"/api/v1/studies/{study_id[:8]}/event-ticket").json()
        assert made == {"url": f"/api/v1/studies/{study_id}/events", "ticket": None, "expires_at": None}
