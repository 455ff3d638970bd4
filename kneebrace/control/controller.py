"""The thesis controller as one per-sample object (thesis Sec. 4.4, Fig. 4.4).

Three stages: the inverse plant (Eq. 4.1-4.2, a state feedback on the measured pose), two
Arimoto ILCs added after it (Eq. 4.3), and the actuator saturation handler (Eq. 4.4-4.5,
Appendix E). Its output is a *request*; every request then passes the safety supervisor
(:mod:`kneebrace.safety`) before a PAM sees it (see :mod:`kneebrace.simulation`).
"""

from __future__ import annotations

from dataclasses import dataclass

from kneebrace.control.ilc import ArimotoILC, ap_learning_error_mm, ie_learning_error_deg
from kneebrace.control.inverse_plant import InversePlantFeedforward, InversePlantTables
from kneebrace.control.saturation import actuator_saturation_handler, split_components
from kneebrace.settings import BraceSettings

__all__ = [
    "ControllerOutput",
    "ThesisController",
]


@dataclass(frozen=True)
class ControllerOutput:
    """One sample's requested PAM forces and how they were composed (all N)."""

    f_medial_n: float
    f_lateral_n: float
    saturation_state: int
    feedforward_ap_n: float
    feedforward_ie_n: float
    learned_ap_n: float
    learned_ie_n: float


class ThesisController:
    """Inverse plant + Arimoto ILC + actuator saturation handler, one call per sample.

    Parameters
    ----------
    tables:
        Identified inverse plant (:func:`kneebrace.control.inverse_plant.identify_inverse_plant`).
    period_samples:
        ILC iteration length = the gait cycle, in samples.
    settings:
        The clinician's settings (:class:`kneebrace.settings.BraceSettings`; used here: r, the
        learning gains, inverse plant on/off, f_max, anti-windup); change them live with
        :meth:`update`.
    relaxation:
        Inverse-plant relaxation alpha in (0, 1]; 0.5 has the fixed point of the thesis's
        continuous loop and converges for loop gains below 3, 1 = literal Eq. 4.1 (see
        :mod:`kneebrace.control.inverse_plant`). A
        research option, not a clinician setting.
    """

    def __init__(
        self,
        tables: InversePlantTables,
        *,
        period_samples: int,
        settings: BraceSettings | None = None,
        relaxation: float = 0.5,
    ) -> None:
        self._settings = settings or BraceSettings()
        s = self._settings
        self.feedforward = InversePlantFeedforward(
            tables, relaxation=relaxation, enabled=s.inverse_plant
        )
        self.ilc_ap = ArimotoILC(period_samples, s.gamma_ap_n_per_mm)
        self.ilc_ie = ArimotoILC(period_samples, s.gamma_ie_n_per_deg)
        self._apply_bounds()
        self._previous_reference: tuple[float, float] | None = None

    @property
    def settings(self) -> BraceSettings:
        return self._settings

    def update(self, settings: BraceSettings) -> None:
        """Apply new settings from the next sample on; the learned signals are kept."""
        if not isinstance(settings, BraceSettings):
            raise TypeError("settings must be kneebrace.settings.BraceSettings")
        self._settings = settings
        self.ilc_ap.gamma = settings.gamma_ap_n_per_mm
        self.ilc_ie.gamma = settings.gamma_ie_n_per_deg
        self.feedforward.enabled = settings.inverse_plant
        self._apply_bounds()

    def set_tables(self, tables: InversePlantTables) -> None:
        """Use an inverse plant identified on another knee (a new laxity upload); the learned
        signals and the relaxation are kept."""
        old = self.feedforward
        self.feedforward = InversePlantFeedforward(
            tables, relaxation=old.relaxation, enabled=old.enabled
        )

    def set_period(self, period_samples: int) -> None:
        """Change the ILC iteration length (gait cycle), keeping the learned shape."""
        self.ilc_ap.set_period(period_samples)
        self.ilc_ie.set_period(period_samples)

    def reset_learning(self) -> None:
        """Forget the learned ILC signals and the feedforward state."""
        self.ilc_ap.reset()
        self.ilc_ie.reset()
        self.feedforward.reset()
        self._previous_reference = None

    def _apply_bounds(self) -> None:
        f_max = self._settings.f_max_n
        self.ilc_ap.bounds = (0.0, f_max) if self._settings.anti_windup else None
        self.ilc_ie.bounds = (-f_max, f_max) if self._settings.anti_windup else None

    def step(
        self,
        *,
        flexion_deg: float,
        reference_ap_mm: float,
        reference_ie_deg: float,
        measured_ap_mm: float | None,
        measured_ie_deg: float | None,
    ) -> ControllerOutput:
        """Requested PAM forces for this sample.

        Parameters
        ----------
        flexion_deg:
            Knee flexion now, deg.
        reference_ap_mm, reference_ie_deg:
            Reference (ACL-intact) motion for this sample, mm and deg.
        measured_ap_mm, measured_ie_deg:
            The braced knee as last measured (the previous sample's), or ``None`` if there is
            no measurement yet (the ILC then plays back without learning and the feedforward
            holds its last value).
        """
        s = self._settings
        error_ap = error_ie = None
        if measured_ap_mm is not None and measured_ie_deg is not None:
            if self._previous_reference is not None:
                prev_ap, prev_ie = self._previous_reference
                error_ap = ap_learning_error_mm(measured_ap_mm, prev_ap)
                error_ie = ie_learning_error_deg(measured_ie_deg, prev_ie)
            ff_ap, ff_ie = self.feedforward.step(
                flexion_deg=flexion_deg,
                reference_ap_mm=reference_ap_mm,
                reference_ie_deg=reference_ie_deg,
                measured_ap_mm=measured_ap_mm,
                measured_ie_deg=measured_ie_deg,
            )
        else:
            ff_ap, ff_ie = self.feedforward.last_output()
        learned_ap = self.ilc_ap.step(error_ap)
        learned_ie = self.ilc_ie.step(error_ie)
        self._previous_reference = (reference_ap_mm, reference_ie_deg)
        medial_star, lateral_star = split_components(ff_ap + learned_ap, ff_ie + learned_ie)
        medial, lateral, state = actuator_saturation_handler(
            float(medial_star), float(lateral_star), s.priority_r, 0.0, s.f_max_n
        )
        return ControllerOutput(
            f_medial_n=float(medial),
            f_lateral_n=float(lateral),
            saturation_state=int(state),
            feedforward_ap_n=ff_ap,
            feedforward_ie_n=ff_ie,
            learned_ap_n=learned_ap,
            learned_ie_n=learned_ie,
        )
