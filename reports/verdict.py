"""The study's verdict: a ranking of every evaluated scheme and sentences generated from it.

Nothing here is fixed text about a particular tube or drift. Each sentence is
produced by a rule from the numbers of the run (the per-scheme figures, the
paired comparisons and the sensitivity indices), and a sentence that names a
cause cites the figure that shows it. The same verdict is written to
``verdict.json`` and shown on the page, so scripts and readers see one answer.

Ranking criterion (default ``p95_rms_error``): the 95th percentile of the
absolute rms tracking error over *all* drifted tubes, an unstable loop counting
as an infinite error, so a scheme that destabilises more than 5 % of the tubes
ranks below every scheme that does not. Ties (values within
:data:`TIE_REL` relative or :data:`TIE_ABS` absolute) are broken by
P(unstable), then by the certified stability margin (larger first).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Any

from .sections.fmt import bounds, pct

__all__ = ["SchemeFigures", "Verdict", "CRITERIA", "TIE_ABS", "TIE_REL", "box_verdict", "decide", "same"]

#: Criteria a ranking can use (all "smaller is better").
CRITERIA = ("p95_rms_error", "median_rms_error", "p95_shape_error", "median_shape_error")
#: Two errors closer than this (fraction of the scan amplitude) are a tie ...
TIE_ABS = 1e-4
#: ... or closer than this relative difference.
TIE_REL = 0.01
#: A parameter whose total Sobol index reaches this share is named as a driver.
DRIVER_SHARE = 0.5

_PARAM_NAMES = {
    "resonance_factor": "resonance drift", "gain_factor": "gain drift", "damping_factor": "damping drift",
    "piston_pole": "the piston pole", "feedthrough_factor": "feedthrough drift",
}


def same(a: float, b: float) -> bool:
    """True when two errors tie: within :data:`TIE_ABS` or :data:`TIE_REL` of each other."""
    if math.isinf(a) or math.isinf(b):
        return a == b
    return abs(a - b) <= max(TIE_ABS, TIE_REL * max(abs(a), abs(b)))


def box_verdict(lower: float | None, upper: float | None) -> str:
    """What bounds on the robust stability margin k* prove about the drift box itself (k* = 1).

    ``lower`` is certified (every tube of the box scaled by it is stable);
    ``upper`` is the scaling of a tube verified unstable by its poles (None: none found).
    """
    if lower is not None and lower >= 1:
        return "k* >= 1: proven stable for every tube of the box"
    if upper is not None and upper < 1:
        return "k* < 1: a tube of the box has an unstable loop (the destabilising tube)"
    return "not proven stable over the whole box, nor shown unstable in it"


@dataclass(frozen=True)
class SchemeFigures:
    """What the verdict knows of one scheme (errors as fractions of the scan amplitude).

    Attributes
    ----------
    scheme : str
        The sweep's method name, with the design where a method runs for several
        designs (``"feedback_shaping:robust"``).
    label : str
        Human-readable name for sentences.
    n : int
        Drifted tubes evaluated (the same tubes for every scheme).
    p95_rms_error, median_rms_error : float
        Absolute rms error over all tubes, unstable = inf.
    p95_shape_error, median_shape_error : float or None
        rms shape error (after the static gain recalibration), unstable = inf;
        None where the sweep did not compute it (no rule then uses it).
    median_abs_gain_error : float or None
        Median of ``|g* - 1|`` over all tubes, unstable = inf (None: not computed).
    p_unstable : float
        Share of tubes with an unstable loop (0 for open-loop schemes).
    p_unstable_ci : tuple of float
        Its 95 % interval.
    has_loop : bool
        Whether the scheme closes a feedback loop (can go unstable).
    stability_margin : float or None
        Certified robust stability margin (lower bound of k*), where computed.
    extras : dict
        Further figures shown side by side (damping, margins, effort, ...).
    """

    scheme: str
    label: str
    n: int
    p95_rms_error: float
    median_rms_error: float
    p95_shape_error: float | None
    median_shape_error: float | None
    median_abs_gain_error: float | None
    p_unstable: float
    p_unstable_ci: tuple
    has_loop: bool
    stability_margin: float | None = None
    extras: dict = field(default_factory=dict)

    def __post_init__(self):
        if not self.scheme or not isinstance(self.scheme, str):
            raise ValueError(f"scheme must be a non-empty string, got {self.scheme!r}")
        if int(self.n) < 1:
            raise ValueError(f"n must be >= 1 (tubes evaluated), got {self.n!r}")
        for f in ("p95_rms_error", "median_rms_error", "p95_shape_error", "median_shape_error",
                  "median_abs_gain_error"):
            if getattr(self, f) is None and f not in ("p95_rms_error", "median_rms_error"):
                continue
            v = float(getattr(self, f))
            if math.isnan(v) or v < 0:
                raise ValueError(f"{f} must be >= 0 (inf for an unstable share), got {v!r}")
        if not 0.0 <= float(self.p_unstable) <= 1.0:
            raise ValueError(f"p_unstable must lie in [0, 1], got {self.p_unstable!r}")

    def to_dict(self) -> dict:
        """JSON-safe dict (inf as the string ``"inf"``)."""
        out: dict[str, Any] = {}
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, float) and math.isinf(v):
                v = "inf"
            elif isinstance(v, tuple):
                v = list(v)
            out[f.name] = v
        return out


@dataclass(frozen=True)
class Verdict:
    """A ranking (best first) and the sentences generated from it."""

    criterion: str
    ranking: tuple
    sentences: tuple

    def to_dict(self) -> dict:
        """The ``verdict.json`` document: each ranking row holds the scheme's figures and its extras."""
        rows = []
        for rank, s in enumerate(self.ranking, start=1):
            d = s.to_dict()
            extras = d.pop("extras")
            d = {"scheme": d.pop("scheme"), "rank": rank, **d}
            d.update({k: v for k, v in extras.items() if k not in d})
            rows.append(d)
        return {"criterion": self.criterion, "ranking": rows, "sentences": list(self.sentences)}


