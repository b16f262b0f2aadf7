"""Controllers: compositions of a sliding surface, a saturation and a reaching law, (24)."""

import abc
import inspect
from typing import ClassVar, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.core import Tracer
from jaxtyping import Array, ArrayLike

from .._core._validation import check_instance, check_interval, check_positive, real_array
from ._constraints import Declarations, ParameterInfo, parameter
from ._functions import AbstractSwitching, HardSign, abs_power, signed_power
from ._implicit import implicit_reaching_term, reaching_term
from ._laws import LAW_HINT, AbstractPredefinedTimeLaw
from ._reaching import (
    SWITCHING_HINT,
    AbstractReachingLaw,
    ConstantRateReachingLaw,
    FixedTimeReachingLaw,
    LawReachingLaw,
    PredefinedTimeReachingLaw,
)
from ._surface import (
    AbstractSurface,
    FixedTimeSurface,
    LawSurface,
    LinearSurface,
    PredefinedTimeSurface,
)


def _switching(switching: AbstractSwitching | None) -> AbstractSwitching:
    """The factories' ``switching``: ``HardSign()`` for ``None``, else checked."""
    if switching is None:
        return HardSign()
    check_instance("switching", switching, AbstractSwitching, hint=SWITCHING_HINT)
    return switching


class ControlOutput(NamedTuple):
    """The control input and the sliding variable it was computed from."""

    control: Array
    sliding: Array


class AbstractController(eqx.Module):
    """A tracking controller for plants of the form (5).

    Called with the tracking error ``e``, its rate ``e'`` (6), the reference acceleration
    ``xd''``, the approximation ``fhat`` of the unknown ``f`` and the known gain ``g``.
    Its reaching law ``r(s)`` enters the control as ``-r(s)/g``.

    Its named, tunable parameters are the leaves declared with `parameter` in its fields and
    in theirs (the surface's, the reaching law's; `declared_parameters`).
    """

    reaching_law: eqx.AbstractVar[AbstractReachingLaw]

    #: Whether the control depends on time: then the closed loop calls it with ``t=t`` as a
    #: keyword after the other arguments (`PrescribedTimeController`); the others are called
    #: without it.
    time_varying: ClassVar[bool] = False

    def check_scalar_gains(self) -> None:
        """Raise ``ValueError`` unless every gain (inexact-array leaf) is a scalar.

        The control (24) of one closed loop takes scalar gains. Array-valued gains are a batch
        of controllers (as ``eqx.filter_vmap`` builds and consumes them): vmap the rollout
        over the batch, inside which every gain is a scalar again. `ClosedLoop.evaluate`
        calls this (at trace time under ``jit``), so a batch passed to a single rollout is
        refused with the gain named instead of failing inside the integrator.
        """
        gains = eqx.filter(self, eqx.is_inexact_array)
        for path, leaf in jax.tree_util.tree_leaves_with_path(gains):
            if jnp.shape(leaf) != ():
                name = jax.tree_util.keystr(path).lstrip(".")
                # Under jit the value is a tracer: only its shape is known.
                value = "" if isinstance(leaf, Tracer) else f" = {np.asarray(leaf)}"
                raise ValueError(
                    f"controller gain {name}{value} of shape {jnp.shape(leaf)} is not "
                    "allowed: a rollout needs scalar gains; for a batch of controllers, vmap "
                    "the rollout over them (eqx.filter_vmap)"
                )

    def hidden_chattering_rate(self, s: ArrayLike, input_gain: ArrayLike, dt: float) -> Array:
        """Chattering per unit time that the hard ``sign(s)`` would add where this controller's
        switching function is smooth: ``2 k q(s) / (|g| dt)``.

        ``k`` is the switching gain (``K`` of (25), ``D2`` of (51)), so a flip of
        ``sign(s)`` moves ``u`` by ``2k/|g|``, and ``q(s)`` is
        `AbstractSwitching.hard_flip_fraction`, the fraction of steps of length ``dt`` on
        which it would flip. Zero for the hard sign (its chattering is in ``u``); for
        ``tanh(s/epsilon)`` it is how the tuning loss sees the chattering of the true law
        (docs/tuning.md).
        """
        law = self.reaching_law
        flips = law.switching.hard_flip_fraction(s)
        return 2 * law.switching_gain * flips / (jnp.abs(jnp.asarray(input_gain)) * dt)

    @property
    def predefined_bound(self) -> float | None:
        """The predefined bound on the ideal settling time of ``e`` from any initial state
        (``T1 + T2`` of the PT-NTSMC, docs: Theory, the predefined bound), as a number; ``None``
        for a controller that guarantees none (the default). Read from concrete gains, not
        under ``jit``."""
        return None

    @abc.abstractmethod
    def __call__(
        self,
        e: ArrayLike,
        edot: ArrayLike,
        reference_acceleration: ArrayLike,
        fhat: ArrayLike,
        input_gain: ArrayLike,
        step: ArrayLike | None = None,
    ) -> ControlOutput:
        """Return ``(u, s)``.

        ``step`` ``None`` (the default) applies the reaching law ``r(s)`` as written (the
        explicit discretisation, what an explicit integrator then steps). A step ``h`` [s]
        applies its backward-Euler counterpart ``r_h(s)`` instead
        (`implicit_reaching_term`): the term that brings the predicted next sliding variable
        to the solution of ``s_next = s - h r(s_next)`` (docs: Numerics).
        """


