"""The compiled closed-loop kernel (issue 12): one implementation of the per-sample loop.

Controller (inverse plant, Arimoto ILC, Appendix E), safety supervisor, PAMs and the braced
knee's equilibrium, compiled with numba and vectorised over independent runs. The physics is in
small functions named like the Python reference's, one module per topic:

======================  ===========================================================
``kernel.laxity``       fitted laxity curves, displacement mode, and their inverse
``kernel.brace``        PAM lines of action, brace loads and their pose derivatives
``kernel.plant``        Newton solve of the braced deficient knee
``kernel.inverse_plant`` the identified inverse plant's tables and their evaluation
``kernel.control``      inverse-plant feedforward, ILC, saturation handler, the controller
``kernel.supervisor``   limits, slew, faults, watchdog, soft limits, event log
``kernel.pam``          PAM range, slew, Daerden-Lefeber pressure
``kernel.loop``         one closed-loop sample; the one entry point over a range of runs
``kernel.pack``         model data and settings as arrays (the one packing module)
``kernel.state``        the struct-of-arrays state, leading run dimension
``kernel.events``       event codes, log records, rendering as the reference's events
``kernel.supervision``  :class:`KernelSupervisor` (the reference supervisor's interface)
``kernel.batch``        :func:`run_batch` (many complete runs)
``kernel.io``           building and checking inputs, typing recorded columns
``kernel.warm``         :func:`compile_kernel` (``python -m kneebrace.kernel``)
======================  ===========================================================
"""

from kneebrace.kernel._jit import CACHE_DIR
from kneebrace.kernel.batch import BatchResult, batch_bytes_per_run, run_batch
from kneebrace.kernel.io import loop_inputs, sensor_arrays
from kneebrace.kernel.loop import COLUMNS, LoopInputs, SensorArrays
from kneebrace.kernel.pack import LoopModel, RunConfig
from kneebrace.kernel.supervision import KernelSupervisor

__all__ = [
    "CACHE_DIR",
    "COLUMNS",
    "BatchResult",
    "KernelSupervisor",
    "LoopInputs",
    "LoopModel",
    "RunConfig",
    "SensorArrays",
    "batch_bytes_per_run",
    "loop_inputs",
    "run_batch",
    "sensor_arrays",
]
