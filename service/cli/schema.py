"""ttbi schema and ttbi metrics: the model's fields and the metrics, as docs/model-reference.md and docs/metrics.md."""

from __future__ import annotations

import sys
from typing import Annotated

import typer

from .format import fail


def schema_cmd(field: Annotated[str | None, typer.Argument(help="A field (track.length) or section (bridge, "
                                                                  "train.vehicle); default: every field")] = None
               ) -> None:
    """Model fields with type, unit, default, range and meaning (as docs/model-reference.md).

    Example: ttbi schema output.points
    """
    from solver.model_doc import UnknownFieldError, field_reference

    try:
        text = field_reference(field)
    except UnknownFieldError as error:
        fail(str(error))
    sys.stdout.write(text if text.endswith("\n") else text + "\n")


def metrics_cmd(pattern: Annotated[str | None, typer.Argument(help="A name (rail_seat_force_left_void1), a glob "
                                                                    "(rail_*) or part of a name; default: all")] = None
                ) -> None:
    """Metrics with unit, meaning, filter, window and standard (as docs/metrics.md).

    Example: ttbi metrics 'bridge_deck_*'
    """
    from solver.registry import UnknownMetricError, metric_reference

    try:
        text = metric_reference(pattern)
    except UnknownMetricError as error:
        fail(str(error))
    sys.stdout.write(text)
