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
from collections import deque

import numpy as np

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
    cos(phi_CF) rising with omega: not constant. Since k = 1/cos(phi_CF) exactly at the fixed point, gamma k
    = 2 delta Omega0sq omega and the width is Delta sqrt(pi / (2 delta Omega0sq omega)), whatever phi_CF.
    Corrections: O(1/Q) from the finite bandwidth (the trigger keeps the largest of an excursion's peaks,
    so the width runs above it), and the trigger's fixed band, band / sigma_y, which the linearised flow
    has too (the linear_width study).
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


# ---------------------------------------------------------------------------------------------
# Noise-induced stops in continuous flow (item 4): escape over the "barrier" v = 0.
#
# In the linearised flow the energy E = u^2/2 + k y^2/2 is that of a damped oscillator at the
# temperature Delta^2/(2 gamma) (equipartition: Var(u) = Delta^2/(2 gamma), k Var(y) the same). The
# pile sticks when v = omega + u reaches 0 with phi <= phi_s: an orbit of energy E reaches u = -omega
# once E >= omega^2/2 (at y = 0, phi = phi_CF; if phi_CF > phi_s, at y = phi_s - phi_CF, adding
# k (phi_CF - phi_s)^2/2). Above that energy the orbit hits the wall within one period: an absorbing
# boundary in energy, the setting of Kramers' low-friction regime.

def escape_barrier(p: Params, omega, Delta) -> float:
    """E_b / T: the barrier in units of the temperature, gamma (omega^2 + k d^2) / Delta^2, with
    d = max(phi_CF - phi_s, 0)."""
    gamma, k = p.linearised(omega)
    d = max(float(p.phi_CF(omega)) - p.phi_s, 0.0)
    return gamma * (omega * omega + k * d * d) / (Delta * Delta)


def kramers_low_friction(p: Params, omega, Delta) -> float:
    """Kramers' energy-diffusion (low-friction) rate, gamma (E_b/T) exp(-E_b/T): the energy loss per
    cycle at the barrier, over T, times the attempt frequency sqrt(k)/(2 pi) and the Boltzmann factor.
    For the harmonic well the action at the barrier is 2 pi E_b / sqrt(k), so the frequency cancels."""
    gamma, _ = p.linearised(omega)
    z = escape_barrier(p, omega, Delta)
    return gamma * z * math.exp(-z)


EIN_SERIES_MAX = 40.0   # above it, the asymptotic series of Ein is used (its smallest term < 1e-16 there)


def ein(z: float) -> float:
    """Ein(z) = int_0^z (e^t - 1)/t dt = sum_n z^n / (n n!), the entire exponential integral."""
    if z > EIN_SERIES_MAX:
        return math.exp(z) / z * _ein_tail(z) - math.log(z) - 0.5772156649015329
    total, term, n = 0.0, 1.0, 0
    while True:
        n += 1
        term *= z / n
        total += term / n
        if term / n < 1e-17 * total:
            return total


def _ein_tail(z: float) -> float:
    """sum_k k! / z^k, the asymptotic series of z e^-z Ei(z), summed to its smallest term."""
    total, term, k = 1.0, 1.0, 0
    while True:
        k += 1
        nxt = term * k / z
        if nxt >= term or nxt < 1e-17:
            return total
        term = nxt
        total += term


def energy_diffusion_rate(p: Params, omega, Delta) -> float:
    """1 / the mean first-passage time of the energy-diffusion equation from E = 0 to E_b.

    Orbit-averaged, E obeys dE = (D - gamma E) dt + sqrt(2 D E) dW (D = Delta^2/2, the orbit average of
    u^2 being E for the harmonic well), with a reflecting boundary at 0: the mean first-passage time is
    (1/gamma) int_0^{z_b} (e^x - 1)/x dx = Ein(z_b)/gamma, z_b = E_b/T. For large z_b it is
    e^{z_b} / (gamma z_b) (1 + 1/z_b + 2/z_b^2 + ...): Kramers' low-friction rate with its 1/z_b corrections.
    """
    gamma, _ = p.linearised(omega)
    z = escape_barrier(p, omega, Delta)
    if z > EIN_SERIES_MAX:   # in logarithms: e^z overflows beyond z = 709
        return gamma * z * math.exp(-z) / _ein_tail(z)
    return gamma / ein(z)


