"""What the report reads: a verified run directory, its schemes, their colours and sample columns.

A *scheme* is one way of scanning that the sweeps evaluated: a sweep method
(``shaping``, ``feedback_shaping``, ...) and, for a method that closes a
loop, the design whose loop it closes. Its name is the method's name, with
``:design`` where the method runs for several designs
(``feedback_shaping:robust``), the names ``verdict.json`` uses.

Every optional document (identification, certificates, Pareto front) or key
that a run lacks simply leaves its figure or row out.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np

from pmbc import model
from pmbc import robustness as rb
from pmbc.robustness.store import RunStore

from .. import figures
from ..documents import designs_from, nominal_tube, verify_study
from ..store import read_json

__all__ = ["CertificateFile", "Run", "Scheme", "method_label"]

#: Canonical order of the methods; others follow in the order the sweeps list them.
_ORDER = ("shaping", "robust_shaping", "tracking_loop", "feedback_shaping", "feedback_shaping_calibrated",
          "feedback_robust_shaping", "feedback_raw", "open_loop_raw")
_LABELS = {
    "shaping": "pure input shaping (eq. 5)",
    "robust_shaping": "robust input shaping",
    "tracking_loop": "tracking loop",
    "feedback_shaping": "feedback + shaping",
    "feedback_shaping_calibrated": "feedback + shaping (calibrated inverse)",
    "feedback_robust_shaping": "feedback + robust shaping",
    "feedback_raw": "feedback, raw triangle",
    "open_loop_raw": "open loop, raw triangle",
}


def method_label(method: str) -> str:
    """A method's name for readers (the sweep's own label where it has one)."""
    spec = getattr(rb, "METHOD_BY_NAME", {}).get(method) or getattr(
        getattr(rb, "config", None), "METHOD_BY_NAME", {}).get(method)
    return _LABELS.get(method) or (getattr(spec, "label", "") or method.replace("_", " "))


@dataclass(frozen=True)
class CertificateFile:
    """One certificate document of the run directory: where it lies, the design it names, its contents."""

    source: str
    name: str
    doc: dict


def _lower(cert: CertificateFile) -> float:
    """The certified lower bound k* as a float (-inf when it is missing or not a number)."""
    try:
        v = float(cert.doc["stability_margin"].get("lower"))
    except (TypeError, ValueError):
        return float("-inf")
    return v if v == v else float("-inf")


@dataclass(frozen=True)
class Scheme:
    """One evaluated scheme: ``key`` (verdict.json name), method, design sweep, label, loop or not."""

    key: str
    method: str
    design: str
    label: str
    has_loop: bool


def _close(a, b) -> bool:
    try:
        return bool(np.isclose(float(a), float(b), rtol=1e-9, atol=0.0))
    except (TypeError, ValueError):
        return False


def _same_knobs(cert: dict, tuned: dict | None, sign: int) -> bool:
    """A certificate's design carries the knobs and the loop sign of the study's design (relative 1e-9).

    ``sign`` is the study's feedback sign, the loop sign of a design whose
    entry carries none (a tracking design's entry carries its own).
    """
    if not isinstance(tuned, dict) or tuned.get("g") is None:
        return False
    if not all(_close(cert.get(k), tuned.get(k)) for k in ("g", "r_c_over_r", "alpha")):
        return False
    if not _close(cert.get("sign"), tuned.get("sign", sign)):
        return False
    if "c_t" in cert and "c_t" in tuned and not _close(cert["c_t"], tuned["c_t"]):
        return False
    co, to = cert.get("outer"), tuned.get("outer")
    if co is None or to is None:
        return co is None and to is None
    cp, tp = co.get("params") or {}, to.get("params") or {}
    return co.get("family") == to.get("family") and set(cp) == set(tp) and all(_close(cp[k], tp[k]) for k in cp)


def _same_box(cert: dict, study: dict | None) -> bool:
    """The certificate's box and nominal point are the study's (relative 1e-9; an absent piston pole is None)."""
    if study is None:
        return False
    box, nominal = cert.get("box"), cert.get("nominal")
    if not isinstance(box, dict) or not isinstance(nominal, dict) or set(box) != set(study["box"]):
        return False
    if not all(isinstance(box[k], list) and len(box[k]) == 2 and all(map(_close, box[k], study["box"][k]))
               for k in box):
        return False
    if set(nominal) != set(study["nominal"]):
        return False
    return all((nominal[k] is None and study["nominal"][k] is None) or _close(nominal[k], study["nominal"][k])
               for k in nominal)


def _same_plant(cert: dict | None, study: dict) -> bool:
    """The certificate's tube is the study's nominal tube: eq. (4) fit, piston pole, displacement gain."""
    if not isinstance(cert, dict) or not isinstance(cert.get("empirical"), dict):
        return False
    e, f = cert["empirical"], study["empirical"]
    if not all(_close(e.get(k), f.get(k)) for k in ("K", "a1", "a2", "d")):
        return False
    p, q = cert.get("piston_pole"), study.get("piston_pole")
    if (p is None) != (q is None) or (p is not None and not _close(p, q)):
        return False
    return _close(cert.get("displacement_gain"), study.get("displacement_gain"))


def _optional_json(path: Path):
    try:
        return read_json(path) if path.is_file() else None
    except (OSError, ValueError):
        return None


class Run:
    """A verified study run directory, read once (documents, not the study's functions)."""

    def __init__(self, run_dir: Path):
        self.dir = Path(run_dir)
        self.manifest = verify_study(self.dir)  # every file checked against its hash, every sweep chunk too
        self.plant = read_json(self.dir / "plant.json")
        self.identification = _optional_json(self.dir / "identification.json")
        self.reproduction = read_json(self.dir / "reproduction.json")
        self.tuning = read_json(self.dir / "tuning.json")
        self.config_text = (self.dir / "config.toml").read_text(encoding="utf-8")
        self.cfg = self.manifest["config"]
        self.sign = int(self.cfg["designs"]["feedback_sign"])
        self.scan = model.Scan(**self.cfg["scan"])
        self.tube = nominal_tube(self.plant)
        self.designs = designs_from(self.tuning)
        self.summaries: dict[str, dict] = {}
        self.stores: dict[str, RunStore] = {}
        # the PMBC designs' sweeps, then the two-loop design's ("tracking": no model.Design of its own)
        for name in (*self.designs, *(["tracking"] if "tracking" not in self.designs else [])):
            d = self.dir / "sweeps" / name
            if (d / "summary.json").exists():
                self.summaries[name] = read_json(d / "summary.json")
                self.stores[name] = RunStore.read(d)
        self.first = next(iter(self.summaries), None)
        self.pareto = _optional_json(self.dir / "pareto.json")
        self.certificates = self._certificates()
        self._cols: dict[tuple, dict] = {}

    def _certificates(self) -> list[CertificateFile]:
        """Every certificate document (``pmbc certify``) in the run directory, each with its file.

        ``certificate.json``, then ``certificates/*.json`` in name order. Two
        files may name the same design (one made on another tube, say): both
        are kept, and :meth:`certificate_of` picks the one that certifies the
        study's loop.
        """
        cdir = self.dir / "certificates"
        paths = [self.dir / "certificate.json", *(sorted(cdir.glob("*.json")) if cdir.is_dir() else [])]
        out = []
        for path in paths:
            d = _optional_json(path)
            if not (isinstance(d, dict) and isinstance(d.get("stability_margin"), dict)):
                continue
            name = d.get("design", {}).get("name") if isinstance(d.get("design"), dict) else d.get("design")
            if isinstance(name, str) and name.strip():
                out.append(CertificateFile(path.relative_to(self.dir).as_posix(), name, d))
        return out

    def certificate_of(self, design: str) -> dict | None:
        """The certificate of study design ``design`` that certifies its very loop over the study's box.

        Certificates are matched by name, then used only if they certify the
        study's loop (:meth:`certificate_mismatch` is None): a certificate of
        other knobs, another sign, another tube or another box says nothing
        about it. Of several that do, the one with the highest certified lower
        bound: each is a proof for the same loop, so the highest holds.
        """
        used = self._used_certificate(design)
        return None if used is None else used.doc

    def _used_certificate(self, design: str) -> CertificateFile | None:
        fits = [c for c in self.certificates if c.name == design and self.certificate_mismatch(c) is None]
        return max(fits, key=_lower) if fits else None  # max keeps the first of equal bounds (file order)

    def certificate_use(self, cert: CertificateFile) -> str | None:
        """Why ``cert`` does not give its design's k* in the ranking, or None when it does."""
        why = self.certificate_mismatch(cert)
        if why is not None:
            return why
        used = self._used_certificate(cert.name)
        return None if used is cert else f"{used.source} certifies this loop with a k* at least as high"

    def certificate_mismatch(self, cert: CertificateFile) -> str | None:
        """Why certificate ``cert`` is not of this study's loop, or None when it is.

        Its design must be a design of the study; its knobs (``g``,
        ``r_c_over_r``, ``alpha``, ``c_t``, the loop sign and a tracking
        design's outer controller) those of ``tuning.json`` and the study's;
        its ``plant`` the study's nominal tube (``plant.json``: the fit, the
        piston pole, the displacement gain; a certificate that records no tube
        is not used); its box and nominal point the study's drift box. All to
        relative 1e-9.
        """
        doc = cert.doc
        tuned = (self.tuning.get("designs") or {}).get(cert.name)
        if tuned is None:
            return "not a design of this study"
        if not isinstance(doc.get("design"), dict) or not _same_knobs(doc["design"], tuned, self.sign):
            return "other knobs than the study's"
        if not _same_plant(doc.get("plant"), self.plant):
            return "another tube than the study's" if isinstance(doc.get("plant"), dict) else \
                "it does not record its tube"
        if not _same_box(doc, self._certification_box):
            return "another box than the study's"
        return None

    @cached_property
    def _certification_box(self) -> dict | None:
        from pmbc.robustness.certify import CertificationBox, CertificationError

        try:
            box = CertificationBox.from_uncertainty(rb.Uncertainty.from_dict(self.cfg.get("uncertainty")), self.tube)
        except (CertificationError, ValueError):
            return None
        return {"box": box.scaled(1.0), "nominal": box.nominal()}

    # ------------------------------------------------------------------ facts
    @property
    def is_paper_tube(self) -> bool:
        """The study's nominal tube is the paper's (Table 1, no piston pole): paper-specific text applies."""
        e = self.plant["empirical"]
        p = model.PAPER_EMPIRICAL
        return (all(np.isclose(float(e[k]), float(getattr(p, k)), rtol=1e-9, atol=0.0) for k in ("K", "a1", "a2", "d"))
                and self.plant.get("piston_pole") is None)

    @property
    def varying(self) -> frozenset:
        """The uncertain parameters the run varies (distribution not ``fixed``)."""
        u = self.cfg.get("uncertainty") or {}
        return frozenset(k for k, v in u.items() if isinstance(v, dict) and v.get("distribution") != "fixed")

    def K(self, design: model.Design) -> model.Rational:
        """The controller of ``design`` on the nominal tube (eq. 10)."""
        return model.controller(design, self.tube.params)

    def loop(self, name: str, tube: model.Tube | None = None) -> model.ClosedLoop:
        """The closed loop of design ``name`` on ``tube`` (default the nominal tube)."""
        return model.ClosedLoop(tube or self.tube, self.K(self.designs[name]), sign=self.sign)

    # ---------------------------------------------------------------- schemes
    @cached_property
    def schemes(self) -> list[Scheme]:
        """Every evaluated scheme in canonical order: method by method (raw triangles last), then design order."""
        where: dict[str, list[str]] = {}
        for name, s in self.summaries.items():
            for m in s.get("methods", []):
                where.setdefault(m, []).append(name)
        rank = {m: i for i, m in enumerate(_ORDER)}
        methods = sorted(where, key=lambda m: (m.endswith("_raw"), rank.get(m, len(_ORDER)), list(where).index(m)))
        loops = set(getattr(rb, "FEEDBACK_METHODS", ())) | {m for m in methods if m.startswith(("feedback", "tracking"))}
        out = []
        for m in methods:  # method by method (raw triangles last), each loop method design by design
            if m not in loops:
                out.append(Scheme(m, m, where[m][0], method_label(m), False))
                continue
            for name in where[m]:
                key = f"{m}:{name}" if len(where[m]) > 1 else m
                out.append(Scheme(key, m, name, f"{method_label(m)} · {name}", True))
        return out

    def scheme(self, key: str) -> Scheme | None:
        """The scheme named ``key``, if evaluated."""
        return next((s for s in self.schemes if s.key == key), None)

    @cached_property
    def colours(self) -> dict[str, str]:
        """One colour per scheme, and each design drawn in the colour of its main loop scheme."""
        keys = [s.key for s in self.schemes]
        loops = [s for s in self.schemes if s.has_loop]
        for name in self.designs:  # designs without a sweep still need their own colour
            if not any(s.design == name for s in loops):
                keys.append(f"design:{name}")
        return figures.palette(keys)

    def design_colour(self, name: str) -> str:
        """The colour of design ``name``: its first loop scheme's (feedback + shaping)."""
        s = next((s for s in self.schemes if s.has_loop and s.design == name), None)
        return self.colours[s.key if s else f"design:{name}"]

    def styles(self, keys: list[str]) -> dict:
        """Figure styles ``{label: {color, gid}}`` for schemes given by key."""
        out = {}
        for k in keys:
            s = self.scheme(k)
            if s is not None:
                out[s.label] = {"color": self.colours[k], "gid": figures.scheme_gid(k)}
        return out

    def design_styles(self) -> dict:
        """Figure styles keyed by design name (Bode plots, poles, Nyquist)."""
        return {n: {"color": self.design_colour(n), "gid": figures.scheme_gid(n, "design")} for n in self.designs}

    # ---------------------------------------------------------------- columns
    def columns(self, design: str, method: str, cols: tuple[str, ...]) -> dict[str, np.ndarray] | None:
        """Columns of one method's rows in one sweep, ordered by sample (None if a column is absent)."""
        store = self.stores.get(design)
        if store is None:
            return None
        key = (design,)
        if key not in self._cols:
            c = store.read_columns(("sample", "method", "status"))
            self._cols[key] = {"sample": np.asarray(c["sample"]), "method": np.asarray(c["method"]).astype(str),
                               "status": np.asarray(c["status"]).astype(str)}
        base = self._cols[key]
        need = [c for c in cols if (design, c) not in self._cols]
        if need:
            try:
                got = store.read_columns(tuple(need))
            except (KeyError, ValueError):
                return None
            for c in need:
                self._cols[(design, c)] = np.asarray(got[c])
        rows = base["method"] == method
        order = np.argsort(base["sample"][rows], kind="stable")
        out = {c: self._cols[(design, c)][rows][order] for c in cols}
        out["status"] = base["status"][rows][order]
        out["sample"] = base["sample"][rows][order]
        return out

    def errors(self, scheme: Scheme, column: str = "rms_error") -> np.ndarray | None:
        """One error column over every tube, an unstable loop as +inf, a failed sample NaN (None if absent)."""
        c = self.columns(scheme.design, scheme.method, (column,))
        if c is None:
            return None
        v = np.asarray(c[column], float).copy()
        v[c["status"] == "unstable"] = np.inf
        v[(c["status"] != "ok") & (c["status"] != "unstable")] = np.nan
        return v

    def status_counts(self, scheme: Scheme) -> tuple[int, int]:
        """(unstable, evaluated) tubes of a scheme (failed samples are not evaluated)."""
        c = self.columns(scheme.design, scheme.method, ())
        st = c["status"] if c is not None else np.array([], str)
        return int(np.sum(st == "unstable")), int(np.sum((st == "ok") | (st == "unstable")))

