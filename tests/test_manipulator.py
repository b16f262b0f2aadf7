"""Manipulators: the two-link arm against an independent derivation, its structure, its energy,
its friction bound through ``M^{-1}``, the one-link case against `SingleJointArm`, gradients,
``jit`` and ``vmap``, and the errors for bad inputs.

The independent derivations are written here from the geometry of two uniform rods (the
centres' positions and the links' angular velocities): a Lagrangian differentiated
symbolically by sympy (the Euler-Lagrange equations) and the kinetic energy's Hessian by
``jax.hessian``.
"""

import math

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import sympy as sp
from helpers import tree_allclose
from scipy.integrate import solve_ivp

import ptsmc_jax as pj

#: (m1, m2, l1, l2, g0): the defaults, and an arm whose links differ.
ROD_PARAMETERS = [(1.5, 1.5, 0.3, 0.3, 10.0), (2.0, 0.7, 0.5, 0.9, 9.81)]
PRESET = (2.9, 0.76, 0.87, 3.04, 0.87)


def _rod_arm(m1, m2, l1, l2, g0, **kwargs):
    return pj.TwoLinkArm(m1=m1, m2=m2, l1=l1, l2=l2, gravity=g0, **kwargs)


def _random_states(key, count, *, position=math.pi, velocity=3.0):
    q_key, dq_key = jax.random.split(key)
    q = jax.random.uniform(q_key, (count, 2), minval=-position, maxval=position)
    dq = jax.random.uniform(dq_key, (count, 2), minval=-velocity, maxval=velocity)
    return jnp.concatenate([q, dq], axis=1)


@pytest.fixture(scope="module")
def lagrangian():
    """The two rods' Euler-Lagrange equations, derived by sympy and lambdified:
    ``mass(q, params)`` = M and ``bias(q, dq, params)`` = the torque at ``q'' = 0``
    (``C q' + G``), ``christoffel(q, dq, params)`` = C from the Christoffel symbols of M, and
    ``energy(q, dq, params)`` = T + V."""
    t = sp.symbols("t")
    m1, m2, l1, l2, g0 = sp.symbols("m1 m2 l1 l2 g0", positive=True)
    q = [sp.Function("q1")(t), sp.Function("q2")(t)]
    # Centres of the rods in the vertical plane, q1 from the horizontal, q2 relative to link 1.
    c1 = [l1 / 2 * sp.cos(q[0]), l1 / 2 * sp.sin(q[0])]
    c2 = [
        l1 * sp.cos(q[0]) + l2 / 2 * sp.cos(q[0] + q[1]),
        l1 * sp.sin(q[0]) + l2 / 2 * sp.sin(q[0] + q[1]),
    ]
    v1, v2 = [x.diff(t) for x in c1], [x.diff(t) for x in c2]
    w1, w2 = q[0].diff(t), q[0].diff(t) + q[1].diff(t)
    kinetic = (
        m1 * (v1[0] ** 2 + v1[1] ** 2) / 2
        + m2 * (v2[0] ** 2 + v2[1] ** 2) / 2
        + (m1 * l1**2 / 12) * w1**2 / 2
        + (m2 * l2**2 / 12) * w2**2 / 2
    )
    potential = m1 * g0 * c1[1] + m2 * g0 * c2[1]
    lagrange = kinetic - potential
    torque = [lagrange.diff(qi.diff(t)).diff(t) - lagrange.diff(qi) for qi in q]
    qs, dqs, ddqs = sp.symbols("qs0:2"), sp.symbols("dqs0:2"), sp.symbols("ddqs0:2")
    plain = {}
    for i in range(2):
        plain[q[i].diff(t, 2)] = ddqs[i]
    for i in range(2):
        plain[q[i].diff(t)] = dqs[i]
    for i in range(2):
        plain[q[i]] = qs[i]
    torque = [expr.subs(plain) for expr in torque]
    mass = [[sp.expand(torque[i]).coeff(ddqs[j]) for j in range(2)] for i in range(2)]
    bias = [expr.subs({ddqs[0]: 0, ddqs[1]: 0}) for expr in torque]
    # C_ij = sum_k c_ijk q_k', c_ijk = (dM_ij/dq_k + dM_ik/dq_j - dM_jk/dq_i) / 2
    christoffel = [
        [
            sum(
                (mass[i][j].diff(qs[k]) + mass[i][k].diff(qs[j]) - mass[j][k].diff(qs[i]))
                / 2
                * dqs[k]
                for k in range(2)
            )
            for j in range(2)
        ]
        for i in range(2)
    ]
    energy = (kinetic + potential).subs(plain)
    params = (m1, m2, l1, l2, g0)
    return {
        "mass": sp.lambdify([qs, params], mass, "numpy"),
        "bias": sp.lambdify([qs, dqs, params], bias, "numpy"),
        "christoffel": sp.lambdify([qs, dqs, params], christoffel, "numpy"),
        "energy": sp.lambdify([qs, dqs, params], energy, "numpy"),
    }


