"""Theory beside simulation: closed forms for the noisy model in continuous flow (issue 12).

Each function takes a model.Params and returns what the linearised (or next-order) dynamics about
the continuous flow (v, phi) = (omega, phi_CF) predict; docs/methods.md derives them and the tests
check them against the kernel. Write y = phi - phi_CF and u = v - omega. Eqs. (4)-(5) with chi = 1:

    du/dt = f(omega + u, phi_CF + y) + Delta xi,   dy/dt = -u,

f the drift. Linearised, f = -gamma u + k y with gamma the relaxation rate and k the restoring
rate at the fixed point (Params.linearised): an Ornstein-Uhlenbeck process in (u, y). phi_CF is
Eq. (6), which is the fixed point of Eq. (4) when Omega0sq = 1/cos(phi_d), the paper's definition and
every canonical spec's; with another Omega0sq the two differ (for Omega0sq = 1.4: 7e-6 rad at omega = 0.1,
6e-4 at omega = 1).
"""
from __future__ import annotations

import math

from .model import Params


def ou_variances(p: Params, omega, Delta) -> tuple[float, float]:
    """Stationary (Var(phi), Var(v)) of the linearised flow: Delta^2/(2 gamma k), Delta^2/(2 gamma)."""
    gamma, k = p.linearised(omega)
    return Delta * Delta / (2.0 * gamma * k), Delta * Delta / (2.0 * gamma)


def phi_shift(p: Params, omega, Delta) -> float:
    """<phi> - phi_CF to leading order, Delta^2 / (4 omega k).

    Stationarity gives <u> = 0 (from dy/dt = -u) and <f> = 0 (from du/dt), <u y> = 0 (from d<y^2>/dt).
    Expanding <f> = 0 to second order: k <y> + f_vv Var(u)/2 + f_phiphi Var(y)/2 = 0, where
    f_phiphi = -f = 0 at the fixed point and f_vv = -2 delta Omega0sq cos(phi_CF) = -gamma/omega.
    With Var(u) = Delta^2/(2 gamma): <y> = Delta^2 / (4 omega k). The corrections are O(Delta^4),
    and O(dt) from the scheme.
    """
    _, k = p.linearised(omega)
    return Delta * Delta / (4.0 * omega * k)


def control_variate(gamma, k, T, dv, dphi, noise_sum, dt):
    """Z / k, the zero-mean correction that phi_mean_cv subtracts from a window's time average of phi.

    Over a window of T = N dt in continuous flow the scheme's own identities hold exactly:
    sum f_n dt = dv - noise_sum (the v update) and sum v_n dt = omega T - dphi - dv dt (the phi
    update), dv, dphi being the window's end-to-end changes. Linearising f = -gamma u + k y turns
    them into Z = [dv - noise_sum - gamma (dphi + dv dt)] / T, approximately k times the window's
    mean of y, whose expectation is exactly 0 in the stationary flow. The noise sum is most of the
    time average's fluctuation, so subtracting Z / k removes most of its variance and none of its
    mean. Valid only without stops (a stop resets v and breaks the first identity).
    """
    return (dv - noise_sum - gamma * (dphi + dv * dt)) / (T * k)



def extremes_width(p: Params, omega, Delta) -> float:
    """<phi_max> - <phi_min> in continuous flow, to leading order: Delta sqrt(pi / (gamma k)).

    The linearised flow y'' + gamma y' + k y = -zeta is weakly damped here (quality factor
    Q = sqrt(k)/gamma is 6-20 for omega in 0.3-1): y is a narrow-band Gaussian oscillation at
    frequency sqrt(k) whose amplitude A drifts slowly, Rayleigh-distributed with the OU deviation
    sigma_y = Delta / sqrt(2 gamma k). The Schmitt trigger records one maximum and one minimum per
    cycle (its band, 0.01, is a tenth of sigma_y), about +A and -A, so the width is
    2 E[A] = 2 sigma_y sqrt(pi/2). It shrinks as 1/sqrt(gamma k), gamma = 2 delta Omega0sq omega
    cos(phi_CF) rising with omega: not constant. Corrections: O(1/Q) from the finite bandwidth (the
    trigger keeps the largest of an excursion's peaks, so the width runs above it), and O(Delta^2).
    """
    gamma, k = p.linearised(omega)
    return Delta * (math.pi / (gamma * k)) ** 0.5


