"""The calibration result as data: ``kneebrace/data/calibration/<dataset>.json``.

:func:`kneebrace.calibration_joint.calibrate` computes the brace geometry, the deficient knee's
extra-laxity shapes and the intact data offsets (``docs/calibration.md``);
:func:`kneebrace.calibration_joint.write_calibration` writes them here, with the content hash
of every data file the calibration read and the command that made it. :mod:`kneebrace.laxity` and
:mod:`kneebrace.calibration` read the result back through :mod:`importlib.resources`
(:func:`read_calibration`), so the numbers that run are the numbers in the file.

The file holds plain numbers only (this module imports nothing from the model, so
:mod:`kneebrace.laxity` can read it without an import cycle). JSON floats are written with
``repr`` precision, so a written file reads back bit for bit.

File layout (format 1)::

    {"format": 1, "dataset": "cadaver C926B_R", "command": "kneebrace calibrate --write",
     "software": {"kneebrace": ..., "numpy": ..., "scipy": ...},
     "inputs": {"laxity/acl_intact_ap.csv": "<sha256>", ...}, "inputs_sha256": "<sha256>",
     "result": {"geometry_mm": {name: mm}, "extra_laxity_shapes": [{dof, flexion_deg,
                peak_load_fraction, peak_ratio}], "data_offsets": [{dof, flexion_deg, load,
                offset}], "cost": ..., "nfev": ..., "rmse": {dof: {angle: rmse}}},
     "starts": {name: {"geometry_mm": ..., "extra_laxity_shapes": [...]}}}

``starts`` are further starting points of :func:`~kneebrace.calibration_joint.calibrate` besides the
result itself (the round-1 calibration of ``docs/calibration.md``), carried from file to file.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping
from dataclasses import dataclass
from functools import cache
from importlib import resources
from pathlib import Path
from typing import Any, Final, Literal

__all__ = [
    "CALIBRATION_INPUTS",
    "DEFAULT_CALIBRATION",
    "FORMAT",
    "CalibrationRecord",
    "CalibrationStart",
    "calibration_path",
    "input_hashes",
    "inputs_sha256",
    "read_calibration",
    "record_from_json",
    "record_to_json",
]

#: Version of the file layout.
FORMAT: Final = 1

#: The shipped calibration (the default cadaver data set).
DEFAULT_CALIBRATION: Final = "C926B_R"

#: Data files (under ``kneebrace/data``) the calibration reads; their hashes are recorded.
CALIBRATION_INPUTS: Final = (
    "laxity/acl_intact_ap.csv",
    "laxity/acl_intact_ie.csv",
    "laxity/acl_deficient_ap.csv",
    "laxity/acl_deficient_ie.csv",
    "inverse_plant/ap.csv",
    "inverse_plant/ie.csv",
)

Dof = Literal["ap", "ie"]
#: dof -> flexion (deg) -> {"peak_load_fraction": ..., "peak_ratio": ...}
ShapeTable = Mapping[str, Mapping[float, Mapping[str, float]]]
#: dof -> flexion (deg) -> data load (N or N*mm) -> offset (mm or deg)
OffsetTable = Mapping[str, Mapping[float, Mapping[float, float]]]


@dataclass(frozen=True)
class CalibrationStart:
    """A starting point of the calibration besides its own last result.

    Attributes
    ----------
    geometry_mm:
        :class:`~kneebrace.geometry.BraceGeometry` parameters by name, mm.
    extra_laxity_shapes:
        :class:`~kneebrace.laxity.ExtraLaxityShape` fields per DoF and flexion angle (deg).
    """

    geometry_mm: Mapping[str, float]
    extra_laxity_shapes: ShapeTable


@dataclass(frozen=True)
class CalibrationRecord:
    """One calibration file.

    Attributes
    ----------
    dataset:
        The laxity data set calibrated, e.g. ``"cadaver C926B_R"``.
    command:
        The command that made the file.
    software:
        Versions of kneebrace, numpy and scipy that made it.
    inputs:
        sha256 of each data file read (:data:`CALIBRATION_INPUTS`), by path under
        ``kneebrace/data``.
    geometry_mm:
        Calibrated :class:`~kneebrace.geometry.BraceGeometry` parameters by name, mm.
    extra_laxity_shapes:
        Calibrated deficient-knee shapes, DoF -> flexion (deg) -> fields.
    data_offsets:
        Calibrated intact data offsets, DoF -> flexion (deg) -> load (N, N*mm) -> mm or deg.
    cost:
        Half the sum of squared scaled residuals at the result (dimensionless).
    nfev:
        Residual evaluations of the run (None: not recorded).
    rmse:
        Per DoF and angle, the App. J RMSE (mm, deg) at the result.
    starts:
        Other starting points, by name.
    """

    dataset: str
    command: str
    software: Mapping[str, str]
    inputs: Mapping[str, str]
    geometry_mm: Mapping[str, float]
    extra_laxity_shapes: ShapeTable
    data_offsets: OffsetTable
    cost: float
    nfev: int | None
    rmse: Mapping[str, Mapping[str, float]]
    starts: Mapping[str, CalibrationStart]

    @property
    def inputs_sha256(self) -> str:
        """One hash over all input files (:func:`inputs_sha256`)."""
        return inputs_sha256(self.inputs)


def input_hashes() -> dict[str, str]:
    """sha256 of each shipped calibration input, by path under ``kneebrace/data``."""
    data = resources.files("kneebrace") / "data"
    return {
        name: hashlib.sha256(data.joinpath(*name.split("/")).read_bytes()).hexdigest()
        for name in CALIBRATION_INPUTS
    }


def inputs_sha256(hashes: Mapping[str, str]) -> str:
    """One sha256 over ``path sha256`` lines of every input, sorted by path."""
    lines = "".join(f"{path} {digest}\n" for path, digest in sorted(hashes.items()))
    return hashlib.sha256(lines.encode()).hexdigest()


def calibration_path(name: str = DEFAULT_CALIBRATION) -> Path:
    """Where the calibration ``name`` lives in a source checkout (for writing it)."""
    return Path(__file__).parent / "data" / "calibration" / f"{name}.json"


def _shapes_to_json(shapes: ShapeTable) -> list[dict[str, Any]]:
    return [
        {"dof": dof, "flexion_deg": float(angle), **{k: float(v) for k, v in fields.items()}}
        for dof, per_angle in shapes.items()
        for angle, fields in sorted(per_angle.items())
    ]


def _shapes_from_json(rows: list[dict[str, Any]]) -> dict[str, dict[float, dict[str, float]]]:
    out: dict[str, dict[float, dict[str, float]]] = {}
    for row in rows:
        fields = {k: float(v) for k, v in row.items() if k not in ("dof", "flexion_deg")}
        out.setdefault(str(row["dof"]), {})[float(row["flexion_deg"])] = fields
    return out


def record_to_json(record: CalibrationRecord) -> str:
    """The file text of ``record`` (floats at ``repr`` precision, so it reads back exactly)."""

    def start(s: CalibrationStart) -> dict[str, Any]:
        return {
            "geometry_mm": {k: float(v) for k, v in s.geometry_mm.items()},
            "extra_laxity_shapes": _shapes_to_json(s.extra_laxity_shapes),
        }

    document = {
        "format": FORMAT,
        "dataset": record.dataset,
        "command": record.command,
        "software": dict(record.software),
        "inputs": dict(sorted(record.inputs.items())),
        "inputs_sha256": record.inputs_sha256,
        "result": {
            "geometry_mm": {k: float(v) for k, v in record.geometry_mm.items()},
            "extra_laxity_shapes": _shapes_to_json(record.extra_laxity_shapes),
            "data_offsets": [
                {"dof": dof, "flexion_deg": float(angle), "load": float(load), "offset": float(v)}
                for dof, per_angle in record.data_offsets.items()
                for angle, per_load in per_angle.items()
                for load, v in per_load.items()
            ],
            "cost": float(record.cost),
            "nfev": record.nfev,
            "rmse": {dof: dict(per) for dof, per in record.rmse.items()},
        },
        "starts": {name: start(s) for name, s in record.starts.items()},
    }
    return json.dumps(document, indent=1) + "\n"


def record_from_json(text: str, *, file: str = "calibration") -> CalibrationRecord:
    """Parse a calibration file (``file`` names it in errors)."""
    document = json.loads(text)
    if document.get("format") != FORMAT:
        raise ValueError(f"{file}: calibration format {document.get('format')!r}, need {FORMAT}")
    result = document["result"]
    offsets: dict[str, dict[float, dict[float, float]]] = {}
    for row in result["data_offsets"]:
        per_angle = offsets.setdefault(str(row["dof"]), {})
        per_angle.setdefault(float(row["flexion_deg"]), {})[float(row["load"])] = float(
            row["offset"]
        )
    record = CalibrationRecord(
        dataset=str(document["dataset"]),
        command=str(document["command"]),
        software={str(k): str(v) for k, v in document["software"].items()},
        inputs={str(k): str(v) for k, v in document["inputs"].items()},
        geometry_mm={str(k): float(v) for k, v in result["geometry_mm"].items()},
        extra_laxity_shapes=_shapes_from_json(result["extra_laxity_shapes"]),
        data_offsets=offsets,
        cost=float(result["cost"]),
        nfev=None if result["nfev"] is None else int(result["nfev"]),
        rmse={
            str(dof): {str(a): float(v) for a, v in per.items()}
            for dof, per in result["rmse"].items()
        },
        starts={
            str(name): CalibrationStart(
                geometry_mm={str(k): float(v) for k, v in s["geometry_mm"].items()},
                extra_laxity_shapes=_shapes_from_json(s["extra_laxity_shapes"]),
            )
            for name, s in document["starts"].items()
        },
    )
    if document.get("inputs_sha256") != record.inputs_sha256:
        raise ValueError(f"{file}: inputs_sha256 does not match its inputs")
    return record


@cache
def read_calibration(
    name: str = DEFAULT_CALIBRATION, *, check_inputs: bool = True
) -> CalibrationRecord:
    """The shipped calibration ``name`` (read once).

    Parameters
    ----------
    name:
        File stem under ``kneebrace/data/calibration``.
    check_inputs:
        Check that the shipped data files still hash as the calibration recorded (off only for
        the starting points of a new calibration, which may follow a change of the data).

    Raises
    ------
    RuntimeError
        If ``check_inputs`` and a shipped data file changed since the calibration: it is stale
        (re-run ``kneebrace calibrate --write``).
    """
    file = f"{name}.json"
    text = (resources.files("kneebrace") / "data" / "calibration" / file).read_text("utf-8")
    record = record_from_json(text, file=file)
    if check_inputs:
        shipped = input_hashes()
        changed = [path for path in CALIBRATION_INPUTS if record.inputs.get(path) != shipped[path]]
        if changed:
            raise RuntimeError(
                f"calibration {file} was made from other data than kneebrace ships now "
                f"(changed: {', '.join(changed)}); re-run `kneebrace calibrate --write`"
            )
    return record