@pytest.mark.parametrize("params", ROD_PARAMETERS)
def test_two_link_arm_matches_the_symbolic_euler_lagrange_equations(lagrangian, params, getkey):
    arm = _rod_arm(*params)
    for x in np.asarray(_random_states(getkey(), 20)):
        q, dq = x[:2], x[2:]
        mass = np.asarray(lagrangian["mass"](q, params), dtype=float)
        bias = np.asarray(lagrangian["bias"](q, dq, params), dtype=float)
        christoffel = np.asarray(lagrangian["christoffel"](q, dq, params), dtype=float)
        qj, dqj = jnp.asarray(q), jnp.asarray(dq)
        assert tree_allclose(arm.mass_matrix(qj), mass, rtol=1e-13, atol=1e-15)
        assert tree_allclose(arm.coriolis_matrix(qj, dqj), christoffel, rtol=1e-12, atol=1e-14)
        model_bias = arm.coriolis_matrix(qj, dqj) @ dqj + arm.gravity_torque(qj)
        assert tree_allclose(model_bias, bias, rtol=1e-12, atol=1e-13)


def _kinetic_energy_of_rods(q, dq, m1, m2, l1, l2):
    """T from the centres' velocities (Jacobians by jax) and the links' angular velocities."""

    def centres(q):
        elbow = l1 * jnp.stack([jnp.cos(q[0]), jnp.sin(q[0])])
        centre1 = elbow / 2
        centre2 = elbow + l2 / 2 * jnp.stack([jnp.cos(q[0] + q[1]), jnp.sin(q[0] + q[1])])
        return centre1, centre2

    v1, v2 = jax.jvp(centres, (q,), (dq,))[1]
    w1, w2 = dq[0], dq[0] + dq[1]
    rotation = (m1 * l1**2 / 12) * w1**2 + (m2 * l2**2 / 12) * w2**2
    return (m1 * v1 @ v1 + m2 * v2 @ v2 + rotation) / 2


@pytest.mark.parametrize("params", ROD_PARAMETERS)
def test_mass_matrix_is_the_hessian_of_the_kinetic_energy(params, getkey):
    m1, m2, l1, l2, g0 = params
    arm = _rod_arm(*params)
    states = _random_states(getkey(), 16)

    def hessian(x):
        return jax.hessian(_kinetic_energy_of_rods, argnums=1)(x[:2], x[2:], m1, m2, l1, l2)

    def heights(q):  # the potential from the centres' heights, V = g0 sum m_i y_i
        return g0 * ((m1 * l1 / 2 + m2 * l1) * jnp.sin(q[0]) + m2 * l2 / 2 * jnp.sin(q[0] + q[1]))

    expected = jax.jit(jax.vmap(hessian))(states)
    assert tree_allclose(jax.vmap(arm.mass_matrix)(states[:, :2]), expected, rtol=1e-13, atol=0)
    gravity = jax.jit(jax.vmap(jax.grad(heights)))(states[:, :2])
    assert tree_allclose(
        jax.vmap(arm.gravity_torque)(states[:, :2]), gravity, rtol=1e-13, atol=1e-14
    )
    assert tree_allclose(
        jax.jit(jax.vmap(jax.grad(arm.potential_energy)))(states[:, :2]),
        gravity,
        rtol=1e-13,
        atol=1e-14,
    )
    kinetic = jax.jit(jax.vmap(lambda x: _kinetic_energy_of_rods(x[:2], x[2:], m1, m2, l1, l2)))(
        states
    )
    assert tree_allclose(
        jax.vmap(lambda x: arm.kinetic_energy(x[:2], x[2:]))(states), kinetic, rtol=1e-13, atol=0
    )


ARMS = {
    "rods": pj.TwoLinkArm(),
    "rods_unequal": _rod_arm(*ROD_PARAMETERS[1]),
    "lumped_preset": pj.LumpedTwoLinkArm(),
}


@pytest.mark.parametrize("arm", ARMS.values(), ids=ARMS.keys())
def test_mass_matrix_is_positive_definite_and_m_dot_minus_2c_skew(arm, getkey):
    states = _random_states(getkey(), 64)
    for x in states:
        q, dq = x[:2], x[2:]
        mass = arm.mass_matrix(q)
        assert tree_allclose(mass, mass.T, rtol=0, atol=0)
        assert float(jnp.min(jnp.linalg.eigvalsh(mass))) > 0
        mass_rate = jax.jvp(arm.mass_matrix, (q,), (dq,))[1]
        coriolis = arm.coriolis_matrix(q, dq)
        skew = mass_rate - 2 * coriolis
        scale = max(float(jnp.max(jnp.abs(mass_rate))), float(jnp.max(jnp.abs(2 * coriolis))))
        assert tree_allclose(skew, -skew.T, rtol=0, atol=1e-15 * scale)
        # and the skew part is not trivially zero: the test can fail
        assert float(jnp.max(jnp.abs(skew))) > 1e-3 * scale


