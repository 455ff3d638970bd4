"""The compiled closed-loop kernel (issue 12): one implementation of the per-sample loop.

Controller (inverse plant, Arimoto ILC, Appendix E), safety supervisor, PAMs and the braced
knee's equilibrium, compiled with numba and vectorised over independent runs. The physics is in
small functions named like the Python reference's, one module per topic:

======================  ===========================================================
``kernel.laxity``       fitted laxity curves, displacement mode, and their inverse
``kernel.brace``        PAM lines of action, brace loads and their pose derivatives
``kernel.plant``        Newton solve of the braced deficient knee
``kernel.control``      inverse plant, ILC, saturation handler, the thesis controller
``kernel.supervisor``   limits, slew, faults, watchdog, soft limits, event log
``kernel.pam``          PAM range, slew, Daerden-Lefeber pressure
``kernel.loop``         one closed-loop sample; a run's span; a range of runs
``kernel.pack``         model data and settings as arrays (the one packing module)
``kernel.state``        the struct-of-arrays state, leading run dimension
``kernel.events``       event codes, log records, rendering as the reference's events
``kernel.supervision``  :class:`KernelSupervisor` (the reference supervisor's interface)
``kernel.live``         :class:`KernelLoop` (one live run, stepped in chunks)
``kernel.batch``        :func:`run_batch` (many complete runs)
``kernel.io``           building and checking inputs, typing recorded columns
``kernel.warm``         :func:`compile_kernel` (``python -m kneebrace.kernel``)
======================  ===========================================================
"""

from kneebrace.kernel._jit import CACHE_DIR
from kneebrace.kernel.batch import BatchResult, batch_bytes_per_run, run_batch
from kneebrace.kernel.live import KernelLoop
from kneebrace.kernel.loop import COLUMNS, LoopInputs
from kneebrace.kernel.pack import LoopModel, RunConfig
from kneebrace.kernel.supervision import KernelSupervisor
from kneebrace.kernel.warm import compile_kernel

__all__ = [
    "CACHE_DIR",
    "COLUMNS",
    "BatchResult",
    "KernelLoop",
    "KernelSupervisor",
    "LoopInputs",
    "LoopModel",
    "RunConfig",
    "batch_bytes_per_run",
    "compile_kernel",
    "run_batch",
]
