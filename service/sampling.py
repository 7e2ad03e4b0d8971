"""Sampled axes of a study: distributions of numeric model fields and the designs that draw them.

A study's `sampling` section gives numeric model fields a distribution and draws a design of rows from them; every
row is one sample, and service/study.py's `expand` (the one expansion of a study) makes one case per row and grid
point. A design is drawn in the unit hypercube and carried to each field through the inverse of its distribution
function, so all designs share one transform:

- analysis "none": `samples` rows by `design` (Latin hypercube, scrambled Sobol' or Halton sequence, or plain
  Monte Carlo; scipy.stats.qmc);
- analysis "sobol": SALib's Saltelli design of `samples` base samples (N·(D + 2) rows, N·(2D + 2) with
  `second_order`), for first-order and total Sobol' indices (service/statistics.py);
- analysis "morris": SALib's Morris design of `samples` trajectories of D + 1 rows on `levels` levels, for
  elementary-effect screening. Level j of p is the distribution's quantile (j + ½)/p, so that every distribution,
  bounded or not, has a finite value at every level.

The same definition (seed included) draws the same rows with the same library versions (docs/deploy/constraints.txt).
"""

from __future__ import annotations

import difflib
import math
from dataclasses import dataclass
from functools import lru_cache
from types import UnionType
from typing import Annotated, Any, Literal, Union, get_args, get_origin

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, WithJsonSchema, field_validator, model_validator
from pydantic_core import PydanticCustomError

SAMPLE_LABEL = "sample"  # the params key of a sampled case's row index (its twin baseline has the same one)
MAX_SAMPLES = 1_000_000  # a typo guard: the case limit per study is far lower and is checked by arithmetic first
MAX_DISTRIBUTIONS = 100
MAX_SAMPLING_SEED = 2**32 - 1
# Draws are kept this far inside (0, 1) before the inverse distribution function (an unbounded distribution has no
# finite value at 0 or 1), and a distribution is refused when more than this probability lies outside the values
# its field allows: then every drawn value is within its field's bounds, whatever the draw.
TAIL_PROBABILITY = 1e-12
INTEGER_NOTE = (
    "an integer field takes {distribution: uniform, low: L, high: H} with whole numbers L ≤ H, drawn as "
    "the integers L..H, each equally likely"
)


class _Distribution(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False)

    unit: Literal["m/s", "km/h"] | None = Field(
        None, description="Unit of the parameters, train.speed only ('m/s' or 'km/h'); values are stored in SI"
    )


class Normal(_Distribution):
    distribution: Literal["normal"]
    mean: float = Field(..., description="Mean, in the field's SI unit (or `unit`)")
    std: float = Field(..., gt=0, description="Standard deviation, > 0")


class LogNormal(_Distribution):
    """A lognormal distribution given by the mean and standard deviation of the value itself (not of its log)."""

    distribution: Literal["lognormal"]
    mean: float = Field(..., gt=0, description="Mean of the value, > 0")
    std: float = Field(..., gt=0, description="Standard deviation of the value, > 0")


class Uniform(_Distribution):
    distribution: Literal["uniform"]
    low: float = Field(..., description="Lower end")
    high: float = Field(..., description="Upper end, > low")

    @model_validator(mode="after")
    def _ordered(self) -> Uniform:
        if not self.high > self.low:
            raise PydanticCustomError("distribution_range", f"high ({self.high:g}) must be greater than low ({self.low:g})")
        return self


class TruncatedNormal(_Distribution):
    """A normal distribution (mean, std of the untruncated one) cut to [low, high]; one end may be left out."""

    distribution: Literal["truncated_normal"]
    mean: float = Field(..., description="Mean of the normal distribution before truncation")
    std: float = Field(..., gt=0, description="Standard deviation before truncation, > 0")
    low: float | None = Field(None, description="Lower end (none: unbounded below)")
    high: float | None = Field(None, description="Upper end (none: unbounded above)")

    @model_validator(mode="after")
    def _ends(self) -> TruncatedNormal:
        if self.low is None and self.high is None:
            raise PydanticCustomError(
                "distribution_range", "give low, high or both (without either it is a normal distribution)"
            )
        if self.low is not None and self.high is not None and not self.high > self.low:
            raise PydanticCustomError("distribution_range", f"high ({self.high:g}) must be greater than low ({self.low:g})")
        return self