def test_vector_field_is_the_plant_form_and_inverts_the_dynamics(getkey):
    arm = pj.TwoLinkArm()
    states = _random_states(getkey(), 16)
    inputs = jax.random.normal(getkey(), (16, 2))
    external = jax.random.normal(getkey(), (16, 2))
    for x, u, w in zip(states, inputs, external, strict=True):
        dx = arm.vector_field(0.0, x, u, w)
        assert tree_allclose(dx[:2], x[2:], rtol=0, atol=0)
        expected = arm.drift(x) + arm.input_gain(x) @ u + arm.disturbance(0.0, x) + w
        assert tree_allclose(dx[2:], expected, rtol=1e-12, atol=1e-12)
        torque = arm.inverse_dynamics(x[:2], x[2:], dx[2:] - w)
        assert tree_allclose(torque, u, rtol=1e-11, atol=1e-11)
        assert tree_allclose(
            arm.input_gain(x) @ arm.mass_matrix(x[:2]), jnp.eye(2), rtol=0, atol=1e-13
        )


def _energy_drift(arm, x0, t1, dts):
    """The largest relative change of T + V along a Tsit5 run at each constant step."""

    def energy(x):
        return arm.kinetic_energy(x[:2], x[2:]) + arm.potential_energy(x[:2])

    term = diffrax.ODETerm(lambda t, x, args: arm.vector_field(t, x, jnp.zeros(2)))
    max_steps = round(t1 / min(dts)) + 1

    def drift(dt):
        solution = diffrax.diffeqsolve(
            term,
            diffrax.Tsit5(),
            t0=0.0,
            t1=t1,
            dt0=dt,
            y0=x0,
            stepsize_controller=diffrax.ConstantStepSize(),
            saveat=diffrax.SaveAt(steps=True),
            max_steps=max_steps,
        )
        assert solution.ts is not None and solution.ys is not None
        energies = jax.vmap(energy)(solution.ys)
        finite = jnp.isfinite(solution.ts)
        change = jnp.where(finite, jnp.abs(energies - energy(x0)), 0.0)
        return jnp.max(change) / jnp.abs(energy(x0)), jnp.max(jnp.where(finite, solution.ts, 0))

    return jax.jit(jax.vmap(drift))(jnp.asarray(dts))


def test_energy_is_conserved_without_damping_friction_or_input(lagrangian):
    params = ROD_PARAMETERS[1]
    arm = _rod_arm(*params, damping=0.0, friction=pj.NoFriction())
    x0 = jnp.array([0.4, 1.2, 2.0, -3.0])
    # The arm's energy is the symbolic Lagrangian's T + V.
    q0, dq0 = np.asarray(x0[:2]), np.asarray(x0[2:])
    independent = float(lagrangian["energy"](q0, dq0, params))
    own = float(arm.kinetic_energy(x0[:2], x0[2:]) + arm.potential_energy(x0[:2]))
    assert own == pytest.approx(independent, rel=1e-14)
    # Tsit5 over 20 s (tens of swings of a chaotic double pendulum) at halving steps.
    dts = (0.004, 0.002, 0.001)
    drifts, ends = _energy_drift(arm, x0, 20.0, dts)
    assert tree_allclose(ends, jnp.full(3, 20.0), rtol=1e-12, atol=0)
    drifts = np.asarray(drifts)
    assert drifts[-1] < 1e-10, drifts
    orders = np.log2(drifts[:-1] / drifts[1:])
    # Tsit5 is of order 5: the drift falls about 32-fold per halving of dt.
    assert np.all(orders > 4.0), (drifts, orders)
    assert np.all(orders < 6.5), (drifts, orders)


