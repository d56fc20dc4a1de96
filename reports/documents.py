"""Reading a study's run directory: the checks and the documents both the study and the report use.

The study (:mod:`pmbc.reports.study`) writes the run directory; the report
(:mod:`pmbc.reports.report`) only reads it. Both need the same answers to
"is this stage complete and unchanged?" and "which tube and which designs
do these documents describe?", so those live here, below both of them (the
report never imports the study).
"""

from __future__ import annotations

from pathlib import Path

from pmbc import model
from pmbc.robustness.store import RunStore, file_sha256

from .store import read_json

__all__ = ["StudyError", "STAGES", "MANIFEST", "stage_problem", "verify_study", "nominal_tube", "designs_from"]

#: The study's stages in order; the report stage is recorded last.
STAGES = ("plant", "tune", "reproduce", "shape", "sweep", "report")
#: The study's manifest in the run directory.
MANIFEST = "study.json"


class StudyError(ValueError):
    """A study cannot run as asked (e.g. an existing run of another config), or its run directory is damaged."""


def stage_problem(run_dir: Path, manifest: dict, stage: str) -> str | None:
    """Why ``stage`` does not count as done in ``run_dir`` (None if it does).

    Parameters
    ----------
    run_dir : Path
        The run directory.
    manifest : dict
        Its ``study.json``.
    stage : str
        One of :data:`STAGES`.
    """
    rec = manifest.get("stages", {}).get(stage)
    if not isinstance(rec, dict) or rec.get("status") != "done":
        return f"stage {stage} has not finished"
    files = rec.get("files")
    if not isinstance(files, dict):
        return f"stage {stage} records no file hashes"
    for name, digest in files.items():
        path = run_dir / name
        if not path.is_file():
            return f"{name} is missing"
        if file_sha256(path) != digest:
            return f"{name} was changed or damaged"
    if stage == "sweep":
        for name, d in (rec.get("designs") or {}).items():
            try:
                store = RunStore.read(run_dir / "sweeps" / name)
                if store.config_hash != d.get("config_hash"):
                    return f"the sweep of {name} belongs to another configuration"
                store.check_complete()
            except (OSError, ValueError) as exc:
                return f"the sweep of {name}: {exc}"
    return None


def verify_study(run_dir: str | Path) -> dict:
    """Check that every stage's files in ``run_dir`` are complete and unchanged; return study.json.

    Parameters
    ----------
    run_dir : str or Path
        A study run directory.

    Returns
    -------
    dict
        The manifest (``study.json``).

    Raises
    ------
    StudyError
        Naming what is missing or damaged and saying to run ``--resume``.
    """
    run_dir = Path(run_dir)
    man_path = run_dir / MANIFEST
    if not man_path.exists():
        raise StudyError(f"{run_dir} is not a pmbc study run directory (no study.json); "
                         "run 'pmbc study --out DIR' first")
    data = read_json(man_path)
    if not isinstance(data, dict) or not isinstance(data.get("stages"), dict):
        raise StudyError(f"{man_path} is not a pmbc study manifest; run 'pmbc study --resume --out {run_dir}'")
    for stage in STAGES[:-1]:
        why = stage_problem(run_dir, data, stage)
        if why:
            raise StudyError(f"the study in {run_dir} is incomplete or damaged ({why}); repair it with "
                             f"'pmbc study --resume --out {run_dir}'")
    return data


def nominal_tube(plant_doc: dict) -> model.Tube:
    """The nominal tube saved by the plant stage (``plant.json``).

    Parameters
    ----------
    plant_doc : dict
        The plant document.
    """
    e = plant_doc["empirical"]
    pole = plant_doc.get("piston_pole")
    return model.Tube.from_empirical(model.EmpiricalFit(e["K"], e["a1"], e["a2"], e["d"]),
                                     piston_pole=pole, displacement_gain=plant_doc["displacement_gain"])


def designs_from(tuning_doc: dict) -> dict[str, model.Design]:
    """The PMBC designs of the tuning stage (those that exist) by name, in order.

    The two-loop tracking design (``structure: "tracking"``) is not one of
    them: ``reports.study.tracking_design_from`` reads it.

    Parameters
    ----------
    tuning_doc : dict
        The tuning document (``tuning.json``).
    """
    out = {}
    for name, row in tuning_doc["designs"].items():
        if row.get("g") is not None and row.get("structure", "pmbc") != "tracking":
            out[name] = model.Design(row["g"], row["r_c_over_r"], row["alpha"], row["c_t"])
    return out