class SlidingModeController(AbstractController):
    """The equivalent-plus-switching control (24) = (11) + (25):

        u = (1/g) [ xd'' - fhat - sat_h(singular) - regular - r(s) ]

    where ``s' = e'' + singular + regular`` (8) is the surface's derivative and ``r`` the
    reaching law. With ``fhat = f`` and no disturbance, ``s' = -r(s)`` wherever the saturation
    is inactive. The PT-NTSMC, the fixed-time baseline and a conventional SMC are all this
    class with different pieces (`ptntsmc`, `fixed_time_smc`, `linear_smc`).
    """

    surface: AbstractSurface
    reaching_law: AbstractReachingLaw
    saturation_bound: Array = eqx.field(converter=real_array("h"), default=50.0)

    def __check_init__(self):
        check_instance(
            "surface", self.surface, AbstractSurface, hint="e.g. PredefinedTimeSurface()"
        )
        check_instance(
            "reaching_law",
            self.reaching_law,
            AbstractReachingLaw,
            hint="e.g. PredefinedTimeReachingLaw()",
        )
        check_positive("h", self.saturation_bound)

    def parameter_declarations(self) -> Declarations:
        """``h``, the bound of the saturation (10), if the surface has a singular term to
        saturate (`AbstractSurface.has_singular_term`; not for the linear surface)."""
        if not self.surface.has_singular_term:
            return {}
        info = ParameterInfo(name="h", tuned_by_default=False)
        return {"saturation_bound": (lambda c: c.saturation_bound, info)}

    @property
    def predefined_bound(self) -> float | None:
        """``T1 + T2`` where the surface and the reaching law both declare a predefined time
        (``predefined_time``: (7) and (25), the PT-NTSMC): ``e`` reaches 0 on ``s = 0`` within
        ``T1`` after ``s`` reached 0 within ``T2``; ``None`` otherwise."""
        sliding, reaching = self.surface.predefined_time, self.reaching_law.predefined_time
        if sliding is None or reaching is None:
            return None
        return float(sliding) + float(reaching)

    def __call__(
        self,
        e: ArrayLike,
        edot: ArrayLike,
        reference_acceleration: ArrayLike,
        fhat: ArrayLike,
        input_gain: ArrayLike,
        step: ArrayLike | None = None,
    ) -> ControlOutput:
        """``(u, s)`` of (24); with a ``step`` ``h``, ``r(s)`` becomes ``r_h(s)``.

        The equivalent part cancels the known part of ``s'`` (where the saturation (10) is
        inactive), so the prediction of the next sliding variable is ``s`` itself and one
        step of ``s' = -r(s)`` is what the backward-Euler term solves.
        """
        reference_acceleration = jnp.asarray(reference_acceleration)
        fhat, input_gain = jnp.asarray(fhat), jnp.asarray(input_gain)
        s = self.surface(e, edot)
        rate = self.surface.rate_terms(e, edot, self.saturation_bound)
        reaching = reaching_term(self.reaching_law, s, step)
        acceleration = reference_acceleration - fhat - rate.singular - rate.regular - reaching
        return ControlOutput(control=acceleration / input_gain, sliding=s)


