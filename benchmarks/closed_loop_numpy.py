"""The benchmark's closed loop in NumPy, vectorised over initial states (explicit Euler).

This is how the loop is written without the toolkit: every signal is an array over the batch
of initial states, the ENN's parameters are ``(n, 25)`` and ``(n, 25, 2)`` arrays, the
adaptive laws (34)-(37) are written out by hand, and the time loop is a Python ``for``.
Same scheme, step, metrics and divergence rule as ``ptsmc_jax.integrate`` with
``diffrax.Euler``: the state is frozen at the first step that makes it non-finite or larger
than ``state_bound``; settling and reaching times are the times after the last sample (steps
0..N) with ``|e|`` or ``|s|`` above the tolerance.
"""

from typing import NamedTuple

import numpy as np
from closed_loop_common import CONSTANTS, PaperConstants, finalise_exit_time


class BatchResult(NamedTuple):
    """What every implementation returns for a batch of initial states."""

    final_state: np.ndarray  # (n, 2) plant state at t1
    settling_time: np.ndarray  # (n,)
    reaching_time: np.ndarray  # (n,)
    diverged: np.ndarray  # (n,) bool


def step_count(t1: float, dt: float) -> int:
    """``N = t1 / dt``, which must be a positive integer."""
    steps = round(t1 / dt)
    if steps < 1 or abs(steps * dt - t1) > 1e-9 * max(t1, 1.0):
        raise ValueError(f"t1 / dt = {t1 / dt} must be a positive integer")
    return steps


def rollout_numpy(
    x0: np.ndarray,
    t1: float,
    dt: float,
    *,
    dtype=np.float64,
    constants: PaperConstants = CONSTANTS,
) -> BatchResult:
    """Roll the closed loop out from every row of ``x0`` (shape ``(n, 2)``) over ``[0, t1]``."""
    c = constants
    steps = step_count(t1, dt)
    x = np.array(x0, dtype=dtype)
    n = x.shape[0]
    centres0, widths0 = c.enn_grid()
    j = centres0.shape[0]
    amygdala = np.zeros((n, j), dtype)  # V
    orbitofrontal = np.zeros((n, j), dtype)  # W
    centres = np.broadcast_to(centres0.astype(dtype), (n, j, 2)).copy()  # gamma
    widths = np.broadcast_to(widths0.astype(dtype), (n, j)).copy()  # b
    error_exit = np.zeros(n, dtype)
    sliding_exit = np.zeros(n, dtype)
    alive = np.ones(n, dtype=bool)

    inertia = c.inertia
    a1, b1 = c.law_coefficients(c.T1, c.eta1)
    a2, b2 = c.law_coefficients(c.T2, c.eta2)
    singular_coefficient = a1 * (1 - c.eta1)
    regular_coefficient = b1 * (1 + c.eta1)
    gravity_torque = c.mass * c.gravity * c.length

    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        for k in range(steps + 1):
            t = k * dt
            xd = np.sin(c.omega * t)
            xd_dot = c.omega * np.cos(c.omega * t)
            xd_ddot = -(c.omega**2) * xd
            x1, x2 = x[:, 0], x[:, 1]
            e = x1 - xd
            edot = x2 - xd_dot

            # ENN (12)-(15): fhat = (V - W)^T g.
            diff = x[:, None, :] - centres
            distance2 = np.sum(diff**2, axis=-1)
            g = np.exp(-distance2 / widths**2)
            fhat = np.sum((amygdala - orbitofrontal) * g, axis=1)

            # Surface (7), its saturated singular rate term (8), (10), reaching law (25).
            abs_e = np.abs(e)
            s = edot + np.sign(e) * (a1 * abs_e ** (1 - c.eta1) + b1 * abs_e ** (1 + c.eta1))
            e_eta = abs_e**c.eta1
            numerator = singular_coefficient * edot
            saturated = np.abs(numerator) > c.h * e_eta
            unsaturated = numerator * np.where(saturated, 1.0, abs_e) ** (-c.eta1)
            singular = np.where(
                saturated, c.h * np.sign(numerator), np.clip(unsaturated, -c.h, c.h)
            )
            regular = regular_coefficient * e_eta * edot
            abs_s = np.abs(s)
            reaching = np.sign(s) * (a2 * abs_s ** (1 - c.eta2) + b2 * abs_s ** (1 + c.eta2) + c.K)
            u = (xd_ddot - fhat - singular - regular - reaching) * inertia  # divide by g = 1/I

            error_exit = np.where(alive & (abs_e > c.tolerance), t + dt, error_exit)
            sliding_exit = np.where(alive & (abs_s > c.tolerance), t + dt, sliding_exit)
            if k == steps:
                break

            # Arm (47) with friction (48)-(49).
            friction = np.where(
                np.abs(x2) >= c.threshold,
                c.coulomb * np.exp(-c.decay * np.abs(x2)) * np.sign(x2),
                c.static * np.sign(x2),
            )
            x2_dot = (u - c.damping * x2 - gravity_torque * np.cos(x1) - friction) / inertia

            # Adaptive laws (34)-(37): gradients of fhat written out by hand (20)-(21).
            weighted = (amygdala - orbitofrontal) * g
            inv_b2 = 1.0 / widths**2
            d_centres = (2.0 * weighted * inv_b2)[:, :, None] * diff
            d_widths = 2.0 * weighted * distance2 * inv_b2 / widths
            s_col = s[:, None]

            new_x = x + dt * np.stack([x2, x2_dot], axis=1)
            new_amygdala = amygdala + dt * c.lambda1 * np.maximum(s_col, 0.0) * g
            new_orbitofrontal = orbitofrontal - dt * c.lambda2 * s_col * g
            new_centres = centres + dt * c.lambda3 * s[:, None, None] * d_centres
            new_widths = widths + dt * c.lambda4 * s_col * d_widths

            ok = np.ones(n, dtype=bool)
            for leaf in (new_x, new_amygdala, new_orbitofrontal, new_widths):
                ok &= np.all(np.isfinite(leaf) & (np.abs(leaf) <= c.state_bound), axis=1)
            ok &= np.all(np.isfinite(new_centres) & (np.abs(new_centres) <= c.state_bound), (1, 2))
            keep = alive & ok
            alive = keep
            x = np.where(keep[:, None], new_x, x)
            amygdala = np.where(keep[:, None], new_amygdala, amygdala)
            orbitofrontal = np.where(keep[:, None], new_orbitofrontal, orbitofrontal)
            centres = np.where(keep[:, None, None], new_centres, centres)
            widths = np.where(keep[:, None], new_widths, widths)

    return BatchResult(
        final_state=x,
        settling_time=finalise_exit_time(error_exit, t1, dt),
        reaching_time=finalise_exit_time(sliding_exit, t1, dt),
        diverged=~alive,
    )