def _key(s: SchemeFigures, criterion: str) -> tuple:
    margin = s.stability_margin if s.stability_margin is not None else (math.inf if not s.has_loop else -math.inf)
    return (getattr(s, criterion), s.p_unstable, -margin)


def _rank(schemes: list[SchemeFigures], criterion: str) -> list[SchemeFigures]:
    """Sort by the criterion; within a tie group (:func:`same` to its first member) by the tie-breakers."""
    order = sorted(schemes, key=lambda s: _key(s, criterion))
    out: list[SchemeFigures] = []
    group: list[SchemeFigures] = []
    for s in order:
        if group and not same(getattr(group[0], criterion), getattr(s, criterion)):
            out += sorted(group, key=lambda g: _key(g, criterion)[1:] + (getattr(g, criterion),))
            group = []
        group.append(s)
    out += sorted(group, key=lambda g: _key(g, criterion)[1:] + (getattr(g, criterion),))
    return out


def _drivers(sobol: dict | None, varying: set) -> list[tuple[str, float]]:
    """Parameters whose total index reaches :data:`DRIVER_SHARE`, largest first (varying ones only)."""
    if not sobol:
        return []
    items = [(p, float(v["total"])) for p, v in sobol.items()
             if p in varying and v.get("total") is not None and math.isfinite(float(v["total"]))]
    items.sort(key=lambda t: -t[1])
    return [(p, t) for p, t in items if t >= DRIVER_SHARE]


