"""Controller primitives: saturation handler (Sec. 4.5.1) and Arimoto ILC (Sec. 4.4.2)."""

from kneebrace.control.saturation import actuator_saturation_handler, split_components

__all__ = ["actuator_saturation_handler", "split_components"]