def test_open_loop_arm_agrees_with_solve_ivp_on_the_symbolic_equations(lagrangian):
    """The model under diffrax's Tsit5 against scipy's DOP853 on the symbolic Euler-Lagrange
    equations, with damping, smooth friction and a sinusoidal torque on each joint."""
    params = ROD_PARAMETERS[1]
    smoothing, damping = 0.05, np.array([1.0, 0.5])
    arm = _rod_arm(
        *params, damping=tuple(damping), friction=pj.SmoothStribeckFriction(smoothing=smoothing)
    )
    x0 = np.array([0.3, -0.8, 1.0, 2.0])
    t1 = 2.0

    def torque(t):
        return np.array([2.0 * np.sin(3.0 * t), 1.0 * np.cos(2.0 * t)])

    def friction(v):  # (48)-(49) smoothed, written out in numpy
        smooth_sign = np.tanh(v / smoothing)
        sigma = 1 / (1 + np.exp(-(np.abs(v) - 0.025) / smoothing))
        coulomb = 0.6 * np.exp(-3.5 * np.abs(v)) * smooth_sign
        return sigma * coulomb + (1 - sigma) * 1.0 * smooth_sign

    def rhs(t, x):
        q, dq = x[:2], x[2:]
        mass = np.asarray(lagrangian["mass"](q, params), dtype=float)
        bias = np.asarray(lagrangian["bias"](q, dq, params), dtype=float)
        ddq = np.linalg.solve(mass, torque(t) - bias - damping * dq - friction(dq))
        return np.concatenate([dq, ddq])

    reference = solve_ivp(rhs, (0.0, t1), x0, method="DOP853", rtol=1e-11, atol=1e-12)
    assert reference.success

    def field(t, x, args):
        u = jnp.stack([2.0 * jnp.sin(3.0 * t), 1.0 * jnp.cos(2.0 * t)])
        return arm.vector_field(t, x, u)

    solution = jax.jit(
        lambda x0: (
            diffrax.diffeqsolve(
                diffrax.ODETerm(field),
                diffrax.Tsit5(),
                t0=0.0,
                t1=t1,
                dt0=2.5e-4,
                y0=x0,
                stepsize_controller=diffrax.ConstantStepSize(),
                max_steps=8001,
            ).ys
        )
    )(jnp.asarray(x0))
    assert solution is not None
    # Tsit5's error is 1.4e-8 at dt = 1e-3, 2.2e-9 at 5e-4, 6.9e-10 at 2.5e-4: less than its
    # order 5, as the smoothed friction is only once differentiable at q' = 0 (two reversals
    # of each velocity here); DOP853's is about 1e-11. The states move by order 1.
    assert tree_allclose(solution[-1], reference.y[:, -1], rtol=0, atol=2e-9), (
        solution[-1] - reference.y[:, -1]
    )
    assert float(np.max(np.abs(reference.y[:, -1] - x0))) > 0.5


def _rod_coefficients(m1, m2, l1, l2):
    """The lumped coefficients of two uniform rods, written out."""
    return (
        (m1 / 3 + m2) * l1**2,
        m2 * l2**2 / 3,
        m2 * l1 * l2 / 2,
        (m1 / 2 + m2) * l1,
        m2 * l2 / 2,
    )


@pytest.mark.parametrize("params", ROD_PARAMETERS)
def test_lumped_coefficients_of_rods_give_the_rod_model(params, getkey):
    m1, m2, l1, l2, g0 = params
    friction = (pj.StribeckFriction(), pj.StribeckFriction(coulomb=0.3, static=0.5))
    rods = _rod_arm(*params, damping=(1.0, 0.5), friction=friction)
    lumped = pj.LumpedTwoLinkArm.from_coefficients(
        _rod_coefficients(m1, m2, l1, l2), gravity=g0, damping=(1.0, 0.5), friction=friction
    )
    assert tree_allclose(rods.lumped().coefficients, lumped.coefficients, rtol=1e-15, atol=0)
    states = _random_states(getkey(), 16)
    inputs = jax.random.normal(getkey(), (16, 2))
    for x, u in zip(states, inputs, strict=True):
        q, dq = x[:2], x[2:]
        assert tree_allclose(lumped.mass_matrix(q), rods.mass_matrix(q), rtol=1e-14, atol=1e-16)
        assert tree_allclose(
            lumped.coriolis_matrix(q, dq), rods.coriolis_matrix(q, dq), rtol=1e-14, atol=1e-16
        )
        assert tree_allclose(
            lumped.gravity_torque(q), rods.gravity_torque(q), rtol=1e-14, atol=1e-14
        )
        assert tree_allclose(
            lumped.vector_field(0.0, x, u), rods.vector_field(0.0, x, u), rtol=1e-12, atol=1e-12
        )
    assert tree_allclose(
        lumped.joint_disturbance_bounds(), rods.joint_disturbance_bounds(), rtol=1e-14, atol=0
    )


def test_lumped_preset_is_not_a_pair_of_rods():
    preset = pj.LumpedTwoLinkArm()
    assert tree_allclose(preset.coefficients, jnp.asarray(PRESET), rtol=0, atol=0)
    assert float(preset.gravity) == 9.8
    _, p2, p3, p4, p5 = PRESET
    # Rods with the preset's p2..p5: l2 = 3 p2 / (2 p5), m2 = 2 p5 / l2, l1 = p3 / p5,
    # m1 = 2 (p4 - m2 l1) / l1, and then p1 = (m1 / 3 + m2) l1^2 = 2.4693, not 2.9.
    l2 = 1.5 * p2 / p5
    m2 = 2 * p5 / l2
    l1 = p3 / p5
    m1 = 2 * (p4 - m2 * l1) / l1
    coefficients = _rod_coefficients(m1, m2, l1, l2)
    assert np.allclose(coefficients[1:], PRESET[1:], rtol=1e-14, atol=0)
    assert coefficients[0] == pytest.approx(2.4693, abs=1e-4)


