"""What every hand-written implementation of the benchmark shares: constants and initial states.

The closed loop is ``ptsmc_jax.paper_example("ptntsmc", "enn")``: the single-joint arm (47)
with the friction (48)-(49), the PT-NTSMC (7), (24)-(25) with the singular
term saturated (10), the emotional neural network (12)-(18) on a 5 x 5 grid and its adaptive
laws (34)-(37) with the Lyapunov-consistent sign of (35), ``xd = sin(pi t / 3)``, explicit
Euler with a fixed step. The constants below are written out the way a researcher would
hard-code them; `check_against_toolkit` asserts they equal the leaves of the toolkit's module,
so the implementations cannot silently drift apart.
"""

import itertools
import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class PaperConstants:
    """The numbers of the paper's example and of the toolkit's documented defaults."""

    # Arm (47) and friction (48)-(49).
    mass: float = 1.5
    length: float = 0.3
    damping: float = 2.0
    gravity: float = 10.0
    coulomb: float = 0.6
    static: float = 1.0
    decay: float = 3.5
    threshold: float = 0.025
    # Reference xd = sin(omega t).
    omega: float = math.pi / 3
    # PT-NTSMC (7), (24)-(25), saturation (10).
    T1: float = 0.5
    T2: float = 0.5
    eta1: float = 0.2
    eta2: float = 0.2
    alpha: float = 1.0
    beta: float = 1.0
    K: float = 30.0
    h: float = 50.0
    # ENN (12)-(18): a 5 x 5 grid over x1 in [-1.5, 1.5], x2 in [-3, 3], width = spacing.
    lower: tuple[float, float] = (-1.5, -3.0)
    upper: tuple[float, float] = (1.5, 3.0)
    nodes_per_dim: int = 5
    # Adaptive laws (34)-(37).
    lambda1: float = 5000.0
    lambda2: float = 5000.0
    lambda3: float = 0.1
    lambda4: float = 0.1
    # Metrics (docs: Theory, the metrics) and divergence.
    tolerance: float = 1e-2
    state_bound: float = 1e8

    @property
    def inertia(self) -> float:
        """``I = m l^2 / 3`` (47)."""
        return self.mass * self.length**2 / 3

    def law_coefficients(self, T: float, eta: float) -> tuple[float, float]:
        """``(k alpha (1/2)^(1-eta/2), k beta (1/2)^(1+eta/2))`` of ``phi`` (Lemma 1)."""
        k = math.pi / (eta * T * math.sqrt(self.alpha * self.beta))
        return k * self.alpha * 0.5 ** (1 - eta / 2), k * self.beta * 0.5 ** (1 + eta / 2)

    def enn_grid(self) -> tuple[np.ndarray, np.ndarray]:
        """The ENN's initial centres ``(25, 2)`` and widths ``(25,)``."""
        axes = [
            np.linspace(lo, hi, self.nodes_per_dim)
            for lo, hi in zip(self.lower, self.upper, strict=True)
        ]
        centres = np.array(list(itertools.product(*axes)))
        extents = np.subtract(self.upper, self.lower)
        spacing = float(np.min(extents / (self.nodes_per_dim - 1)))
        return centres, np.full(centres.shape[0], spacing)


CONSTANTS = PaperConstants()


def initial_states(n: int, seed: int = 0, half_width=(0.5, 1.0)) -> np.ndarray:
    """``n`` initial plant states drawn uniformly from a box around the paper's ``(pi/6, 0)``.

    The box is ``x1 in pi/6 +- 0.5`` rad, ``x2 in +- 1`` rad/s (inside the ENN's box).
    """
    rng = np.random.default_rng(seed)
    centre = np.array([math.pi / 6, 0.0])
    return centre + rng.uniform(-1.0, 1.0, size=(n, 2)) * np.asarray(half_width)


def finalise_exit_time(exit_time: np.ndarray, t1: float, dt: float) -> np.ndarray:
    """The toolkit's settling/reaching time from the running "last exit" time
    (docs: Theory, the metrics).

    ``exit_time`` is ``t_k + dt`` of the last sample ``k`` outside the band (``t0`` if none);
    a trajectory still outside at ``t1`` has not settled (``inf``).
    """
    return np.where(exit_time > t1 + 0.5 * dt, np.inf, exit_time)


def check_against_toolkit(constants: PaperConstants = CONSTANTS) -> None:
    """Raise ``AssertionError`` unless the constants equal ``paper_example``'s leaves."""
    import ptsmc_jax

    system = ptsmc_jax.paper_example("ptntsmc", "enn")
    plant, controller, enn = system.plant, system.controller, system.approximator
    # The paper's example is made of these pieces (and the checks below need their fields).
    assert isinstance(plant, ptsmc_jax.SingleJointArm)
    assert isinstance(plant.friction, ptsmc_jax.StribeckFriction)
    assert isinstance(controller, ptsmc_jax.SlidingModeController)
    assert isinstance(controller.surface, ptsmc_jax.PredefinedTimeSurface)
    assert isinstance(controller.reaching_law, ptsmc_jax.PredefinedTimeReachingLaw)
    assert isinstance(enn, ptsmc_jax.EmotionalNN)
    assert isinstance(system.reference, ptsmc_jax.SinusoidalReference)
    friction, rates = plant.friction, system.adaptation.rates
    centres, widths = constants.enn_grid()
    pairs = {
        "mass": (plant.mass, constants.mass),
        "length": (plant.length, constants.length),
        "damping": (plant.damping, constants.damping),
        "gravity": (plant.gravity, constants.gravity),
        "coulomb": (friction.coulomb, constants.coulomb),
        "static": (friction.static, constants.static),
        "decay": (friction.decay, constants.decay),
        "threshold": (friction.threshold, constants.threshold),
        "omega": (system.reference.frequency, constants.omega),
        "T1": (controller.surface.T1, constants.T1),
        "T2": (controller.reaching_law.T2, constants.T2),
        "eta1": (controller.surface.eta1, constants.eta1),
        "eta2": (controller.reaching_law.eta2, constants.eta2),
        "alpha": (controller.surface.alpha, constants.alpha),
        "beta": (controller.surface.beta, constants.beta),
        "K": (controller.reaching_law.K, constants.K),
        "h": (controller.saturation_bound, constants.h),
        "lambda1": (rates["amygdala_weights"], constants.lambda1),
        "lambda2": (rates["orbitofrontal_weights"], constants.lambda2),
        "lambda3": (rates["centres"], constants.lambda3),
        "lambda4": (rates["widths"], constants.lambda4),
        "centres": (enn.centres, centres),
        "widths": (enn.widths, widths),
        "amygdala_weights": (enn.amygdala_weights, 0.0),
        "orbitofrontal_weights": (enn.orbitofrontal_weights, 0.0),
    }
    for name, (toolkit, ours) in pairs.items():
        toolkit = np.asarray(toolkit, dtype=float)
        if not np.allclose(toolkit, ours, rtol=1e-6, atol=0.0):
            raise AssertionError(f"{name}: ptsmc_jax has {toolkit}, the benchmark has {ours}")
    gates = system.adaptation.gates
    expected = {
        "amygdala_weights": "positive_part",
        "orbitofrontal_weights": "s",
        "centres": "s",
        "widths": "s",
    }
    if gates != expected:
        raise AssertionError(f"adaptation gates {gates} differ from the benchmark's {expected}")