def ptntsmc(
    *,
    T1: ArrayLike = 0.5,
    T2: ArrayLike = 0.5,
    eta1: ArrayLike = 0.2,
    eta2: ArrayLike = 0.2,
    alpha: ArrayLike = 1.0,
    beta: ArrayLike = 1.0,
    K: ArrayLike = 30.0,
    h: ArrayLike = 50.0,
    switching: AbstractSwitching | None = None,
    surface_law: AbstractPredefinedTimeLaw | None = None,
    reaching_law: AbstractPredefinedTimeLaw | None = None,
) -> SlidingModeController:
    """The predefined-time non-singular terminal SMC, surface (7), control (24)-(25), sat (10).

        s = e' + phi(e; T1, eta1)                                                  (7)
        u = (1/g) [ xd'' - fhat - sat_h(c1 e' |e|^(-eta1)) - c2 |e|^(eta1) e'
                    - phi(s; T2, eta2) - K sign(s) ]                               (24)

    With an exact model and no disturbance ``e`` settles within ``T1 + T2`` from any initial
    state (see the Theory page of the docs, sections "The controller (24) = (11) + (25)" and
    "The predefined bound T1 + T2"). The defaults follow the paper where it gives a value; the
    docs' Defaults page gives the reasons and measurements for the others.

    Args:
        T1: Predefined time of the sliding phase [s]: on ``s = 0``, ``e`` reaches 0 within it.
        T2: Predefined time of the reaching phase [s]: ``s`` reaches 0 within it.
        eta1: Exponent ``0 < eta1 < 1`` of the surface's law (7).
        eta2: Exponent ``0 < eta2 < 1`` of the reaching law (25).
        alpha: Coefficient ``alpha > 0`` of the low power of the law of Lemma 1.
        beta: Coefficient ``beta > 0`` of its high power. With ``alpha = beta`` the print's
            slip in (7) does not matter.
        K: Switching gain of (25); must exceed the bound on approximation error plus
            disturbance, (39)-(40). The default is above the friction bound ``1/I = 22.2`` of
            the paper's arm.
        h: Bound of the saturation (10) of the singular term.
        switching: The switching function in ``K sign(s)``: ``None`` gives
            [HardSign][ptsmc_jax.HardSign]; [SmoothSign][ptsmc_jax.SmoothSign] for
            gradient-based tuning.
        surface_law: The predefined-time law of the surface (7), e.g.
            [ExponentialLaw][ptsmc_jax.ExponentialLaw]: a
            [LawSurface][ptsmc_jax.LawSurface] whose parameters are named ``T1``, ``q1``,
            ... ``None`` (the default): Lemma 1's law from ``T1``, ``eta1``, ``alpha``,
            ``beta`` (which a law replaces: they must then be left at their defaults).
        reaching_law: The predefined-time law of the reaching law (25): a
            [LawReachingLaw][ptsmc_jax.LawReachingLaw] with ``K``, whose parameters are named
            ``T2``, ``q2``, ... ``None``: Lemma 1's law from ``T2``, ``eta2``, ``alpha``,
            ``beta``. The predefined bound is the sum of the two laws' predefined times.

    Returns:
        A [SlidingModeController][ptsmc_jax.SlidingModeController] with a
            [PredefinedTimeSurface][ptsmc_jax.PredefinedTimeSurface] (or a
            [LawSurface][ptsmc_jax.LawSurface]) and a
            [PredefinedTimeReachingLaw][ptsmc_jax.PredefinedTimeReachingLaw] (or a
            [LawReachingLaw][ptsmc_jax.LawReachingLaw]), its gains as array leaves
            (vmappable, differentiable).

    Raises:
        ValueError: For a law together with a value of a parameter that it replaces.
    """
    switching = _switching(switching)
    given = {"T1": T1, "eta1": eta1, "T2": T2, "eta2": eta2, "alpha": alpha, "beta": beta}
    defaults = inspect.signature(ptntsmc).parameters  # the law replaces them only as defaults
    replaced = {
        "surface_law": ("T1", "eta1") + (("alpha", "beta") if reaching_law is not None else ()),
        "reaching_law": ("T2", "eta2") + (("alpha", "beta") if surface_law is not None else ()),
    }
    for option, law in (("surface_law", surface_law), ("reaching_law", reaching_law)):
        if law is None:
            continue
        check_instance(option, law, AbstractPredefinedTimeLaw, hint=LAW_HINT)
        for name in replaced[option]:
            if not _is_default(given[name], defaults[name].default):
                raise ValueError(
                    f"{name} = {given[name]!r} is not allowed with {option}: the law replaces "
                    f"it; give the law its parameters (e.g. {type(law).__name__}("
                    "predefined_time=...))"
                )
    surface = (
        PredefinedTimeSurface(T1=T1, eta1=eta1, alpha=alpha, beta=beta)
        if surface_law is None
        else LawSurface(law=surface_law)
    )
    reaching = (
        PredefinedTimeReachingLaw(
            T2=T2, eta2=eta2, alpha=alpha, beta=beta, K=K, switching=switching
        )
        if reaching_law is None
        else LawReachingLaw(law=reaching_law, K=K, switching=switching)
    )
    return SlidingModeController(surface=surface, reaching_law=reaching, saturation_bound=h)