@jax.jit
def _mass_matrices(arm, q2):
    return jax.vmap(lambda c: arm.mass_matrix(jnp.stack([jnp.zeros_like(c), c])))(q2)


def _grid_bounds(arm, points=200_001):
    masses = np.asarray(_mass_matrices(arm, jnp.linspace(-math.pi, math.pi, points)))
    inverses = np.linalg.inv(masses)  # numpy's inverse, an independent computation
    return np.max(np.abs(inverses) @ np.asarray(arm.friction_bounds()), axis=0)


_joint_disturbance_bounds = jax.jit(lambda arm: arm.joint_disturbance_bounds())


def _random_lumped_arms(key, count):
    arms = []
    for subkey in jax.random.split(key, count):
        k1, k2, k3 = jax.random.split(subkey, 3)
        p1, p2 = np.asarray(jax.random.uniform(k1, (2,), minval=0.05, maxval=3.0))
        # p3 up to 0.999 sqrt(p1 p2): M nearly singular at cos q2 = +-1 in some draws
        p3 = float(jax.random.uniform(k2, (), minval=0.01, maxval=0.999)) * math.sqrt(p1 * p2)
        f1, f2 = np.asarray(jax.random.uniform(k3, (2,), minval=0.0, maxval=2.0))
        friction = (pj.StribeckFriction(static=f1, coulomb=0.0), pj.StribeckFriction(static=f2))
        arms.append(pj.LumpedTwoLinkArm(p1=p1, p2=p2, p3=p3, friction=friction))
    return arms


def test_joint_disturbance_bounds_are_the_supremum_over_q2(getkey):
    arms = [pj.TwoLinkArm(), _rod_arm(*ROD_PARAMETERS[1]), pj.LumpedTwoLinkArm()]
    arms += _random_lumped_arms(getkey(), 20)
    for arm in arms:
        closed_form = np.asarray(_joint_disturbance_bounds(arm))
        grid = _grid_bounds(arm)
        # the grid's maximum is a value of the function, so at most the supremum, and the
        # grid is dense enough to come within 1e-6 of it
        assert np.all(grid <= closed_form * (1 + 1e-12)), (arm, grid, closed_form)
        assert np.allclose(grid, closed_form, rtol=1e-6, atol=0), (arm, grid, closed_form)
    assert float(pj.LumpedTwoLinkArm().disturbance_bound()) == pytest.approx(
        float(np.max(np.asarray(pj.LumpedTwoLinkArm().joint_disturbance_bounds()))), rel=0
    )


def test_joint_disturbance_bounds_bound_the_disturbance(getkey):
    arm = pj.TwoLinkArm(friction=(pj.StribeckFriction(), pj.StribeckFriction(static=0.8)))
    states = _random_states(getkey(), 4096, velocity=0.05)  # both friction branches
    psi = jax.jit(jax.vmap(lambda x: arm.disturbance(0.0, x)))(states)
    bounds = arm.joint_disturbance_bounds()
    assert bool(jnp.all(jnp.abs(psi) <= bounds))
    assert tree_allclose(arm.friction_bounds(), jnp.array([1.0, 0.8]), rtol=0, atol=0)
    # Joint i's bound is attained: at the worst q2 of a fine grid, with each velocity in the
    # static branch (|q'| < 0.025, friction Fbar sign(q')) and of the sign of M^{-1}_ij.
    q2 = jnp.linspace(-math.pi, math.pi, 200_001)
    inverses = np.linalg.inv(
        np.asarray(jax.vmap(lambda c: arm.mass_matrix(jnp.stack([0.0, c])))(q2))
    )
    for i in range(2):
        worst = int(np.argmax(np.abs(inverses[:, i, :]).sum(axis=1)))
        velocity = 0.01 * np.sign(inverses[worst, i, :])
        x = jnp.concatenate([jnp.array([0.3, q2[worst]]), jnp.asarray(velocity)])
        attained = abs(float(arm.disturbance(0.0, x)[i]))
        assert attained <= float(bounds[i]) * (1 + 1e-14)
        assert attained == pytest.approx(float(bounds[i]), rel=1e-6)