Distribution = Annotated[Normal | LogNormal | Uniform | TruncatedNormal, Field(discriminator="distribution")]


class Sampling(BaseModel):
    """Numeric model fields drawn from distributions: `samples` rows of a design, each one case per grid point."""

    model_config = ConfigDict(extra="forbid", strict=True)

    samples: int = Field(
        ...,
        ge=1,
        le=MAX_SAMPLES,
        description="N: samples (analysis none), base samples of the "
        "Saltelli design (sobol) or Morris trajectories (morris)",
    )
    design: Literal["latin_hypercube", "sobol", "halton", "monte_carlo"] | None = Field(
        None,
        description="How analysis 'none' draws its samples (default latin_hypercube); 'sobol' needs N a power "
        "of 2. The sobol and morris analyses draw their own designs (leave it out)",
    )
    seed: int = Field(0, ge=0, le=MAX_SAMPLING_SEED, description="Seed of the design: the same seed, the same samples")
    analysis: Literal["none", "sobol", "morris"] = Field(
        "none",
        description="What the samples are for: 'none' (statistics), 'sobol' (Sobol' indices: the Saltelli "
        "design, N a power of 2), 'morris' (Morris screening)",
    )
    second_order: bool = Field(
        False, description="analysis 'sobol': also second-order indices (N·(2D + 2) rows instead of N·(D + 2))"
    )
    levels: int | None = Field(None, ge=2, le=100, description="analysis 'morris': levels of the grid, even (default 4)")
    distributions: dict[str, Distribution] = Field(
        ...,
        min_length=1,
        max_length=MAX_DISTRIBUTIONS,
        description="Dotted model path of a numeric field -> its distribution (normal, lognormal, uniform, "
        "truncated_normal), parameters in SI units (train.speed may give a unit)",
    )

    @field_validator("samples", "seed", "levels", mode="before")
    @classmethod
    def _whole(cls, value: object) -> object:
        # 8.0 is a whole number, as for every integer of the model (solver.model.whole_number).
        from solver.model import whole_number

        return whole_number(value)

    @property
    def levels_used(self) -> int:
        return self.levels if self.levels is not None else 4

    @property
    def design_used(self) -> str:
        """The design drawn: the named one for analysis 'none', else 'saltelli' or 'morris'."""
        if self.analysis == "sobol":
            return "saltelli"
        if self.analysis == "morris":
            return "morris"
        return self.design or "latin_hypercube"


def _inline(schema: dict) -> dict:
    """A JSON schema with its $defs written in place (and no OpenAPI discriminator, whose mapping names them), so it
    can be embedded in another schema whose definitions it must not add to."""
    definitions = schema.pop("$defs", {})

    def walk(node: Any) -> Any:
        if isinstance(node, dict):
            if "$ref" in node:
                return walk(dict(definitions[node["$ref"].rsplit("/", 1)[1]]))
            return {key: walk(value) for key, value in node.items() if key != "discriminator"}
        if isinstance(node, list):
            return [walk(item) for item in node]
        return node

    return walk(schema)


SamplingField = Annotated[Sampling, WithJsonSchema(_inline(Sampling.model_json_schema()))]


# --- the model fields a distribution may set ---------------------------------------------------------------------


