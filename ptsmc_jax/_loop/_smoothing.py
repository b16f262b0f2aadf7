"""The smooth surrogate of a closed loop, for the methods that follow gradients.

Each part that gradients cannot pass through says what stands in for it
(`AbstractSwitching.smoothed`, `AbstractFriction.smoothed`); `smooth_surrogate` traverses a
loop and asks every such part. The requirement's robustness, a minimum over time, has its
smooth stand-in here too (`soft_robustness`). Every workflow that differentiates a rollout
(tuning by gradient, the worst-case search's gradient ascent) uses these, and only these.
"""

import jax
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike

from .._physics._friction import AbstractFriction
from .._physics._functions import AbstractSwitching
from ._closed_loop import ClosedLoop


def _is_smoothable(node) -> bool:
    return isinstance(node, AbstractSwitching | AbstractFriction)


def smooth_surrogate(
    system: ClosedLoop, epsilon: ArrayLike, friction_smoothing: ArrayLike = 2.5e-3
) -> ClosedLoop:
    """The same closed loop with every switching function replaced by its smooth form
    (``tanh(s / epsilon)``, `SmoothSign`, by default) and every friction model by its own
    (the Stribeck friction (48)-(49) by `SmoothStribeckFriction` of width
    ``friction_smoothing``): what each part's ``smoothed`` returns.

    Only what gradients cannot pass through is replaced; gains, approximator, reference and
    everything else are shared. ``epsilon`` may be traced (annealing recompiles nothing).
    """

    def replace(node):
        if isinstance(node, AbstractSwitching):
            return node.smoothed(epsilon)
        if isinstance(node, AbstractFriction):
            return node.smoothed(friction_smoothing)
        return node

    return jax.tree.map(replace, system, is_leaf=_is_smoothable)


def soft_robustness(
    tracking_error: Array,
    inside: Array,
    tolerance: ArrayLike,
    temperature: float = 1e-3,
    delta: float = 1e-4,
) -> Array:
    """The smooth stand-in for the requirement's robustness ``rho = min_k (band - |e_k|)``
    over the samples ``inside`` its window (docs: Theory, the requirement): a soft minimum
    ``-tau log(mean_k exp(-(band - |e_k|_delta) / tau))`` with ``|e|_delta =
    sqrt(e^2 + delta^2)``, which tends to ``rho`` as ``tau, delta -> 0``."""
    margin = tolerance - jnp.sqrt(tracking_error * tracking_error + delta**2)
    scaled = jnp.where(inside, -margin / temperature, -jnp.inf)
    count = jnp.maximum(jnp.sum(inside), 1).astype(tracking_error.dtype)
    return -temperature * (jax.nn.logsumexp(scaled) - jnp.log(count))