def melnikov_depopulation(delta_e: float, n: int = 4000) -> float:
    """Mel'nikov-Meshkov's depopulation factor A(delta_e) = exp((1/(2 pi)) int ln(1 - exp(-delta_e (x^2 +
    1/4))) / (x^2 + 1/4) dx) over the real line; A ~ delta_e for small, -> 1 for large energy loss."""
    # x = tan(s)/2 maps the line to (-pi/2, pi/2) with dx / (x^2 + 1/4) = 2 ds: a smooth integrand.
    s = (np.arange(n) + 0.5) / n * math.pi - math.pi / 2
    integrand = 2.0 * np.log(-np.expm1(-delta_e * (np.tan(s) ** 2 / 4.0 + 0.25)))
    return math.exp(float(np.sum(integrand)) * (math.pi / n) / (2.0 * math.pi))


def energy_loss(p: Params, omega, Delta) -> float:
    """delta_e = 2 pi gamma (E_b/T) / sqrt(k): the energy lost in one cycle of the barrier orbit, over T.
    Small delta_e is energy diffusion's regime; large, the barrier's population is depleted."""
    gamma, k = p.linearised(omega)
    return 2.0 * math.pi * gamma * escape_barrier(p, omega, Delta) / math.sqrt(k)


def melnikov_meshkov_rate(p: Params, omega, Delta) -> float:
    """The turnover rate A(delta_e) sqrt(k)/(2 pi) exp(-E_b/T), delta_e = 2 pi gamma z_b / sqrt(k) the
    energy lost per cycle on the barrier orbit over T. Small delta_e gives kramers_low_friction; large
    delta_e the transition-state rate of the harmonic well: the absorbing wall v = 0 has no saddle and so
    no spatial-diffusion factor of its own."""
    _, k = p.linearised(omega)
    w0 = math.sqrt(k)
    z = escape_barrier(p, omega, Delta)
    return melnikov_depopulation(energy_loss(p, omega, Delta)) * w0 / (2.0 * math.pi) * math.exp(-z)


# ---------------------------------------------------------------------------------------------
# A two-state renewal picture of intermittency (item 5). After every stop the pile rests, and the
# next flowing phase starts from rest: short (an avalanche) with probability p_short, independently of
# the past, else continuous flow lasting tau plus an exponential time of rate h = cf_hazard_rate.

def renewal_cycle(p_short, h, tau, short_flow, rest):
    """(mean time in continuous flow per phase, mean time per phase) of the renewal picture, elementwise
    (a run of length L then holds L over the second flowing phases):
    q (tau + 1/h) and p (short_flow + rest) + q (tau + 1/h + rest), q = 1 - p_short; short_flow is the
    mean avalanche, rest the mean rest phase after a stop. h = 0 (no escape) makes a long phase endless."""
    p, h = np.asarray(p_short, float), np.asarray(h, float)
    q = 1.0 - p
    with np.errstate(divide="ignore", invalid="ignore"):
        long_flow = np.where(q > 0, tau + 1.0 / h, 0.0)
        cycle = p * (short_flow + rest) + np.where(q > 0, q * (long_flow + rest), 0.0)
        return np.where(q > 0, q * long_flow, 0.0), cycle


def renewal_f_CF(p_short, h, tau, short_flow, rest):
    """The fraction of time in continuous flow, q (tau + 1/h) / (p (short_flow + rest) + q (tau + 1/h +
    rest)); 1 where a long phase never ends (h = 0), 0 where every phase is short."""
    flow, cycle = renewal_cycle(p_short, h, tau, short_flow, rest)
    with np.errstate(invalid="ignore"):
        return np.where(np.isinf(cycle), 1.0, flow / cycle)


def renewal_logit(q, h, tau, short_flow, rest):
    """ln(f / (1 - f)) of renewal_f_CF from the capture chance q = 1 - p_short itself, elementwise: ln(q (tau +
    1/h)) - ln(p (short_flow + rest) + q rest). For the rare captures of splitting (q down to 1e-42), where 1 - q
    is 1 to the last bit and renewal_f_CF(1 - q, ...) would see no capture at all, and f within 1e-16 of 1
    has no logit left. +inf where h = 0, -inf where q = 0."""
    q, h = np.asarray(q, float), np.asarray(h, float)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.log(q) + np.log(tau + 1.0 / h) - np.log((1.0 - q) * (short_flow + rest) + q * rest)