def _is_default(value: ArrayLike, default: float) -> bool:
    """Whether a factory argument is its default (a traced value counts as given)."""
    if isinstance(value, Tracer):
        return False
    array = np.asarray(value)
    return array.shape == () and float(array) == default


def fixed_time_smc(
    *,
    xi1: ArrayLike = 4.0,
    xi2: ArrayLike = 4.0,
    z1: ArrayLike = 0.6,
    z2: ArrayLike = 1.4,
    xi3: ArrayLike = 10.0,
    xi4: ArrayLike = 10.0,
    v1: ArrayLike = 0.6,
    v2: ArrayLike = 1.4,
    D2: ArrayLike = 30.0,
    h: ArrayLike = 50.0,
    switching: AbstractSwitching | None = None,
) -> SlidingModeController:
    """The fixed-time SMC baseline (50)-(51), in its consistent form.

        s = e' + xi1 |e|^l1 sign(e) + xi2 |e|^l2 sign(e)                               (50)
        u = (1/g) [ xd'' - fhat - sat_h(xi1 l1 |e|^(l1-1) e') - xi2 l2 |e|^(l2-1) e'
                    - xi3 |s|^l3 sign(s) - xi4 |s|^l4 sign(s) - D2 sign(s) ]          (51)

    ``l1``, ``l2`` are ``z1``, ``z2`` inside ``|e| < 1`` and 1 outside; ``l3``, ``l4`` likewise
    ``v1``, ``v2`` in ``|s|`` (see the Theory page of the docs, section "The fixed-time
    baseline (50)-(51)"). Departure from the print: (51) prints ``u = -g(x)[f - x1d + ...]``;
    the consistent form is ``u = (1/g)[xd'' - fhat - ...]``, as for (24). The paper gives no
    gains; the docs' Defaults page says why these.

    Args:
        xi1: Gain ``> 0`` of the low power of the surface (50).
        xi2: Gain ``> 0`` of its high power.
        z1: Low exponent ``0 < z1 < 1`` of the surface near ``e = 0``.
        z2: High exponent ``z2 > 1`` of the surface near ``e = 0``.
        xi3: Gain ``> 0`` of the low power of the reaching law (51).
        xi4: Gain ``> 0`` of its high power.
        v1: Low exponent ``0 < v1 < 1`` of the reaching law near ``s = 0``.
        v2: High exponent ``v2 > 1`` of the reaching law near ``s = 0``.
        D2: Switching gain of (51), the counterpart of ``K`` in (25), (39)-(40).
        h: Bound of the saturation of the singular term ``xi1 l1 |e|^(l1-1) e'``.
        switching: The switching function in ``D2 sign(s)``: ``None`` gives
            [HardSign][ptsmc_jax.HardSign].

    Returns:
        A [SlidingModeController][ptsmc_jax.SlidingModeController] with a
            [FixedTimeSurface][ptsmc_jax.FixedTimeSurface] and a
            [FixedTimeReachingLaw][ptsmc_jax.FixedTimeReachingLaw].
    """
    switching = _switching(switching)
    return SlidingModeController(
        surface=FixedTimeSurface(xi1=xi1, xi2=xi2, z1=z1, z2=z2),
        reaching_law=FixedTimeReachingLaw(
            xi3=xi3, xi4=xi4, v1=v1, v2=v2, D2=D2, switching=switching
        ),
        saturation_bound=h,
    )