@dataclass(frozen=True)
class NumericField:
    """A numeric field of the solver model: whether it is an integer, and its bounds (None: unbounded)."""

    path: str
    integer: bool
    low: float | None
    high: float | None
    low_inclusive: bool
    high_inclusive: bool

    def admits(self, value: float) -> bool:
        """Whether the field takes this value (its bounds, inclusive or not)."""
        above_low = self.low is None or value > self.low or (value == self.low and self.low_inclusive)
        below_high = self.high is None or value < self.high or (value == self.high and self.high_inclusive)
        return bool(above_low and below_high)

    def allowed(self, unit: str = "") -> str:
        parts = ([f"{'≥' if self.low_inclusive else '>'} {_shown(self.low)}"] if self.low is not None else []) + (
            [f"{'≤' if self.high_inclusive else '<'} {_shown(self.high)}"] if self.high is not None else []
        )
        return f"{self.path} {' and '.join(parts)}{unit}" if parts else f"{self.path}: any finite number"


def _shown(value: float) -> str:
    """A number as written: whole numbers in full (a seed bound 2147483647, not 2.15e+09)."""
    return str(int(value)) if float(value).is_integer() and abs(value) < 1e15 else f"{value:g}"


def _members(annotation: Any) -> list[Any]:
    """The members of a union annotation (itself when not a union), Annotated members unwrapped to their type."""
    members = get_args(annotation) if get_origin(annotation) in (Union, UnionType) else (annotation,)
    return [get_args(m)[0] if get_origin(m) is Annotated else m for m in members]


def _constraints(info: Any) -> list[Any]:
    """The bound objects (Gt, Ge, Lt, Le) of a field: its own and those of an Annotated number in its union."""
    found = list(info.metadata)
    annotation = info.annotation
    for member in get_args(annotation) if get_origin(annotation) in (Union, UnionType) else (annotation,):
        if get_origin(member) is Annotated and get_args(member)[0] in (int, float):
            for item in member.__metadata__:
                found.extend(getattr(item, "metadata", [item]))
    return found


def _numeric_paths(node: Any, prefix: str = "") -> dict[str, Any]:
    """Every dotted path of a numeric field under a pydantic model (of every member of a union) -> its FieldInfo.
    A field is numeric when a number is one of the values it takes (bridge.damping_ratio also takes 'en1991')."""
    found: dict[str, Any] = {}
    for name, field in node.model_fields.items():
        members = _members(field.annotation)
        if any(m in (int, float) for m in members) and not any(get_origin(m) in (list, dict) for m in members):
            found.setdefault(prefix + name, field)
        for member in members:
            if isinstance(member, type) and issubclass(member, BaseModel):
                for path, info in _numeric_paths(member, prefix + name + ".").items():
                    found.setdefault(path, info)
    return found


@lru_cache(maxsize=1)
def numeric_fields() -> dict[str, NumericField]:
    """The numeric fields of the solver model by dotted path (e.g. 'train.vehicle.car_body_mass')."""
    from solver import Model

    from .study import MAX_SEED

    fields = {}
    for path, info in _numeric_paths(Model).items():
        low = high = None
        low_inclusive = high_inclusive = True
        for item in _constraints(info):
            for name, inclusive in (("gt", False), ("ge", True)):
                if getattr(item, name, None) is not None:
                    low, low_inclusive = float(getattr(item, name)), inclusive
            for name, inclusive in (("lt", False), ("le", True)):
                if getattr(item, name, None) is not None:
                    high, high_inclusive = float(getattr(item, name)), inclusive
        integer = int in _members(info.annotation) and float not in _members(info.annotation)
        if path == "irregularity.seed":  # the store keeps seeds as 32-bit integers
            high, high_inclusive = float(MAX_SEED), True
        fields[path] = NumericField(path, integer, low, high, low_inclusive, high_inclusive)
    return fields


# --- checks that need the model's schema and the rest of the study -------------------------------------------------


def _where(path: str) -> str:
    return f"sampling.distributions.{path}"