def two_state_rates(p_short, h, tau, short_flow, rest):
    """(k_in, k_out): the rates of a memoryless two-state picture (stick-slip <-> continuous flow) whose sojourns
    have the renewal picture's means, elementwise. A continuous-flow sojourn lasts tau + 1/h, so k_out =
    1 / (tau + 1/h); a stick-slip one is the rest after the long phase and p / q short cycles of short_flow +
    rest, so k_in = q / (q rest + p (short_flow + rest)), q = 1 - p_short. Its stationary k_in / (k_in + k_out)
    is renewal_f_CF. h = 0 (no escape) gives k_out = 0; q = 0 (every phase short) gives k_in = 0."""
    p, h = np.asarray(p_short, float), np.asarray(h, float)
    q = 1.0 - p
    with np.errstate(divide="ignore", invalid="ignore"):
        k_out = np.where(h > 0, h / (1.0 + h * tau), 0.0)
        k_in = np.where(q > 0, q / (q * rest + p * (short_flow + rest)), 0.0)
    return k_in, k_out


def two_state_ramp(k_in, k_out, step, P0=0.0):
    """The master equation dP/dt = k_in (1 - P) - k_out P of the continuous-flow occupation P along a ramp, its
    rates constant over each step of length `step` (arrays (..., steps), the last axis in time order), solved
    exactly over each step. Returns (P at the end of each step, the mean of P over each step); broadcasts over
    the leading axes (error draws, say). The rates are assumed adiabatic in omega and the phases memoryless
    (docs/results.md says where that fails)."""
    k_in, k_out = np.broadcast_arrays(np.asarray(k_in, float), np.asarray(k_out, float))
    total = k_in + k_out
    with np.errstate(divide="ignore", invalid="ignore"):
        P_eq = np.where(total > 0, k_in / total, 0.0)
        x = total * step
        decay = np.exp(-x)
        # the step's mean of a relaxing exponential: (1 - e^-x) / x, and its limit 1 - x/2 where x is tiny
        mean_factor = np.where(x > 1e-8, -np.expm1(-x) / np.where(x > 0, x, 1.0), 1.0 - 0.5 * x)
    end, mean = np.empty_like(P_eq), np.empty_like(P_eq)
    P = np.broadcast_to(np.asarray(P0, float), P_eq.shape[:-1]).copy()
    for j in range(P_eq.shape[-1]):
        e = P_eq[..., j]
        mean[..., j] = e + (P - e) * mean_factor[..., j]
        P = e + (P - e) * decay[..., j]
        end[..., j] = P
    return end, mean


def no_run_probability(p, n_trials, N):
    """P(no run of N successes in n_trials Bernoulli(p) trials), elementwise over arrays p, n_trials.

    The recurrence A_M = A_{M-1} - (1 - p) p^N A_{M-N-1} (M > N), A_M = 1 for M < N, A_N = 1 - p^N:
    a first run of N ends at trial M only after a failure at M - N and no run before it."""
    p = np.asarray(p, float)
    n_trials = np.broadcast_to(np.asarray(n_trials, np.int64), p.shape)
    M = int(n_trials.max()) if n_trials.size else 0
    fail_run = (1.0 - p) * p ** N
    out = np.where(n_trials < N, 1.0, np.nan)
    last = deque([np.ones_like(p)] * N, maxlen=N + 1)   # A_{m-N-1} .. A_{m-1}, A_{-1} = 1 by convention
    for m in range(N, M + 1):
        a = last[-1] - (p ** N if m == N else fail_run * last[0])
        last.append(a)
        out = np.where(n_trials == m, a, out)
    return out


def euler_delta_eff(p: Params, omega, dt) -> float:
    """The delta at which the exact flow damps the oscillation about phi_CF as explicit Euler at step dt does.

    Linearised, (u, y) evolve by A = [[-gamma, k], [-1, 0]], and an explicit Euler step multiplies the
    oscillation's energy by det(I + dt A) = 1 - gamma dt + k dt^2: the damping rate gamma - k dt, to first
    order in dt. gamma is proportional to delta, so the step acts as delta_eff = delta (1 - k dt / gamma)
    = delta (1 - dt / (2 delta Omega0sq omega cos^2 phi_CF)), since k = 1/cos(phi_CF) at the fixed point.
    """
    gamma, k = p.linearised(omega)
    return p.delta * (1.0 - k * dt / gamma)