def decide(schemes: list[SchemeFigures], *, criterion: str = "p95_rms_error",
           varying: set | frozenset = frozenset(), sensitivity: dict | None = None,
           paired: dict | None = None, tube_note: str | None = None) -> Verdict:
    """Rank the schemes and generate the verdict's sentences.

    Parameters
    ----------
    schemes : list of SchemeFigures
        Every evaluated scheme, all on the same drifted tubes.
    criterion : str
        One of :data:`CRITERIA`.
    varying : set of str
        The uncertain parameters the run actually varies; no sentence names another.
    sensitivity : dict, optional
        ``{scheme: {figure: {parameter: {"first": .., "total": ..}}}}`` (Sobol indices),
        figures ``"rms_error"`` and ``"rms_shape_error"``.
    paired : dict, optional
        ``{(a, b): frac_a_better}`` over all tubes (unstable = worse), or
        ``{(a, b): {"frac", "n", "ci"}}`` with the tube count and the Wilson interval.
    tube_note : str, optional
        A sentence about the study's own nominal tube (e.g. the paper's sign erratum),
        given only when it applies to this tube.
    """
    if criterion not in CRITERIA:
        raise ValueError(f"criterion must be one of {', '.join(CRITERIA)}, got {criterion!r}")
    if not schemes:
        raise ValueError("no scheme to rank: the run evaluated no method")
    names = [s.scheme for s in schemes]
    if len(set(names)) != len(names):
        raise ValueError(f"scheme names must be unique, got {names}")
    if any(getattr(s, criterion) is None for s in schemes):
        raise ValueError(f"criterion {criterion} needs that figure for every scheme; the sweep did not compute "
                         "it for " + ", ".join(s.scheme for s in schemes if getattr(s, criterion) is None))
    ranking = _rank(list(schemes), criterion)
    best = ranking[0]
    crit_text = {"p95_rms_error": "p95 absolute rms error", "median_rms_error": "median absolute rms error",
                 "p95_shape_error": "p95 shape error", "median_shape_error": "median shape error"}[criterion]
    out: list[str] = []
    if tube_note:
        out.append(tube_note)
    tied = [s for s in ranking[1:] if same(getattr(s, criterion), getattr(best, criterion))
            and s.p_unstable == best.p_unstable]
    head = f"Recommended: {best.label}, with the lowest {crit_text} over the {best.n} drifted tubes"
    if tied:
        head += " (tied with " + ", ".join(s.label for s in tied) + ")"
    out.append(head + f": {pct(getattr(best, criterion))}, median {pct(best.median_rms_error)}"
               + (f", shape error p95 {pct(best.p95_shape_error)}" if best.p95_shape_error is not None else "")
               + (f", unstable in {pct(best.p_unstable)} of the tubes" if best.has_loop else ", no loop to destabilise")
               + ".")
    if len(ranking) > 1:
        nxt = next((s for s in ranking[1:] if s not in tied), None)
        if nxt is not None:
            out.append(f"Next: {nxt.label} at {pct(getattr(nxt, criterion))} ({crit_text}).")
    out += _shape_sentence(ranking, criterion)
    out += _loop_sentences(ranking)
    out += _gain_sentences(ranking, varying)
    out += _cause_sentences(ranking, sensitivity, varying)
    if paired:
        out += _paired_sentences(paired, {s.scheme: s.label for s in schemes})
    return Verdict(criterion, tuple(ranking), tuple(x[:1].upper() + x[1:] for x in out))


def _shape_sentence(ranking: list[SchemeFigures], criterion: str) -> list[str]:
    """Who is best on p95 shape error, and who ties with it, when that differs from the ranking's story."""
    if criterion in ("p95_shape_error", "median_shape_error"):
        return []
    have = [s for s in ranking if s.p95_shape_error is not None]
    if len(have) < 2:
        return []
    top = min(have, key=lambda s: (s.p95_shape_error, s.p_unstable))
    tied = [s for s in have if s is not top and same(s.p95_shape_error, top.p95_shape_error)]
    if not tied and top is ranking[0]:
        return []
    who = top.label + ("" if not tied else " and " + ", ".join(s.label for s in tied) + " tie")
    return [f"On shape error alone (the error left after recalibrating the scan gain), {who}"
            + (" at" if tied else " is lowest at") + f" p95 {pct(top.p95_shape_error)}."]


def _span(values: list[float], fmt) -> str:
    lo, hi = min(values), max(values)
    return fmt(lo) if fmt(lo) == fmt(hi) else f"{fmt(lo)}–{fmt(hi)}"


def _split(s: SchemeFigures) -> tuple[str, str | None]:
    """(method label, loop design) of a scheme: ``"feedback + shaping · paper"`` -> ``("feedback + shaping", "paper")``.

    A scheme without a design in its extras, or whose label does not end in
    ``" · <design>"``, is its label alone.
    """
    design = s.extras.get("design")
    tail = f" · {design}"
    if design and s.label.endswith(tail) and len(s.label) > len(tail):
        return s.label[:-len(tail)], str(design)
    return s.label, None


def _and(words: list[str]) -> str:
    """``a``, ``a and b``, ``a, b and c``."""
    return words[0] if len(words) == 1 else ", ".join(words[:-1]) + " and " + words[-1]


def _listed(schemes: list[SchemeFigures], pool: list[SchemeFigures] | None = None) -> str:
    """The schemes as one list, each method once with the loop designs it runs on, in order of first appearance.

    ``"feedback + shaping · paper, robust and nominal; pure input shaping"``:
    items are separated by ``"; "`` because labels hold commas
    ("feedback, raw triangle"). With ``pool`` (the schemes the list is a part
    of), the schemes of designs that every scheme of ``pool`` closing them is
    among (two at least) are one item: "every scheme of the robust and nominal loops".
    """
    split = [_split(s) for s in schemes]
    whole: list[str] = []
    if pool is not None:
        have = {s.scheme for s in schemes}
        for d in dict.fromkeys(d for _, d in split if d is not None):
            of_d = [p.scheme for p in pool if _split(p)[1] == d]
            if len(of_d) >= 2 and have.issuperset(of_d):
                whole.append(d)
    items: dict[tuple, list[str]] = {}
    for method, design in split:
        if design in whole:
            items.setdefault((None, False), [])  # where the first of them stands
            continue
        items.setdefault((method, design is not None), [])
        if design is not None and design not in items[(method, True)]:
            items[(method, True)].append(design)
    every = f"every scheme of the {_and(whole)} loop{'s' if len(whole) > 1 else ''}" if whole else ""
    return "; ".join(every if m is None else m + (f" · {_and(d)}" if d else "") for (m, _), d in items.items())