def _frozen(distribution: Normal | LogNormal | Uniform | TruncatedNormal, factor: float):
    """The scipy distribution in SI units (`factor`: from the given unit to SI)."""
    from scipy import stats  # here: scipy.stats takes a second to import, and most studies sample nothing

    d = distribution
    if isinstance(d, Normal):
        return stats.norm(loc=d.mean * factor, scale=d.std * factor)
    if isinstance(d, LogNormal):
        # Of the value: sigma_ln² = ln(1 + cov²), median = mean·exp(−sigma_ln²/2); written so that no cov overflows.
        cov = d.std / d.mean
        sigma2 = math.log1p(cov * cov) if cov < 1e150 else 2.0 * math.log(cov)
        return stats.lognorm(s=math.sqrt(sigma2), scale=d.mean * factor * math.exp(-sigma2 / 2.0))
    if isinstance(d, Uniform):
        return stats.uniform(loc=d.low * factor, scale=(d.high - d.low) * factor)
    low = -math.inf if d.low is None else (d.low - d.mean) / d.std
    high = math.inf if d.high is None else (d.high - d.mean) / d.std
    return stats.truncnorm(low, high, loc=d.mean * factor, scale=d.std * factor)


def _unit_factor(path: str, distribution: Any) -> float:
    from .study import SPEED_UNITS, StudyError

    if distribution.unit is None:
        return 1.0
    if path.rsplit(".", 1)[-1] != "speed":
        raise StudyError(
            _where(path), "'unit' is only for train.speed ('m/s' or 'km/h'); give other distributions in SI units"
        )
    return SPEED_UNITS[distribution.unit]


def _check_integer(path: str, distribution: Any, field: NumericField) -> None:
    from .study import StudyError

    if not isinstance(distribution, Uniform):
        raise StudyError(
            _where(path), f"{path} is an integer field: {INTEGER_NOTE} (got a {distribution.distribution} distribution)"
        )
    for name in ("low", "high"):
        value = getattr(distribution, name)
        if not float(value).is_integer():
            raise StudyError(_where(path), f"{path} is an integer field: '{name}' must be a whole number, got {value:g}")
    if not (field.admits(distribution.low) and field.admits(distribution.high)):
        raise StudyError(
            _where(path),
            f"uniform on {_shown(distribution.low)}..{_shown(distribution.high)} is outside what the model allows: "
            f"{field.allowed()}",
        )


def _check_support(path: str, distribution: Any, field: NumericField, factor: float) -> None:
    """Refuse a distribution that puts more than TAIL_PROBABILITY outside what the field allows."""
    from .study import StudyError

    with np.errstate(all="ignore"):
        frozen = _frozen(distribution, factor)
        below = float(frozen.cdf(field.low)) if field.low is not None else 0.0
        above = float(frozen.sf(field.high)) if field.high is not None else 0.0
        ends = frozen.ppf([TAIL_PROBABILITY, 0.5, 1.0 - TAIL_PROBABILITY])
    if not (np.all(np.isfinite(ends)) and math.isfinite(below) and math.isfinite(above)):
        raise StudyError(_where(path), "the distribution's parameters give no finite values (check their magnitudes)")
    # Draws lie between the ends (the inverse distribution function is monotone), so allowed ends allow every draw;
    # the ends also catch values that round to a bound (a lognormal whose tiny values underflow to 0).
    if below <= TAIL_PROBABILITY and above <= TAIL_PROBABILITY and field.admits(ends[0]) and field.admits(ends[2]):
        return
    unit = " m/s" if path.rsplit(".", 1)[-1] == "speed" else ""
    parameters = {k: v for k, v in distribution.model_dump(exclude={"distribution", "unit"}).items() if v is not None}
    given = ", ".join(f"{k} {v:g}" for k, v in parameters.items())
    if distribution.unit and factor != 1.0:
        given += f" {distribution.unit} (" + ", ".join(f"{v * factor:.4g}" for v in parameters.values()) + " m/s)"
    elif distribution.unit:
        given += f" {distribution.unit}"
    share = below + above
    if share > TAIL_PROBABILITY:
        problem = f"puts {share:.3g} of its probability outside what the model allows"
    else:  # inside in exact arithmetic, not in floating point
        problem = f"draws values from {ends[0]:.6g} to {ends[2]:.6g}, which leave what the model allows"
    raise StudyError(
        _where(path),
        f"a {distribution.distribution} distribution with {given} {problem} ({field.allowed(unit)}; at most "
        f"{TAIL_PROBABILITY:g} may lie outside); use a truncated_normal with low/high within that range, "
        "a lognormal for a positive field, or a uniform within it",
    )


