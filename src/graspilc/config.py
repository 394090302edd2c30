"""Validated configuration of a learning campaign (TOML files, defaults for the IFRH).

A TOML file's fields mirror the options of ``graspilc run``; unknown fields and bad
values are refused with the field's name, what was expected and what was found. Types
are strict (``runs = true`` or ``runs = "2"`` is refused, never read as 1 or 2), numbers
must be finite, and every count has an upper bound, so a typo cannot start a campaign
that runs until it is killed.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    field_validator,
    model_validator,
)

from graspilc.errors import ConfigError
from graspilc.hands.base import FINGERS
from graspilc.hands.parameters import HandParameters
from graspilc.readfile import read_toml

__all__ = [
    "Backend",
    "LawName",
    "DEFAULT_OBJECTS",
    "MAX_SEED",
    "WarmEntry",
    "WarmStart",
    "CampaignConfig",
    "make_config",
    "load_config",
]

Backend = Literal["mujoco", "lti", "serial"]
LawName = Literal["paper", "p-type", "norm-optimal", "none"]
DEFAULT_OBJECTS = ("spool", "ball", "dowel")
MAX_SEED = 2**63 - 1
"""Largest seed: SQLite stores it as a signed 64-bit integer."""


class WarmEntry(BaseModel):
    """A learned feedforward a campaign may start from: what it was learned on, and where.

    Taken from a stored grasp (:mod:`graspilc.library`); the campaign carries it to its own
    reference and object through its own identified model (:mod:`graspilc.carryover`).
    """

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True, allow_inf_nan=False)

    object: str
    finger: str
    source: str = Field(description="provenance: store, campaign, run and iteration")
    backend: Backend
    dt: float = Field(gt=0, le=1, description="sample period of the grasp (s)")
    reference: list[float] = Field(min_length=10, max_length=2000, description="N")
    feedforward: list[float] = Field(min_length=10, max_length=2000, description="N")
    error_norm: float = Field(ge=0, description="||e|| of the grasp that applied it (N)")
    plant_num: list[float] = Field(min_length=1, max_length=20)
    plant_den: list[float] = Field(min_length=2, max_length=21)

    @model_validator(mode="after")
    def _same_length(self) -> WarmEntry:
        if len(self.reference) != len(self.feedforward):
            raise ValueError(
                f"reference and feedforward of one grasp, found {len(self.reference)} and "
                f"{len(self.feedforward)} samples"
            )
        return self


class WarmStart(BaseModel):
    """Where a campaign's runs start: these entries' feedforward instead of zero."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True, allow_inf_nan=False)

    entries: list[WarmEntry] = Field(min_length=1, max_length=1000)