def test_manipulator_plant_estimates_the_bound_on_a_grid():
    rods = pj.TwoLinkArm()
    generic = pj.ManipulatorPlant(
        mass_matrix_fn=lambda q: rods.mass_matrix(q),
        coriolis_fn=lambda q, dq: rods.coriolis_matrix(q, dq),
        gravity_fn=lambda q: rods.gravity_torque(q),
        dof=2,
        damping=2.0,
    )
    estimate = np.asarray(generic.joint_disturbance_bounds())
    exact = np.asarray(rods.joint_disturbance_bounds())
    assert np.all(estimate <= exact * (1 + 1e-12))
    assert np.allclose(estimate, exact, rtol=1e-2, atol=0)
    asserted = eqx.tree_at(
        lambda plant: plant.disturbance_bounds,
        generic,
        jnp.array([50.0, 140.0]),
        is_leaf=lambda v: v is None,
    )
    assert tree_allclose(
        asserted.joint_disturbance_bounds(), jnp.array([50.0, 140.0]), rtol=0, atol=0
    )
    assert float(asserted.disturbance_bound()) == 140.0


def _one_link(arm: pj.SingleJointArm, **kwargs) -> pj.ManipulatorPlant:
    inertia = arm.mass * arm.length**2 / 3
    return pj.ManipulatorPlant(
        mass_matrix_fn=lambda q: jnp.reshape(inertia, (1, 1)),
        coriolis_fn=lambda q, dq: jnp.zeros((1, 1)),
        # the paper's gravity term (47) is a point mass's, m g0 l cos x1 (a rod's: m g0 l / 2)
        gravity_fn=lambda q: arm.mass * arm.gravity * arm.length * jnp.cos(q),
        dof=1,
        damping=arm.damping,
        friction=arm.friction,
        **kwargs,
    )


@pytest.mark.parametrize(
    "friction", [pj.StribeckFriction(), pj.SmoothStribeckFriction(), pj.NoFriction()]
)
def test_one_link_manipulator_is_the_single_joint_arm(friction, getkey):
    arm = pj.SingleJointArm(friction=friction)
    link = _one_link(arm)
    assert link.state_names == ("q1", "dq1")
    states = jnp.concatenate(
        [
            jax.random.uniform(getkey(), (256, 1), minval=-4.0, maxval=4.0),
            jax.random.uniform(getkey(), (256, 1), minval=-0.1, maxval=0.1),  # both branches
        ],
        axis=0,
    ).reshape(-1, 2)
    inputs = jax.random.normal(getkey(), (states.shape[0],)) * 5
    times = jax.random.uniform(getkey(), (states.shape[0],))
    single = jax.vmap(arm.vector_field)(times, states, inputs)
    manipulator = jax.vmap(lambda t, x, u: link.vector_field(t, x, u[None]))(times, states, inputs)
    scale = float(jnp.max(jnp.abs(single[:, 1])))
    assert tree_allclose(manipulator, single, rtol=1e-14, atol=4e-16 * scale)
    assert float(link.disturbance_bound()) == pytest.approx(
        float(arm.disturbance_bound()), rel=1e-14
    )


def test_vector_field_gradients_match_finite_differences(getkey):
    """Through the linear solve: the gradient with respect to the state, the input and the arm's
    masses and lengths, against central differences."""
    x = _random_states(getkey(), 1)[0]
    u = jax.random.normal(getkey(), (2,))
    weights = jax.random.normal(getkey(), (4,))
    arm = pj.TwoLinkArm(friction=pj.SmoothStribeckFriction(smoothing=0.5), damping=(2.0, 1.0))

    def objective(x, u, parameters):
        m1, m2, l1, l2 = parameters
        plant = eqx.tree_at(lambda a: (a.m1, a.m2, a.l1, a.l2), arm, (m1, m2, l1, l2))
        return weights @ plant.vector_field(0.0, x, u)

    parameters = jnp.array([1.5, 1.5, 0.3, 0.3])
    points = (x, u, parameters)
    gradients = jax.jit(jax.grad(objective, argnums=(0, 1, 2)))(*points)
    step = 1e-6
    for argnum, (point, gradient) in enumerate(zip(points, gradients, strict=True)):

        def shifted(bump, argnum=argnum, point=point):
            args = list(points)
            args[argnum] = point + bump
            return objective(*args)

        bumps = step * jnp.eye(point.shape[0])
        up, down = jax.jit(jax.vmap(shifted))(jnp.concatenate([bumps, -bumps])).reshape(2, -1)
        differences = (up - down) / (2 * step)
        assert tree_allclose(gradient, differences, rtol=1e-6, atol=1e-6), argnum
        assert float(jnp.max(jnp.abs(gradient))) > 1e-3  # a nonzero gradient, or nothing tested


