"""The one model schema: every input of a case, with SI units and defaults (defaults.md).

The same pydantic classes are used by the solver, the REST API and the CLI, so a model that
validates here validates everywhere, with the same error messages.
"""

from __future__ import annotations

import math
import warnings
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, PrivateAttr, field_validator, model_validator

GRAVITY = 9.81  # m/s², standard gravity used for all weights
DEFAULT_TRACK_LENGTH = 56.0  # m, the paper's section of interest (12 m of track on each side of its 32 m bridge)


def whole_number(value: object) -> object:
    # JSON and JSON Schema count 2.0 as an integer, so an integer field takes it; 2.5, true and "2" stay refused.
    if isinstance(value, float) and value.is_integer():
        return int(value)
    return value


class _Schema(BaseModel):
    # Strict: a number is a number (never a bool or a string such as "100" coerced to one), an integer an integer,
    # and NaN or infinity is refused as not finite rather than failing a bound with a confusing message.
    model_config = ConfigDict(extra="forbid", validate_assignment=False, strict=True, allow_inf_nan=False)

    @model_validator(mode="before")
    @classmethod
    def _whole_numbers(cls, data: object) -> object:
        # An integer field takes a whole number written as 2.0 (see whole_number); done here rather than in an
        # annotated type, which would lose the fields' bounds in the JSON Schema.
        if isinstance(data, dict):
            integers = {name for name, field in cls.model_fields.items() if field.annotation in (int, int | None)}
            if any(isinstance(data.get(name), float) for name in integers):
                return {key: whole_number(value) if key in integers else value for key, value in data.items()}
        return data


_KINDS = {bool: "a boolean", str: "a string", int: "an integer", float: "a number", list: "a list", dict: "a mapping",
          type(None): "null"}


def error_message(error: dict) -> str:
    """One pydantic error as users read it: NaN and infinities are 'not a finite number' (not a bound they miss),
    and a value of the wrong type is named with its type ('got a string "100"'), since nothing is coerced."""
    kind, given = error.get("type", ""), error.get("input")
    if kind == "finite_number":
        return f"{given!r} is not a finite number"
    message = error["msg"]
    if kind.endswith("_type") or kind in ("literal_error", "enum"):
        shown = repr(given) if not isinstance(given, dict | list) else type(given).__name__
        if len(shown) > 40:
            shown = shown[:37] + "..."
        message += f", got {_KINDS.get(type(given), type(given).__name__)}" + (
            f" {shown}" if not isinstance(given, dict | list | type(None)) else "")
    return message


PositiveFloat = Annotated[float, Field(gt=0)]
FrequencyPair = Annotated[list[float], Field(min_length=2, max_length=2)]  # [f_a, f_b], Hz