class CampaignConfig(BaseModel):
    """Everything that defines a campaign; stored with it, so a resume repeats it exactly."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True, allow_inf_nan=False)

    backend: Backend = "mujoco"
    objects: list[str] = Field(default_factory=lambda: list(DEFAULT_OBJECTS), min_length=1)
    fingers: list[str] = Field(default_factory=lambda: ["thumb"], min_length=1)
    runs: int = Field(10, ge=1, le=1000, description="independent learning runs per object")
    iterations: int = Field(
        6, ge=0, le=1000, description="last iteration index K (iterations 0..K)"
    )
    samples: int = Field(
        90, ge=10, le=2000, description="force-control samples per trial (<= 114 s)"
    )
    law: LawName = "paper"
    gain: float = Field(1.0, gt=0, le=10, description="learning gain γ of the paper's law")
    cutoff_hz: Annotated[float, Field(gt=0)] | Literal["auto"] | None = Field(
        "auto", description="D cutoff (Hz); None: no D; auto: designed from the model"
    )
    decay_from: Annotated[int, Field(ge=0, le=1000)] | Literal["auto"] | None = Field(
        "auto",
        description="first update whose gain decays (γ/2, γ/3, ...); None: constant γ; "
        "auto: designed from the model",
    )
    filter_order: int = Field(2, ge=1, le=8)
    inverse: Literal["auto", "exact", "zero-phase"] = Field(
        "auto", description="learning filter: 1/T, its zero-phase inverse, or designed"
    )
    effort_price: float = Field(
        1.1,
        ge=1,
        le=10,
        description="trade-off: the smoothest feedforward whose predicted converged error "
        "is within this multiple of the smallest (1: error alone)",
    )
    constrained: bool = Field(
        True, description="project every update onto the hand's limits (range, slew, force)"
    )
    reidentify: bool = Field(
        True,
        description="fit the model to every learning grasp and redesign the learning filter "
        "when it leaves the design's stated uncertainty",
    )
    ptype_gain: float = Field(0.5, gt=0, le=10, description="gain k of the p-type law")
    input_weight: float = Field(0.0, ge=0, le=1e6, description="norm-optimal ρ")
    step_weight: float = Field(1e-3, gt=0, le=1e6, description="norm-optimal λ")
    poles: list[float] = Field(default_factory=lambda: [-3.0, -3.0], min_length=1)
    delay: int = Field(1, ge=0, le=20, description="extra samples of delay in T")
    rise_s: float = Field(0.5, gt=0, le=60, description="rise time of the force reference (s)")
    reference_n: float | None = Field(None, gt=0, le=19.62, description="None: per object")
    noise_n: float | None = Field(
        None, ge=0, le=19.62, description="sensor noise (N); None: backend's"
    )
    contact_threshold_n: float = Field(0.2, gt=0, le=19.62)
    servo_resolution_deg: float = Field(0.1, ge=0, le=10, description="lti backend's servo step")
    approach_speed_deg_per_s: float = Field(10.0, gt=0, le=600)
    converge_tol: float | None = Field(
        None, ge=0, le=1, description="stop a run when the error norm improves by less than this"
    )
    divergence_growth: float | None = Field(
        0.2,
        ge=0,
        description="guard: relative growth of the error norm, twice in a row; None: no guard",
    )
    plant_num: list[float] | None = Field(
        None, min_length=1, max_length=20, description="lti backend's plant numerator (z)"
    )
    plant_den: list[float] | None = Field(
        None, min_length=2, max_length=21, description="lti backend's plant denominator (z)"
    )
    plant_dt: float = Field(
        0.0568, gt=0, le=1, description="lti backend's sample period (s), with plant_num"
    )
    plant_delay: int = Field(
        0, ge=0, le=20, description="samples of input delay added to the lti backend's plant"
    )
    seed: int = Field(0, ge=0, le=MAX_SEED)
    port: str | None = None
    baud: int = Field(115200, gt=0, le=4_000_000)
    hand: HandParameters | None = Field(
        None, description="the simulated hand's deviations from its nominal model"
    )
    warm_start: WarmStart | None = Field(
        None, description="learned feedforwards the runs start from (graspilc run --warm-start)"
    )
    warm_carry: Literal["scaled", "through-model"] = Field(
        "scaled",
        description="how a warm start reaches another force: scaled with it, or the part "
        "the model explains recomputed through the identified loop",
    )

    @field_validator("fingers")
    @classmethod
    def _known_fingers(cls, v: list[str]) -> list[str]:
        bad = [f for f in v if f not in FINGERS]
        if bad:
            raise ValueError(f"unknown finger(s) {bad}; choose from {list(FINGERS)}")
        if len(set(v)) != len(v):
            raise ValueError(f"each finger once, found {v}")
        return v

    @field_validator("objects")
    @classmethod
    def _distinct_objects(cls, v: list[str]) -> list[str]:
        if len(set(v)) != len(v):
            raise ValueError(f"each object once, found {v}")
        return v

    @field_validator("poles")
    @classmethod
    def _stable_poles(cls, v: list[float]) -> list[float]:
        if any(p >= 0 for p in v):
            raise ValueError(f"continuous target poles must be negative (rad/s), found {v}")
        if any(p < -1000 for p in v):
            raise ValueError(f"continuous target poles must be -1000 rad/s or slower, found {v}")
        return v

    @model_validator(mode="before")
    @classmethod
    def _gain_of_the_chosen_law(cls, data: Any) -> Any:
        """``gain`` is the chosen law's gain, in a file as with --gain: the p-type law's k."""
        if (
            isinstance(data, dict)
            and data.get("law") == "p-type"
            and "gain" in data
            and "ptype_gain" not in data
        ):
            data = {k: v for k, v in data.items() if k != "gain"} | {"ptype_gain": data["gain"]}
        return data

    @model_validator(mode="after")
    def _options_that_apply(self) -> CampaignConfig:
        """Refuse options the chosen backend or law would ignore."""
        if self.port is not None and self.backend != "serial":
            raise ValueError(
                f"port {self.port!r} is for the serial backend, found backend "
                f"{self.backend!r}: add --backend serial, or leave out --port"
            )
        if self.gain != 1.0 and self.law != "paper":
            raise ValueError(
                f"gain is the paper law's γ, found gain {self.gain} with law {self.law!r}: "
                "the p-type law's gain is ptype_gain (--gain with --law p-type), "
                "norm-optimal and none have no gain"
            )
        if self.warm_carry != "scaled" and self.warm_start is None:
            raise ValueError(
                f"warm_carry says how a warm start reaches another force, found warm_carry "
                f"{self.warm_carry!r} without a warm start: add --warm-start, or leave it out"
            )
        if self.ptype_gain != 0.5 and self.law != "p-type":
            raise ValueError(
                f"ptype_gain is the p-type law's gain, found ptype_gain {self.ptype_gain} "
                f"with law {self.law!r}: give law = 'p-type', or leave ptype_gain out"
            )
        return self

    @model_validator(mode="after")
    def _plant_is_the_lti_backends(self) -> CampaignConfig:
        """Your own plant: numerator and denominator together, on the lti backend only."""
        own = self.plant_num is not None or self.plant_den is not None
        rest = self.plant_dt != 0.0568 or self.plant_delay != 0
        if (own or rest) and self.backend != "lti":
            raise ValueError(
                f"plant_num, plant_den, plant_dt and plant_delay define the lti backend's "
                f"plant, found backend {self.backend!r}: add --backend lti, or leave them out"
            )
        if (self.plant_num is None) != (self.plant_den is None):
            raise ValueError(
                "give both plant_num and plant_den (descending powers of z), or neither "
                "(the paper's thumb-on-spool plant)"
            )
        if rest and not own:
            raise ValueError(
                "plant_dt and plant_delay go with your own plant_num and plant_den; the "
                "paper's plant has dt 0.0568 s and no extra delay"
            )
        if self.plant_num is not None and self.plant_den is not None:
            if self.plant_den[0] == 0:
                raise ValueError(
                    f"plant_den must start with a non-zero z^n, found {self.plant_den}"
                )
            if len(self.plant_num) >= len(self.plant_den):
                raise ValueError(
                    f"the plant must be strictly proper (a servo command acts one sample "
                    f"later): numerator degree {len(self.plant_num) - 1} must be below "
                    f"denominator degree {len(self.plant_den) - 1}"
                )
            if not any(self.plant_num):
                raise ValueError("plant_num is all zeros: no force would follow the servo")
        return self

    @model_validator(mode="after")
    def _hand_is_simulated(self) -> CampaignConfig:
        if self.hand is not None and self.hand.given() and self.backend != "mujoco":
            raise ValueError(
                f"hand parameters {sorted(self.hand.given())} vary the simulated MuJoCo "
                f"hand, found backend {self.backend!r}; use backend 'mujoco' or drop them"
            )
        return self


def _explain(exc: ValidationError, source: str) -> ConfigError:
    lines = []
    for err in exc.errors():
        field = ".".join(str(p) for p in err["loc"]) or "(top level)"
        found = err.get("input")
        lines.append(f"{field}: {err['msg']} (found {found!r})")
    return ConfigError(
        f"{source}: invalid configuration:\n  "
        + "\n  ".join(lines)
        + "\nfix these fields (see `graspilc run --help`)"
    )


def make_config(values: dict[str, Any], source: str = "options") -> CampaignConfig:
    """Validate a mapping of fields into a CampaignConfig (errors name the bad field)."""
    try:
        return CampaignConfig(**values)
    except ValidationError as exc:
        raise _explain(exc, source) from None
    except TypeError as exc:  # a non-string key
        raise ConfigError(f"{source}: {exc}") from None


def load_config(path: str | Path, overrides: dict[str, Any] | None = None) -> CampaignConfig:
    """Read a TOML configuration file; ``overrides`` (options given explicitly) win.

    Raises
    ------
    ConfigError
        The file is missing, is not TOML, or has a bad or unknown field.
    """
    p = Path(path)
    data = read_toml(p, "the configuration", error=ConfigError)  # regular, bounded, UTF-8
    return make_config(data | (overrides or {}), str(p))
