"""companiond: an onboard companion-computer autopilot for ArduPilot fixed-wing aircraft.

The packages:

- ``companiond.model``: airframe files, forces and moments, equations of motion, trim,
  linearisation and modes, the effect catalog (pure, no I/O).
- ``companiond.estimation``: the EKF with wind.
- ``companiond.guidance``: missions, paths (lines, fillets, Dubins), path followers.
- ``companiond.control``: inverse kinematics and outer loops.
- ``companiond.diagnose``: sim-versus-recording mismatch.
"""

import os

__version__ = "0.1.0"
__all__ = ["BLAS_THREAD_VARIABLES", "__version__", "one_blas_thread"]

#: the thread-count variables of the BLAS libraries numpy may be built with
BLAS_THREAD_VARIABLES = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def one_blas_thread() -> None:
    """One BLAS thread in this process and the ones it starts, unless the user set their own.

    ``diagnose`` and identification batch their own work (candidate models x windows) into
    small matrix products, and run one recording per core; a multi-threaded BLAS beside them
    only adds threads that spin. The setting is read when numpy loads, so this is called
    before it does (this module imports nothing else); child processes inherit it.
    """
    for variable in BLAS_THREAD_VARIABLES:
        os.environ.setdefault(variable, "1")