class Bridge(_Schema):
    """One or more simply supported spans in a row (default: the paper's 32 m box girder)."""

    start: float = Field(12.0, description="x of the first span's left bearing, m (track coordinates); ≥ 0 with a "
                         "track: the section of interest 0 ≤ x ≤ track.length covers the bridge")
    spans: list[PositiveFloat] = Field(
        default_factory=lambda: [32.0], min_length=1, max_length=50,
        description="Span lengths in travel order, m; the spans follow each other from bridge.start, simply "
        "supported, and all share the section and material of the fields below"
    )
    youngs_modulus: float = Field(34.5e9, gt=0, description="Young's modulus E_b, Pa")
    poisson_ratio: float = Field(0.2, ge=0, lt=0.5, description="Poisson ratio ν (shear modulus G = E/2(1+ν)), -")
    area: float = Field(8.98, gt=0, description="Cross-sectional area A_b, m²")
    inertia_vertical: float = Field(11.1, gt=0, description="Second moment of area for vertical bending I_y, m⁴")
    inertia_lateral: float = Field(93.8, gt=0, description="Second moment of area for lateral bending I_z, m⁴")
    torsion_constant: float = Field(22.7, gt=0, description="Saint-Venant torsion constant J_b, m⁴")
    mass_per_length: float = Field(43630.0, gt=0, description="Mass per unit length m_b (girder and deck), kg/m")
    torsional_mass_per_length: float | None = Field(
        None,
        gt=0,
        description="Polar mass moment of inertia per length, kg·m²/m; default m_b/A·(I_y + I_z)",
    )
    torsion_centre_depth: float = Field(
        1.05, ge=0, description="h_b: height of the deck (rail supports) above the torsion centre, m"
    )
    damping_ratio: Annotated[float, Field(ge=0, lt=1)] | Literal["en1991"] = Field(
        0.02,
        description="Damping ratio ζ of the Rayleigh damping, met exactly at the two frequencies of "
        "bridge.rayleigh_frequencies (smaller between them, larger outside), -; or 'en1991': the lower limit of "
        "EN 1991-2 Table 6.6 for bridge.construction and the span length (docs/model.md, 'EN 1991-2')",
    )
    rayleigh_frequencies: Literal["f1_f2", "f1_f_max"] | FrequencyPair | None = Field(
        None,
        description="Where the Rayleigh damping C = αM + βK of the girder equals bridge.damping_ratio (between the "
        "two frequencies every mode is damped less than ζ, outside them more): 'f1_f2' the first two vertical bending "
        "frequencies of the first span (the paper's fit); 'f1_f_max' the lowest first bending frequency of the spans "
        "and the highest upper limit f_max = max(30 Hz, 1.5·f0, f3) of the EN 1991-2 deck acceleration; default "
        "(null) 'f1_f_max' with damping_ratio 'en1991' (no mode the EN check counts more damped than Table 6.6 "
        "allows), else 'f1_f2'; or two frequencies [f_a, f_b] with 0 < f_a < f_b, Hz",
    )
    construction: Literal["steel", "composite", "prestressed_concrete", "filler_beam", "reinforced_concrete"] | None = (
        Field(None, description="Bridge type of EN 1991-2 Table 6.6, for damping_ratio 'en1991': steel, composite, "
              "prestressed_concrete, filler_beam or reinforced_concrete"))
    element_length: float = Field(1.0, gt=0, le=10, description="Target beam element length, m")
    deck_type: Literal["ballasted", "direct_fastening"] = Field(
        "direct_fastening",
        description="Track form on the deck, for the EN 1990 A2.4.4.2.1 deck acceleration limit: 'ballasted' "
        "3.5 m/s², 'direct_fastening' 5.0 m/s². Unless given it follows track.kind: 'ballasted' for a ballasted "
        "track, else direct_fastening (rails on discrete pads/fasteners straight on the deck, or no track)",
    )

    @field_validator("damping_ratio", mode="before")
    @classmethod
    def _damping_value(cls, value: object) -> object:
        # One clear message instead of one per member of the union.
        if isinstance(value, bool):
            raise ValueError(f"{value!r} is not allowed (a boolean): give a ratio 0 ≤ ζ < 1 or 'en1991' (EN 1991-2 "
                             "Table 6.6)")
        if isinstance(value, str) and value != "en1991":
            raise ValueError(f"{value!r} is not allowed: give a ratio 0 ≤ ζ < 1 or 'en1991' (EN 1991-2 Table 6.6)")
        if isinstance(value, float) and not math.isfinite(value):
            raise ValueError(f"{value!r} is not a finite number: give a ratio 0 ≤ ζ < 1 or 'en1991' (EN 1991-2 "
                             "Table 6.6)")
        if isinstance(value, int | float) and not isinstance(value, bool) and not 0 <= value < 1:
            raise ValueError(f"{value} is not allowed: give a ratio 0 ≤ ζ < 1 or 'en1991' (EN 1991-2 Table 6.6)")
        return value

    @field_validator("rayleigh_frequencies", mode="before")
    @classmethod
    def _rayleigh_frequencies_value(cls, value: object) -> object:
        # One clear message instead of one per member of the union.
        allowed = "give 'f1_f2', 'f1_f_max' or a list of two frequencies f_a < f_b in Hz, both above 0 (e.g. 4.5, 40.9)"
        if value is None or value in ("f1_f2", "f1_f_max"):
            return value
        if isinstance(value, str):
            raise ValueError(f"{value!r} is not allowed: {allowed}")
        numbers = list(value) if isinstance(value, list | tuple) else None
        if (numbers is None or len(numbers) != 2
                or not all(isinstance(f, int | float) and not isinstance(f, bool) for f in numbers)):
            raise ValueError(f"{value!r} is not allowed: {allowed}")
        if not all(math.isfinite(f) for f in numbers):
            raise ValueError(f"{numbers} Hz is not allowed: not a finite number; {allowed}")
        if not 0 < numbers[0] < numbers[1]:
            raise ValueError(f"{numbers} Hz is not allowed: {allowed}")
        return [float(f) for f in numbers]

    @model_validator(mode="after")
    def _en_damping(self) -> Bridge:
        if self.damping_ratio == "en1991" and self.construction is None:
            raise ValueError("bridge.damping_ratio 'en1991' needs bridge.construction: one of steel, composite, "
                             "prestressed_concrete, filler_beam, reinforced_concrete (EN 1991-2 Table 6.6)")
        return self

    @property
    def end(self) -> float:
        return self.start + sum(self.spans)

    @property
    def zeta(self) -> float:
        """The damping ratio the model uses, -: damping_ratio, or EN 1991-2 Table 6.6 for the longest span (the
        smallest ζ of the spans: one Rayleigh damping serves every span, so the lower bound is kept)."""
        if self.damping_ratio != "en1991":
            return float(self.damping_ratio)
        assert self.construction is not None
        return min(en1991_damping_ratio(self.construction, span) for span in self.spans)

    def bending_frequencies(self, span: float, orders: tuple[int, ...]) -> list[float]:
        """Vertical bending frequencies f_n of a simply supported span of this girder (beam theory), Hz."""
        return [bending_frequency(n, span, self.youngs_modulus * self.inertia_vertical, self.mass_per_length)
                for n in orders]

    def en1991_band(self, span: float) -> tuple[float, float, float]:
        """f0, f3 and the upper limit f_max of the frequencies the EN 1991-2 deck acceleration counts, for a span, Hz."""
        f0, f3 = self.bending_frequencies(span, (1, 3))
        return f0, f3, en1991_deck_frequency_limit(f0, f3)

    def en1991_band_orders(self, span: float) -> list[int]:
        """Orders n of the bending modes of a span that the EN deck acceleration counts, f_n = n²·f1 ≤ f_max, -."""
        f1, _, f_max = self.en1991_band(span)
        return list(range(1, math.isqrt(int(f_max / f1 * (1 + 1e-12))) + 1))

    def rayleigh_fit_frequencies(self) -> tuple[float, float]:
        """The two frequencies at which the Rayleigh damping equals zeta (bridge.rayleigh_frequencies resolved), Hz."""
        rule = self.rayleigh_frequencies
        if rule is None:
            rule = "f1_f_max" if self.damping_ratio == "en1991" else "f1_f2"
        if rule == "f1_f2":
            f1, f2 = self.bending_frequencies(self.spans[0], (1, 2))
            return f1, f2
        if rule == "f1_f_max":
            bands = [self.en1991_band(span) for span in self.spans]
            return min(f0 for f0, _, _ in bands), max(f_max for _, _, f_max in bands)
        return rule[0], rule[1]

    def damping_warnings(self) -> list[dict]:
        """A warning when a given bridge.rayleigh_frequencies damps a mode the EN deck acceleration counts more than
        EN 1991-2 Table 6.6 gives (damping_ratio 'en1991'); the run goes ahead as asked."""
        if self.damping_ratio != "en1991" or self.rayleigh_frequencies is None or self.zeta == 0:
            return []
        f_a, f_b = self.rayleigh_fit_frequencies()
        for i, span in enumerate(self.spans, start=1):
            f1 = self.en1991_band(span)[0]
            for n in self.en1991_band_orders(span):
                f = n**2 * f1
                zeta = self.zeta * (f_a * f_b / f + f) / (f_a + f_b)  # Rayleigh ζ(f), equal to ζ at f_a and f_b
                if zeta > self.zeta * (1 + 1e-9):
                    metrics = ["bridge_deck_acceleration_*"]
                    return [{
                        "code": "rayleigh_damping_above_en1991",
                        "field": "bridge.rayleigh_frequencies",
                        "value": self.rayleigh_frequencies,
                        "recommended": "f1_f_max",
                        "metrics": metrics,
                        "message": f"bridge.rayleigh_frequencies = {self.rayleigh_frequencies} damps bending mode {n} "
                                   f"of span {i} ({f:.1f} Hz) at ζ = {100 * zeta:.2f} %, more than the "
                                   f"{100 * self.zeta:.2f} % of EN 1991-2 Table 6.6: {', '.join(metrics)} may be "
                                   "low (unsafe); set bridge.rayleigh_frequencies to f1_f_max or leave it unset",
                    }]
        return []

    @property
    def torsional_mass(self) -> float:
        if self.torsional_mass_per_length is not None:
            return self.torsional_mass_per_length
        return self.mass_per_length / self.area * (self.inertia_vertical + self.inertia_lateral)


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


