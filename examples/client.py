"""A short ttbi API client: submit a study, follow its progress over Server-Sent Events, save the amplification CSV.

    python examples/client.py examples/paper_section4.yaml --server http://127.0.0.1:8000 \\
        --metric rail_acceleration_vertical_left_A --out amplification.csv

The stream is parsed by httpx-sse and resumed with Last-Event-ID if the connection drops; keep-alive comments the
server sends every 15 s are not events. Set TTBI_TOKEN when the server requires a token. Every error is one line on
stderr and exit code 1.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import httpx
import yaml
from httpx_sse import SSEError, connect_sse

EVENTS = ("progress", "end")  # what the server's event stream sends (docs/api.md)
GIVE_UP_AFTER = 120.0  # s without an event or keep-alive before the client stops trying


class ClientError(Exception):
    """One line for the user: what went wrong and what to do."""


def problem(response: httpx.Response) -> ClientError:
    """The API's problem+json answer as one line (its first field error when there is one)."""
    try:
        body = response.json()
    except ValueError:
        return ClientError(f"{response.status_code}: {response.text[:300]}")
    errors = body.get("errors") or []
    detail = f"{errors[0]['field']}: {errors[0]['message']}" if errors else body.get("detail", "")
    return ClientError(f"{response.status_code} {body.get('title', '')}: {detail}")


def read_study(path: Path) -> str:
    """The study file's text, checked to be a YAML (or JSON) mapping. It is sent as it is, as YAML: the server reads
    numbers such as 1e10 as numbers (PyYAML here would give a string, which the server refuses)."""
    try:
        text = path.read_text(encoding="utf-8")
        data = yaml.safe_load(text)
    except (OSError, UnicodeDecodeError) as error:
        raise ClientError(f"{path}: cannot be read as a text file ({getattr(error, 'strerror', None) or error})") \
            from None
    except yaml.YAMLError as error:
        raise ClientError(f"{path}: not valid YAML ({' '.join(str(error).split())})") from None
    if not isinstance(data, dict):
        raise ClientError(f"{path}: expected a study (a mapping with name, base, axes: docs/study.md)")
    return text


def follow(client: httpx.Client, study_id: str) -> dict:
    """Print every progress event until the study ends; returns the final summary."""
    last_id = None
    last_seen = time.monotonic()
    while True:
        headers = {"Last-Event-ID": last_id} if last_id else {}
        try:
            with connect_sse(client, "GET", f"/api/v1/studies/{study_id}/events", headers=headers,
                             timeout=httpx.Timeout(30, read=None)) as source:
                if source.response.status_code != 200:
                    source.response.read()
                    raise problem(source.response)
                for event in source.iter_sse():
                    last_id = event.id or last_id
                    last_seen = time.monotonic()
                    # httpx-sse also yields an empty "message" after a keep-alive comment once an id was seen.
                    if event.event not in EVENTS or not event.data:
                        continue
                    summary = json.loads(event.data)
                    counts = " ".join(f"{k}={v}" for k, v in summary.get("counts", {}).items() if v)
                    eta = summary.get("eta_seconds")
                    print(f"{summary.get('progress', 1.0):6.1%}  {summary['state']:9}  {counts}"
                          + (f"  eta {eta:.0f} s" if eta is not None else ""), flush=True)
                    if event.event == "end":
                        return summary
        except (httpx.TransportError, SSEError) as error:  # dropped connection: resume after the last event seen
            if time.monotonic() - last_seen > GIVE_UP_AFTER:
                raise ClientError(f"lost the server for {GIVE_UP_AFTER:.0f} s ({error.__class__.__name__}); the "
                                  f"study goes on there: follow it with 'ttbi status {study_id} --watch "
                                  f"--server {client.base_url}'") from None
            print(f"stream interrupted ({error.__class__.__name__}); resuming", file=sys.stderr)
            time.sleep(1.0)


def run(args: argparse.Namespace) -> None:
    study = read_study(args.study)
    token = os.environ.get("TTBI_TOKEN")
    headers = {"Authorization": f"Bearer {token}"} if token else {}
    with httpx.Client(base_url=args.server, headers=headers, timeout=30) as client:
        try:
            response = client.post("/api/v1/studies", content=study.encode(),
                                   headers={"content-type": "application/yaml"})
        except httpx.TransportError as error:
            raise ClientError(f"cannot reach {args.server} ({error.__class__.__name__}); is 'ttbi serve' running "
                              "there, or is --server / TTBI_SERVER right?") from None
        if response.status_code != 202:
            raise problem(response)
        study_id = response.json()["id"]
        print(f"study {study_id} submitted ({response.headers['location']})", flush=True)
        summary = follow(client, study_id)
        response = client.get(f"/api/v1/studies/{study_id}/amplification",
                              params={"metric": args.metric, "format": "csv"})
        if response.status_code != 200:
            raise problem(response)
        args.out.write_text(response.text)
        print(f"{summary['state']}: {response.text.count(chr(10)) - 1} amplification rows of {args.metric} "
              f"in {args.out}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("study", type=Path, help="study YAML or JSON")
    parser.add_argument("--server", default=os.environ.get("TTBI_SERVER", "http://127.0.0.1:8000"))
    parser.add_argument("--metric", default="rail_acceleration_vertical_left_A", help="metric (docs/metrics.md)")
    parser.add_argument("--out", type=Path, default=Path("amplification.csv"))
    args = parser.parse_args()
    try:
        run(args)
    except ClientError as error:
        sys.exit(f"error: {error}")
    except KeyboardInterrupt:
        sys.exit("interrupted: the study goes on on the server")


if __name__ == "__main__":
    main()