def euler_omega_T(p: Params, dt, deltas, omega_Ts, iterations=60) -> float:
    """Explicit Euler's omega_T at step dt predicted from the exact omega_T(delta): the omega w at which
    w = omega_T(delta_eff(w)) (euler_delta_eff), omega_T(delta) interpolated in log delta from the table
    (deltas, omega_Ts), e.g. the omega_T_delta dataset. NaN where the root leaves the table."""
    deltas, omega_Ts = np.asarray(deltas, float), np.asarray(omega_Ts, float)
    keep = np.isfinite(omega_Ts)
    order = np.argsort(deltas[keep])
    log_delta, w_T = np.log(deltas[keep][order]), omega_Ts[keep][order]

    def excess(w):   # increasing in w: delta_eff grows with w, omega_T falls with delta
        d = euler_delta_eff(p, w, dt)
        if d <= 0 or math.log(d) < log_delta[0]:
            return -math.inf
        return w - float(np.interp(math.log(d), log_delta, w_T))

    lo, hi = float(w_T.min()), float(w_T.max())
    if not excess(lo) <= 0 <= excess(hi):
        return math.nan
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if excess(mid) < 0 else (lo, mid)
    return 0.5 * (lo + hi)


def escape_action(p: Params, omega, linear=False, eps=1e-3, n_theta=240, h=0.02, t_max=None) -> float:
    """S_esc: the Freidlin-Wentzell quasi-potential from the continuous-flow focus to the wall v = 0, the
    exponent of the escape rate h ~ exp(-S_esc / Delta^2) as Delta -> 0.

    The noise drives v alone, dv = f dt + Delta dW, dphi = (omega - v) dt, so the action of a path is
    (1/2) int (dv/dt - f)^2 dt and its Hamiltonian H = p_v (f + p_v / 2) + p_phi (omega - v). The optimal
    escape is a zero-energy trajectory of H leaving the focus on its unstable manifold (shooting): started on
    the small ellipse U = eps^2 of the linearised quasi-potential U = gamma (u^2 + k y^2), with p = grad U,
    and followed by RK4 (step h) to v = 0, where S = eps^2 + int p . dx. The minimum over the starting angle
    (a scan of n_theta, refined twice about the best) is S_esc. For the linearised drift (linear=True) it is
    exactly gamma omega^2, E_b/T times Delta^2: the shooting gives it to 1.3e-4 at the default step and
    scan, 3e-5 at h = 0.01 and 720 angles (tests/test_escape.py).
    """
    gamma, k = p.linearised(omega)
    phi_CF = float(p.phi_CF(omega))
    t_max = t_max if t_max is not None else 40.0 / gamma   # the path's energy grows as exp(gamma t) from eps^2

    from .shooting import escape_shots   # numba: only where an action is computed

    def shoot(theta):
        return escape_shots(theta, float(omega), gamma, k, phi_CF, p.tan_phi_d, p.dOm, linear, eps, h,
                            int(t_max / h))

    theta = np.linspace(0.0, 2 * math.pi, n_theta, endpoint=False)
    S = shoot(theta)
    width = 2 * math.pi / n_theta
    for _ in range(2):   # refine about the best angle
        centre = theta[np.argmin(S)]
        theta = centre + np.linspace(-width, width, 41)
        S = shoot(theta)
        width /= 20
    return float(np.min(S))


# ---------------------------------------------------------------------------------------------
# Capture (issue 21, item 4): an avalanche released at (0, phi_s) below omega_T stops; noise can carry it
# into the basin of continuous flow. The basin's edge is the orbit that grazes the wall v = 0 where the
# drift vanishes, at phi_d: points inside it never reach the wall, points outside do.

def _drift_flow(p: Params, omega, sign=1.0):
    """The noiseless Eqs. (4)-(5), (v, phi) -> (dv/dt, dphi/dt), forward (sign 1) or backward in time."""
    def F(v, phi):
        return sign * p.drift(v, phi), sign * (omega - v)
    return F


def _rk4(F, x, h, inputs=None):
    """One RK4 step of the list of states x (numbers or arrays); F takes the first `inputs` of them (all by
    default) and returns every derivative, so that an integral (the action) rides along."""
    n = len(x) if inputs is None else inputs
    k1 = F(*x[:n])
    k2 = F(*[a + 0.5 * h * b for a, b in zip(x[:n], k1)])
    k3 = F(*[a + 0.5 * h * b for a, b in zip(x[:n], k2)])
    k4 = F(*[a + h * b for a, b in zip(x[:n], k3)])
    return [a + h / 6 * (b1 + 2 * b2 + 2 * b3 + b4) for a, b1, b2, b3, b4 in zip(x, k1, k2, k3, k4)]