def _who(members: list[SchemeFigures], pool: list[SchemeFigures], everyone: str = "every scheme") -> str:
    """``members`` (a part of ``pool``) named for a sentence, as briefly as the run allows.

    ``everyone`` when they are the whole pool; else the shorter of their list
    (:func:`_listed`) and ``"<everyone> but <the others' list>"``.
    """
    keys = {s.scheme for s in members}
    others = [s for s in pool if s.scheme not in keys]
    if not others:
        return everyone
    listed = _listed(members, pool)
    but = f"{everyone} but {_listed(others, pool)}"
    return but if len(but) < len(listed) else listed


def _loop_sentences(ranking: list[SchemeFigures]) -> list[str]:
    """One stability sentence per loop design (every scheme closing it shares it), in ranking order.

    Loops whose sentences would read the same (the same schemes close them and
    the same figures follow) share one sentence: "The robust and nominal loops
    (each shared by ...) are certified stable ...".
    """
    groups: dict[str, list[SchemeFigures]] = {}
    for s in ranking:  # schemes closing the same loop (one design) share its stability: one sentence per loop
        if s.has_loop:
            groups.setdefault(str(s.extras.get("design") or s.scheme), []).append(s)
    said: dict[tuple, list[tuple]] = {}  # (several, methods, verb, figures) -> (design, first scheme, methods)
    for design, group in groups.items():
        s = group[0]
        # the two-loop scheme is certified (and sampled) with its damping and tracking loops closed at once
        closed = " with both loops closed" if s.scheme.split(":")[0] == "tracking_loop" else ""
        shrunk = (f"certified stable{closed} only for the box scaled by {s.stability_margin:.3g}"
                  if s.stability_margin is not None else None)
        if s.p_unstable > 0:
            verb = ("destabilises", "destabilise")
            rest = f"{pct(s.p_unstable)} of the drifted tubes {bounds(*s.p_unstable_ci)}"
            rest += f"; {{it}} is {shrunk}" if shrunk else ""
        elif s.stability_margin is not None and s.stability_margin >= 1:
            verb = ("is", "are")
            rest = (f"certified stable{closed} over the whole drift box (robust stability margin "
                    f"k* ≥ {s.stability_margin:.3g}, a certified lower bound), not only on the sampled tubes")
        else:  # stable on every sample, but the samples are all the evidence there is for the whole box
            verb = ("is", "are")
            rest = f"stable on all {s.n} sampled tubes (P(unstable) in {bounds(*s.p_unstable_ci)}, Wilson 95 %), "
            rest += (f"but {{it}} is {shrunk}" if shrunk else
                     "but no certificate covers {it}: {its} stability over the whole drift box rests on the samples")
        # the schemes' methods, without the design they share: two loops closed by the same methods, in
        # whatever order they rank, may share a sentence (it lists them in the first loop's order)
        members = tuple(_split(g)[0] for g in group)
        said.setdefault((len(group) > 1, frozenset(members), verb, rest), []).append((design, s, members))
    out = []
    for (several, _, verb, rest), loops in said.items():
        designs = [d for d, _, _ in loops]
        one = len(designs) == 1
        if not several:  # one scheme per loop: "feedback + shaping · robust and nominal"
            who = _listed([s for _, s, _ in loops])
        else:
            names = "; ".join(loops[0][2])
            who = (f"The {designs[0]} loop (shared by {names})" if one
                   else f"The {_and(designs)} loops (each shared by {names})")
        # two placeholders replaced (not str.format: no other brace of the text is read)
        text = rest.replace("{its}", "its" if one else "each one's").replace("{it}", "it" if one else "each")
        out.append(f"{who} {verb[0] if one else verb[1]} {text}.")
    return out


