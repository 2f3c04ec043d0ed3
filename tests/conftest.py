import math
import textwrap

import numpy as np
import pytest
from scipy.integrate import solve_ivp

PAPER = dict(phi_s=0.87, phi_d=0.77, delta=0.1)


def reference_avalanche(omega, phi_s=0.87, phi_d=0.77, delta=0.1, Omega0sq=None):
    """Independent reference: scipy DOP853 at tight tolerance with events, chi = 1 flow from (0, phi_s).

    Returns dict with T_av, phi_r (first v -> 0), phi_max, phi_min (v = omega crossings), v_min.
    """
    Om = 1 / math.cos(phi_d) if Omega0sq is None else Omega0sq

    def rhs(t, y):
        v, p = y
        return [math.sin(p) - math.cos(p) * (math.tan(phi_d) + delta * Om * v * v), omega - v]

    stop = lambda t, y: y[0]  # noqa: E731
    stop.direction = -1
    phi_ev = lambda t, y: y[0] - omega  # noqa: E731
    vmin = lambda t, y: rhs(t, y)[0]  # noqa: E731
    vmin.direction = 1
    vmin.terminal = True
    s = solve_ivp(rhs, (0, 200), [0.0, phi_s], method="DOP853", rtol=1e-13, atol=1e-14,
                  events=[stop, phi_ev, vmin])
    out = dict(T_av=math.nan, phi_r=math.nan, v_min=s.y_events[2][0][0])
    if s.t_events[0].size:
        out["T_av"], out["phi_r"] = s.t_events[0][0], s.y_events[0][0][1]
    phis = s.y_events[1][:, 1]
    out["phi_max"], out["phi_min"] = (phis[0], phis[1]) if len(phis) >= 2 else (math.nan, math.nan)
    return out


def write_spec(tmp_path, text, name="spec.toml"):
    path = tmp_path / name
    path.write_text(textwrap.dedent(text))
    return path


SMALL_DETERMINISTIC = """\
name = "det_small"
study = "deterministic"
[model]
phi_s = 0.87
phi_d = 0.77
delta = 0.1
[sweep]
omega = { start = 0.02, stop = 0.6, num = 12 }
[integrator]
dt = 0.01
"""


@pytest.fixture
def project(tmp_path, monkeypatch):
    """An empty project folder (experiments/, results/) as the working directory."""
    (tmp_path / "experiments").mkdir()
    (tmp_path / "results").mkdir()
    monkeypatch.chdir(tmp_path)
    return tmp_path
