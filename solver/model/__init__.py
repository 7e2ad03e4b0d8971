"""The one model schema: every input of a case, with SI units and defaults (defaults.md).

The same pydantic classes are used by the solver, the REST API and the CLI, so a model that
validates here validates everywhere, with the same error messages.

base.py holds the strict base class and its messages; bridge.py, track.py, train.py and settings.py the
sections of a case; case.py the whole `Model`.
"""

from .base import DEFAULT_TRACK_LENGTH, GRAVITY, FrequencyPair, PositiveFloat, error_message, whole_number
from .bridge import Bridge, bending_frequency, en1991_damping_ratio, en1991_deck_frequency_limit
from .case import Model
from .settings import Contact, Irregularity, Output, SolverSettings
from .track import (
    BallastLayers,
    Rail,
    RecordedSleeper,
    Support,
    Track,
    UnsupportedSleeper,
    default_track_length,
    sleeper_position,
)
from .train import (
    HSLM_A_TRAINS,
    HSLM_POWER_CAR_AXLES,
    HSLM_POWER_CAR_TO_COACH,
    ICE3_POWER_CAR,
    HslmTrain,
    MovingForceVehicle,
    RailCar,
    SprungMassVehicle,
    Train,
    Vehicle,
)

__all__ = ["BallastLayers", "Bridge", "Contact", "DEFAULT_TRACK_LENGTH", "FrequencyPair", "GRAVITY", "HSLM_A_TRAINS",
           "HSLM_POWER_CAR_AXLES", "HSLM_POWER_CAR_TO_COACH", "HslmTrain", "ICE3_POWER_CAR", "Irregularity", "Model",
           "MovingForceVehicle", "Output", "PositiveFloat", "Rail", "RailCar", "RecordedSleeper", "SolverSettings",
           "SprungMassVehicle", "Support", "Track", "Train", "UnsupportedSleeper", "Vehicle", "bending_frequency",
           "default_track_length", "en1991_damping_ratio", "en1991_deck_frequency_limit", "error_message",
           "sleeper_position", "whole_number"]