class MovingForceVehicle(_Schema):
    """Constant axle loads moving at the train speed (no vehicle dynamics)."""

    kind: Literal["moving_force"] = Field("moving_force", description="Selects this vehicle type")
    length: float = Field(24.775, gt=0, description="Car length (car-to-car spacing), m")
    axle_positions: list[float] = Field(
        default_factory=lambda: [2.45, 4.95, 19.825, 22.325],
        min_length=1,
        description="Axle positions behind the car front, m",
    )
    axle_loads: list[PositiveFloat] = Field(
        default_factory=lambda: [143_226.0] * 4, min_length=1, description="Axle loads, N (split equally to both rails)"
    )

    @model_validator(mode="after")
    def _same_length(self) -> MovingForceVehicle:
        if len(self.axle_positions) != len(self.axle_loads):
            raise ValueError("axle_positions and axle_loads must have the same number of entries")
        if any(p < 0 or p > self.length for p in self.axle_positions):
            raise ValueError(f"axle_positions must lie in [0, length = {self.length}] m")
        return self


# EN 1991-2 Table 6.3 (6.4.6.1.1): HSLM-A train number -> (intermediate coaches N, coach length D m, bogie axle spacing d m,
# point force P N).
HSLM_A_TRAINS: dict[int, tuple[int, float, float, float]] = {
    1: (18, 18.0, 2.0, 170e3), 2: (17, 19.0, 3.5, 200e3), 3: (16, 20.0, 2.0, 180e3), 4: (15, 21.0, 3.0, 190e3),
    5: (14, 22.0, 2.0, 170e3), 6: (13, 23.0, 2.0, 180e3), 7: (13, 24.0, 2.0, 190e3), 8: (12, 25.0, 2.5, 190e3),
    9: (11, 26.0, 2.0, 210e3), 10: (11, 27.0, 2.0, 210e3),
}
HSLM_POWER_CAR_AXLES = (0.0, 3.0, 14.0, 17.0)  # m, behind the leading axle (EN 1991-2 Figure 6.12)
HSLM_POWER_CAR_TO_COACH = 3.525  # m, from the power car's last axle to the end coach's first axle (Figure 6.12)


class HslmTrain(_Schema):
    """One HSLM-A universal train of EN 1991-2 6.4.6.1.1 (Table 6.3, Figure 6.12) as constant point forces: two
    4-axle power cars, two end coaches and N intermediate coaches on N + 1 articulation bogies, 2N + 14 axles of
    load P."""

    kind: Literal["hslm_a"] = Field("hslm_a", description="Selects this vehicle type")
    number: int = Field(1, ge=1, le=10, description="HSLM-A train number of EN 1991-2 Table 6.3 (A1 ... A10), -")

    @property
    def coaches(self) -> int:
        """N, the number of intermediate coaches, -."""
        return HSLM_A_TRAINS[self.number][0]

    @property
    def coach_length(self) -> float:
        """D, the coach length (articulation to articulation), m."""
        return HSLM_A_TRAINS[self.number][1]

    @property
    def bogie_axle_spacing(self) -> float:
        """d, the axle spacing within a bogie, m."""
        return HSLM_A_TRAINS[self.number][2]

    @property
    def point_force(self) -> float:
        """P, the load of every axle, N."""
        return HSLM_A_TRAINS[self.number][3]

    @property
    def axle_positions(self) -> list[float]:
        """Axle positions behind the leading axle, m (Figure 6.12). The front half, mirrored at the rear: power car
        axles at 0, 3, 14, 17 m; the coupling to the end coach half-way (3.525/2 m) between the power car's last
        axle and the end coach's bogie; the end coach of length D from that coupling to the first articulation
        bogie centre; then an articulation bogie every D (N + 1 in all)."""
        N, D, d, _ = HSLM_A_TRAINS[self.number]
        coupling = HSLM_POWER_CAR_AXLES[-1] + HSLM_POWER_CAR_TO_COACH / 2
        end_bogie = HSLM_POWER_CAR_AXLES[-1] + HSLM_POWER_CAR_TO_COACH + d / 2  # centre of the end coach's bogie
        articulations = [coupling + D * (k + 1) for k in range(N + 1)]  # bogie centres
        total = 2 * coupling + (N + 2) * D  # first to last axle
        front = list(HSLM_POWER_CAR_AXLES) + [end_bogie - d / 2, end_bogie + d / 2]
        bogies = [c + s for c in articulations for s in (-d / 2, d / 2)]
        rear = [total - x for x in reversed(front)]
        return [round(x, 9) for x in front + bogies + rear]

    @property
    def axle_loads(self) -> list[float]:
        return [self.point_force] * (2 * self.coaches + 14)

    @property
    def length(self) -> float:
        """Distance from the first to the last axle, m (the standard defines no buffer overhang)."""
        return self.axle_positions[-1]


