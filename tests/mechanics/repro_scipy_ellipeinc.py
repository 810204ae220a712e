"""Reproducer: scipy.special.ellipeinc is discontinuous at an argument the elastica hits (scipy 1.17.1).

Run it in a clean process: ``python -I tests/mechanics/repro_scipy_ellipeinc.py``.  It prints scipy's version,
scipy's E(psi | m) at the bad argument, scipy's value at m rounded to 0.75, and the integral by quadrature.
On scipy 1.17.1 the first is 1.1207 and the other two 1.0450.  The arguments are exact doubles (hex): a 30
degree tip sampled at 801 points, m = (1 + sin phi) / 2 as float arithmetic gives it, three ulps below 0.75.
Rounded to print precision, ellipeinc(1.25367, 0.75), they do not reproduce it.  Upstream: the same kind of
jump is scipy/scipy#19498 ("BUG: discontinuity in ellipeinc", open).
"""

import json

import numpy as np
import scipy
from scipy.integrate import quad
from scipy.special import ellipeinc

PSI = float.fromhex("0x1.40f0905b8d7e4p+0")  # 1.2536707137601235
M = float.fromhex("0x1.7fffffffffffdp-1")    # 0.7499999999999997

if __name__ == "__main__":
    integral = quad(lambda t: np.sqrt(1.0 - M * np.sin(t) ** 2), 0.0, PSI, epsabs=1e-13, epsrel=1e-13)[0]
    print(json.dumps({"scipy": scipy.__version__, "psi": PSI, "m": M, "scipy_ellipeinc": float(ellipeinc(PSI, M)),
                      "scipy_ellipeinc_m_0_75": float(ellipeinc(PSI, 0.75)), "integral": integral}))