def check(sampling: Sampling, axis_paths: list[str], seeds: list[int]) -> None:
    """What the schema cannot say: each distribution's field exists and is numeric, its values are allowed there,
    a field is sampled or an axis but not both, and the design's options fit the analysis. Raises StudyError naming
    the field and what is allowed."""
    from .study import DEFECT_AXIS, StudyError

    fields = numeric_fields()
    for path, distribution in sampling.distributions.items():
        if path not in fields:
            close = difflib.get_close_matches(path, list(fields), n=3)
            hint = f"; did you mean {' or '.join(close)}?" if close else " (GET /model-schema lists the model's fields)"
            kind = "the defect axis" if path.split(".")[0] == DEFECT_AXIS else "not a numeric field of the model"
            raise StudyError(_where(path), f"'{path}' is {kind}: a distribution sets one number or integer{hint}")
        if path in axis_paths:
            raise StudyError(_where(path), f"'{path}' is also an axis; a field is either an axis or sampled")
        if path == "irregularity.seed" and seeds:
            raise StudyError(_where(path), "irregularity.seed is sampled and also given by 'seeds'; give one of them")
        field = fields[path]
        factor = _unit_factor(path, distribution)
        if field.integer:
            _check_integer(path, distribution, field)
        else:
            _check_support(path, distribution, field, factor)
    if sampling.design is not None and sampling.analysis != "none":
        raise StudyError(
            "sampling.design",
            f"analysis '{sampling.analysis}' draws its own design "
            f"({sampling.design_used}); leave 'design' out, or use analysis 'none'",
        )
    if sampling.second_order and sampling.analysis != "sobol":
        raise StudyError("sampling.second_order", "second-order indices are for analysis 'sobol' only")
    if sampling.levels is not None and sampling.analysis != "morris":
        raise StudyError("sampling.levels", "levels are for analysis 'morris' only")
    if sampling.analysis == "morris" and sampling.levels_used % 2:
        raise StudyError(
            "sampling.levels",
            f"{sampling.levels_used} levels: Morris's design needs an even number "
            "of levels (a step of half the levels covers each level equally), e.g. 4 or 6",
        )
    if sampling.analysis == "morris" and sampling.samples < 2:
        raise StudyError(
            "sampling.samples",
            "the Morris screening needs at least 2 trajectories (their spread is the confidence interval)",
        )
    n = sampling.samples
    if sampling.design_used in ("sobol", "saltelli") and n & (n - 1):
        lower = 1 << (n.bit_length() - 1)
        raise StudyError(
            "sampling.samples",
            f"{n} is not a power of 2; the Sobol' sequence keeps its balance only for N = 2^k: use {lower} or {2 * lower}",
        )


def row_count(sampling: Sampling) -> int:
    """The design's rows (cases per grid point), by arithmetic."""
    d, n = len(sampling.distributions), sampling.samples
    if sampling.analysis == "sobol":
        return n * (2 * d + 2 if sampling.second_order else d + 2)
    if sampling.analysis == "morris":
        return n * (d + 1)
    return n


