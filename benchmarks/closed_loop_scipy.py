"""The benchmark's closed loop one initial state at a time: scipy ``solve_ivp`` and a Python loop.

Both integrate the same 127-dimensional state ``(x1, x2, V, W, gamma, b)`` with a right-hand
side written in NumPy for one trajectory (the ENN's 25 nodes as small arrays), the way the loop
is written when each simulation is a separate call:

* `rollout_solve_ivp`: ``scipy.integrate.solve_ivp(method="RK23")``, the Bogacki-Shampine
  3(2) pair, forced to the fixed step ``dt`` (``first_step = max_step = dt`` and tolerances so
  loose that no step is rejected). This is **not** the toolkit's default scheme (explicit
  Euler): compare it only with ptsmc_jax run with ``diffrax.Bosh3()``, the same tableau. An
  adaptive RK45 would not be comparable at all: the switching term ``K sign(s)`` makes the
  right-hand side discontinuous on ``s = 0`` and step-size control grinds there. Settling
  and reaching times are taken from the solution on the step grid (``t_eval``).
* `rollout_python_euler`: explicit Euler in a Python ``for`` loop, the same scheme, step,
  metrics and divergence rule as the toolkit's default, so it is compared with it directly.
"""

import numpy as np
from closed_loop_common import CONSTANTS, PaperConstants, finalise_exit_time
from closed_loop_numpy import BatchResult, step_count
from scipy.integrate import solve_ivp


class _Loop:
    """The closed-loop right-hand side for one trajectory (state vector of length 2 + 5 j)."""

    def __init__(self, constants: PaperConstants):
        c = self.c = constants
        self.centres0, self.widths0 = c.enn_grid()
        self.j = self.centres0.shape[0]
        self.a1, self.b1 = c.law_coefficients(c.T1, c.eta1)
        self.a2, self.b2 = c.law_coefficients(c.T2, c.eta2)
        self.singular_coefficient = self.a1 * (1 - c.eta1)
        self.regular_coefficient = self.b1 * (1 + c.eta1)
        self.gravity_torque = c.mass * c.gravity * c.length

    def initial_state(self, x0) -> np.ndarray:
        j = self.j
        return np.concatenate(
            [np.asarray(x0, float), np.zeros(2 * j), self.centres0.ravel(), self.widths0]
        )

    def split(self, y):
        j = self.j
        return y[:2], y[2 : 2 + j], y[2 + j : 2 + 2 * j], y[2 + 2 * j : 4 * j + 2], y[4 * j + 2 :]

    def evaluate(self, t: float, y: np.ndarray) -> tuple[np.ndarray, float, float]:
        """``(dy/dt, e, s)`` at ``(t, y)``."""
        c = self.c
        x, amygdala, orbitofrontal, centres, widths = self.split(y)
        centres = centres.reshape(-1, 2)
        x1, x2 = x
        xd = np.sin(c.omega * t)
        xd_dot = c.omega * np.cos(c.omega * t)
        xd_ddot = -(c.omega**2) * xd
        e, edot = x1 - xd, x2 - xd_dot

        diff = x - centres
        distance2 = np.sum(diff**2, axis=1)
        g = np.exp(-distance2 / widths**2)
        weight = amygdala - orbitofrontal
        fhat = weight @ g

        abs_e = abs(e)
        s = edot + np.sign(e) * (self.a1 * abs_e ** (1 - c.eta1) + self.b1 * abs_e ** (1 + c.eta1))
        e_eta = abs_e**c.eta1
        numerator = self.singular_coefficient * edot
        if abs(numerator) > c.h * e_eta:
            singular = c.h * np.sign(numerator)
        else:
            singular = min(max(numerator * abs_e ** (-c.eta1), -c.h), c.h)
        regular = self.regular_coefficient * e_eta * edot
        abs_s = abs(s)
        reaching = np.sign(s) * (
            self.a2 * abs_s ** (1 - c.eta2) + self.b2 * abs_s ** (1 + c.eta2) + c.K
        )
        u = (xd_ddot - fhat - singular - regular - reaching) * c.inertia

        if abs(x2) >= c.threshold:
            friction = c.coulomb * np.exp(-c.decay * abs(x2)) * np.sign(x2)
        else:
            friction = c.static * np.sign(x2)
        x2_dot = (u - c.damping * x2 - self.gravity_torque * np.cos(x1) - friction) / c.inertia

        weighted = weight * g
        inv_b2 = 1.0 / widths**2
        d_centres = (2.0 * weighted * inv_b2)[:, None] * diff
        d_widths = 2.0 * weighted * distance2 * inv_b2 / widths
        dy = np.concatenate(
            [
                [x2, x2_dot],
                c.lambda1 * max(s, 0.0) * g,
                -c.lambda2 * s * g,
                (c.lambda3 * s * d_centres).ravel(),
                c.lambda4 * s * d_widths,
            ]
        )
        return dy, e, s


