"""The figures: what they say (labels, titles, counts) and that the library leaves the
user's matplotlib backend alone. Synthetic sweep results keep every test cheap."""

import os
import subprocess
import sys
from types import SimpleNamespace
from typing import Any, cast

import matplotlib

matplotlib.use("Agg")  # (the test process draws to files; the library itself does not choose)

import matplotlib.pyplot as plt
import numpy as np
import pytest
from matplotlib.collections import PathCollection, PolyCollection

import ptsmc_jax as pj
from ptsmc_jax import plotting

SUCCESSFUL = int(pj.RolloutResult.successful._value)
NONFINITE = int(pj.RolloutResult.nonfinite._value)


def _sweep_result(
    n: int, *, diverged: int = 0, unsettled: int = 0, bound: float | None = 1.0, seed: int = 0
) -> pj.SweepResult:
    """``n`` states; the first ``diverged`` diverged, the next ``unsettled`` did not settle;
    settling times between 0.05 and 0.3 s, growing with the initial error."""
    rng = np.random.default_rng(seed)
    errors = rng.uniform([-2.0, -5.0], [2.0, 5.0], size=(n, 2))
    norm = np.hypot(errors[:, 0], errors[:, 1])
    settling = 0.05 + 0.25 * np.arctan(norm) / (np.pi / 2)
    result = np.full(n, SUCCESSFUL, dtype=np.int8)
    result[:diverged] = NONFINITE
    settling[: diverged + unsettled] = np.inf
    zeros = np.zeros(n)
    return pj.SweepResult(
        initial_states=errors,
        initial_errors=errors,
        settling_time=settling,
        reaching_time=settling,
        ise=zeros,
        peak_u=zeros,
        chattering=zeros,
        divergence_time=np.where(result != SUCCESSFUL, 0.01, np.inf),
        result=result,
        meta={
            "config": {"sampler": {"sampler": "box"}, "tolerance": 0.01},
            "predefined_bound": bound,
        },
    )


@pytest.fixture(autouse=True)
def _close_figures():
    yield
    plt.close("all")


@pytest.fixture
def ax():
    return plt.subplots()[1]


def _texts(ax) -> str:
    return "\n".join(text.get_text() for text in ax.texts)


@pytest.mark.slow  # a fresh Python process
def test_importing_the_library_keeps_the_users_backend():
    # MPLBACKEND=svg selects the (non-interactive, always available) svg backend; importing
    # ptsmc_jax and its figures, and drawing one, must leave it selected.
    code = (
        "import ptsmc_jax, ptsmc_jax.plotting, matplotlib, matplotlib.pyplot as plt\n"
        "plt.subplots()\n"
        "print(matplotlib.get_backend())\n"
    )
    environment = os.environ | {"MPLBACKEND": "svg", "JAX_PLATFORMS": "cpu"}
    completed = subprocess.run(
        [sys.executable, "-c", code], env=environment, capture_output=True, text=True, timeout=120
    )
    assert completed.returncode == 0, completed.stderr
    assert completed.stdout.strip().lower() == "svg"


def test_many_states_are_drawn_as_a_density(ax):
    many = _sweep_result(plotting.DENSITY_THRESHOLD + 1000)
    handle = plotting.settling_time_plot(many, ax=ax)
    assert isinstance(handle, PolyCollection)  # hexagonal bins, not one marker per state
    assert not isinstance(handle, PathCollection)
    assert len(ax.figure.axes) == 2  # and a colour bar
    assert ax.figure.axes[1].get_ylabel() == "states per bin"
    few = _sweep_result(100)
    _, other = plt.subplots()
    assert isinstance(plotting.settling_time_plot(few, ax=other), PathCollection)
    # density=False keeps the markers for any N (e.g. to overlay controllers).
    _, forced = plt.subplots()
    assert isinstance(plotting.settling_time_plot(many, ax=forced, density=False), PathCollection)


def test_initial_error_axis_has_units(ax):
    plotting.settling_time_plot(_sweep_result(50), ax=ax)
    label = ax.get_xlabel()
    assert "in rad," in label and "in rad/s" in label
    assert ax.get_ylabel() == "settling time of $e$ [s]"


def test_title_names_n_sampler_and_band(tmp_path):
    result = _sweep_result(123)
    title = plotting.sweep_title(result)
    assert "N = 123 states" in title
    assert "box sampler" in title
    assert "0.01 rad" in title
    paths = plotting.save_sweep_figures(result, tmp_path, label="ptntsmc")
    assert all(path.stat().st_size > 0 for path in paths)