class SprungMassVehicle(_Schema):
    """A mass on a spring (the 1/4 car of the paper's Example 1), bonded to the surface it runs on."""

    kind: Literal["sprung_mass"] = Field("sprung_mass", description="Selects this vehicle type")
    length: float = Field(24.775, gt=0, description="Car length (spacing between successive sprung masses), m")
    position: float = Field(0.0, ge=0, description="Contact point behind the car front, m")
    mass: float = Field(5757.0, gt=0, description="Sprung mass M_v, kg")
    stiffness: float = Field(1.595e6, gt=0, description="Suspension stiffness k_v, N/m")


class RailCar(_Schema):
    """A four-axle, two-bogie car with 27 DOFs (defaults: ICE3-type trailer car)."""

    kind: Literal["car27"] = Field("car27", description="Selects this vehicle type (the default)")
    preset: Literal["ice3_trailer", "ice3_power"] | None = Field(
        None, description="Start from a named parameter set; explicitly given fields override it"
    )
    car_body_mass: float = Field(44000.0, gt=0, description="Car body mass, kg")
    car_body_roll_inertia: float = Field(1.0e5, gt=0, description="Car body roll inertia, kg·m²")
    car_body_pitch_inertia: float = Field(2.7e6, gt=0, description="Car body pitch inertia, kg·m²")
    car_body_yaw_inertia: float = Field(2.7e6, gt=0, description="Car body yaw inertia, kg·m²")
    bogie_mass: float = Field(2400.0, gt=0, description="Bogie frame mass, kg")
    bogie_roll_inertia: float = Field(1.8e3, gt=0, description="Bogie roll inertia, kg·m²")
    bogie_pitch_inertia: float = Field(2.2e3, gt=0, description="Bogie pitch inertia, kg·m²")
    bogie_yaw_inertia: float = Field(2.2e3, gt=0, description="Bogie yaw inertia, kg·m²")
    wheelset_mass: float = Field(2400.0, gt=0, description="Wheelset mass, kg")
    wheelset_roll_inertia: float = Field(1.1e3, gt=0, description="Wheelset roll inertia, kg·m²")
    primary_vertical_stiffness: float = Field(7.0e5, gt=0, description="Primary suspension, vertical, per side, N/m")
    primary_lateral_stiffness: float = Field(5.0e6, gt=0, description="Primary suspension, lateral, per side, N/m")
    primary_vertical_damping: float = Field(5.0e3, ge=0, description="Primary suspension, vertical, N·s/m")
    primary_lateral_damping: float = Field(0.0, ge=0, description="Primary suspension, lateral, N·s/m")
    secondary_vertical_stiffness: float = Field(3.0e5, gt=0, description="Secondary suspension, vertical, N/m")
    secondary_lateral_stiffness: float = Field(2.8e5, gt=0, description="Secondary suspension, lateral, N/m")
    secondary_vertical_damping: float = Field(6.0e3, ge=0, description="Secondary suspension, vertical, N·s/m")
    secondary_lateral_damping: float = Field(2.5e4, ge=0, description="Secondary suspension, lateral, N·s/m")
    length: float = Field(24.775, gt=0, description="Car length over couplers, m")
    bogie_distance: float = Field(17.375, gt=0, description="Distance between bogie centres, m")
    wheelbase: float = Field(2.5, gt=0, description="Bogie wheelbase, m")
    primary_lateral_span: float = Field(2.0, gt=0, description="Lateral distance between primary springs, m")
    secondary_lateral_span: float = Field(1.9, gt=0, description="Lateral distance between secondary springs, m")
    car_body_to_secondary: float = Field(0.8, ge=0, description="Height of car body centre above secondary, m")
    secondary_to_bogie: float = Field(0.3, ge=0, description="Height of secondary suspension above bogie centre, m")
    bogie_to_wheelset: float = Field(0.14, ge=0, description="Height of bogie centre above wheelset centre, m")
    wheel_radius: float = Field(0.46, gt=0, description="Wheel rolling radius R, m")
    contact_half_distance: float = Field(
        0.7465, gt=0, description="e: half the lateral distance between the wheel-rail contact points, m"
    )

    @model_validator(mode="before")
    @classmethod
    def _apply_preset(cls, data: object) -> object:
        if isinstance(data, dict) and data.get("preset") == "ice3_power":
            return {**ICE3_POWER_CAR, **data}
        return data

    @model_validator(mode="after")
    def _geometry(self) -> RailCar:
        if self.bogie_distance + self.wheelbase >= self.length:
            raise ValueError(
                f"bogie_distance + wheelbase ({self.bogie_distance + self.wheelbase} m) must be less than length "
                f"({self.length} m)"
            )
        return self

    @property
    def total_mass(self) -> float:
        return self.car_body_mass + 2 * self.bogie_mass + 4 * self.wheelset_mass

    @property
    def axle_positions(self) -> list[float]:
        """Axle positions behind the car front, m (the car is symmetric about its centre)."""
        centre = self.length / 2
        half_b, half_w = self.bogie_distance / 2, self.wheelbase / 2
        return [centre - half_b - half_w, centre - half_b + half_w, centre + half_b - half_w, centre + half_b + half_w]


ICE3_POWER_CAR: dict[str, float] = {
    "car_body_mass": 48000.0,
    "car_body_roll_inertia": 1.15e5,
    "bogie_mass": 3200.0,
    "bogie_roll_inertia": 3.2e3,
    "bogie_pitch_inertia": 7.2e3,
    "bogie_yaw_inertia": 6.8e3,
    "wheelset_roll_inertia": 1.2e3,
    "primary_vertical_stiffness": 1.04e6,
    "primary_lateral_stiffness": 3.0e6,
    "secondary_vertical_stiffness": 4.0e5,
    "secondary_lateral_stiffness": 2.4e5,
    "secondary_lateral_damping": 3.0e4,
}

Vehicle = Annotated[RailCar | SprungMassVehicle | MovingForceVehicle | HslmTrain, Field(discriminator="kind")]


