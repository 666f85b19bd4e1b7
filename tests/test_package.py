"""The package root: what every entry point may import before numpy loads."""

from __future__ import annotations

import os
import subprocess
import sys

from companiond import BLAS_THREAD_VARIABLES


def _child(code: str, **env: str) -> str:
    clean = {k: v for k, v in os.environ.items() if k not in BLAS_THREAD_VARIABLES}
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=60, env={**clean, **env}, check=True)
    return proc.stdout.strip()


def test_importing_the_package_loads_no_numpy_and_sets_one_blas_thread():
    code = ("import sys, os, companiond; companiond.one_blas_thread(); "
            "print('numpy' in sys.modules, [os.environ[v] for v in companiond.BLAS_THREAD_VARIABLES])")
    assert _child(code) == "False ['1', '1', '1']"


def test_a_users_own_thread_count_wins():
    code = "import os, companiond; companiond.one_blas_thread(); print(os.environ['OPENBLAS_NUM_THREADS'])"
    assert _child(code, OPENBLAS_NUM_THREADS="4") == "4"
