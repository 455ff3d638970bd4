"""One patient, as every interface runs it: knees, walking pattern, body weight, knee side.

A :class:`Patient` names its inputs; each is either the built-in default (the cadaver C926B_R
knees of thesis App. F/G, the normative gait of ``kneebrace.gait``) or an uploaded file
(:class:`InputFile`). Everything derived from them (the fitted knees, the gait cycle, the
sources with their content hashes) is computed here once, so a batch run, a REST job and a
live dashboard session of one patient run on the same numbers (:mod:`kneebrace.loop`).

>>> patient = Patient(code="P-0001", body_weight_kg=70.0)
>>> patient.sources()["gait"].name
'normative level walking'
>>> patient.gait_cycle().stride_samples
1100
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
from dataclasses import dataclass, field
from functools import cached_property
from typing import Final, Literal

import numpy as np

from kneebrace.conventions import DEFAULT_BODY_WEIGHT_KG, KneeSide
from kneebrace.datasets import (
    DEFAULT_DATASET_NAME,
    Dof,
    Knee,
    LaxityData,
    default_laxity_file,
    read_laxity_csv,
)
from kneebrace.gait import CONTROL_RATE_HZ, GaitCycle, normative_cycle
from kneebrace.gait_import import GAIT_FORMATS, GaitFormat, read_gait_file
from kneebrace.gait_reading import FlexionSign
from kneebrace.laxity import KneeLaxityModel, default_knee_models
from kneebrace.settings import BODY_WEIGHT

__all__ = ["BUILT_IN_KNEE_NAME", "DataSource", "InputFile", "LaxitySlot", "Patient"]

#: How the built-in knees are named to people.
BUILT_IN_KNEE_NAME: Final = f"built-in cadaver knee {DEFAULT_DATASET_NAME.removeprefix('cadaver ')}"
#: The four laxity tables of a patient, ``(knee, dof)``.
LaxitySlot = Literal["intact_ap", "intact_ie", "deficient_ap", "deficient_ie"]
LAXITY_SLOTS: Final[tuple[tuple[LaxitySlot, Knee, Dof], ...]] = (
    ("intact_ap", "intact", "ap"),
    ("intact_ie", "intact", "ie"),
    ("deficient_ap", "deficient", "ap"),
    ("deficient_ie", "deficient", "ie"),
)


def sha256_hex(content: bytes) -> str:
    return hashlib.sha256(content).hexdigest()


@dataclass(frozen=True)
class InputFile:
    """An uploaded file as stored: name, bytes and upload time.

    Attributes
    ----------
    file_name:
        The name it was uploaded with (shown in messages; never a path).
    content:
        The bytes.
    uploaded_at:
        ISO 8601 time of the upload, if known.
    """

    file_name: str
    content: bytes = field(repr=False)
    uploaded_at: str | None = None

    @property
    def sha256(self) -> str:
        return sha256_hex(self.content)


@dataclass(frozen=True)
class DataSource:
    """Where one input of a run comes from: a name for people and a content hash.

    Attributes
    ----------
    name:
        The file name, or the built-in data's name.
    sha256:
        SHA-256 of the content: the file's bytes, the shipped table's bytes, or, for the
        normative gait, of the generated samples (float64, flexion, AP force, IE torque).
    built_in:
        True for the shipped defaults.
    uploaded_at:
        ISO 8601 upload time of a file, if known.
    """

    name: str
    sha256: str
    built_in: bool
    uploaded_at: str | None = None

    def describe(self) -> str:
        """``"built-in cadaver knee C926B_R"`` or ``"knee.csv, uploaded 2026-12-18"``."""
        if self.built_in or self.uploaded_at is None:
            return self.name
        return f"{self.name}, uploaded {self.uploaded_at[:10]}"

    def as_dict(self) -> dict[str, object]:
        """What a run's summary records: name, hash, built-in or not (not the upload time, so a
        re-import of the same file gives the same summary)."""
        return {"name": self.name, "sha256": self.sha256, "built_in": self.built_in}


@dataclass(frozen=True)
class Patient:
    """A patient's knees, walking pattern and body, validated on construction.

    Attributes
    ----------
    code:
        Pseudonymous patient code (never a name).
    knee_side:
        The braced knee: mirrors the drawing and picks a motion file's knee column.
    body_weight_kg:
        Body weight, kg, in the range of :data:`kneebrace.settings.BODY_WEIGHT`; scales the
        normative gait and gait loads given in %BW (thesis Sec. 4.3).
    intact_ap, intact_ie, deficient_ap, deficient_ie:
        Uploaded laxity tables (``kneebrace.datasets.read_laxity_csv`` format) of the healthy
        and the injured knee, or None for the built-in cadaver C926B_R table.
    gait:
        Uploaded gait file (CSV, OpenSim .mot/.sto or C3D), or None for the normative gait.
    gait_format:
        ``"csv"``, ``"mot"`` or ``"c3d"``; None = from the file name.
    gait_side:
        Knee column of a motion file with both knees; None = ``knee_side``.
    gait_flexion_sign:
        Knee-angle sign of a motion file (``"auto"`` detects it).
    """

    code: str = "DEMO"
    knee_side: KneeSide = "right"
    body_weight_kg: float = DEFAULT_BODY_WEIGHT_KG
    intact_ap: InputFile | None = None
    intact_ie: InputFile | None = None
    deficient_ap: InputFile | None = None
    deficient_ie: InputFile | None = None
    gait: InputFile | None = None
    gait_format: GaitFormat | None = None
    gait_side: KneeSide | None = None
    gait_flexion_sign: FlexionSign = "auto"

    def __post_init__(self) -> None:
        if self.knee_side not in ("left", "right"):
            raise ValueError(f"knee_side must be 'left' or 'right', got {self.knee_side!r}")
        if self.gait_side not in (None, "left", "right"):
            raise ValueError(f"gait_side must be 'left', 'right' or None, got {self.gait_side!r}")
        if self.gait_format is not None and self.gait_format not in GAIT_FORMATS:
            raise ValueError(
                f"gait_format must be one of {', '.join(GAIT_FORMATS)} or None, "
                f"got {self.gait_format!r}"
            )
        if self.gait_flexion_sign not in ("auto", "positive", "negative"):
            raise ValueError(
                "gait_flexion_sign must be auto, positive or negative, "
                f"got {self.gait_flexion_sign!r}"
            )
        object.__setattr__(
            self, "body_weight_kg", BODY_WEIGHT.check("body_weight_kg", self.body_weight_kg)
        )

    def replace(self, **changes: object) -> Patient:
        """A copy with ``changes`` (validated; derived data is recomputed)."""
        return dataclasses.replace(self, **changes)  # type: ignore[arg-type]

    # ------------------------------------------------------------------------------ knees
    def laxity_data(self, knee: Knee) -> LaxityData:
        """The laxity data of the healthy (``"intact"``) or injured (``"deficient"``) knee.

        Raises
        ------
        KneebraceDataError
            Naming file, row and column of every problem in an uploaded table.
        """
        tables = {}
        names = []
        for slot, slot_knee, dof in LAXITY_SLOTS:
            if slot_knee != knee:
                continue
            upload: InputFile | None = getattr(self, slot)
            if upload is None:
                file_name, content = default_laxity_file(knee, dof)
                names.append(f"{DEFAULT_DATASET_NAME} {dof.upper()}")
            else:
                file_name, content = upload.file_name, upload.content
                names.append(upload.file_name)
            tables[dof] = read_laxity_csv(content, file_name=file_name, dof=dof)
        return LaxityData(name=" + ".join(names), ap=tables["ap"], ie=tables["ie"])

    @cached_property
    def knee_models(self) -> dict[Knee, KneeLaxityModel]:
        """The fitted healthy and injured knee (thesis Sec. 3.3.5-3.3.6).

        The built-in knees are the calibrated cadaver fits (:func:`kneebrace.laxity.
        default_knee_models`, ``docs/calibration.md``). An uploaded table is fitted with the
        standard fit: the healthy knee to its data, the injured knee with the healthy one as
        reference (its posterior and external branches are the healthy knee's).

        Raises
        ------
        KneebraceDataError
            A table that cannot be read or fitted, naming the file.
        """
        default = default_knee_models()
        uploaded = {slot for slot, *_ in LAXITY_SLOTS if getattr(self, slot) is not None}
        if not uploaded:
            return {"intact": default["intact"], "deficient": default["deficient"]}
        intact = (
            default["intact"]
            if not uploaded & {"intact_ap", "intact_ie"}
            else KneeLaxityModel.fit_intact(self.laxity_data("intact"))
        )
        deficient = KneeLaxityModel.fit_deficient(self.laxity_data("deficient"), reference=intact)
        return {"intact": intact, "deficient": deficient}

    # ------------------------------------------------------------------------------- gait
    def gait_cycle(self, rate_hz: float = CONTROL_RATE_HZ) -> GaitCycle:
        """The walking pattern the loop repeats: the normative stride at this body weight, or
        the uploaded file's strides (``kneebrace.gait_import.read_gait_file``).

        Raises
        ------
        KneebraceDataError
            Naming file, row and column of every problem in an uploaded gait.
        """
        if rate_hz == CONTROL_RATE_HZ:
            return self._gait_cycle_at_control_rate
        return self._read_gait(rate_hz)

    @cached_property
    def _gait_cycle_at_control_rate(self) -> GaitCycle:
        return self._read_gait(CONTROL_RATE_HZ)

    def _read_gait(self, rate_hz: float) -> GaitCycle:
        if self.gait is None:
            return normative_cycle(self.body_weight_kg, rate_hz=rate_hz)
        return read_gait_file(
            io.BytesIO(self.gait.content),
            file_name=self.gait.file_name,
            format=self.gait_format,
            body_weight_kg=self.body_weight_kg,
            knee_side=self.gait_side or self.knee_side,
            flexion_sign=self.gait_flexion_sign,
            rate_hz=rate_hz,
        )

    # ---------------------------------------------------------------------------- sources
    def sources(self) -> dict[str, DataSource]:
        """Where every input comes from: ``intact_ap`` ... ``deficient_ie`` and ``gait``."""
        return dict(self._sources)

    @cached_property
    def _sources(self) -> dict[str, DataSource]:
        # Once per patient (it is immutable): the built-in files are read and hashed here, and
        # a dashboard tab asks for its sources at every status update.
        out: dict[str, DataSource] = {}
        for slot, knee, dof in LAXITY_SLOTS:
            upload: InputFile | None = getattr(self, slot)
            if upload is None:
                _, content = default_laxity_file(knee, dof)
                out[slot] = DataSource(BUILT_IN_KNEE_NAME, sha256_hex(content), built_in=True)
            else:
                out[slot] = DataSource(
                    upload.file_name, upload.sha256, built_in=False, uploaded_at=upload.uploaded_at
                )
        if self.gait is None:
            cycle = self.gait_cycle()
            samples = np.stack([cycle.flexion_deg, cycle.ap_force_n, cycle.ie_torque_nmm])
            out["gait"] = DataSource(
                cycle.name, sha256_hex(samples.astype("<f8").tobytes()), built_in=True
            )
        else:
            out["gait"] = DataSource(
                self.gait.file_name,
                self.gait.sha256,
                built_in=False,
                uploaded_at=self.gait.uploaded_at,
            )
        return out