def linear_smc(
    *,
    slope: ArrayLike = 5.0,
    rate: ArrayLike = 10.0,
    K: ArrayLike = 30.0,
    switching: AbstractSwitching | None = None,
) -> SlidingModeController:
    """A conventional SMC: linear surface ``s = e' + c e``, reaching law ``k s + K sign(s)``.

    On ``s = 0``, ``e`` decays exponentially with rate ``c`` (asymptotic convergence, no
    predefined time); a reference for the predefined-time design.

    Args:
        slope: The slope ``c > 0`` of the surface.
        rate: The proportional rate ``k >= 0`` of the reaching law.
        K: The switching gain ``K >= 0``; must exceed the bound on approximation error plus
            disturbance, as in (39)-(40).
        switching: The switching function in ``K sign(s)``: ``None`` gives
            [HardSign][ptsmc_jax.HardSign].

    Returns:
        A [SlidingModeController][ptsmc_jax.SlidingModeController] with a
            [LinearSurface][ptsmc_jax.LinearSurface] and a
            [ConstantRateReachingLaw][ptsmc_jax.ConstantRateReachingLaw].
    """
    switching = _switching(switching)
    return SlidingModeController(
        surface=LinearSurface(slope=slope),
        reaching_law=ConstantRateReachingLaw(rate=rate, K=K, switching=switching),
        saturation_bound=1.0,
    )


_RATIO = (
    "p and q of the terminal SMC must keep 1 < p/q < 2 together, which tuning each by its own "
    "reparametrisation cannot guarantee; keep them fixed (set them with with_parameters or "
    "--params)"
)