class Train(_Schema):
    """A train of identical cars running at constant speed."""

    speed: float = Field(100.0, gt=0, le=200, description="Train speed, m/s")
    cars: int = Field(5, ge=1, le=20, description="Number of cars, -; 1 for kind hslm_a (one whole train), its "
                      "default there")
    vehicle: Vehicle = Field(default_factory=RailCar, description="The car type (kind: car27, sprung_mass, "
                             "moving_force, hslm_a)")

    @model_validator(mode="before")
    @classmethod
    def _default_kind(cls, data: object) -> object:
        # Partial overrides ("train.vehicle.car_body_mass: ...") mean the default 27-DOF car.
        if isinstance(data, dict) and isinstance(data.get("vehicle"), dict) and "kind" not in data["vehicle"]:
            data = {**data, "vehicle": {**data["vehicle"], "kind": "car27"}}
        vehicle = data.get("vehicle") if isinstance(data, dict) else None
        kinds = {"car27": RailCar, "sprung_mass": SprungMassVehicle, "moving_force": MovingForceVehicle,
                 "hslm_a": HslmTrain}
        if isinstance(vehicle, dict) and isinstance(vehicle.get("kind"), str) and vehicle["kind"] in kinds:
            # A field of another vehicle kind (a base of one kind, an axis over a field of another): say so.
            fields = kinds[vehicle["kind"]].model_fields
            foreign = [key for key in vehicle if key not in fields]
            if foreign:
                raise ValueError(f"train.vehicle.{foreign[0]} is not a field of vehicle kind '{vehicle['kind']}' "
                                 f"(its fields: {', '.join(fields)})")
        # An HSLM-A vehicle is a whole train: one of it unless told otherwise (and then it must be 1).
        if isinstance(data, dict) and isinstance(data.get("vehicle"), dict) and data["vehicle"].get("kind") == "hslm_a":
            return {"cars": 1, **data}
        return data

    @model_validator(mode="after")
    def _whole_train(self) -> Train:
        if isinstance(self.vehicle, HslmTrain) and self.cars != 1:
            raise ValueError(f"train.cars = {self.cars} is not allowed with vehicle kind 'hslm_a': an HSLM-A train is "
                             "a whole train (power cars, end coaches and intermediate coaches), so train.cars must "
                             "be 1 (or left out)")
        return self


class Contact(_Schema):
    """Wheel-rail contact: linearized Hertz springs with no tension."""

    kind: Literal["linear", "hertz"] = Field(
        "linear", description="'linear': the given stiffnesses; 'hertz': Hertz theory linearized at the static load"
    )
    vertical_stiffness: float = Field(1.4e8, gt=0, description="Vertical contact stiffness k_wr^v, N/m")
    lateral_stiffness: float = Field(1.4e8, gt=0, description="Lateral contact stiffness k_wr^w, N/m")
    hertz_coefficient: float | None = Field(
        None, gt=0, description="Hertz G, m/N^(2/3); default 4.57e-8·R^-0.149 (conical tread)"
    )

    def vertical_stiffness_at(self, static_load: float, wheel_radius: float) -> float:
        """The vertical spring stiffness used, N/m: the given one, or Hertz theory linearized at the static wheel
        load, k = 1.5·P0^(1/3)/G."""
        if self.kind != "hertz":
            return self.vertical_stiffness
        G = self.hertz_coefficient if self.hertz_coefficient is not None else 4.57e-8 * wheel_radius**-0.149
        return 1.5 * static_load ** (1.0 / 3.0) / G


class Irregularity(_Schema):
    """Track geometry irregularity (none by default, as in the paper's Section 4)."""

    kind: Literal["none", "german_low", "german_high", "fra", "profile"] = Field(
        "none", description="Spectrum to sample, or a user-supplied 'profile'"
    )
    fra_class: int = Field(6, ge=1, le=6, description="FRA track class for kind 'fra' (vertical profile only), -")
    seed: int = Field(0, ge=0, description="Random seed of the sample, -")
    wavelength_min: float | None = Field(
        None, gt=0, description="Shortest wavelength sampled, m; default the spectrum's usual band: German 1 m, FRA 1.524 m")
    wavelength_max: float | None = Field(
        None, gt=0, description="Longest wavelength sampled, m; default German 120 m, FRA 304.8 m")
    bands: int = Field(1500, ge=10, le=20000, description="Number of frequency bands of the spectral sum, -")
    x: list[float] = Field(default_factory=list, description="kind 'profile': positions, m (increasing)")
    vertical_left: list[float] = Field(default_factory=list, description="kind 'profile': left rail, vertical, m")
    vertical_right: list[float] = Field(default_factory=list, description="kind 'profile': right rail, vertical, m")
    lateral_left: list[float] = Field(default_factory=list, description="kind 'profile': left rail, lateral, m")
    lateral_right: list[float] = Field(default_factory=list, description="kind 'profile': right rail, lateral, m")

    def band(self) -> tuple[float, float]:
        """(shortest, longest) wavelength sampled, m: the given ones, else the spectrum's usual band."""
        usual = (1.524, 304.8) if self.kind == "fra" else (1.0, 120.0)
        return (self.wavelength_min if self.wavelength_min is not None else usual[0],
                self.wavelength_max if self.wavelength_max is not None else usual[1])

    @model_validator(mode="after")
    def _check(self) -> Irregularity:
        shortest, longest = self.band()
        if shortest >= longest:
            raise ValueError(f"wavelength_min ({shortest} m) must be smaller than wavelength_max ({longest} m)")
        if self.kind == "profile":
            n = len(self.x)
            if n < 2:
                raise ValueError("kind 'profile' needs at least two positions in 'x'")
            if any(b <= a for a, b in zip(self.x, self.x[1:], strict=False)):
                raise ValueError("'x' of a profile must be strictly increasing")
            for name in ("vertical_left", "vertical_right", "lateral_left", "lateral_right"):
                values = getattr(self, name)
                if values and len(values) != n:
                    raise ValueError(f"'{name}' must have as many entries as 'x' ({n}) or be empty")
        return self


