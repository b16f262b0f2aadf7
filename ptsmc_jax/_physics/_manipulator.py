"""Manipulators with n joints in Euler-Lagrange form.

    M(q) q'' + C(q, q') q' + G(q) + D q' + F(q') = tau + tau_d

with the state ``x = (q, q')`` stacked in that order, so that (5) holds with vectors:
``f(x) = -M^{-1}(C q' + G + D q')``, ``g(x) = M^{-1}`` (an n x n matrix) and
``psi = -M^{-1} F(q')``.
"""

import abc
import math
from collections.abc import Callable, Sequence
from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.core import Tracer
from jaxtyping import Array, ArrayLike

from .._core._custom_types import JointMatrix, JointState, JointVector, Scalar
from .._core._validation import (
    check_callable,
    check_instance,
    check_integer,
    check_nonnegative,
    check_positive,
    real_array,
)
from ._friction import AbstractFriction, StribeckFriction
from ._plant import AbstractPlant

#: What ``friction`` of a manipulator may be: one model for every joint, or one per joint.
JointFriction = AbstractFriction | tuple[AbstractFriction, ...]

_FRICTION_HINT = (
    "one friction model for every joint, e.g. StribeckFriction() or NoFriction(), or a tuple "
    "with one per joint"
)


def _joint_friction(value) -> JointFriction:
    """Field converter: a list of friction models becomes a tuple (a pytree node either way)."""
    return tuple(value) if isinstance(value, list) else value


def _check_joint_friction(friction, dof: int) -> None:
    if isinstance(friction, tuple):
        if len(friction) != dof:
            raise ValueError(
                f"friction has {len(friction)} models; a manipulator with {dof} joints takes "
                f"{dof} (one per joint) or a single model for every joint"
            )
        for i, model in enumerate(friction):
            check_instance(f"friction[{i}]", model, AbstractFriction, hint=_FRICTION_HINT)
    else:
        check_instance("friction", friction, AbstractFriction, hint=_FRICTION_HINT)


def _check_per_joint(name: str, value: Array, dof: int) -> None:
    """``value`` is one number for every joint (shape ``()``) or one per joint (``(dof,)``)."""
    shape = jnp.shape(value)
    if shape not in ((), (dof,)):
        raise ValueError(
            f"{name} has shape {shape}; a manipulator with {dof} joints takes one value for "
            f"every joint (shape ()) or one per joint (shape ({dof},))"
        )


#: Up to this many joints, `AbstractManipulator` solves with ``M`` by an unrolled Cholesky
#: factorisation (`_solve_spd`); above, by ``jnp.linalg.solve``.
_UNROLLED_SOLVE_MAX_DOF = 6


def _solve_spd(matrix: JointMatrix, rhs: Array) -> Array:
    """``M^{-1} b`` for a symmetric positive definite ``M`` (``b``: a vector or a matrix of
    columns), by the factorisation ``M = L L^T`` and two triangular solves.

    For up to `_UNROLLED_SOLVE_MAX_DOF` joints the factorisation is written out entry by entry
    (the size is static), which XLA fuses into elementwise arithmetic over a batch of states:
    ``jnp.linalg.solve`` instead calls LAPACK's LU once per matrix, which makes the two-link
    arm's vector field about three times as expensive (benchmarks/bench_manipulator.py). The
    written-out form reads only the lower triangle of ``M``, and a matrix that is not positive
    definite gives NaN (a rollout reports it as diverged) instead of a finite wrong answer.
    Differentiable.
    """
    n = matrix.shape[0]
    if n > _UNROLLED_SOLVE_MAX_DOF:
        return jnp.linalg.solve(matrix, rhs)
    lower: list[list[Array]] = [[] for _ in range(n)]
    for j in range(n):
        pivot = jnp.sqrt(matrix[j, j] - sum((lower[j][k] ** 2 for k in range(j)), 0.0))
        lower[j].append(pivot)
        for i in range(j + 1, n):
            entry = matrix[i, j] - sum((lower[i][k] * lower[j][k] for k in range(j)), 0.0)
            lower[i].append(entry / pivot)
    forward: list[Array] = []
    for i in range(n):
        partial = sum((lower[i][k] * forward[k] for k in range(i)), 0.0)
        forward.append((rhs[i] - partial) / lower[i][i])
    solution: list[Array] = [jnp.zeros_like(rhs[0])] * n
    for i in reversed(range(n)):
        partial = sum((lower[k][i] * solution[k] for k in range(i + 1, n)), 0.0)
        solution[i] = (forward[i] - partial) / lower[i][i]
    return jnp.stack(solution)