class TerminalSlidingModeController(AbstractController):
    """The classical non-singular terminal SMC of Feng, Yu and Man (2002), for tracking:

        s = e + (1/beta) |e'|^(p/q) sign(e'),                       1 < p/q < 2
        u = (1/g) [ xd'' - fhat - beta (q/p) |e'|^(2 - p/q) sign(e') - r(s) ]

    With ``fhat = f`` and no disturbance, ``e'' = -beta (q/p) |e'|^(2-p/q) sign(e') - r(s)``
    and ``s' = e' + (p/(q beta)) |e'|^(p/q - 1) e'' = -(p/(q beta)) |e'|^(p/q - 1) r(s)``, so
    ``s s' <= 0`` and ``s`` reaches 0 in finite time. The exponent ``2 - p/q`` is positive, so
    the control has no singularity at ``e' = 0`` (the point of the non-singular design); on
    ``s = 0``, ``e' = -(beta |e|)^(q/p) sign(e)`` and ``e`` reaches 0 at
    ``|e(0)|^(1 - q/p) / (beta^(q/p) (1 - q/p))``, a time that grows without bound with the
    initial error (finite-time, not fixed- or predefined-time). ``r`` is a reaching law
    (``k s + K sign(s)`` in `finite_time_smc`). ``p`` and ``q`` are the textbook's odd
    integers; only the ratio matters here because the powers are taken as signed powers.

    Reference: Y. Feng, X. Yu, Z. Man, "Non-singular terminal sliding mode control of rigid
    manipulators", Automatica 38 (2002) 2159-2167.
    """

    beta: Array = parameter(converter=real_array("beta"), default=10.0)
    p: Array = parameter(converter=real_array("p"), default=5.0, fixed=_RATIO)
    q: Array = parameter(converter=real_array("q"), default=3.0, fixed=_RATIO)
    reaching_law: AbstractReachingLaw = eqx.field(default_factory=ConstantRateReachingLaw)

    def __check_init__(self):
        check_instance(
            "reaching_law",
            self.reaching_law,
            AbstractReachingLaw,
            hint="e.g. ConstantRateReachingLaw()",
        )
        check_positive("beta", self.beta)
        check_positive("p", self.p)
        check_positive("q", self.q)
        check_interval("p/q", self.p / self.q, lower=1.0, upper=2.0)

    def sliding_variable(self, e: ArrayLike, edot: ArrayLike) -> Array:
        """``s = e + (1/beta) |e'|^(p/q) sign(e')``."""
        return jnp.asarray(e) + signed_power(edot, self.p / self.q) / self.beta

    def __call__(
        self,
        e: ArrayLike,
        edot: ArrayLike,
        reference_acceleration: ArrayLike,
        fhat: ArrayLike,
        input_gain: ArrayLike,
        step: ArrayLike | None = None,
    ) -> ControlOutput:
        """``(u, s)`` of the non-singular terminal SMC; with a ``step`` ``h``, ``r(s)``
        becomes ``r_(mu h)(s)``.

        Here ``s' = -mu r(s)`` with ``mu = (p/(q beta)) |e'|^(p/q - 1) >= 0``, held over the
        step, so the backward-Euler step of ``s`` has the length ``mu h``; where ``mu = 0``
        (``e' = 0``) the step does not move ``s`` and ``r(s)`` is kept.
        """
        reference_acceleration, fhat = jnp.asarray(reference_acceleration), jnp.asarray(fhat)
        s = self.sliding_variable(e, edot)
        ratio = self.p / self.q
        equivalent = self.beta * signed_power(edot, 2 - ratio) / ratio
        if step is None:
            reaching = self.reaching_law(s)
        else:
            mobility = ratio * abs_power(edot, ratio - 1) / self.beta
            local = jnp.asarray(step) * mobility
            moving = local > 0
            safe = jnp.where(moving, local, jnp.ones_like(local))
            implicit = implicit_reaching_term(self.reaching_law, s, safe)
            reaching = jnp.where(moving, implicit, self.reaching_law(s))
        acceleration = reference_acceleration - fhat - equivalent - reaching
        return ControlOutput(control=acceleration / input_gain, sliding=s)


def finite_time_smc(
    *,
    beta: ArrayLike = 10.0,
    p: ArrayLike = 5.0,
    q: ArrayLike = 3.0,
    rate: ArrayLike = 10.0,
    K: ArrayLike = 30.0,
    switching: AbstractSwitching | None = None,
) -> TerminalSlidingModeController:
    """A finite-time reference: the non-singular terminal SMC (Feng, Yu, Man 2002).

    ``s = e + (1/beta) |e'|^(p/q) sign(e')`` with reaching law ``rate * s + K sign(s)``; on
    ``s = 0``, ``e`` reaches 0 at ``|e(0)|^(1 - q/p) / (beta^(q/p) (1 - q/p))``, a time that
    grows with the initial error (see the Theory page of the docs, section "Other reference
    controllers"). Defaults (docs/sweeps.md): ``p/q = 5/3``, the textbook choice in the
    middle of (1, 2); ``beta = 10`` puts the sliding-phase settling time of the paper's initial
    error ``e(0) = pi/6`` at about 0.5 s, comparable to ``T1 = 0.5`` of the PT-NTSMC;
    ``K = 30`` and ``rate = 10`` as in [linear_smc][ptsmc_jax.linear_smc] (``K`` above the
    friction bound ``1/I = 22.2`` of the arm).

    Args:
        beta: The gain ``beta > 0`` of the surface.
        p: Numerator of the surface's exponent ``p/q``, with ``1 < p/q < 2``.
        q: Denominator of the exponent. Only the ratio matters (signed powers).
        rate: The proportional rate ``>= 0`` of the reaching law.
        K: The switching gain ``>= 0``; must exceed the bound on approximation error plus
            disturbance.
        switching: The switching function in ``K sign(s)``: ``None`` gives
            [HardSign][ptsmc_jax.HardSign].

    Returns:
        A [TerminalSlidingModeController][ptsmc_jax.TerminalSlidingModeController] with a
            [ConstantRateReachingLaw][ptsmc_jax.ConstantRateReachingLaw].
    """
    switching = _switching(switching)
    return TerminalSlidingModeController(
        beta=beta,
        p=p,
        q=q,
        reaching_law=ConstantRateReachingLaw(rate=rate, K=K, switching=switching),
    )


