"""The implicit (backward-Euler) discretisation of a reaching law's set-valued sign.

For ``s' = -r(s)``, ``r(s) = c(s) + k Sgn(s)`` (`AbstractReachingLaw.continuous` and
``switching_gain``), one backward-Euler step of length ``h`` from ``s`` chooses the reaching
term from the *next* sliding variable, ``s_next = s - h r(s_next)``, with ``Sgn`` the
set-valued sign (``Sgn(0) = [-1, 1]``). Because ``c`` is odd and nondecreasing the step has
exactly one solution: ``s_next = 0`` where ``|s| <= h k``, otherwise ``s_next = sign(s) rho``
with ``rho > 0`` the root of ``rho + h c(rho) = |s| - h k``, whose left side increases
strictly. The applied term is ``(s - s_next) / h``: ``k sat(s / (h k))`` for ``c = 0`` (a
projection onto ``[-hk, hk]``), a saturation whose layer comes from the step, not from a
tuned boundary layer.
"""

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike

from ._reaching import AbstractReachingLaw

#: The most Newton steps of the root (each safeguarded by bisection on the bracket
#: ``[0, |s| - hk]``); it stops earlier where every step has converged to rounding, from the
#: secant start in about five. The tests check the residual over sixteen decades of ``s``.
NEWTON_STEPS = 40


def _stop_gradient(tree):
    return jax.tree.map(lambda x: jax.lax.stop_gradient(x) if eqx.is_array(x) else x, tree)


def _residual(law: AbstractReachingLaw, rho: Array, target: Array, step: Array) -> Array:
    return rho + step * law.continuous(rho) - target


def _root(law: AbstractReachingLaw, target: Array, step: Array) -> Array:
    """``rho`` in ``[0, target]`` with ``rho + step c(rho) = target`` (``target > 0``):
    Newton's method, falling back to bisection where a step would leave the bracket."""

    def slope(rho):
        return jax.jvp(lambda r: _residual(law, r, target, step), (rho,), (jnp.ones_like(rho),))

    upper_value = step * law.continuous(target)
    # The secant between F(0) = -target and F(target) = step c(target) starts Newton inside.
    start = target * target / (target + upper_value)

    def body(carry):
        count, rho, lower, upper, _ = carry
        value, derivative = slope(rho)
        lower = jnp.where(value < 0, rho, lower)
        upper = jnp.where(value > 0, rho, upper)
        safe = jnp.where(derivative > 0, derivative, 1.0)
        newton = rho - value / safe
        inside = (derivative > 0) & (newton > lower) & (newton < upper)
        new = jnp.where(value == 0, rho, jnp.where(inside, newton, 0.5 * (lower + upper)))
        tiny = 4 * jnp.finfo(new.dtype).eps * jnp.maximum(jnp.abs(new), jnp.finfo(new.dtype).tiny)
        converged = jnp.all((jnp.abs(new - rho) <= tiny) | (upper - lower <= tiny))
        return count + 1, new, lower, upper, converged

    def running(carry):
        count, _, _, _, converged = carry
        return (count < NEWTON_STEPS) & ~converged

    zero = jnp.zeros_like(target)
    start_carry = (jnp.asarray(0), start, zero, target, jnp.asarray(False))
    _, rho, _, _, _ = jax.lax.while_loop(running, body, start_carry)
    return rho


def implicit_reaching_term(law: AbstractReachingLaw, s: ArrayLike, step: ArrayLike) -> Array:
    """The reaching term of one backward-Euler step of ``s' = -r(s)`` of length ``step``.

        s_next = s - h (c(s_next) + k Sgn(s_next))
        r_h(s) = (s - s_next) / h = s / h                    if |s| <= h k
                                  = sign(s) (c(rho) + k)      otherwise, rho + h c(rho) = |s| - h k

    ``c`` is ``law.continuous`` (``phi(s; T2, eta2)`` of (25), the powers of (51), ``rate s``)
    and ``k`` its ``switching_gain``; nothing here knows their formulas. Element-wise
    (one root per joint), traceable, vmappable. As ``h -> 0`` it tends to ``r(s)`` with the
    hard sign, whatever the law's own switching function.

    Differentiable by the implicit function theorem: the root is computed without gradients
    and then corrected by one Newton step whose derivative is ``-F_theta / F_rho``, with
    ``F(rho; theta) = rho + h c(rho; theta) - |s| + h k`` (the value moves by rounding only),
    so forward and reverse mode see ``d rho = -(dF / F_rho)`` and never differentiate
    through the iterations.
    """
    s, step = jnp.asarray(s), jnp.asarray(step)
    gain = law.switching_gain
    target = jnp.abs(s) - step * gain
    moving = target > 0
    safe_target = jnp.where(moving, target, jnp.ones_like(target))
    frozen_law, frozen_target, frozen_step = _stop_gradient((law, safe_target, step))
    rho0 = jax.lax.stop_gradient(_root(frozen_law, frozen_target, frozen_step))
    _, derivative = jax.jvp(
        lambda r: _residual(frozen_law, r, frozen_target, frozen_step),
        (rho0,),
        (jnp.ones_like(rho0),),
    )
    rho = rho0 - _residual(law, rho0, safe_target, step) / derivative
    outside = jnp.sign(s) * (law.continuous(rho) + gain)
    return jnp.where(moving, outside, s / step)


def reaching_term(law: AbstractReachingLaw, s: ArrayLike, step: ArrayLike | None = None) -> Array:
    """The reaching term a controller applies: ``r(s)`` as written for ``step`` ``None`` (the
    explicit discretisation), else its backward-Euler term ``r_h(s)``
    (`implicit_reaching_term`) over the step ``h``."""
    return law(s) if step is None else implicit_reaching_term(law, s, step)