class AbstractManipulator(AbstractPlant):
    """A manipulator with ``dof`` joints, ``M(q) q'' + C(q, q') q' + G(q) + D q' + F(q') = tau``
    plus a disturbance torque ``tau_d``, as the plant (5) with vector states: ``x1 = q``,
    ``x2 = q'``, ``f(x) = -M^{-1}(C q' + G + D q')``, ``g(x) = M^{-1}`` and
    ``psi = -M^{-1} F(q')``. Any other disturbance torque ``tau_d`` enters `vector_field` as the
    acceleration ``external = M^{-1} tau_d``, as a disturbance enters every plant.

    The state is ``x = (q, q')`` stacked, length ``2 dof``, named
    ``("q1", ..., "qn", "dq1", ..., "dqn")`` (with ``dof = 1``: ``("q1", "dq1")``; the names
    follow from the class, not from the number of joints, so a one-link manipulator is named as
    every manipulator is, and `SingleJointArm` keeps ``("x1", "x2")``). ``u`` is the joint
    torque ``tau`` (shape ``(dof,)``).

    Subclasses give ``mass_matrix`` ``M(q)`` (symmetric positive definite), ``coriolis_matrix``
    ``C(q, q')``, ``gravity_torque`` ``G(q)`` and ``joint_disturbance_bounds``, and hold
    ``damping`` (``D = diag(d_i)``, one value for every joint or one per joint) and ``friction``
    (``F_i(q_i')``, one `AbstractFriction` for every joint or a tuple with one per joint).
    ``M^{-1}`` is always applied by a linear solve, never formed and multiplied: by the Cholesky
    factorisation ``M = L L^T`` written out entry by entry for up to six joints (which XLA
    fuses over a batch of states), by ``jnp.linalg.solve`` above; differentiable either way.
    """

    dof: eqx.AbstractVar[int]
    damping: eqx.AbstractVar[Array]
    friction: eqx.AbstractVar[JointFriction]

    @abc.abstractmethod
    def mass_matrix(self, q: JointVector) -> JointMatrix:
        """``M(q)``, symmetric positive definite."""

    @abc.abstractmethod
    def coriolis_matrix(self, q: JointVector, dq: JointVector) -> JointMatrix:
        """``C(q, q')``, with ``M' - 2C`` skew-symmetric."""

    @abc.abstractmethod
    def gravity_torque(self, q: JointVector) -> JointVector:
        """``G(q)``, the gradient of the potential energy."""

    @abc.abstractmethod
    def joint_disturbance_bounds(self) -> JointVector:
        """``ell_i >= sup |psi_i|`` per joint, ``psi = -M^{-1} F(q')``: the supremum over
        configurations of ``sum_j |M^{-1}_ij(q)| Fbar_j``, ``Fbar_j`` the bound of joint
        ``j``'s friction."""

    @property
    def state_names(self) -> tuple[str, ...]:
        """``("q1", ..., "qn", "dq1", ..., "dqn")``."""
        joints = range(1, self.dof + 1)
        return (*(f"q{i}" for i in joints), *(f"dq{i}" for i in joints))

    def split_state(self, x: JointState) -> tuple[JointVector, JointVector]:
        """``(q, q')`` from ``x = (q, q')``."""
        return x[: self.dof], x[self.dof :]

    def damping_torque(self, dq: JointVector) -> JointVector:
        """``D q'`` with ``D = diag(d_1, ..., d_n)``."""
        return jnp.broadcast_to(self.damping, (self.dof,)) * dq

    def friction_torque(self, dq: JointVector) -> JointVector:
        """``F(q')``: joint ``i``'s friction model at ``q_i'``."""
        if isinstance(self.friction, tuple):
            return jnp.stack([model(dq[i]) for i, model in enumerate(self.friction)])
        return self.friction(dq)

    def friction_bounds(self) -> JointVector:
        """``(Fbar_1, ..., Fbar_n)``, each joint's friction bound ``sup |F_i|``."""
        if isinstance(self.friction, tuple):
            return jnp.stack([jnp.asarray(model.bound()) for model in self.friction])
        return jnp.broadcast_to(self.friction.bound(), (self.dof,))

    def kinetic_energy(self, q: JointVector, dq: JointVector) -> Scalar:
        """``T = q'^T M(q) q' / 2``."""
        return 0.5 * dq @ self.mass_matrix(q) @ dq

    def inverse_dynamics(self, q: JointVector, dq: JointVector, ddq: JointVector) -> JointVector:
        """The torque ``M q'' + C q' + G + D q' + F(q')`` that gives the acceleration ``q''``
        without disturbance."""
        return self.mass_matrix(q) @ ddq + self._bias_torque(q, dq) + self.friction_torque(dq)

    def _bias_torque(self, q: JointVector, dq: JointVector) -> JointVector:
        """``C(q, q') q' + G(q) + D q'``."""
        return self.coriolis_matrix(q, dq) @ dq + self.gravity_torque(q) + self.damping_torque(dq)

    def drift(self, x: JointState) -> JointVector:
        """``f(x) = -M^{-1}(C q' + G + D q')``."""
        q, dq = self.split_state(x)
        return -_solve_spd(self.mass_matrix(q), self._bias_torque(q, dq))

    def input_gain(self, x: JointState) -> JointMatrix:
        """``g(x) = M(q)^{-1}``, an n x n matrix (solved against the identity)."""
        q, _ = self.split_state(x)
        return _solve_spd(self.mass_matrix(q), jnp.eye(self.dof, dtype=q.dtype))

    def disturbance(self, t: ArrayLike, x: JointState) -> JointVector:
        """``psi = -M^{-1} F(q')``."""
        q, dq = self.split_state(x)
        return -_solve_spd(self.mass_matrix(q), self.friction_torque(dq))

    def disturbance_bound(self) -> Array:
        """``ell`` of Assumption 1 for the vector ``psi``: ``max_i |psi_i| <= ell``, the largest
        of `joint_disturbance_bounds` (a scalar, as for every plant; the per-joint bounds that
        per-joint gains ``K_i`` need are `joint_disturbance_bounds`)."""
        return jnp.max(self.joint_disturbance_bounds())

    def vector_field(
        self, t: ArrayLike, x: JointState, u: ArrayLike, external: ArrayLike | None = None
    ) -> JointState:
        """``(q', q'')`` with ``q'' = M^{-1}(tau - C q' - G - D q' - F(q')) [+ external]``,
        one linear solve; ``u`` is ``tau`` (shape ``(dof,)``, or a scalar for every joint) and
        ``external`` an added disturbance of the acceleration (as for `AbstractPlant`)."""
        q, dq = self.split_state(x)
        torque = jnp.broadcast_to(u, (self.dof,)) - self._bias_torque(q, dq)
        acceleration = _solve_spd(self.mass_matrix(q), torque - self.friction_torque(dq))
        if external is not None:
            acceleration = acceleration + external
        return jnp.concatenate([dq, acceleration])