def prescribed_gain(
    t: ArrayLike, T: ArrayLike, c: ArrayLike, hold: ArrayLike
) -> tuple[Array, Array]:
    """The time-varying gain ``mu(t) = c / (T - t)`` of prescribed-time control (Song et al.
    2017) and its derivative ``c / (T - t)^2``, frozen from ``t_s = T - hold`` on: ``(c/hold,
    0)`` for ``t >= t_s`` (the switch to the frozen-time system of Shakouri).

    ``z' = -mu(t) z`` gives ``z(t) = z0 (1 - t/T)^c`` up to ``t_s``: ``|z(t_s)| = |z0|
    (hold/T)^c``, and exponential decay at the rate ``c/hold`` after it, with a bounded gain.
    Without the freeze (``hold -> 0``) every ``z0`` reaches 0 exactly at ``T`` and the gain
    grows without bound as ``t -> T``.
    """
    t, T, c, hold = (jnp.asarray(x) for x in (t, T, c, hold))
    frozen = t >= T - hold
    remaining = jnp.where(frozen, hold, T - jnp.where(frozen, 0.0, t))
    gain = c / remaining
    return gain, jnp.where(frozen, jnp.zeros_like(gain), gain / remaining)


_PRESCRIBED_TIMES = "T1 and T2 are the prescribed times the user chooses (e = 0 at T1 + T2)"


class PrescribedTimeController(AbstractController):
    """Prescribed-time sliding-mode control with time-varying gains (Song et al. 2017):

        s = e' + mu1(t) e,                          mu1(t) = c1 / (T1 + T2 - t)
        u = (1/g) [ xd'' - fhat - mu1 e' - mu1' e - mu2(t) s - r(s) ],   mu2(t) = c2 / (T2 - t)

    With ``fhat = f`` and no disturbance, ``s' = -mu2(t) s - r(s)``: ``s = 0`` by ``T2``
    whatever ``s(0)``; on ``s = 0``, ``e' = -mu1(t) e`` and ``e(t) = e(T2) ((T - t)/(T - T2))^c1``
    reaches 0 *exactly* at the prescribed time ``T = T1 + T2``, from every initial state.
    The price is the gain: ``mu1`` and ``mu2`` grow without bound as ``t`` approaches their
    times, and so does the input wherever ``e`` or ``s`` is not exactly on its ideal
    trajectory (a disturbance, a discretisation error). Each gain is therefore frozen at its
    value ``c/hold`` from ``hold`` seconds before its time on (`prescribed_gain`): the switch
    to the frozen-time system of A. Shakouri, "On the prescribed-time attractivity and
    frozen-time eigenvalues of linear time-varying systems" (arXiv:2112.12120), which shows
    that the frozen system near the convergence time is exponentially stable. With the freeze
    ``e`` is at ``|e(T2)| (hold/T1)^c1`` at ``T - hold`` and decays exponentially after it.
    ``c1 >= 2`` keeps ``mu1' e ~ (T - t)^(c1 - 2)`` bounded on the ideal trajectory.

    References: Y. Song, Y. Wang, J. Holloway, M. Krstic, "Time-varying feedback for
    regulation of normal-form nonlinear systems in prescribed finite time", Automatica 83
    (2017) 243-251.

    The controller's call takes the time ``t`` (`AbstractController.time_varying`).
    """

    time_varying: ClassVar[bool] = True

    T1: Array = parameter(converter=real_array("T1"), default=0.5, fixed=_PRESCRIBED_TIMES, rank=-4)
    T2: Array = parameter(converter=real_array("T2"), default=0.5, fixed=_PRESCRIBED_TIMES, rank=-4)
    c1: Array = parameter(converter=real_array("c1"), default=3.0, rank=-3)
    c2: Array = parameter(converter=real_array("c2"), default=2.0, rank=-3)
    hold: Array = parameter(converter=real_array("hold"), default=0.01, tuned_by_default=False)
    reaching_law: AbstractReachingLaw = eqx.field(default_factory=ConstantRateReachingLaw)

    def __check_init__(self):
        check_positive("T1", self.T1)
        check_positive("T2", self.T2)
        check_positive("c1", self.c1)
        check_positive("c2", self.c2)
        check_positive("hold", self.hold)
        check_instance(
            "reaching_law",
            self.reaching_law,
            AbstractReachingLaw,
            hint="e.g. ConstantRateReachingLaw()",
        )
        if not isinstance(self.hold, Tracer) and not isinstance(self.T2, Tracer):
            check_interval("hold", self.hold, upper=float(np.min(np.asarray(self.T2))))

    @property
    def predefined_bound(self) -> float | None:
        """``T1 + T2``: the prescribed time at which ``e`` reaches 0 (ideal, without the
        freeze)."""
        return float(self.T1) + float(self.T2)

    def sliding_variable(self, e: ArrayLike, edot: ArrayLike, t: ArrayLike) -> Array:
        """``s = e' + mu1(t) e``."""
        mu1, _ = prescribed_gain(t, self.T1 + self.T2, self.c1, self.hold)
        return jnp.asarray(edot) + mu1 * jnp.asarray(e)

    def __call__(
        self,
        e: ArrayLike,
        edot: ArrayLike,
        reference_acceleration: ArrayLike,
        fhat: ArrayLike,
        input_gain: ArrayLike,
        step: ArrayLike | None = None,
        t: ArrayLike = 0.0,
    ) -> ControlOutput:
        """``(u, s)`` of the prescribed-time control at time ``t``; with a ``step`` ``h``,
        the reaching law ``r(s)`` becomes its backward-Euler term ``r_h(s)`` (the
        time-varying ``mu2 s`` stays explicit)."""
        e, edot = jnp.asarray(e), jnp.asarray(edot)
        mu1, mu1_rate = prescribed_gain(t, self.T1 + self.T2, self.c1, self.hold)
        mu2, _ = prescribed_gain(t, self.T2, self.c2, self.hold)
        s = edot + mu1 * e
        acceleration = (
            jnp.asarray(reference_acceleration)
            - jnp.asarray(fhat)
            - mu1 * edot
            - mu1_rate * e
            - mu2 * s
            - reaching_term(self.reaching_law, s, step)
        )
        return ControlOutput(control=acceleration / jnp.asarray(input_gain), sliding=s)