def _paired_sentences(paired: dict, labels: dict[str, str]) -> list[str]:
    """Per reference scheme, the share of tubes on which each scheme tracks better.

    The two best are named (all of them when there are three at most), the rest given as a
    range; every share, with its interval, is in the paired scatter figure's caption. A share
    given as ``{"frac", "n", "ci"}`` is named with its Wilson interval and the tube count, so
    that "in 100 %" of three tubes does not read as a certainty.
    """
    def share(v) -> tuple[float, Any, Any]:
        return (float(v["frac"]), v.get("n"), v.get("ci")) if isinstance(v, dict) else (float(v), None, None)

    by_ref: dict[str, list[tuple[str, float, Any, Any]]] = {}
    for (a, b), v in sorted(paired.items(), key=lambda kv: (kv[0][1], -share(kv[1])[0], kv[0][0])):
        by_ref.setdefault(b, []).append((labels.get(a, a), *share(v)))
    out = []
    for b, parts in by_ref.items():
        named, rest = (parts, []) if len(parts) <= 3 else (parts[:2], parts[2:])
        text = "; ".join(f"{label} in {pct(frac)}" + (f" {bounds(*ci)}" if ci else "") for label, frac, _, ci in named)
        if rest:
            text += f"; the {len(rest)} other schemes in {_span([p[1] for p in rest], pct)}"
        counts = {p[2] for p in parts}
        of = f"of the {counts.pop()} tubes" if len(counts) == 1 and None not in counts else "of them"
        out.append(f"Paired over the same tubes, tracking better than {labels.get(b, b)}: {text} {of} "
                   "(an unstable loop counts as worse; every share in the paired scatter figure).")
    return out


def _gain_sentences(ranking: list[SchemeFigures], varying) -> list[str]:
    """Schemes whose absolute error is mostly static gain (median |g* - 1| > 2x the shape error): one
    sentence for the best such scheme, one for the others together."""
    if "gain_factor" not in varying:
        return []
    hit = [s for s in ranking if s.median_abs_gain_error is not None and s.median_shape_error is not None
           and math.isfinite(s.median_rms_error) and s.median_rms_error > 0
           and s.median_abs_gain_error > 2 * s.median_shape_error]
    if not hit:
        return []
    first, rest = hit[0], hit[1:]
    out = [f"{first.label}'s absolute error is mostly static gain: median |g* − 1| "
           f"{pct(first.median_abs_gain_error)} against a shape error of {pct(first.median_shape_error)}; "
           "a recalibration of the scan gain would remove it."]
    if rest:
        pool = [s for s in ranking if s is not first and s.median_abs_gain_error is not None
                and s.median_shape_error is not None]
        out.append(f"So is that of {len(rest)} more scheme{'s' if len(rest) > 1 else ''} ("
                   + _who(rest, pool, "all the others") + "): median |g* − 1| "
                   + _span([s.median_abs_gain_error for s in rest], pct) + " against shape errors of "
                   + _span([s.median_shape_error for s in rest], pct) + ".")
    return out


def _cause_sentences(ranking: list[SchemeFigures], sensitivity: dict | None, varying) -> list[str]:
    """The main driver of each scheme's absolute and shape error (total Sobol index), grouped by driver."""
    groups: dict[tuple[str, str], list[tuple[SchemeFigures, float]]] = {}
    for s in ranking:
        sens = (sensitivity or {}).get(s.scheme) or {}
        for figure in ("rms_error", "rms_shape_error"):
            drv = _drivers(sens.get(figure), set(varying))
            if drv:
                groups.setdefault((figure, drv[0][0]), []).append((s, drv[0][1]))
    out = []
    pool = {f: [s for s in ranking if ((sensitivity or {}).get(s.scheme) or {}).get(f)] for f in
            ("rms_error", "rms_shape_error")}
    for (figure, p), members in groups.items():
        what = {"rms_error": "absolute error", "rms_shape_error": "shape error"}[figure]
        ts = [t for _, t in members]
        name = _PARAM_NAMES.get(p, p)
        if len(members) == 1:
            s, t = members[0]
            out.append(f"{name} explains {100 * min(t, 1.0):.0f} % of the variance of {s.label}'s {what} "
                       f"(total Sobol index {t:.2f}, Sobol figure).")
            continue
        who = _who([s for s, _ in members], pool[figure])
        out.append(f"{name} explains {_span([100 * min(t, 1.0) for t in ts], lambda v: f'{v:.0f} %')} of the "
                   f"variance of the {what} of {who} (total Sobol index {_span(ts, lambda v: f'{v:.2f}')}, "
                   "Sobol figure).")
    return out
