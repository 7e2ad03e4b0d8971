"""The track: rails, rail supports, ballast layers, sleepers; unsupported (hanging) and recorded sleepers."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, PrivateAttr, model_validator

from .base import DEFAULT_TRACK_LENGTH, _Schema
from .bridge import Bridge


class Rail(_Schema):
    """One rail (CHN60 by default); the two rails of the track are identical."""

    youngs_modulus: float = Field(206e9, gt=0, description="Young's modulus E_r, Pa")
    inertia_vertical: float = Field(3.217e-5, gt=0, description="Second moment of area for vertical bending, m⁴")
    inertia_lateral: float = Field(5.24e-6, gt=0, description="Second moment of area for lateral bending, m⁴")
    mass_per_length: float = Field(60.64, gt=0, description="Mass per unit length of one rail, kg/m")


class Support(_Schema):
    """Discrete rail support (pad/fastener/sleeper) per rail per sleeper."""

    vertical_stiffness: float = Field(6e7, gt=0, description="Vertical stiffness k_rb^v, N/m")
    vertical_damping: float = Field(7.5e4, ge=0, description="Vertical damping c_rb^v, N·s/m")
    lateral_stiffness: float = Field(1.5e7, gt=0, description="Lateral stiffness k_rb^w, N/m")
    lateral_damping: float = Field(6e4, ge=0, description="Lateral damping c_rb^w, N·s/m")


class BallastLayers(_Schema):
    """The layers of a ballasted track per sleeper and rail seat (track.kind 'ballasted'): rail pad, rigid sleeper,
    ballast block with shear coupling to its neighbours, subgrade (or, on the bridge, the deck).

    Defaults: the ballasted-track set of Zhai, Wang & Lin (2004), "Modelling and experiment of railway ballast
    vibrations", J. Sound Vib. 270, 673–683, as TTB-2D (Cantero) ships it (TrackProp_Zhai_et_al_*.m); see
    docs/model.md, 'Track models'. Per rail seat = per rail per sleeper.
    """

    pad_stiffness: float = Field(6.5e7, gt=0, description="Rail pad vertical stiffness per rail seat, N/m")
    pad_damping: float = Field(7.5e4, ge=0, description="Rail pad vertical damping per rail seat, N·s/m")
    sleeper_mass: float = Field(251.0, gt=0, description="Mass of one (whole, rigid) sleeper, kg")
    sleeper_length: float = Field(2.6, gt=0, le=5, description="Sleeper length, m (for the default roll inertia)")
    sleeper_roll_inertia: float | None = Field(
        None, gt=0, description="Roll inertia of the sleeper about its centre, kg·m²; default that of a uniform bar, "
        "sleeper_mass·sleeper_length²/12")
    ballast_mass: float = Field(531.4, gt=0, description="Vibrating ballast mass per rail seat, kg")
    ballast_stiffness: float = Field(1.3775e8, gt=0, description="Ballast stiffness under one rail seat, N/m")
    ballast_damping: float = Field(5.88e4, ge=0, description="Ballast damping under one rail seat, N·s/m")
    ballast_shear_stiffness: float = Field(
        7.84e7, ge=0, description="Shear stiffness between neighbouring ballast blocks (same rail), N/m")
    ballast_shear_damping: float = Field(
        8.0e4, ge=0, description="Shear damping between neighbouring ballast blocks (same rail), N·s/m")
    subgrade_stiffness: float = Field(7.75e7, gt=0, description="Subgrade stiffness under one ballast block, N/m")
    subgrade_damping: float = Field(3.115e4, ge=0, description="Subgrade damping under one ballast block, N·s/m")
    deck_stiffness: float = Field(
        1.3775e8, gt=0, description="Stiffness between a ballast block and the bridge deck (replaces the subgrade "
        "on the bridge), N/m")
    deck_damping: float = Field(5.88e4, ge=0, description="Damping between a ballast block and the deck, N·s/m")
    sleeper_bearing_area: float = Field(
        0.26, gt=0, description="Sleeper underside area bearing on the ballast per rail seat, m² (for the ballast "
        "pressure)")
    ballast_base_area: float = Field(
        0.6, gt=0, description="Area over which one ballast block bears on the subgrade or deck, m² (for the "
        "pressure under the ballast)")

    def roll_inertia(self) -> float:
        if self.sleeper_roll_inertia is not None:
            return self.sleeper_roll_inertia
        return self.sleeper_mass * self.sleeper_length**2 / 12.0


class Track(_Schema):
    """Left and right rails on discrete supports over the whole modelled track."""

    length: float | None = Field(
        None, gt=0, le=2000, description="Length of the section of interest, from x = 0, m; it must cover the "
        "bridge (bridge.start + sum of bridge.spans ≤ track.length). Default (null): "
        f"max({DEFAULT_TRACK_LENGTH:g} m, bridge.start + bridge end), as much track after the bridge as before it "
        f"({DEFAULT_TRACK_LENGTH:g} m for the default bridge or no bridge; meta.track_length_rule)")
    lead_in: float = Field(
        80.0, ge=0, le=500, description="Modelled subgrade track before x = 0 (absorbs the entry transient), m"
    )
    lead_out: float = Field(
        80.0, ge=0, le=500, description="Modelled subgrade track after the section (absorbs the exit transient), m"
    )
    rail_ends: Literal["clamped", "free"] = Field(
        "clamped", description="How the modelled rails join the rigid rail beyond them: 'clamped' (continuous rail, "
        "no jump for a wheel entering the track) or 'free' ends (an entry kick that rings along the rail)")
    sleeper_spacing: float = Field(1.0, gt=0.05, le=5, description="Distance between sleepers (rail supports), m")
    elements_per_sleeper_bay: int | None = Field(
        None, ge=1, le=32, description="Rail beam elements between two sleepers near the rail probes (every output "
        "point and unsupported sleeper, ± output.force_window_half_width + track.probe_margin), -; unset: the mesh "
        "rule's (meta.mesh_rule: 5 for sleeper spacings of 0.5–1 m)")
    section_elements_per_sleeper_bay: int | None = Field(
        None, ge=1, le=32, description="Rail beam elements between two sleepers in the rest of the section of "
        "interest and track.refined_margin either side, -; unset: the mesh rule's (2 for sleeper spacings of "
        "0.5–1 m), at most elements_per_sleeper_bay")
    lead_elements_per_sleeper_bay: int = Field(
        1, ge=1, le=32, description="Rail beam elements between two sleepers in the lead-in and lead-out outside the "
        "refined zone, -")
    refined_margin: float = Field(
        10.0, ge=0, le=500, description="How far the section's rail mesh reaches beyond the section of interest into "
        "the lead-in and the lead-out, m")
    probe_margin: float = Field(
        2.0, ge=0, le=100, description="How far the probes' rail mesh reaches beyond the wheel-force window "
        "(output.force_window_half_width) of every output point and unsupported sleeper, m")
    rail_offset: float = Field(0.757, gt=0, le=2, description="f: lateral distance of each rail from the centre line, m")
    rail: Rail = Field(default_factory=Rail)
    kind: Literal["direct_fastening", "ballasted"] = Field(
        "direct_fastening",
        description="'direct_fastening' (default, the paper's model): each rail on a vertical and a lateral "
        "spring–dashpot per sleeper (track.support) straight onto the deck or ground; 'ballasted': rail pad, rigid "
        "sleeper (vertical and roll), ballast block and subgrade or deck per rail seat (track.ballast), the "
        "lateral rail support as in track.support")
    support: Support = Field(default_factory=Support)
    ballast: BallastLayers = Field(default_factory=BallastLayers, description="Layers of kind 'ballasted'")
    # The length used when `length` is null: set by Model from the bridge (default_track_length).
    _derived_length: float = PrivateAttr(DEFAULT_TRACK_LENGTH)

    @property
    def section_length(self) -> float:
        """Length of the section of interest, m: track.length, or the default derived from the bridge."""
        return self.length if self.length is not None else self._derived_length

    @property
    def x_min(self) -> float:
        return -self.lead_in

    @property
    def x_max(self) -> float:
        return self.section_length + self.lead_out


class UnsupportedSleeper(_Schema):
    """A sleeper whose support has failed (hanging sleeper)."""

    x: float | None = Field(None, description="Position of the sleeper, m (x = 0 at the section start); a multiple "
                            "of track.sleeper_spacing (sleepers lie every sleeper_spacing from x = 0)")
    index: int | None = Field(None, description="Sleeper index, 0 at x = 0, counting in the direction of travel "
                              "(x = index · track.sleeper_spacing); give x or index")
    side: Literal["left", "right", "both"] = Field("both", description="Which rail loses its support")
    residual_fraction: float = Field(
        0.0, ge=0, le=1, description="Fraction of the vertical stiffness and damping that remains, -"
    )
    remove_lateral: bool = Field(False, description="Also reduce the lateral support by residual_fraction")
    gap: float | None = Field(
        None, ge=0, le=1.0,
        description="Void under the sleeper (ballasted: between sleeper and ballast; direct fastening: under the "
        "rail seat), m, in the unloaded track: the support acts only once the sleeper (rail) has moved down by the "
        "gap, and never pulls. Absent: no gap law, the support is removed or weakened by residual_fraction; "
        "0: the sleeper rests on its support without preload. With a gap, residual_fraction (default then 1) is "
        "the fraction of the support's stiffness and damping that acts once the gap has closed")

    @model_validator(mode="before")
    @classmethod
    def _gap_default_fraction(cls, data: object) -> object:
        # With a gap the support that closes is the intact one unless a fraction is given.
        if isinstance(data, dict) and data.get("gap") is not None and "residual_fraction" not in data:
            return {**data, "residual_fraction": 1.0}
        return data

    @model_validator(mode="after")
    def _one_locator(self) -> UnsupportedSleeper:
        if (self.x is None) == (self.index is None):
            raise ValueError("give exactly one of 'x' (m) or 'index' for an unsupported sleeper")
        if self.gap is not None and self.residual_fraction <= 0:
            raise ValueError("residual_fraction must be > 0 with a gap (allowed range 0 < residual_fraction ≤ 1: "
                             "the fraction of the support that acts once the gap has closed)")
        return self


class RecordedSleeper(_Schema):
    """A sleeper whose rail seats are recorded as a void's are, with its support intact (output.sleepers)."""

    x: float | None = Field(None, description="Position of the sleeper, m (x = 0 at the section start); a multiple "
                            "of track.sleeper_spacing")
    index: int | None = Field(None, description="Sleeper index, 0 at x = 0, counting in the direction of travel; "
                              "give x or index")
    side: Literal["left", "right", "both"] = Field("both", description="Which rail seats are recorded")

    @model_validator(mode="after")
    def _one_locator(self) -> RecordedSleeper:
        if (self.x is None) == (self.index is None):
            raise ValueError("give exactly one of 'x' (m) or 'index' for a recorded sleeper")
        return self


def default_track_length(bridge: Bridge | None) -> float:
    """track.length when not given, m: at least the paper's 56 m, and long enough to leave as much track after the
    bridge as before it (bridge.start + bridge end), so that the section of interest always covers the bridge."""
    if bridge is None:
        return DEFAULT_TRACK_LENGTH
    return max(DEFAULT_TRACK_LENGTH, round(bridge.start + bridge.end, 9))


def sleeper_position(track: Track, sleeper: UnsupportedSleeper | RecordedSleeper) -> float:
    return sleeper.x if sleeper.x is not None else sleeper.index * track.sleeper_spacing  # type: ignore[operator]