class SolverSettings(_Schema):
    """Newmark-β time integration."""

    time_step: float | None = Field(
        None, gt=0, le=0.01,
        description="Time step Δt, s. Default (null): the converged step of the model's discretization and speed "
        "(docs/model.md, 'Time step'; meta.time_step_rule). A coarser step runs as asked, and its result carries a "
        "warning naming the metrics that are not converged")
    integrator: Literal["newmark", "generalized_alpha"] = Field(
        "newmark", description="'newmark': Newmark-β with `beta`, `gamma` (default: average acceleration, the paper's "
        "method); 'generalized_alpha': Chung & Hulbert's method, second order with numerical damping of the "
        "highest frequencies set by `spectral_radius` (docs/model.md, 'Time step')")
    spectral_radius: float = Field(
        0.9, ge=0, le=1, description="Generalized-α: spectral radius ρ∞ at infinite frequency (1: no numerical "
        "damping; smaller: more damping of the frequencies the step cannot resolve), -")
    beta: float = Field(0.25, gt=0, le=0.5, description="Newmark β, -")
    gamma: float = Field(0.5, ge=0.5, le=1.0, description="Newmark γ, -")
    max_contact_iterations: int = Field(30, ge=1, le=200, description="Contact-state iterations per step, -")
    method: Literal["fast", "reference"] = Field(
        "fast", description="'fast': factorize once + low-rank contact update; 'reference': refactorize every step"
    )
    max_steps: int = Field(5_000_000, ge=1, description="Refuse runs with more time steps than this, -")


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


class Output(_Schema):
    """What to measure."""

    points: dict[str, float] = Field(
        default_factory=lambda: {"A": 6.0, "B": 28.0},
        description="Named rail measuring points, x in m; names are letters/digits. Given, they replace A and B",
    )
    sleepers: list[RecordedSleeper] = Field(
        default_factory=list, max_length=200,
        description="Sleepers recorded like the unsupported ones but with their support intact: the void metrics "
        "(sleeper motion, support forces and pressures at the sleeper and its neighbours) of entry m are named "
        "void{n} with n = len(unsupported_sleepers) + m. A study's intact baseline gets the seats of its defect "
        "cases here, so that their void metrics have an amplification (docs/study.md)")
    force_window_half_width: float = Field(
        5.0, gt=0, description="Half-width of the window around each point for wheel-rail force peaks, m"
    )
    per_wheel_forces: bool = Field(False, description="Also return the force history of every wheel")
    keep_series: bool = Field(True, description="Return time histories (peaks are always returned)")

    @model_validator(mode="after")
    def _names(self) -> Output:
        for name in self.points:
            if not name.isalnum():
                raise ValueError(f"point name {name!r} must be letters and digits only")
        return self


