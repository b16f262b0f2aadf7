"""The names the command line offers (controllers, approximators, samplers), without JAX, so
that ``ptsmc ... --help`` answers at once; the modules that build the objects import them
from here."""

CONTROLLERS: tuple[str, ...] = (
    "ptntsmc",
    "fixed_time",
    "finite_time",
    "linear",
    "prescribed_time",
)
APPROXIMATORS: tuple[str, ...] = ("enn", "rbf", "exact", "none")
#: The predefined-time laws of ``--surface-law`` and ``--reaching-law``
#: (`ptsmc_jax._physics._laws.LAWS`).
LAW_NAMES: tuple[str, ...] = ("arctan", "exponential", "rational", "gamma", "aldana_lopez")
#: The initial-state samplers' command-line names (`ptsmc_jax._scenarios._samplers.SAMPLERS`).
SAMPLER_NAMES: tuple[str, ...] = ("box", "grid", "log-radius")
#: The worst-case search methods (`ptsmc_jax._search._methods.METHODS`).
SEARCH_METHODS: tuple[str, ...] = (
    "random",
    "sobol",
    "cmaes",
    "gradient",
    "hybrid",
    "nelder-mead",
    "descent",
)
#: The tuners of ``ptsmc tune --method`` (`ptsmc_jax.TuneConfig.method`).
TUNE_METHODS: tuple[str, ...] = ("gradient", "cmaes", "nelder-mead")
#: The environment variable that moves the persistent compilation cache (a folder) or turns it
#: off (``off``); `ptsmc_jax._execute.enable_compilation_cache` reads it.
CACHE_VARIABLE: str = "PTSMC_JAX_CACHE_DIR"
