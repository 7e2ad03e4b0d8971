"""A short ttbi API client: submit a study, follow its progress over Server-Sent Events, save the amplification CSV.

    python examples/client.py examples/paper_section4.yaml --server http://127.0.0.1:8000 \\
        --metric rail_acceleration_vertical_left_A --out amplification.csv

The stream is resumed with Last-Event-ID if the connection drops. Set TTBI_TOKEN when the server requires a token.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import httpx
import yaml
from httpx_sse import connect_sse


def fail(response: httpx.Response) -> None:
    problem = response.json() if "json" in response.headers.get("content-type", "") else {}
    sys.exit(f"error {response.status_code}: {problem.get('detail', response.text[:300])}")


def follow(client: httpx.Client, study_id: str) -> dict:
    """Print every progress event until the study ends; returns the final summary."""
    last_id = None
    while True:
        headers = {"Last-Event-ID": last_id} if last_id else {}
        try:
            with connect_sse(client, "GET", f"/api/v1/studies/{study_id}/events", headers=headers,
                             timeout=httpx.Timeout(30, read=None)) as source:
                for event in source.iter_sse():
                    last_id = event.id or last_id
                    summary = event.json()
                    counts = " ".join(f"{k}={v}" for k, v in summary["counts"].items() if v)
                    eta = summary.get("eta_seconds")
                    print(f"{summary['progress']:6.1%}  {summary['state']:9}  {counts}"
                          + (f"  eta {eta:.0f} s" if eta else ""), flush=True)
                    if event.event == "end":
                        return summary
        except httpx.TransportError as error:  # dropped connection: resume after the last event seen
            print(f"stream interrupted ({error.__class__.__name__}); resuming", file=sys.stderr)
            time.sleep(1.0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("study", type=Path, help="study YAML or JSON")
    parser.add_argument("--server", default=os.environ.get("TTBI_SERVER", "http://127.0.0.1:8000"))
    parser.add_argument("--metric", default="rail_acceleration_vertical_left_A", help="metric (docs/metrics.md)")
    parser.add_argument("--out", type=Path, default=Path("amplification.csv"))
    args = parser.parse_args()

    token = os.environ.get("TTBI_TOKEN")
    headers = {"Authorization": f"Bearer {token}"} if token else {}
    with httpx.Client(base_url=args.server, headers=headers, timeout=30) as client:
        response = client.post("/api/v1/studies", json=yaml.safe_load(args.study.read_text()))
        if response.status_code != 202:
            fail(response)
        study_id = response.json()["id"]
        print(f"study {study_id} submitted ({response.headers['location']})")
        summary = follow(client, study_id)
        response = client.get(f"/api/v1/studies/{study_id}/amplification",
                              params={"metric": args.metric, "format": "csv"})
        if response.status_code != 200:
            fail(response)
        args.out.write_text(response.text)
        print(f"{summary['state']}: {response.text.count(chr(10)) - 1} amplification rows of {args.metric} "
              f"in {args.out}")


if __name__ == "__main__":
    main()
