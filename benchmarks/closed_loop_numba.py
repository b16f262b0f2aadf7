"""The benchmark's closed loop in numba: a compiled loop per initial state, ``prange`` over states.

This is the fast hand-written baseline: scalar code per trajectory (the ENN's 25 nodes in an
inner loop), the adaptive laws (34)-(37) written out by hand, parallel over initial states
with ``numba.prange``. Same scheme (explicit Euler), step, metrics and divergence rule as
``ptsmc_jax.integrate`` with ``diffrax.Euler``. Compiled with numba's defaults (no
``fastmath``), so the floating-point semantics are IEEE like the other implementations.
Needs the optional extra ``pip install ptsmc_jax[numba]``.
"""

import math

import numba  # pyright: ignore[reportMissingImports]  (the optional "numba" extra)
import numpy as np
from closed_loop_common import CONSTANTS, PaperConstants, finalise_exit_time
from closed_loop_numpy import BatchResult, step_count


@numba.njit(parallel=True, cache=False)
def _rollout_kernel(
    x0, centres0, widths0, steps, dt, p, final_state, error_exit, sliding_exit, dead
):
    (
        inertia,
        a1,
        b1,
        a2,
        b2,
        singular_coefficient,
        regular_coefficient,
        eta1,
        eta2,
        h,
        gain,
        omega,
        damping,
        gravity_torque,
        coulomb,
        static,
        decay,
        threshold,
        lambda1,
        lambda2,
        lambda3,
        lambda4,
        tolerance,
        state_bound,
    ) = p
    n = x0.shape[0]
    j = centres0.shape[0]
    for i in numba.prange(n):
        x1 = x0[i, 0]
        x2 = x0[i, 1]
        amygdala = np.zeros(j, x0.dtype)
        orbitofrontal = np.zeros(j, x0.dtype)
        centres = centres0.copy()
        widths = widths0.copy()
        g = np.empty(j, x0.dtype)
        distance2 = np.empty(j, x0.dtype)
        e_exit = 0.0
        s_exit = 0.0
        alive = True
        for k in range(steps + 1):
            t = k * dt
            xd = math.sin(omega * t)
            xd_dot = omega * math.cos(omega * t)
            xd_ddot = -(omega**2) * xd
            e = x1 - xd
            edot = x2 - xd_dot

            fhat = 0.0
            for m in range(j):
                d0 = x1 - centres[m, 0]
                d1 = x2 - centres[m, 1]
                distance2[m] = d0 * d0 + d1 * d1
                g[m] = math.exp(-distance2[m] / (widths[m] * widths[m]))
                fhat += (amygdala[m] - orbitofrontal[m]) * g[m]

            abs_e = abs(e)
            sign_e = np.sign(e)
            s = edot + sign_e * (a1 * abs_e ** (1 - eta1) + b1 * abs_e ** (1 + eta1))
            e_eta = abs_e**eta1
            numerator = singular_coefficient * edot
            if abs(numerator) > h * e_eta:
                singular = h * np.sign(numerator)
            else:
                singular = min(max(numerator * abs_e ** (-eta1), -h), h)
            regular = regular_coefficient * e_eta * edot
            abs_s = abs(s)
            reaching = np.sign(s) * (a2 * abs_s ** (1 - eta2) + b2 * abs_s ** (1 + eta2) + gain)
            u = (xd_ddot - fhat - singular - regular - reaching) * inertia

            if abs_e > tolerance:
                e_exit = t + dt
            if abs_s > tolerance:
                s_exit = t + dt
            if k == steps:
                break

            if abs(x2) >= threshold:
                friction = coulomb * math.exp(-decay * abs(x2)) * np.sign(x2)
            else:
                friction = static * np.sign(x2)
            x2_dot = (u - damping * x2 - gravity_torque * math.cos(x1) - friction) / inertia

            new_x1 = x1 + dt * x2
            new_x2 = x2 + dt * x2_dot
            ok = abs(new_x1) <= state_bound and abs(new_x2) <= state_bound  # False for NaN
            positive_s = max(s, 0.0)
            for m in range(j):
                weighted = (amygdala[m] - orbitofrontal[m]) * g[m]
                inv_b2 = 1.0 / (widths[m] * widths[m])
                common = dt * lambda3 * s * 2.0 * weighted * inv_b2
                c0 = centres[m, 0] + common * (x1 - centres[m, 0])
                c1 = centres[m, 1] + common * (x2 - centres[m, 1])
                b = (
                    widths[m]
                    + dt * lambda4 * s * 2.0 * weighted * distance2[m] * inv_b2 / widths[m]
                )
                v = amygdala[m] + dt * lambda1 * positive_s * g[m]
                w = orbitofrontal[m] - dt * lambda2 * s * g[m]
                ok = ok and abs(c0) <= state_bound and abs(c1) <= state_bound
                ok = ok and abs(b) <= state_bound and abs(v) <= state_bound
                ok = ok and abs(w) <= state_bound
                # Written in place: a failed step is caught at the next check and the
                # trajectory stops there (the other implementations freeze the last good state).
                centres[m, 0] = c0
                centres[m, 1] = c1
                widths[m] = b
                amygdala[m] = v
                orbitofrontal[m] = w
            if not ok:
                alive = False
                break
            x1 = new_x1
            x2 = new_x2
        final_state[i, 0] = x1
        final_state[i, 1] = x2
        error_exit[i] = e_exit
        sliding_exit[i] = s_exit
        dead[i] = not alive


def _parameters(c: PaperConstants) -> tuple:
    a1, b1 = c.law_coefficients(c.T1, c.eta1)
    a2, b2 = c.law_coefficients(c.T2, c.eta2)
    return (
        c.inertia,
        a1,
        b1,
        a2,
        b2,
        a1 * (1 - c.eta1),
        b1 * (1 + c.eta1),
        c.eta1,
        c.eta2,
        c.h,
        c.K,
        c.omega,
        c.damping,
        c.mass * c.gravity * c.length,
        c.coulomb,
        c.static,
        c.decay,
        c.threshold,
        c.lambda1,
        c.lambda2,
        c.lambda3,
        c.lambda4,
        c.tolerance,
        c.state_bound,
    )


def rollout_numba(
    x0: np.ndarray,
    t1: float,
    dt: float,
    *,
    constants: PaperConstants = CONSTANTS,
) -> BatchResult:
    """Roll the closed loop out from every row of ``x0`` (shape ``(n, 2)``) over ``[0, t1]``.

    float64 throughout. The first call compiles the kernel (time it on a tiny input to
    separate the compile time from the run time).
    """
    dtype = np.float64
    steps = step_count(t1, dt)
    x0 = np.ascontiguousarray(x0, dtype=dtype)
    n = x0.shape[0]
    centres, widths = constants.enn_grid()
    final_state = np.empty((n, 2), dtype)
    error_exit = np.empty(n, dtype)
    sliding_exit = np.empty(n, dtype)
    dead = np.empty(n, np.bool_)
    params = tuple(dtype(v) for v in _parameters(constants))
    _rollout_kernel(
        x0,
        centres.astype(dtype),
        widths.astype(dtype),
        steps,
        dtype(dt),
        params,
        final_state,
        error_exit,
        sliding_exit,
        dead,
    )
    return BatchResult(
        final_state=final_state,
        settling_time=finalise_exit_time(error_exit, t1, dt),
        reaching_time=finalise_exit_time(sliding_exit, t1, dt),
        diverged=dead,
    )