def avalanche_extremes_offset(p: Params, omega, dt=1e-4) -> tuple[float, float]:
    """(c_max, c_min): in stick-slip, <phi_max> - phi_max = c_max Delta^2 and <phi_min> - phi_min =
    c_min Delta^2 to leading order, phi_max and phi_min being the deterministic extremes.

    An avalanche starts at rest at phi_s, with no noise in its past. Along the deterministic avalanche
    x0(t) = (v, phi) the noise adds a Gaussian deviation xi of covariance C, dC/dt = J C + C J^T +
    e_v e_v^T (per Delta^2, J the Jacobian), and a mean deviation m, dm/dt = J m + f''[C]/2 e_v: the
    drift's curvature acting on C (f_vv = -2 delta Omega0sq cos(phi), f_vphi = 2 delta Omega0sq v
    sin(phi), f_phiphi = -f). At an extreme of phi (v = omega, phi'' = -f) the noisy path's extreme also
    moves by its random slope -xi_v: the minimum of phi0 + a s^2/2 - xi_v s over s is -xi_v^2/(2a). So
    c = m_phi - C_vv / (2 phi''), evaluated where v0 crosses omega: up for the maximum, down for the
    minimum. The maximum comes early, before the noise has built up; the minimum late, after it has
    (docs/results.md). Integrated with RK4 at step dt until both extremes are passed.
    """
    tan_phi_d, dOm = p.tan_phi_d, p.dOm

    def rhs(y):
        v, phi, cvv, cvp, cpp, mv, mp = y
        s, c = math.sin(phi), math.cos(phi)
        f = s - c * (tan_phi_d + dOm * v * v)
        f_v, f_p = -2.0 * dOm * v * c, c + s * (tan_phi_d + dOm * v * v)
        curvature = -2.0 * dOm * c * cvv + 2.0 * (2.0 * dOm * v * s) * cvp - f * cpp
        return (f, omega - v, 2.0 * (f_v * cvv + f_p * cvp) + 1.0, f_v * cvp + f_p * cpp - cvv, -2.0 * cvp,
                f_v * mv + f_p * mp + 0.5 * curvature, -mv)

    def offset(y):
        v, phi = y[0], y[1]
        phi2 = -(math.sin(phi) - math.cos(phi) * (tan_phi_d + dOm * v * v))   # phi'' = -v' = -f
        return y[6] - y[2] / (2.0 * phi2)

    y = (0.0, p.phi_s, 0.0, 0.0, 0.0, 0.0, 0.0)
    found = {}
    t = 0.0
    while t < 1e3:   # an avalanche passes both extremes within a few time units
        k1 = rhs(y)
        k2 = rhs(tuple(a + 0.5 * dt * b for a, b in zip(y, k1)))
        k3 = rhs(tuple(a + 0.5 * dt * b for a, b in zip(y, k2)))
        k4 = rhs(tuple(a + dt * b for a, b in zip(y, k3)))
        y1 = tuple(a + dt / 6.0 * (b + 2.0 * c + 2.0 * d + e) for a, b, c, d, e in zip(y, k1, k2, k3, k4))
        t += dt
        for name, up in (("max", True), ("min", False)):
            if name not in found and (y[0] < omega <= y1[0] if up else y[0] > omega >= y1[0]):
                w = (omega - y[0]) / (y1[0] - y[0])
                found[name] = offset(tuple(a + w * (b - a) for a, b in zip(y, y1)))
        if len(found) == 2 or (y1[0] <= 0.0 and t > dt):   # both extremes, or the avalanche stopped
            break
        y = y1
    return found.get("max", math.nan), found.get("min", math.nan)