class Model(_Schema):
    """A complete TTBI case. Every field has a default: the paper's Section 4 intact baseline."""

    bridge: Bridge | None = Field(default_factory=Bridge, description="The bridge, or null for track on subgrade")
    track: Track | None = Field(default_factory=Track, description="The track, or null for wheels on the bridge")
    unsupported_sleepers: list[UnsupportedSleeper] = Field(default_factory=list, max_length=200)
    train: Train = Field(default_factory=Train)
    contact: Contact = Field(default_factory=Contact)
    irregularity: Irregularity = Field(default_factory=Irregularity)
    solver: SolverSettings = Field(default_factory=SolverSettings)
    output: Output = Field(default_factory=Output)

    @model_validator(mode="before")
    @classmethod
    def _deprecated_output_deck(cls, data: object) -> object:
        # output.deck (ballasted | ballastless) became bridge.deck_type; old inputs keep working, with a warning.
        if not (isinstance(data, dict) and isinstance(data.get("output"), dict) and "deck" in data["output"]):
            return data
        output = dict(data["output"])
        old = output.pop("deck")
        mapped = {"ballasted": "ballasted", "ballastless": "direct_fastening"}.get(old)
        if mapped is None:
            raise ValueError(f"output.deck = {old!r} is not allowed: use bridge.deck_type, 'ballasted' or "
                             "'direct_fastening' (output.deck is deprecated)")
        warnings.warn("output.deck is deprecated: use bridge.deck_type ('ballasted' or 'direct_fastening'; "
                      "'ballastless' means 'direct_fastening')", DeprecationWarning, stacklevel=2)
        data = {**data, "output": output}
        bridge = data.get("bridge", {})
        if isinstance(bridge, dict):
            if bridge.get("deck_type", mapped) != mapped:
                raise ValueError(f"output.deck = {old!r} contradicts bridge.deck_type = {bridge['deck_type']!r}; "
                                 "give only bridge.deck_type (output.deck is deprecated)")
            data["bridge"] = {**bridge, "deck_type": mapped}
        return data

    @model_validator(mode="after")
    def _consistent(self) -> Model:
        try:
            return self._check_consistent()
        except (OverflowError, ZeroDivisionError, ValueError) as error:
            if isinstance(error, ValueError) and str(error) != "math domain error":
                raise
            # Values each within their bounds whose combination no float can hold (an element of 1e-300 m over a
            # span of 32 m): refused as input, not failed as a run.
            raise ValueError(f"the model's values overflow floating point ({error}): give values of ordinary "
                             "magnitude (e.g. bridge.element_length, train.speed)") from None

    def _check_consistent(self) -> Model:
        if self.bridge is None and self.track is None:
            raise ValueError("a model needs a bridge, a track or both")
        if self.track is None:
            if self.unsupported_sleepers or self.output.sleepers:
                field = "unsupported_sleepers" if self.unsupported_sleepers else "output.sleepers"
                raise ValueError(f"{field} need a track (track is null)")
            if self.irregularity.kind != "none":
                raise ValueError("irregularity needs a track (track is null)")
        else:
            self._check_track(self.track)
        if self.solver.integrator == "generalized_alpha":
            gapped = [i for i, s in enumerate(self.unsupported_sleepers) if s.gap is not None]
            if gapped:
                raise ValueError(
                    f"unsupported_sleepers.{gapped[0]}.gap: voided sleepers with a gap need solver.integrator "
                    "'newmark' (the gap supports' dashpots are not carried at the generalized-α intermediate time)")
        self._check_stepping()
        return self

    def _check_track(self, track: Track) -> None:
        """The track's derived length and the places given on it: sleepers, voids, output points."""
        if track.length is None:
            track._derived_length = default_track_length(self.bridge)
        if self.bridge is not None:
            self._bridge_on_section(track, self.bridge)
            if track.kind == "ballasted" and "deck_type" not in self.bridge.model_fields_set:
                self.bridge.deck_type = "ballasted"  # the EN 1990 limit of the track form modelled
        located = [(f"unsupported_sleepers.{i}", s) for i, s in enumerate(self.unsupported_sleepers)]
        for where, sleeper in located + [(f"output.sleepers.{i}", s) for i, s in enumerate(self.output.sleepers)]:
            x = sleeper_position(track, sleeper)
            if not track.x_min - 1e-9 <= x <= track.x_max + 1e-9:
                raise ValueError(f"{where}: x = {x} m is outside the track ({track.x_min}–{track.x_max} m)")
            if abs(x / track.sleeper_spacing - round(x / track.sleeper_spacing)) > 1e-6:
                raise ValueError(
                    f"{where}: no sleeper at x = {x} m; sleepers are every {track.sleeper_spacing} m from x = 0"
                )
        seats: dict[tuple[int, str], int] = {}
        for i, sleeper in enumerate(self.unsupported_sleepers):
            index = round(sleeper_position(track, sleeper) / track.sleeper_spacing)
            for side in (("left", "right") if sleeper.side == "both" else (sleeper.side,)):
                j = seats.setdefault((index, side), i)
                if j != i and (sleeper.gap is not None or self.unsupported_sleepers[j].gap is not None):
                    raise ValueError(f"unsupported_sleepers.{j} and unsupported_sleepers.{i} both describe the "
                                     f"{side} rail seat of the sleeper at x = {index * track.sleeper_spacing} m "
                                     "and one has a gap: give each rail seat once")
        for name, x in self.output.points.items():
            if not track.x_min <= x <= track.x_max:
                raise ValueError(f"output.points.{name}: x = {x:g} m is outside the modelled track: allowed "
                                 f"range {track.x_min:g} m ≤ x ≤ {track.x_max:g} m (lead-in, section of "
                                 "interest, lead-out)")

    def _check_stepping(self) -> None:
        """The time step against the travel per step, and the number of steps."""
        cell = self.travel_cell()
        dt, v = self.time_step, self.train.speed
        # A wheel must sample every sleeper bay (and bridge element) at several points, or the moving contact
        # aliases the sleeper-passing excitation.
        if v * dt > cell / 4 * (1 + 1e-9):
            raise ValueError(
                f"solver.time_step = {dt} s is too coarse for speed {v} m/s and {self._travel_cell_name()} "
                f"{cell:.3g} m: allowed range 0 < time_step ≤ {cell / (4 * v):.3g} s (a wheel may move at most a "
                f"quarter of it per step)"
            )
        if not math.isfinite(self.duration() / self.time_step):
            raise ValueError(f"the run would need endless time steps (train.speed = {self.train.speed:g} m/s over "
                             f"{self.section_of_interest_end():g} m at {self.time_step:g} s)")
        steps = self.step_count()
        if steps > self.solver.max_steps:
            raise ValueError(f"the run needs {steps if steps < 10**15 else format(steps, '.3g')} time steps, more than "
                             f"solver.max_steps = {self.solver.max_steps}")


    @staticmethod
    def _bridge_on_section(track: Track, bridge: Bridge) -> None:
        """The section of interest (0 ≤ x ≤ track.length) must cover the bridge: its wheel forces, car-body
        accelerations and the run's end (the last axle past track.length) are taken over it."""
        spans = f"{bridge.start:g}–{bridge.end:g} m"
        if bridge.start < 0:
            raise ValueError(f"bridge.start = {bridge.start:g} m puts the bridge ({spans}) into the lead-in: allowed "
                             "range bridge.start ≥ 0 m (the section of interest, 0 ≤ x ≤ track.length, must cover "
                             "the bridge)")
        if bridge.end > track.section_length + 1e-9:
            raise ValueError(
                f"track.length = {track.section_length:g} m ends before the bridge does ({spans}): allowed range "
                f"{bridge.end:g} m ≤ track.length ≤ 2000 m (the section of interest must cover the bridge, or the "
                f"run ends with the train on it); leave track.length out for "
                f"{default_track_length(bridge):g} m, as much track after the bridge as before it")

    def track_length_rule(self) -> dict | None:
        """The section of interest's length and where it comes from (meta.track_length_rule), None without a
        track: chosen_by 'user' (track.length given), 'bridge' (not given, lengthened past 56 m to cover the
        bridge: bridge.start + bridge end) or 'default' (not given: 56 m)."""
        if self.track is None:
            return None
        default = default_track_length(self.bridge)
        chosen_by = "user" if self.track.length is not None else "bridge" if default > DEFAULT_TRACK_LENGTH else "default"
        return {"length": self.track.section_length, "chosen_by": chosen_by, "default": default,
                "rule": f"max({DEFAULT_TRACK_LENGTH:g} m, bridge.start + bridge end)"}

    # Derived layout -------------------------------------------------------------------------------------------
    def travel_cell(self) -> float:
        """The shortest sleeper spacing or bridge element a wheel crosses, m: a wheel moves at most a quarter of it
        per step."""
        cells = [self.track.sleeper_spacing] if self.track is not None else []
        if self.bridge is not None:
            cells += [span / max(1, round(span / self.bridge.element_length)) for span in self.bridge.spans]
        return min(cells)

    def _travel_cell_name(self) -> str:
        if self.track is not None and self.travel_cell() == self.track.sleeper_spacing:
            return "sleeper spacing"
        return "bridge element length"

    def element_lengths(self) -> list[float]:
        lengths = []
        if self.track is not None:
            from .timestep import elements_per_bay, section_elements_per_bay

            track = self.track
            lengths += [track.sleeper_spacing / n for n in (elements_per_bay(track), section_elements_per_bay(track),
                                                           track.lead_elements_per_sleeper_bay)]
        if self.bridge is not None:
            lengths += [span / max(1, round(span / self.bridge.element_length)) for span in self.bridge.spans]
        return lengths

    def section(self) -> tuple[float, float]:
        """Start and end of the modelled structure where wheels run on flexible supports, m."""
        if self.track is not None:
            return self.track.x_min, self.track.x_max
        assert self.bridge is not None
        return self.bridge.start, self.bridge.end

    def section_of_interest_end(self) -> float:
        return self.track.section_length if self.track is not None else self.bridge.end  # type: ignore[union-attr]

    def axle_offsets(self) -> list[float]:
        """Distance of every axle (or contact point) behind the leading one, m."""
        vehicle = self.train.vehicle
        if isinstance(vehicle, SprungMassVehicle):
            per_car = [vehicle.position]
        else:
            per_car = list(vehicle.axle_positions)
        offsets = [car * vehicle.length + p for car in range(self.train.cars) for p in per_car]
        lead = min(offsets)
        return [o - lead for o in offsets]

    def start_position(self) -> float:
        """Leading axle at t = 0, m: at the start of the modelled structure, moved back (by less than one step) to a
        multiple of v·Δt, so that the train passes x = 0 at a time step whatever the lead-in length: the sampling
        phase of the response at A and B, which moves rail acceleration peaks by up to ~15 % at Δt = 1 ms, is then
        independent of where the model begins."""
        start, _ = self.section()
        step = self.train.speed * self.time_step
        return math.floor(start / step + 1e-9) * step

    def duration(self) -> float:
        """Run time: from the leading axle at the start to the last axle past the end of the section of interest, s;
        for constant forces on the bridge alone (track: null, the EN 1991-2 practice) one period of the lowest first
        bending frequency of the spans longer, for the free vibration after the train has left: off resonance the
        deck acceleration can peak there (HSLM-A on the default span: up to 23 % above its peak during the passage,
        always within 0.42 periods of the exit). A vehicle with dynamics of its own keeps the passage's window."""
        distance = self.section_of_interest_end() - self.start_position() + max(self.axle_offsets())
        passage = distance / self.train.speed
        constant_forces = isinstance(self.train.vehicle, MovingForceVehicle | HslmTrain)
        if self.track is None and self.bridge is not None and constant_forces:
            return passage + 1.0 / min(self.bridge.en1991_band(span)[0] for span in self.bridge.spans)
        return passage

    def step_count(self) -> int:
        return int(math.ceil(self.duration() / self.time_step - 1e-9))

    # Time step ----------------------------------------------------------------------------------------------
    @property
    def time_step(self) -> float:
        """The step the run uses, s: solver.time_step if given, else the recommended one."""
        return self.solver.time_step if self.solver.time_step is not None else self.time_step_rule()["recommended"]

    def highest_frequencies(self) -> dict[str, float]:
        """The highest frequencies the reported metrics count and a wheel can excite, Hz (timestep.py)."""
        from .timestep import reported_frequencies

        return reported_frequencies(self)

    def time_step_rule(self) -> dict:
        """The recommended step and why (timestep.time_step_rule)."""
        from .timestep import time_step_rule

        return time_step_rule(self)

    def mesh_rule(self) -> dict | None:
        """The recommended rail mesh and why (timestep.mesh_rule), None without a track."""
        from .timestep import mesh_rule

        return None if self.track is None else mesh_rule(self.track)

    def discretization_warnings(self) -> list[dict]:
        """A warning for a solver.time_step or track.elements_per_sleeper_bay coarser than recommended."""
        from .timestep import discretization_warnings

        return discretization_warnings(self)