def basin_edge(p: Params, omega, h=1e-3, t_max=400.0):
    """The edge of the continuous-flow basin: (v, phi) along the grazing orbit, from where it leaves the
    wall at (0, phi_g) to where it touches it at (0, phi_d), and phi_g.

    Followed backward from the graze, the orbit spirals away from the stable focus until it meets the
    wall again, at phi_g. The orbit and the wall between phi_d and phi_g enclose the basin: an avalanche
    from rest is captured exactly when phi_s <= phi_g, so phi_g(omega_T) = phi_s (to 6e-8 at the
    paper's parameters, tests/test_escape.py). Raises ValueError when the orbit does not return within
    t_max (no basin bounded by the wall: the focus is unstable or an unstable cycle bounds it).
    """
    F = _drift_flow(p, omega, sign=-1.0)
    x = [0.0, p.phi_d]
    v, phi = [0.0], [p.phi_d]
    for _ in range(int(t_max / h)):
        new = _rk4(F, x, h)
        if new[0] <= 0.0 and len(v) > 10:
            w = x[0] / (x[0] - new[0])
            phi_g = x[1] + w * (new[1] - x[1])
            return np.array([0.0, *v[::-1]]), np.array([phi_g, *phi[::-1]]), phi_g
        x = new
        v.append(x[0])
        phi.append(x[1])
    raise ValueError(f"omega = {omega}: the grazing orbit does not return to the wall within t = {t_max}")


def _edge_polar(p: Params, omega):
    """The basin's edge (the grazing orbit and the wall between phi_d and phi_g) as (angle, radius) about the
    focus (v, phi) = (omega, phi_CF), sorted by angle, the angle atan2(v - omega, phi - phi_CF); and phi_g.
    Raises ValueError unless the basin is star-shaped about the focus (each angle meets the edge once)."""
    v, phi, phi_g = basin_edge(p, omega)
    wall = np.linspace(p.phi_d, phi_g, 202)[1:-1]
    V, P = np.concatenate([v, np.zeros_like(wall)]), np.concatenate([phi, wall])
    c = float(p.phi_CF(omega))
    theta, r = np.arctan2(V - omega, P - c), np.hypot(V - omega, P - c)
    turn = np.diff(np.unwrap(theta))
    if not ((turn > 0).all() or (turn < 0).all()):
        raise ValueError(f"omega = {omega}: the basin is not star-shaped about the focus")
    order = np.argsort(theta)
    return theta[order], r[order], phi_g


def basin_radii(p: Params, omega, n=720) -> np.ndarray:
    """The basin edge's radius about the focus at n angles evenly spaced from -pi, for splitting.basin_depth."""
    theta, r, _ = _edge_polar(p, omega)
    return np.interp(-math.pi + 2 * math.pi * np.arange(n) / n, theta, r, period=2 * math.pi)


def _periodic(xp, fp, period):
    """xp and fp as np.interp(x, xp, fp, period=period) prepares them: xp mod period, sorted, and one point
    more at each end from the other (numpy's function_base.interp), for shooting._interp."""
    xp = np.asarray(xp, float) % period
    order = np.argsort(xp)
    xp, fp = xp[order], np.asarray(fp, float)[order]
    return np.concatenate((xp[-1:] - period, xp, xp[0:1] + period)), np.concatenate((fp[-1:], fp, fp[0:1]))


def capture_action(p: Params, omega, h=0.005, n=200, p_max=0.3, t_max=60.0, refinements=4) -> float:
    """S_cap: the Freidlin-Wentzell action for an avalanche released at (0, phi_s) to enter the basin of
    continuous flow, the exponent of the capture probability 1 - p_short ~ exp(-S_cap / Delta^2) below
    omega_T; 0 at and above omega_T, where the noiseless avalanche is captured.

    Convention as escape_action's: the action is (1/2) int (dv/dt - f)^2 dt, and a free end time makes
    the optimal path a zero-energy trajectory of H = p_v (f + p_v / 2) + p_phi (omega - v), so that
    p . dx/dt = p_v^2 / 2 and p_phi(0) follows from p_v(0). The one-parameter family in p_v(0) is shot
    by RK4 (step h) until it enters the basin (S there) or reaches the wall (lost). The action grows from
    the momentum at which the family first touches the basin's edge, so the minimum sits on that
    threshold: a scan of n momenta in [-p_max, p_max] brackets it, and each refinement narrows it 40-fold.
    """
    found = _capture_optimum(p, omega, h, n, p_max, t_max, refinements)
    return 0.0 if found is None else found[1]