def rollout_python_euler(
    x0: np.ndarray, t1: float, dt: float, *, constants: PaperConstants = CONSTANTS
) -> BatchResult:
    """Explicit Euler, one Python loop per initial state (rows of ``x0``), float64."""
    loop = _Loop(constants)
    steps = step_count(t1, dt)
    n = len(x0)
    final_state = np.empty((n, 2))
    error_exit, sliding_exit = np.zeros(n), np.zeros(n)
    dead = np.zeros(n, bool)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        for i in range(n):
            y = loop.initial_state(x0[i])
            for k in range(steps + 1):
                t = k * dt
                dy, e, s = loop.evaluate(t, y)
                if abs(e) > constants.tolerance:
                    error_exit[i] = t + dt
                if abs(s) > constants.tolerance:
                    sliding_exit[i] = t + dt
                if k == steps:
                    break
                new_y = y + dt * dy
                if not np.all(np.abs(new_y) <= constants.state_bound):  # False for NaN too
                    dead[i] = True
                    break
                y = new_y
            final_state[i] = y[:2]
    return BatchResult(
        final_state=final_state,
        settling_time=finalise_exit_time(error_exit, t1, dt),
        reaching_time=finalise_exit_time(sliding_exit, t1, dt),
        diverged=dead,
    )


def rollout_solve_ivp(
    x0: np.ndarray, t1: float, dt: float, *, constants: PaperConstants = CONSTANTS
) -> BatchResult:
    """``solve_ivp(method="RK23")`` at the fixed step ``dt``, one call per initial state."""
    loop = _Loop(constants)
    steps = step_count(t1, dt)
    grid = np.arange(steps + 1) * dt
    n = len(x0)
    final_state = np.empty((n, 2))
    settling, reaching = np.empty(n), np.empty(n)
    dead = np.zeros(n, bool)
    rhs = lambda t, y: loop.evaluate(t, y)[0]
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        for i in range(n):
            solution = solve_ivp(
                rhs,
                (0.0, t1),
                loop.initial_state(x0[i]),
                method="RK23",
                t_eval=grid,
                first_step=dt,
                max_step=dt,
                rtol=1e3,  # no step is ever rejected: the step is dt throughout
                atol=1e12,
            )
            ys = solution.y
            if not solution.success or ys.shape[1] != grid.size or not np.all(np.isfinite(ys)):
                dead[i] = True
                final_state[i] = np.nan
                settling[i] = reaching[i] = np.inf
                continue
            final_state[i] = ys[:2, -1]
            observed = np.array([loop.evaluate(t, y)[1:] for t, y in zip(grid, ys.T, strict=True)])
            outside_e = np.flatnonzero(np.abs(observed[:, 0]) > constants.tolerance)
            outside_s = np.flatnonzero(np.abs(observed[:, 1]) > constants.tolerance)
            e_exit = grid[outside_e[-1]] + dt if outside_e.size else 0.0
            s_exit = grid[outside_s[-1]] + dt if outside_s.size else 0.0
            settling[i] = finalise_exit_time(np.asarray(e_exit), t1, dt)
            reaching[i] = finalise_exit_time(np.asarray(s_exit), t1, dt)
    return BatchResult(
        final_state=final_state, settling_time=settling, reaching_time=reaching, diverged=dead
    )
