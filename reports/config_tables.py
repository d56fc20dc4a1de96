"""The study's ``[shaping]`` and ``[tracking]`` tables (issues 12 and 13), validated like every table."""

from __future__ import annotations

from dataclasses import dataclass, field, fields

from pmbc.model import check_keys, json_safe
from pmbc.model._checks import check_bool, check_choice, check_int, config_call
from pmbc.tuning.cotune import COTUNE_OBJECTIVES, CotuneSpec
from pmbc.tuning.shaping import ShapingSpec

__all__ = ["ShapingConfig", "TrackingConfig", "SHAPING_SOURCES"]

#: Where robust shaping takes its training tubes from.
SHAPING_SOURCES = ("draws", "box", "both")


def _wrap(key: str, fn, *args, **kw):
    """Run a validating constructor; its errors become ConfigErrors naming ``key``."""
    return config_call(key, fn, *args, **kw)


@dataclass(frozen=True)
class ShapingConfig:
    """Robust input shaping (issue 12): one designed input for the open loop and one per feedback design.

    The table's keys are these parameters and every field of
    :class:`tuning.shaping.ShapingSpec` (objective, error, beta, bounds, solver).

    Parameters
    ----------
    enabled : bool
        Design robust shaped inputs and sweep them (methods robust_shaping and feedback_robust_shaping).
    spec : tuning.shaping.ShapingSpec
        What the design minimises and under which bounds.
    train : int
        Monte-Carlo training tubes drawn from [uncertainty] (source draws or both), >= 1.
    fresh : int
        Fresh tubes (never the training ones) on which the design is verified against eq. (5), >= 1.
    source : {"draws", "box", "both"}
        Training tubes: Monte-Carlo draws, the robust tuning's scenario tubes, or both.
    seed : int
        Seed of the training and fresh draws, >= 0.
    """

    enabled: bool = True
    spec: ShapingSpec = field(default_factory=ShapingSpec)
    train: int = 200
    fresh: int = 2000
    source: str = "draws"
    seed: int = 0

    def __post_init__(self):
        check_bool("enabled", self.enabled)
        if not isinstance(self.spec, ShapingSpec):
            raise ValueError(f"spec must be a tuning.shaping.ShapingSpec, got {type(self.spec).__name__}")
        check_int("train", self.train, lo=1, hi=10**6)
        check_int("fresh", self.fresh, lo=1, hi=10**7)
        check_choice("source", self.source, SHAPING_SOURCES)
        check_int("seed", self.seed, lo=0)

    @classmethod
    def from_dict(cls, table: dict) -> ShapingConfig:
        """The ``[shaping]`` table: the parameters above and the ShapingSpec fields, in one flat table."""
        table = dict(table)
        own = [f.name for f in fields(cls) if f.name != "spec"]
        check_keys("shaping", table, own + [f.name for f in fields(ShapingSpec)])
        kw = {k: table.pop(k) for k in own if k in table}
        return _wrap("shaping", cls, spec=ShapingSpec.from_dict(table), **kw)

    def to_dict(self) -> dict:
        """The flat ``[shaping]`` table (JSON-safe)."""
        return json_safe({"enabled": self.enabled, **self.spec.to_dict(), "train": self.train,
                          "fresh": self.fresh, "source": self.source, "seed": self.seed})


@dataclass(frozen=True)
class TrackingConfig:
    """The two-loop tracking design (issue 13): co-tuned after the robust optimum and swept as "tracking".

    Parameters
    ----------
    enabled : bool
        Co-tune a tracking loop on the tip sensor with the damping loop and sweep it (method tracking_loop).
    objective : {"tracking", "weighted", "damping"}
        Co-tuning objective: worst-case rms tracking error, a weighted sum with damping, or damping.
    pareto_points : int
        Points per structure of the damping vs worst-case tracking front in pareto.json (0: off, else >= 2).
    n_starts : int
        Co-tuning starts; the first is the robust optimum (further starts are seeded random points).
    """

    enabled: bool = True
    objective: str = "tracking"
    pareto_points: int = 0
    n_starts: int = 1

    def __post_init__(self):
        check_bool("enabled", self.enabled)
        check_choice("objective", self.objective, COTUNE_OBJECTIVES)
        check_int("pareto_points", self.pareto_points, lo=0, hi=100)
        check_int("n_starts", self.n_starts, lo=1, hi=100)
        if self.pareto_points == 1:
            raise ValueError("pareto_points = 1 is not allowed; use 0 (off) or at least 2 points")
        CotuneSpec(objective=self.objective)  # e.g. "damping" needs a tracking bound: say so here

    def cotune_spec(self, feedback_sign: int) -> CotuneSpec:
        """The co-tuning spec of the study's feedback sign."""
        return CotuneSpec(objective=self.objective, feedback_sign=feedback_sign, n_starts=self.n_starts)

    @classmethod
    def from_dict(cls, table: dict) -> TrackingConfig:
        """The ``[tracking]`` table (every key validated)."""
        check_keys("tracking", table, [f.name for f in fields(cls)])
        return _wrap("tracking", cls, **table)

    def to_dict(self) -> dict:
        """The ``[tracking]`` table (JSON-safe)."""
        return json_safe({f.name: getattr(self, f.name) for f in fields(self)})
