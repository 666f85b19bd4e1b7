"""Import footprint of the estimator (the daemon's RSS budget): ``import companiond.estimation``
must not load scipy.stats (~43 MB resident), while filterpy.stats keeps working when used;
and the pure-math chi-square gates agree with scipy.stats.chi2."""

from __future__ import annotations

import math
import subprocess
import sys

import pytest
from scipy.stats import chi2

from companiond.estimation.params import EkfParamsError, chi2_gate, chi2_sf


def _python(code: str) -> str:
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=60, check=False)
    assert done.returncode == 0, done.stderr
    return done.stdout


def test_the_estimator_does_not_load_scipy_stats_and_filterpy_stats_still_works():
    """One interpreter (imports are the cost): after ``import companiond.estimation``
    scipy.stats is not loaded, filterpy.kalman is; then filterpy.stats, used as users use
    it, is the real module and answers correctly."""
    out = _python(
        "import sys, math\n"
        "import numpy as np\n"
        "import companiond.estimation\n"
        "from companiond.estimation import EkfParams, initial_state, step\n"
        "print('scipy.stats' in sys.modules, 'filterpy.kalman' in sys.modules)\n"
        "import filterpy.stats as s\n"
        "from filterpy.stats import gaussian, logpdf\n"
        "from filterpy.kalman import KalmanFilter\n"
        "print(round(logpdf(1.0, 0.0, 1.0), 9), round(s.norm_cdf((0, 1), 0, 1), 6),\n"
        "      round(gaussian(0.0, 0.0, 1.0), 9))\n"
        "kf = KalmanFilter(dim_x=2, dim_z=1)\n"
        "kf.x[:] = 1.0; kf.H[:] = [[1.0, 0.0]]\n"
        "kf.update(np.array([0.0]))\n"
        "print(round(kf.log_likelihood, 9), type(sys.modules['filterpy.stats']).__name__,\n"
        "      'scipy.stats' in sys.modules)\n"
    )
    imported, first, second = out.splitlines()
    assert imported.split() == ["False", "True"]  # filterpy is used, its stats are not loaded
    assert first.split() == ["-1.418938533", "0.341345", "0.39894228"]
    ll, module_type, loaded = second.split()
    # y = -1, S = H P H' + R = 2: log N(y; 0, S)
    assert float(ll) == pytest.approx(-0.25 - 0.5 * math.log(4.0 * math.pi), abs=1e-8)
    assert module_type == "module" and loaded == "True"  # the real one, loaded on first use


@pytest.mark.parametrize("dof", range(1, 13))
def test_chi2_gate_matches_scipy(dof):
    for p in (0.025, 0.5, 0.9, 0.95, 0.975, 0.99, 0.999, 0.9999, 0.99999, 1.0 - 1e-9):
        assert chi2_gate(p, dof) == pytest.approx(chi2.ppf(p, dof), rel=1e-12)
    for x in (1e-3, 0.5, 3.0, 10.0, 40.0, 100.0):
        assert chi2_sf(x, dof) == pytest.approx(chi2.sf(x, dof), rel=1e-12)


@pytest.mark.parametrize(("p", "dof"), [(1.0, 1), (0.0, 2), (0.9, 0), (float("nan"), 1)])
def test_chi2_gate_refuses_what_is_not_a_quantile(p, dof):
    with pytest.raises(EkfParamsError, match="chi2_gate"):
        chi2_gate(p, dof)