@pytest.mark.parametrize("arm", ARMS.values(), ids=ARMS.keys())
def test_vector_field_under_jit_and_vmap(arm, getkey):
    states = _random_states(getkey(), 32)
    inputs = jax.random.normal(getkey(), (32, 2))
    batched = jax.jit(jax.vmap(lambda x, u: arm.vector_field(0.0, x, u)))(states, inputs)
    single = jax.jit(lambda t, x, u: arm.vector_field(t, x, u))
    one_by_one = jnp.stack([single(0.0, x, u) for x, u in zip(states, inputs, strict=True)])
    assert tree_allclose(batched, one_by_one, rtol=1e-13, atol=1e-13)
    eager = jnp.stack(
        [arm.vector_field(0.0, x, u) for x, u in zip(states[:2], inputs[:2], strict=True)]
    )
    assert tree_allclose(batched[:2], eager, rtol=1e-13, atol=1e-13)
    # a batch of arms, vmapped over a leaf
    masses = jnp.array([1.0, 1.5, 2.0])

    def with_mass(m2):
        return eqx.tree_at(lambda a: a.p2 if isinstance(a, pj.LumpedTwoLinkArm) else a.m2, arm, m2)

    fields = jax.vmap(lambda m2: with_mass(m2).vector_field(0.0, states[0], inputs[0]))(masses)
    for m2, field in zip(masses, fields, strict=True):
        assert tree_allclose(
            field, with_mass(m2).vector_field(0.0, states[0], inputs[0]), rtol=1e-13, atol=1e-13
        )
    bounds = jax.jit(lambda a: a.joint_disturbance_bounds())(arm)
    assert tree_allclose(bounds, arm.joint_disturbance_bounds(), rtol=1e-14, atol=0)


def test_state_names_and_friction_per_joint():
    arm = pj.TwoLinkArm(friction=[pj.NoFriction(), pj.StribeckFriction()])
    assert arm.state_names == ("q1", "q2", "dq1", "dq2")
    assert arm.dof == 2
    assert isinstance(arm.friction, tuple)
    torque = arm.friction_torque(jnp.array([1.0, 1.0]))
    assert tree_allclose(torque, jnp.array([0.0, 0.6 * math.exp(-3.5)]), rtol=1e-15, atol=0)
    assert tree_allclose(arm.friction_bounds(), jnp.array([0.0, 1.0]), rtol=0, atol=0)
    three = pj.ManipulatorPlant(
        mass_matrix_fn=lambda q: jnp.eye(3),
        coriolis_fn=lambda q, dq: jnp.zeros((3, 3)),
        gravity_fn=lambda q: jnp.zeros(3),
        dof=3,
    )
    assert three.state_names == ("q1", "q2", "q3", "dq1", "dq2", "dq3")
    assert tree_allclose(three.joint_disturbance_bounds(), jnp.ones(3), rtol=0, atol=0)


@pytest.mark.parametrize("dof", [1, 3, 6, 7])
def test_accelerations_solve_with_the_mass_matrix(dof, getkey):
    """Up to six joints the solve is a written-out Cholesky factorisation, above it LAPACK's:
    both against numpy's solve, for a random well-conditioned M(q) and random states."""
    factor = jax.random.normal(getkey(), (dof, dof))
    base = factor @ factor.T + dof * jnp.eye(dof)
    coupling = jax.random.normal(getkey(), (dof, dof))
    coupling = coupling + coupling.T
    plant = pj.ManipulatorPlant(
        mass_matrix_fn=lambda q: base + 0.5 * jnp.sin(q[0]) * coupling / dof,
        coriolis_fn=lambda q, dq: jnp.outer(jnp.cos(q), dq) / dof,
        gravity_fn=lambda q: jnp.cos(q),
        dof=dof,
        damping=0.5,
        friction=pj.NoFriction(),
    )
    states = jax.random.normal(getkey(), (8, 2 * dof))
    inputs = jax.random.normal(getkey(), (8, dof))
    fields = jax.jit(jax.vmap(lambda x, u: plant.vector_field(0.0, x, u)))(states, inputs)
    masses = np.asarray(jax.jit(jax.vmap(plant.mass_matrix))(states[:, :dof]))
    rows = zip(np.asarray(states), np.asarray(inputs), np.asarray(fields), masses, strict=True)
    for x, u, field, mass in rows:
        q, dq = x[:dof], x[dof:]
        torque = u - np.cos(q) - np.outer(np.cos(q), dq) @ dq / dof - 0.5 * dq
        assert np.allclose(field[dof:], np.linalg.solve(mass, torque), rtol=1e-12, atol=1e-13)
        assert np.array_equal(field[:dof], dq)
    gain = plant.input_gain(states[0])
    assert tree_allclose(
        gain @ plant.mass_matrix(states[0, :dof]), jnp.eye(dof), rtol=0, atol=1e-13
    )


def test_a_mass_matrix_that_is_not_positive_definite_gives_nan():
    plant = pj.ManipulatorPlant(
        mass_matrix_fn=lambda q: jnp.array([[1.0, 2.0], [2.0, 1.0]]),  # eigenvalues 3 and -1
        coriolis_fn=lambda q, dq: jnp.zeros((2, 2)),
        gravity_fn=lambda q: jnp.zeros(2),
        dof=2,
        disturbance_bounds=0.0,
    )
    field = plant.vector_field(0.0, jnp.zeros(4), jnp.ones(2))
    assert bool(jnp.all(jnp.isnan(field[2:])))