def en1991_damping_ratio(construction: str, span: float) -> float:
    """Lower limit of the damping ratio of EN 1991-2 Table 6.6 for a bridge type and span length L, - (the table
    gives per cent): steel and composite 0.5 + 0.125 (20 − L) for L < 20 m, else 0.5; prestressed concrete
    1.0 + 0.07 (20 − L), else 1.0; filler beam and reinforced concrete 1.5 + 0.07 (20 − L), else 1.5."""
    base, slope = {"steel": (0.5, 0.125), "composite": (0.5, 0.125), "prestressed_concrete": (1.0, 0.07),
                   "filler_beam": (1.5, 0.07), "reinforced_concrete": (1.5, 0.07)}[construction]
    percent = base + slope * (20.0 - span) if span < 20.0 else base
    return percent / 100.0


def default_track_length(bridge: Bridge | None) -> float:
    """track.length when not given, m: at least the paper's 56 m, and long enough to leave as much track after the
    bridge as before it (bridge.start + bridge end), so that the section of interest always covers the bridge."""
    if bridge is None:
        return DEFAULT_TRACK_LENGTH
    return max(DEFAULT_TRACK_LENGTH, round(bridge.start + bridge.end, 9))


def bending_frequency(n: int, length: float, bending_stiffness: float, mass_per_length: float) -> float:
    """n-th bending frequency of a simply supported Euler–Bernoulli beam, f_n = n²π/(2L²)·√(EI/m), Hz."""
    return n**2 * math.pi / (2.0 * length**2) * math.sqrt(bending_stiffness / mass_per_length)


def en1991_deck_frequency_limit(f0: float, f3: float) -> float:
    """Highest frequency EN 1991-2 6.4.6.5(3) counts in the deck acceleration: max(30 Hz, 1.5·f0, f3), Hz."""
    return max(30.0, 1.5 * f0, f3)


def sleeper_position(track: Track, sleeper: UnsupportedSleeper | RecordedSleeper) -> float:
    return sleeper.x if sleeper.x is not None else sleeper.index * track.sleeper_spacing  # type: ignore[operator]