def _two_link_mass_matrix(p1: Array, p2: Array, p3: Array, q: JointVector) -> JointMatrix:
    """``M(q2) = [[p1 + p2 + 2 p3 cos q2, p2 + p3 cos q2], [p2 + p3 cos q2, p2]]``."""
    c = jnp.cos(q[1])
    m12 = p2 + p3 * c
    return jnp.stack([jnp.stack([p1 + p2 + 2 * p3 * c, m12]), jnp.stack([m12, p2 + 0 * c])])


def _two_link_coriolis_matrix(p3: Array, q: JointVector, dq: JointVector) -> JointMatrix:
    """``C = [[h q2', h (q1' + q2')], [-h q1', 0]]``, ``h = -p3 sin q2``."""
    h = -p3 * jnp.sin(q[1])
    return jnp.stack([jnp.stack([h * dq[1], h * (dq[0] + dq[1])]), jnp.stack([-h * dq[0], 0 * h])])


def _two_link_gravity_torque(p4: Array, p5: Array, gravity: Array, q: JointVector) -> JointVector:
    """``G = (p4 g0 cos q1 + p5 g0 cos(q1 + q2), p5 g0 cos(q1 + q2))``."""
    outer = p5 * gravity * jnp.cos(q[0] + q[1])
    return jnp.stack([p4 * gravity * jnp.cos(q[0]) + outer, outer])