def describe_rows(sampling: Sampling) -> str:
    """How the rows come about, for messages ('64 samples (Saltelli design: 16 × (3 + 2))')."""
    d, n, rows = len(sampling.distributions), sampling.samples, row_count(sampling)
    if sampling.analysis == "sobol":
        per_sample = f"2·{d} + 2" if sampling.second_order else f"{d} + 2"
        return f"{rows} samples (Saltelli design: {n} base samples × ({per_sample}))"
    if sampling.analysis == "morris":
        return f"{rows} samples (Morris design: {n} trajectories × ({d} + 1))"
    return f"{rows} samples"


# --- drawing --------------------------------------------------------------------------------------------------------


def problem(sampling: Sampling) -> dict:
    """SALib's problem of the design in the unit hypercube (the distributions are applied afterwards)."""
    names = list(sampling.distributions)
    return {"num_vars": len(names), "names": names, "bounds": [[0.0, 1.0]] * len(names)}


def unit_design(sampling: Sampling) -> np.ndarray:
    """The design in the unit hypercube, rows × fields (Morris: the level grid 0, 1/(p - 1), ..., 1)."""
    d, n, seed = len(sampling.distributions), sampling.samples, sampling.seed
    design = sampling.design_used
    if design == "saltelli":
        from SALib.sample import sobol as saltelli

        return saltelli.sample(problem(sampling), n, calc_second_order=sampling.second_order, scramble=True, seed=seed)
    if design == "morris":
        from SALib.sample import morris

        return morris.sample(problem(sampling), n, num_levels=sampling.levels_used, seed=seed)
    rng = np.random.default_rng(seed)
    if design == "monte_carlo":
        return rng.random((n, d))
    from scipy.stats import qmc

    engines = {
        "latin_hypercube": lambda: qmc.LatinHypercube(d=d, rng=rng),
        "sobol": lambda: qmc.Sobol(d=d, scramble=True, rng=rng),
        "halton": lambda: qmc.Halton(d=d, scramble=True, rng=rng),
    }
    return engines[design]().random(n)


def probabilities(sampling: Sampling, unit: np.ndarray) -> np.ndarray:
    """Each design point's non-exceedance probability in (0, 1): Morris levels at quantiles (j + ½)/p, other designs
    kept TAIL_PROBABILITY inside (0, 1)."""
    if sampling.design_used == "morris":
        p = sampling.levels_used
        return (np.rint(unit * (p - 1)) + 0.5) / p
    return np.clip(unit, TAIL_PROBABILITY, 1.0 - TAIL_PROBABILITY)


def draw(sampling: Sampling) -> list[dict[str, float | int]]:
    """The design's rows as field values in SI units (integers for integer fields), in row order."""
    fields = numeric_fields()
    q = probabilities(sampling, unit_design(sampling))
    columns: dict[str, list] = {}
    for j, (path, distribution) in enumerate(sampling.distributions.items()):
        if fields[path].integer:
            low, high = int(distribution.low), int(distribution.high)
            columns[path] = [min(high, low + int(math.floor(u * (high - low + 1)))) for u in q[:, j]]
        else:
            values = _frozen(distribution, _unit_factor(path, distribution)).ppf(q[:, j])
            columns[path] = [float(v) for v in values]
    return [{path: column[i] for path, column in columns.items()} for i in range(len(q))]


def extends_by_prefix(sampling: Sampling) -> bool:
    """Whether the design of N samples is the first rows of the design of more (the same seed and fields): true of
    Sobol', Halton, Monte Carlo, Saltelli and Morris, so a study asking for more samples reuses every case it has
    (service/study.py: model_hash); false of the Latin hypercube, whose strata change with N."""
    return sampling.design_used != "latin_hypercube"


def sample_index(params: dict[str, str]) -> int | None:
    """The design row of a case from its params (None: not a sampled case)."""
    label = params.get(SAMPLE_LABEL)
    return int(label) if label is not None else None


def grid_point(params: dict[str, str], sampling: Sampling) -> dict[str, str]:
    """A case's labels without its sample: the grid point (axis values, defect, seed) its statistics belong to."""
    return {k: v for k, v in params.items() if k != SAMPLE_LABEL and k not in sampling.distributions}