def test_diverged_and_not_settled_are_counted_apart(ax):
    result = _sweep_result(40, diverged=2, unsettled=3)
    handle = plotting.settling_time_plot(result, ax=ax, label="ptntsmc")
    assert handle.get_label() == "ptntsmc (3 not settled, 2 diverged)"
    assert len(cast(Any, handle).get_offsets()) == 35
    assert _texts(ax) == ""  # not all diverged: no note


def test_an_all_diverged_sweep_says_so(tmp_path, ax):
    result = _sweep_result(8, diverged=8)
    handle = plotting.settling_time_plot(result, ax=ax, label="ptntsmc")
    assert handle.get_label() == "ptntsmc (8 diverged)"  # not "8 not settled"
    assert "all 8 states diverged" in _texts(ax)
    _, histogram_ax = plt.subplots()
    plotting.settling_time_histogram(result, ax=histogram_ax, label="ptntsmc")
    assert "all 8 states diverged" in _texts(histogram_ax)
    plotting.save_sweep_figures(result, tmp_path, label="ptntsmc")  # draws without error


def test_histogram_fits_the_data_and_names_a_far_bound(ax):
    result = _sweep_result(500, bound=1.5)  # settling times end below 0.3 s
    plotting.settling_time_histogram(result, ax=ax)
    largest = float(np.max(result.settling_time))
    assert ax.get_xlim()[1] == pytest.approx(1.05 * largest)
    assert not ax.lines  # no line at 1.5 s to stretch the axis
    assert "$T_1 + T_2$ = 1.5 s lies off the axis" in ax.get_xlabel()


def test_histogram_draws_a_near_bound_as_a_line(ax):
    result = _sweep_result(500, bound=0.35)
    plotting.settling_time_histogram(result, ax=ax)
    (line,) = ax.lines
    assert np.asarray(line.get_xdata(), dtype=float)[0] == 0.35
    assert ax.get_xlim()[1] > 0.35
    assert "off the axis" not in ax.get_xlabel()


def test_sliding_variable_axis_has_a_unit(ax):
    response = SimpleNamespace(time=np.linspace(0, 1, 5), sliding_variable=np.zeros(5))
    plotting.sliding_plot(cast(pj.Response, response), ax=ax)
    assert ax.get_ylabel() == "$s$ [rad/s]"


def test_convergence_times_beyond_the_bounds_are_explained(ax):
    times = {
        "PT-NTSMC": {
            "reaching of s, band 0.01": 4.5085,
            "reaching of s, band 0.2": 0.185,
            "settling of e, band 0.01": 0.1645,
        }
    }
    plotting.convergence_time_plot(times, bounds={"T2": 0.5, "T1 + T2": 1.0}, ax=ax)
    notes = [text.get_text() for text in ax.texts]
    assert "4.508 s\nlast exit\nfrom the band" in notes
    assert "0.185 s" in notes  # below the bounds: the value only
    caption = ax.get_xlabel()
    assert "last exit from the band" in caption
    assert "re-leaves a tight band" in caption
    labels = ax.get_legend_handles_labels()[1]
    assert "reaching of s, band 0.01" in labels  # the band used, in the legend
    _, bare = plt.subplots()
    plotting.convergence_time_plot(times, bounds={"T2": 0.5}, ax=bare, caption=None)
    assert bare.get_xlabel() == ""


def test_tuning_figure_says_what_a_gradient_free_history_holds():
    """CMA-ES and Nelder-Mead histories (epsilon NaN) plot the discontinuous best loss per
    generation, the parameters relative to the initial gains given, not to the first row."""
    nan = float("nan")
    history = {
        "step": np.arange(3.0),
        "loss": np.asarray([3.0, 2.0, 2.0]),
        "gradient_norm": np.full(3, nan),
        "epsilon": np.full(3, nan),
        "skipped": np.zeros(3),
        "dropped": np.zeros(3),
        "K": np.asarray([40.0, 45.0, 50.0]),
    }
    figure = plotting.tuning_history_figure(history, initial={"K": 30.0})
    left, right = figure.axes
    assert left.get_ylabel() == "training loss, discontinuous (best so far)"
    assert left.get_xlabel() == "generation / iteration"
    assert right.get_ylabel() == "parameter / initial value"
    np.testing.assert_allclose(
        np.asarray(right.lines[0].get_ydata(), float), [40 / 30, 45 / 30, 50 / 30]
    )
    plt.close(figure)
    gradient = history | {"epsilon": np.full(3, 0.1)}
    figure = plotting.tuning_history_figure(gradient)
    assert figure.axes[0].get_ylabel() == "training loss (surrogate)"
    np.testing.assert_allclose(
        np.asarray(figure.axes[1].lines[0].get_ydata(), float), [1.0, 45 / 40, 50 / 40]
    )
    plt.close(figure)