def _two_link_potential_energy(p4: Array, p5: Array, gravity: Array, q: JointVector) -> Scalar:
    """``V = p4 g0 sin q1 + p5 g0 sin(q1 + q2)``, with ``G = dV/dq``."""
    return gravity * (p4 * jnp.sin(q[0]) + p5 * jnp.sin(q[0] + q[1]))


def _two_link_joint_bounds(p1: Array, p2: Array, p3: Array, friction_bounds: Array) -> JointVector:
    """``sup over q2 of sum_j |M^{-1}_ij(q2)| Fbar_j`` for the two-link arm: the larger of
    its values at ``cos q2 = +1`` and ``-1`` (why: `LumpedTwoLinkArm.joint_disturbance_bounds`).
    """
    f1, f2 = friction_bounds[0], friction_bounds[1]
    c = jnp.stack([jnp.ones_like(p1), -jnp.ones_like(p1)])
    det = p1 * p2 - p3**2 * c**2
    off = jnp.abs(p2 + p3 * c)
    sums = jnp.stack([p2 * f1 + off * f2, off * f1 + (p1 + p2 + 2 * p3 * c) * f2]) / det
    return jnp.max(sums, axis=-1)


class LumpedTwoLinkArm(AbstractManipulator):
    """The planar elbow arm in a vertical plane, in the lumped coefficients ``p1, ..., p5``
    much of the sliding-mode literature writes it in:

        M = [[p1 + p2 + 2 p3 cos q2, p2 + p3 cos q2], [p2 + p3 cos q2, p2]]
        h = -p3 sin q2,   C = [[h q2', h (q1' + q2')], [-h q1', 0]]
        G = (p4 g0 cos q1 + p5 g0 cos(q1 + q2), p5 g0 cos(q1 + q2))

    with ``q1`` measured from the horizontal and ``q2`` relative to link 1. The defaults are
    the commonly used preset ``p = (2.9, 0.76, 0.87, 3.04, 0.87)``, ``g0 = 9.8``, without
    damping and with the paper's friction (48)-(49) on each joint.

    Any rigid two-link arm has such coefficients (`TwoLinkArm.lumped` gives those of two
    rods), but not every set of coefficients is a pair of uniform rods: the preset is not
    (rods with its ``p2, ..., p5`` would have ``p1 = 2.47``). ``M`` is positive definite for
    every ``q2`` exactly when ``p1 p2 > p3^2``, which is checked.
    """

    p1: Array = eqx.field(converter=real_array("p1"), default=2.9)
    p2: Array = eqx.field(converter=real_array("p2"), default=0.76)
    p3: Array = eqx.field(converter=real_array("p3"), default=0.87)
    p4: Array = eqx.field(converter=real_array("p4"), default=3.04)
    p5: Array = eqx.field(converter=real_array("p5"), default=0.87)
    gravity: Array = eqx.field(converter=real_array("gravity"), default=9.8)
    damping: Array = eqx.field(converter=real_array("damping"), default=0.0)
    friction: JointFriction = eqx.field(converter=_joint_friction, default_factory=StribeckFriction)
    dof: ClassVar[int] = 2

    def __check_init__(self):
        for name in ("p1", "p2", "p3"):
            check_positive(name, getattr(self, name))
        for name in ("p4", "p5"):
            check_nonnegative(name, getattr(self, name))
        check_nonnegative("gravity", self.gravity)
        _check_per_joint("damping", self.damping, self.dof)
        check_nonnegative("damping", self.damping)
        _check_joint_friction(self.friction, self.dof)
        values = [getattr(self, name) for name in ("p1", "p2", "p3")]
        if not any(isinstance(v, Tracer) for v in values):
            p1, p2, p3 = (np.asarray(v) for v in values)
            if not np.all(p1 * p2 > p3**2):
                raise ValueError(
                    f"p1 = {p1.tolist()!r}, p2 = {p2.tolist()!r}, p3 = {p3.tolist()!r} is not "
                    "allowed: the mass matrix is positive definite for every q2 only if "
                    f"p1 p2 > p3^2 (here p1 p2 = {(p1 * p2).tolist()!r}, "
                    f"p3^2 = {(p3**2).tolist()!r})"
                )

    @classmethod
    def from_coefficients(
        cls,
        coefficients: Sequence[float] | ArrayLike,
        *,
        gravity: ArrayLike = 9.8,
        damping: ArrayLike | Sequence[float] = 0.0,
        friction: JointFriction | list[AbstractFriction] | None = None,
    ) -> "LumpedTwoLinkArm":
        """The arm with ``(p1, p2, p3, p4, p5) = coefficients``."""
        values = real_array("coefficients")(coefficients)
        if values.shape != (5,):
            raise ValueError(
                f"coefficients = {coefficients!r} is not allowed: coefficients must be the "
                f"five numbers (p1, p2, p3, p4, p5), not an array of shape {values.shape}"
            )
        p1, p2, p3, p4, p5 = values
        return cls(
            p1=p1,
            p2=p2,
            p3=p3,
            p4=p4,
            p5=p5,
            gravity=gravity,
            damping=damping,
            friction=StribeckFriction() if friction is None else friction,
        )

    @property
    def coefficients(self) -> Array:
        """``(p1, p2, p3, p4, p5)``."""
        return jnp.stack([self.p1, self.p2, self.p3, self.p4, self.p5])

    def mass_matrix(self, q: JointVector) -> JointMatrix:
        """``M(q2)`` in the lumped coefficients."""
        return _two_link_mass_matrix(self.p1, self.p2, self.p3, q)

    def coriolis_matrix(self, q: JointVector, dq: JointVector) -> JointMatrix:
        """``C = [[h q2', h (q1' + q2')], [-h q1', 0]]``, ``h = -p3 sin q2``."""
        return _two_link_coriolis_matrix(self.p3, q, dq)

    def gravity_torque(self, q: JointVector) -> JointVector:
        """``G = (p4 g0 cos q1 + p5 g0 cos(q1 + q2), p5 g0 cos(q1 + q2))``."""
        return _two_link_gravity_torque(self.p4, self.p5, self.gravity, q)

    def potential_energy(self, q: JointVector) -> Scalar:
        """``V = p4 g0 sin q1 + p5 g0 sin(q1 + q2)``, with ``G = dV/dq``."""
        return _two_link_potential_energy(self.p4, self.p5, self.gravity, q)

    def joint_disturbance_bounds(self) -> JointVector:
        """``sup over q2 of sum_j |M^{-1}_ij(q2)| Fbar_j`` per joint, in closed form: the
        larger of the values with the arm stretched (``q2 = 0``) and folded (``q2 = pi``).

        With ``c = cos q2``, ``M^{-1} = [[p2, -(p2 + p3 c)], [-(p2 + p3 c), p1 + p2 + 2 p3 c]]
        / (p1 p2 - p3^2 c^2)``, so each sum is ``L(c) / Q(c)``, ``Q = p1 p2 - p3^2 c^2 > 0``,
        ``L >= 0`` convex and linear on either side of the kink ``p2 + p3 c = 0``. Where
        ``L = alpha + beta c``, the derivative's numerator is ``N = beta p3^2 c^2 + 2 alpha p3^2
        c + beta p1 p2``, and where ``N = 0`` the second derivative is ``N'/Q^2 = 2 p3^2 L /
        Q^2 > 0``: a minimum. At the kink the slope of ``L`` rises by ``2 p3 Fbar_j >= 0``, so
        no maximum is there either, and the maximum over ``c in [-1, 1]`` is at ``c = +-1``.
        """
        return _two_link_joint_bounds(self.p1, self.p2, self.p3, self.friction_bounds())


