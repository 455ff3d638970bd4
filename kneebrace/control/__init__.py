"""Controller primitives: saturation handler (Sec. 4.5.1) and Arimoto ILC (Sec. 4.4.2)."""

from kneebrace.control.ilc import ArimotoILC, ap_learning_error_mm, ie_learning_error_deg
from kneebrace.control.saturation import actuator_saturation_handler, split_components

__all__ = [
    "ArimotoILC",
    "actuator_saturation_handler",
    "ap_learning_error_mm",
    "ie_learning_error_deg",
    "split_components",
]