def capture_instanton(p: Params, omega, h=0.005, n=200, p_max=0.3, t_max=60.0, refinements=4) -> np.ndarray:
    """The optimal path of capture_action (same arguments): (steps, 5) rows of (v, phi, p_v, p_phi, S) every h
    from release to the first step inside the basin. p = (p_v, p_phi) is the gradient of the action from
    release, so S + p . (x - x_j) is the action near the path's point j (splitting.instanton_table).
    Raises ValueError at and above omega_T, where no fluctuation is needed."""
    from .shooting import capture_path

    found = _capture_optimum(p, omega, h, n, p_max, t_max, refinements)
    if found is None:
        raise ValueError(f"omega = {omega}: the noiseless avalanche is captured (omega_T or above)")
    args = found[2]
    path = capture_path(found[0], *args)
    if not path[-1, 0] > 0.0:
        raise ValueError(f"omega = {omega}: the optimal path reaches the wall before the basin")
    return path


def _capture_optimum(p, omega, h, n, p_max, t_max, refinements):
    """(p_v(0), S_cap, shooting arguments) of capture_action's optimum; None where phi_g >= phi_s."""
    theta_edge, r_edge, phi_g = _edge_polar(p, omega)
    if phi_g >= p.phi_s:
        return None
    from .shooting import capture_shots   # numba: only where an action is computed

    f0 = float(p.drift(0.0, p.phi_s))
    xp, fp = _periodic(theta_edge, r_edge, 2 * math.pi)
    args = (float(omega), p.phi_s, f0, p.tan_phi_d, p.dOm, float(p.phi_CF(omega)), xp, fp, h, int(t_max / h))

    def shoot(pv0):
        return capture_shots(np.asarray(pv0, float), *args)

    pv0 = np.concatenate([-np.geomspace(p_max, 1e-7, n // 2), np.geomspace(1e-7, p_max, n // 2)])
    S = shoot(pv0)
    if not np.isfinite(S).any():
        raise ValueError(f"omega = {omega}: no path of |p_v(0)| <= {p_max} enters the basin")
    best = int(np.argmin(S))
    # the threshold: the neighbour of the best on the side where paths are lost
    lost = best - 1 if best > 0 and not np.isfinite(S[best - 1]) else best + 1
    if not 0 <= lost < len(S) or np.isfinite(S[lost]):
        return float(pv0[best]), float(S[best]), args   # the minimum is interior: no threshold to refine
    a, b, S_b = pv0[lost], pv0[best], S[best]   # a lost, b captured
    for _ in range(refinements):  # each shot narrows the bracket 40-fold
        trial = np.linspace(a, b, 41)
        S_trial = shoot(trial)   # each member shot on its own: S_b is what shooting b alone gives
        first = int(np.argmax(np.isfinite(S_trial)))
        a, b, S_b = trial[first - 1], trial[first], S_trial[first]
    return float(b), float(S_b), args


def boundary_omega(p: Params, lo=0.08, hi=0.20, xtol=1e-4, gaps=None) -> tuple[float, float]:
    """omega* where S_cap = S_esc, and the action there: the limit of the phase boundary f_CF = 1/2 as
    Delta -> 0, where both rates are activated and the smaller action wins. S_cap - S_esc falls through 0
    between lo and hi (S_cap falls to 0 at omega_T, S_esc grows as gamma omega^2); regula falsi with the
    Illinois correction, until a step moves omega by less than xtol. gaps: S_cap - S_esc at lo and hi where
    the caller has them (a grid), not computed again."""
    def gap(w):
        S_esc = escape_action(p, w)
        return capture_action(p, w) - S_esc, S_esc

    a, b = lo, hi
    fa, fb = gaps if gaps is not None else (gap(a)[0], gap(b)[0])
    if not fa > 0 > fb:
        raise ValueError(f"S_cap - S_esc does not change sign between omega = {lo} and {hi}")
    side, last = 0, math.inf
    for _ in range(50):
        c = b - fb * (b - a) / (fb - fa)
        fc, S_esc = gap(c)
        if fc > 0:
            a, fa = c, fc
            fb, side = (0.5 * fb if side == -1 else fb), -1
        else:
            b, fb = c, fc
            fa, side = (0.5 * fa if side == 1 else fa), 1
        if abs(c - last) < xtol:
            break
        last = c
    return c, S_esc