class TwoLinkArm(AbstractManipulator):
    """The planar elbow arm of two uniform rods in a vertical plane: masses ``m1, m2``, lengths
    ``l1, l2``, centres ``lc_i = l_i / 2``, inertias about the centres ``I_i = m_i l_i^2 / 12``:

        M11 = I1 + I2 + m1 lc1^2 + m2 (l1^2 + lc2^2 + 2 l1 lc2 cos q2)
        M12 = M21 = I2 + m2 (lc2^2 + l1 lc2 cos q2),   M22 = I2 + m2 lc2^2
        h = -m2 l1 lc2 sin q2,   C = [[h q2', h (q1' + q2')], [-h q1', 0]]
        G1 = (m1 lc1 + m2 l1) g0 cos q1 + m2 lc2 g0 cos(q1 + q2),   G2 = m2 lc2 g0 cos(q1 + q2)

    with ``q1`` measured from the horizontal and ``q2`` relative to link 1. A rod's gravity
    torque is ``m g0 l / 2`` at its centre, not the point mass ``m g0 l`` of the paper's
    single joint (47). The defaults are the paper's link twice (``m = 1.5``, ``l = 0.3``),
    damping 2 and gravity 10, with the paper's friction (48)-(49) on each joint.
    """

    m1: Array = eqx.field(converter=real_array("m1"), default=1.5)
    m2: Array = eqx.field(converter=real_array("m2"), default=1.5)
    l1: Array = eqx.field(converter=real_array("l1"), default=0.3)
    l2: Array = eqx.field(converter=real_array("l2"), default=0.3)
    damping: Array = eqx.field(converter=real_array("damping"), default=2.0)
    gravity: Array = eqx.field(converter=real_array("gravity"), default=10.0)
    friction: JointFriction = eqx.field(converter=_joint_friction, default_factory=StribeckFriction)
    dof: ClassVar[int] = 2

    def __check_init__(self):
        for name in ("m1", "m2", "l1", "l2"):
            check_positive(name, getattr(self, name))
        check_nonnegative("gravity", self.gravity)
        _check_per_joint("damping", self.damping, self.dof)
        check_nonnegative("damping", self.damping)
        _check_joint_friction(self.friction, self.dof)

    def _lumped(self) -> tuple[Array, Array, Array, Array, Array]:
        lc1, lc2 = self.l1 / 2, self.l2 / 2
        inertia1, inertia2 = self.m1 * self.l1**2 / 12, self.m2 * self.l2**2 / 12
        return (
            inertia1 + self.m1 * lc1**2 + self.m2 * self.l1**2,
            inertia2 + self.m2 * lc2**2,
            self.m2 * self.l1 * lc2,
            self.m1 * lc1 + self.m2 * self.l1,
            self.m2 * lc2,
        )

    def lumped(self) -> LumpedTwoLinkArm:
        """The same arm in lumped coefficients: ``p1 = I1 + m1 lc1^2 + m2 l1^2``,
        ``p2 = I2 + m2 lc2^2``, ``p3 = m2 l1 lc2``, ``p4 = m1 lc1 + m2 l1``, ``p5 = m2 lc2``
        (for rods ``p1 = (m1/3 + m2) l1^2``, ``p2 = m2 l2^2 / 3``, ``p3 = m2 l1 l2 / 2``,
        ``p4 = (m1/2 + m2) l1``, ``p5 = m2 l2 / 2``)."""
        p1, p2, p3, p4, p5 = self._lumped()
        return LumpedTwoLinkArm(
            p1=p1,
            p2=p2,
            p3=p3,
            p4=p4,
            p5=p5,
            gravity=self.gravity,
            damping=self.damping,
            friction=self.friction,
        )

    # The rods' M, C, G and V are the lumped ones with the rods' coefficients (`lumped`).

    def mass_matrix(self, q: JointVector) -> JointMatrix:
        """``M(q2)`` of the two rods."""
        p1, p2, p3, _, _ = self._lumped()
        return _two_link_mass_matrix(p1, p2, p3, q)

    def coriolis_matrix(self, q: JointVector, dq: JointVector) -> JointMatrix:
        """``C = [[h q2', h (q1' + q2')], [-h q1', 0]]``, ``h = -m2 l1 lc2 sin q2``."""
        return _two_link_coriolis_matrix(self._lumped()[2], q, dq)

    def gravity_torque(self, q: JointVector) -> JointVector:
        """``G1 = (m1 lc1 + m2 l1) g0 cos q1 + m2 lc2 g0 cos(q1 + q2)``,
        ``G2 = m2 lc2 g0 cos(q1 + q2)``."""
        _, _, _, p4, p5 = self._lumped()
        return _two_link_gravity_torque(p4, p5, self.gravity, q)

    def potential_energy(self, q: JointVector) -> Scalar:
        """``V = (m1 lc1 + m2 l1) g0 sin q1 + m2 lc2 g0 sin(q1 + q2)``, the heights of the
        centres, with ``G = dV/dq``."""
        _, _, _, p4, p5 = self._lumped()
        return _two_link_potential_energy(p4, p5, self.gravity, q)

    def joint_disturbance_bounds(self) -> JointVector:
        """``sup over q2 of sum_j |M^{-1}_ij(q2)| Fbar_j`` per joint, in closed form: the
        larger of the values at ``q2 = 0`` and ``q2 = pi``, as
        `LumpedTwoLinkArm.joint_disturbance_bounds` shows, with the rods' coefficients."""
        p1, p2, p3, _, _ = self._lumped()
        return _two_link_joint_bounds(p1, p2, p3, self.friction_bounds())