def _fn(q):
    return jnp.eye(2)


@pytest.mark.parametrize(
    ("build", "error", "match"),
    [
        (
            lambda: pj.TwoLinkArm(m1=-1.0),
            ValueError,
            r"m1 = -1\.0 is not allowed: m1 must lie in \(0, inf\)",
        ),
        (
            lambda: pj.TwoLinkArm(l2=0.0),
            ValueError,
            r"l2 = 0\.0 is not allowed: l2 must lie in \(0, inf\)",
        ),
        (lambda: pj.TwoLinkArm(m2=math.nan), ValueError, r"m2 = nan is not allowed"),
        (
            lambda: pj.TwoLinkArm(m1="heavy"),
            ValueError,
            r"m1 = 'heavy' is not allowed: m1 must be a real number",
        ),
        (
            lambda: pj.TwoLinkArm(damping=-0.5),
            ValueError,
            r"damping = -0\.5 is not allowed: damping must lie in \[0, inf\)",
        ),
        (
            lambda: pj.TwoLinkArm(damping=(1.0, 2.0, 3.0)),
            ValueError,
            r"damping has shape \(3,\); a manipulator with 2 joints takes one value for every "
            r"joint \(shape \(\)\) or one per joint \(shape \(2,\)\)",
        ),
        (lambda: pj.TwoLinkArm(gravity=-9.8), ValueError, r"gravity = -9\.8 is not allowed"),
        (
            lambda: pj.TwoLinkArm(friction="stribeck"),
            TypeError,
            r"friction = 'stribeck' is not allowed: friction must be an instance of "
            "AbstractFriction",
        ),
        (
            lambda: pj.TwoLinkArm(friction=(pj.NoFriction(),)),
            ValueError,
            r"friction has 1 models; a manipulator with 2 joints takes 2 \(one per joint\)",
        ),
        (
            lambda: pj.TwoLinkArm(friction=(pj.NoFriction(), 0.6)),
            TypeError,
            r"friction\[1\] = 0\.6 is not allowed",
        ),
        (
            lambda: pj.LumpedTwoLinkArm(p2=0.0),
            ValueError,
            r"p2 = 0\.0 is not allowed: p2 must lie in \(0, inf\)",
        ),
        (
            lambda: pj.LumpedTwoLinkArm(p5=-1.0),
            ValueError,
            r"p5 = -1\.0 is not allowed: p5 must lie in \[0, inf\)",
        ),
        (
            lambda: pj.LumpedTwoLinkArm(p1=1.0, p2=0.5, p3=0.8),
            ValueError,
            r"p1 = 1\.0, p2 = 0\.5, p3 = 0\.8 is not allowed: the mass matrix is positive "
            r"definite for every q2 only if p1 p2 > p3\^2",
        ),
        (
            lambda: pj.LumpedTwoLinkArm.from_coefficients((1.0, 2.0)),
            ValueError,
            r"coefficients = \(1\.0, 2\.0\) is not allowed: coefficients must be the five "
            r"numbers \(p1, p2, p3, p4, p5\)",
        ),
        (
            lambda: pj.ManipulatorPlant(
                mass_matrix_fn=None,  # pyright: ignore[reportArgumentType]
                coriolis_fn=_fn,
                gravity_fn=_fn,
                dof=2,
            ),
            TypeError,
            r"mass_matrix_fn = None is not allowed: mass_matrix_fn must be callable",
        ),
        (
            lambda: pj.ManipulatorPlant(mass_matrix_fn=_fn, coriolis_fn=_fn, gravity_fn=_fn, dof=0),
            ValueError,
            r"dof = 0 is not allowed: dof must be >= 1",
        ),
        (
            lambda: pj.ManipulatorPlant(
                mass_matrix_fn=_fn,
                coriolis_fn=_fn,
                gravity_fn=_fn,
                dof=2.0,  # pyright: ignore[reportArgumentType]
            ),
            ValueError,
            r"dof = 2\.0 is not allowed: dof must be an integer",
        ),
        (
            lambda: pj.ManipulatorPlant(
                mass_matrix_fn=_fn, coriolis_fn=_fn, gravity_fn=_fn, dof=2, disturbance_bounds=-1.0
            ),
            ValueError,
            r"disturbance_bounds = -1\.0 is not allowed",
        ),
        (
            lambda: pj.ManipulatorPlant(
                mass_matrix_fn=_fn,
                coriolis_fn=_fn,
                gravity_fn=_fn,
                dof=2,
                disturbance_bounds=(1.0, 2.0, 3.0),
            ),
            ValueError,
            r"disturbance_bounds has shape \(3,\)",
        ),
    ],
)
def test_bad_inputs_are_refused_by_name(build, error, match):
    with pytest.raises(error, match=match):
        build()