def prescribed_time_smc(
    *,
    T1: ArrayLike = 0.5,
    T2: ArrayLike = 0.5,
    c1: ArrayLike = 3.0,
    c2: ArrayLike = 2.0,
    hold: ArrayLike = 0.01,
    rate: ArrayLike = 10.0,
    K: ArrayLike = 30.0,
    switching: AbstractSwitching | None = None,
) -> PrescribedTimeController:
    """Prescribed-time SMC with time-varying gains (Song et al. 2017), frozen ``hold`` seconds
    before their times (`PrescribedTimeController`): ``e = 0`` exactly at ``T1 + T2`` in the
    ideal loop, from every initial state, at the price of a gain that grows as ``t`` nears it.

    Args:
        T1: The surface's share of the prescribed time ``T1 + T2`` [s].
        T2: The reaching phase's prescribed time [s].
        c1: Exponent ``> 0`` of the surface's decay ``(1 - t/T)^c1`` (``>= 2``: bounded
            ideal input).
        c2: Exponent ``> 0`` of the reaching phase's decay.
        hold: How long before each prescribed time its gain is frozen [s], ``< T2``.
        rate: The constant rate of the reaching law ``rate s + K sign(s)``.
        K: The switching gain ``>= 0``; must exceed the bound on approximation error plus
            disturbance.
        switching: The switching function in ``K sign(s)``: ``None`` gives
            [HardSign][ptsmc_jax.HardSign].

    Returns:
        A [PrescribedTimeController][ptsmc_jax.PrescribedTimeController].
    """
    switching = _switching(switching)
    return PrescribedTimeController(
        T1=T1,
        T2=T2,
        c1=c1,
        c2=c2,
        hold=hold,
        reaching_law=ConstantRateReachingLaw(rate=rate, K=K, switching=switching),
    )