#: About how many configurations `ManipulatorPlant` takes the supremum over when no bound is
#: asserted (a regular grid over [-pi, pi)^n).
_BOUND_GRID_SIZE = 4096


class ManipulatorPlant(AbstractManipulator):
    """A manipulator with ``dof`` joints from three functions, e.g. for a user's own arm:
    ``mass_matrix_fn(q)`` (``M``, n x n, symmetric positive definite), ``coriolis_fn(q, dq)``
    (``C``, n x n) and ``gravity_fn(q)`` (``G``, length n), each JAX-traceable and static.

    ``disturbance_bounds`` is the user's asserted ``ell_i >= sup |psi_i|`` per joint (one number
    for every joint or one per joint), as `FunctionPlant`'s ``bound``. Without it
    (``None``), `joint_disturbance_bounds` takes the largest ``sum_j |M^{-1}_ij(q)| Fbar_j``
    over a regular grid of about 4096 configurations in ``[-pi, pi)^n``
    (``round(4096^(1/n))`` points per joint, at least 2): exact where ``M`` is constant, an
    estimate from below for revolute joints whose ``M`` varies, and no bound at all for
    prismatic joints, so assert it there.
    """

    mass_matrix_fn: Callable = eqx.field(static=True)
    coriolis_fn: Callable = eqx.field(static=True)
    gravity_fn: Callable = eqx.field(static=True)
    dof: int = eqx.field(static=True)
    damping: Array = eqx.field(converter=real_array("damping"), default=0.0)
    friction: JointFriction = eqx.field(converter=_joint_friction, default_factory=StribeckFriction)
    disturbance_bounds: Array | None = eqx.field(
        converter=lambda value: None if value is None else real_array("disturbance_bounds")(value),
        default=None,
    )

    def __check_init__(self):
        check_callable("mass_matrix_fn", self.mass_matrix_fn)
        check_callable("coriolis_fn", self.coriolis_fn)
        check_callable("gravity_fn", self.gravity_fn)
        check_integer("dof", self.dof, lower=1)
        _check_per_joint("damping", self.damping, self.dof)
        check_nonnegative("damping", self.damping)
        _check_joint_friction(self.friction, self.dof)
        if self.disturbance_bounds is not None:
            _check_per_joint("disturbance_bounds", self.disturbance_bounds, self.dof)
            check_nonnegative("disturbance_bounds", self.disturbance_bounds)

    def mass_matrix(self, q: JointVector) -> JointMatrix:
        """``mass_matrix_fn(q)``."""
        return self.mass_matrix_fn(q)

    def coriolis_matrix(self, q: JointVector, dq: JointVector) -> JointMatrix:
        """``coriolis_fn(q, dq)``."""
        return self.coriolis_fn(q, dq)

    def gravity_torque(self, q: JointVector) -> JointVector:
        """``gravity_fn(q)``."""
        return self.gravity_fn(q)

    def joint_disturbance_bounds(self) -> JointVector:
        """The asserted ``disturbance_bounds``, or their estimate over the grid of
        configurations (see the class)."""
        if self.disturbance_bounds is not None:
            return jnp.broadcast_to(self.disturbance_bounds, (self.dof,))
        points = max(2, round(_BOUND_GRID_SIZE ** (1 / self.dof)))
        axis = jnp.linspace(-math.pi, math.pi, points, endpoint=False)
        grid = jnp.stack(jnp.meshgrid(*([axis] * self.dof), indexing="ij"), axis=-1)
        configurations = grid.reshape(-1, self.dof)
        friction_bounds = self.friction_bounds()

        def row_sums(q):
            inverse = _solve_spd(self.mass_matrix(q), jnp.eye(self.dof, dtype=q.dtype))
            return jnp.abs(inverse) @ friction_bounds

        return jnp.max(jax.vmap(row_sums)(configurations), axis=0)
