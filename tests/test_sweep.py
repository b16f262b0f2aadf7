"""Monte-Carlo sweeps: equal to per-state `simulate`, resumable, sharded, multi-process, files.

Small on purpose (N <= 64, t1 <= 0.5 s, dt = 1e-3): every sweep of one configuration reuses
the executable compiled by the module's first one (the sweep caches it by structure).
"""

import json
import os
import socket
import subprocess
import sys
import textwrap
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import ptsmc_jax as pj
from ptsmc_jax import with_parameters
from ptsmc_jax._execute import ChunkStore, to_json
from ptsmc_jax._scenarios import make_sampler, uniform_samples
from ptsmc_jax._workflows import CSV_COLUMNS, read_csv
from ptsmc_jax.cli import main as cli_main

T1, DT, N, SEED, CHUNK = 0.25, 1e-3, 24, 7, 10
SAMPLER = pj.LogRadiusSampler(radius_min=1e-2, radius_max=1e1)
CONTINUOUS = ("ise", "peak_u", "chattering")
DISCRETE = ("settling_time", "reaching_time", "result", "initial_states", "initial_errors")
REPO = Path(__file__).resolve().parents[1]


def _run_sweep(system, **kwargs):
    options: dict[str, Any] = dict(
        n=N, seed=SEED, options=pj.RolloutOptions(t1=T1, dt=DT), chunk_size=CHUNK, progress=False
    )
    return pj.sweep(system, SAMPLER, **(options | kwargs))


@pytest.fixture(scope="module")
def paper_system():
    return pj.paper_example("ptntsmc", "enn")


@pytest.fixture(scope="module")
def exact_system():
    return pj.paper_example("ptntsmc", "exact")


@pytest.fixture(scope="module")
def paper_sweep(paper_system, tmp_path_factory):
    out = tmp_path_factory.mktemp("paper_sweep")
    return out, _run_sweep(paper_system, out=out)


@pytest.fixture(scope="module")
def exact_sweep(exact_system):
    return _run_sweep(exact_system)


def _same(a: pj.SweepResult, b: pj.SweepResult) -> None:
    """Bit for bit equal: every column, the result codes and the divergence times."""
    for name in (*DISCRETE, *CONTINUOUS, "divergence_time"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


# ------------------------------------------------------------------------------------- samplers


def test_samplers_are_deterministic_and_independent_of_chunking():
    indices = np.arange(50)
    whole = SAMPLER.sample(3, indices, 50)
    pieces = np.concatenate([SAMPLER.sample(3, indices[i : i + 7], 50) for i in range(0, 50, 7)])
    np.testing.assert_array_equal(whole, pieces)
    assert not np.array_equal(whole, SAMPLER.sample(4, indices, 50))
    radius = np.hypot(whole[:, 0], whole[:, 1])
    assert np.all((radius >= 1e-2) & (radius < 1e1))
    u = uniform_samples(0, np.arange(20_000))
    assert np.all((u >= 0) & (u < 1))
    # log-uniform: each of the six decades of [1e-3, 1e3) holds about a sixth of the states
    wide = pj.LogRadiusSampler().sample(0, np.arange(6000), 6000)
    counts = np.histogram(np.log10(np.hypot(*wide.T)), bins=6, range=(-3, 3))[0]
    assert np.all(np.abs(counts - 1000) < 120), counts
    box = pj.BoxSampler(x1_range=(0.0, 1.0), x2_range=(-2.0, -1.0)).sample(0, indices, 50)
    assert np.all((box[:, 0] >= 0) & (box[:, 0] < 1) & (box[:, 1] >= -2) & (box[:, 1] < -1))
    grid = pj.GridSampler(x1_range=(0.0, 1.0), x2_range=(0.0, 2.0)).sample(0, np.arange(9), 9)
    np.testing.assert_array_equal(grid[:3], [[0, 0], [0, 1], [0, 2]])
    np.testing.assert_array_equal(grid[-1], [1, 2])
    with pytest.raises(ValueError, match="perfect square"):
        pj.GridSampler().check_size(10)
    with pytest.raises(ValueError, match="radius_min must be smaller"):
        pj.LogRadiusSampler(radius_min=1.0, radius_max=1.0)
    with pytest.raises(ValueError, match="cannot be used with the box sampler"):
        make_sampler("box", radius_min=1.0)


# --------------------------------------------------------------------------- the batch rollout


def test_sweep_equals_simulate_per_state(paper_system, paper_sweep):
    _, result = paper_sweep
    assert len(result) == N
    np.testing.assert_allclose(
        result.initial_states - result.initial_errors,
        np.broadcast_to([0.0, float(jnp.pi / 3)], (N, 2)),  # x = xd(0) + e, xd'(0) = pi/3
        rtol=0,
        atol=1e-12,
    )
    for i in range(0, N, 4):
        # The sweep of a predefined-time controller counts the sliding chattering from T1 + T2.
        response = pj.simulate(
            paper_system,
            result.initial_states[i],
            t1=T1,
            dt=DT,
            save_every=None,
            throw=False,
            chattering_start=paper_system.controller.predefined_bound,
        )
        metrics = response.metrics
        # The located times are arithmetic on the samples (a few ulp apart under vmap, like
        # the sums); the samples themselves are the same.
        for name in ("settling_time", "reaching_time"):
            column, single = getattr(result, name)[i], float(getattr(metrics, name))
            assert np.isfinite(column) == np.isfinite(single), name
            np.testing.assert_allclose(column, single, rtol=1e-14, err_msg=name)
        assert result.result[i] == int(response.result._value)
        # vmap may round a few operations differently from the single-state program
        np.testing.assert_allclose(result.ise[i], float(metrics.ise), rtol=1e-10)
        np.testing.assert_allclose(result.peak_u[i], float(metrics.peak_control), rtol=1e-10)
        np.testing.assert_allclose(result.chattering[i], float(metrics.chattering), rtol=1e-10)
        np.testing.assert_allclose(
            result.chattering_sliding[i], float(metrics.chattering_sliding), rtol=1e-10
        )
    assert np.any(np.isfinite(result.settling_time))


def test_results_do_not_depend_on_chunk_size(exact_system, exact_sweep):
    _same(exact_sweep, _run_sweep(exact_system, chunk_size=7))


def test_float32_sweep_is_close_to_float64(exact_system, exact_sweep):
    single = _run_sweep(exact_system, dtype=jnp.float32)
    assert single.meta["config"]["dtype"] == "float32"
    finite = np.isfinite(exact_sweep.settling_time)
    np.testing.assert_array_equal(finite, np.isfinite(single.settling_time))
    # within one step of float64 (plus the float32 rounding of the time grid)
    assert np.all(
        np.abs(single.settling_time[finite] - exact_sweep.settling_time[finite]) < 1.5 * DT
    )


# ------------------------------------------------------------------------------------- resuming


def test_resume_after_interruption_equals_uninterrupted_run(
    paper_system, paper_sweep, tmp_path, monkeypatch
):
    reference_dir, reference = paper_sweep
    real_save = ChunkStore.save
    written = []

    def save_then_crash(store, index, start, stop, arrays):
        if len(written) == 1:
            # a crash in the middle of the second chunk's write leaves a partial temp file
            path = store.chunk_path(index)
            (path.parent / f".{path.name}.partial.tmp").write_bytes(b"PK\x03\x04 truncated")
            raise KeyboardInterrupt
        real_save(store, index, start, stop, arrays)
        written.append(index)

    with monkeypatch.context() as patch:
        patch.setattr(ChunkStore, "save", save_then_crash)
        with pytest.raises(KeyboardInterrupt):
            _run_sweep(paper_system, out=tmp_path)
    assert sorted(p.name for p in (tmp_path / "chunks").glob("chunk_*.npz")) == ["chunk_00000.npz"]
    assert not (tmp_path / "results.csv").exists()

    resumed = _run_sweep(paper_system, out=tmp_path)
    assert resumed.meta["resumed_chunks"] == 1
    assert resumed.meta["computed_states"] == N - CHUNK
    _same(resumed, reference)
    csv = (tmp_path / "results.csv").read_bytes()
    assert csv == (reference_dir / "results.csv").read_bytes()

    # a restart of a finished sweep computes nothing and gives the same files
    again = _run_sweep(paper_system, out=tmp_path)
    assert again.meta["computed_states"] == 0
    assert (tmp_path / "results.csv").read_bytes() == csv


def test_resume_refuses_another_configuration(paper_system, paper_sweep):
    out, _ = paper_sweep
    with pytest.raises(ValueError, match="different configuration"):
        _run_sweep(paper_system, out=out, seed=SEED + 1)
    with pytest.raises(ValueError, match="different configuration"):
        _run_sweep(with_parameters(paper_system, {"K": 31.0}), out=out)


# -------------------------------------------------------------------- sharding and processes

_WORKER = textwrap.dedent(
    """
    import json, sys
    import jax
    config = json.loads(sys.argv[1])
    if config.get("process_id") is not None:
        jax.distributed.initialize(
            coordinator_address=config["coordinator"], num_processes=2,
            process_id=config["process_id"], initialization_timeout=120,
        )
    jax.config.update("jax_enable_x64", True)
    import numpy as np
    import ptsmc_jax as pj
    sampler = pj.LogRadiusSampler(radius_min=config["radius"][0], radius_max=config["radius"][1])
    result = pj.sweep(
        pj.paper_example("ptntsmc", "exact"), sampler, n=config["n"], seed=config["seed"],
        options=pj.RolloutOptions(t1=config["t1"], dt=config["dt"]), chunk_size=config["chunk"],
        progress=False,
        out=config.get("out"),
    )
    print(json.dumps({"devices": result.meta["device_count"],
                      "processes": result.meta["process_count"]}))
    """
)


def _worker_config(**extra) -> dict:
    return {
        "radius": [SAMPLER.radius_min, SAMPLER.radius_max],
        "n": N,
        "seed": SEED,
        "t1": T1,
        "dt": DT,
        "chunk": CHUNK,
    } | extra


def _worker(config: dict, env_extra: dict | None = None) -> subprocess.Popen:
    env = {key: value for key, value in os.environ.items() if key != "XLA_FLAGS"}
    env |= env_extra or {}
    return subprocess.Popen(
        [sys.executable, "-c", _WORKER, json.dumps(config)],
        cwd=REPO,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _finish(process: subprocess.Popen) -> dict:
    stdout, stderr = process.communicate()
    assert process.returncode == 0, stderr[-3000:]
    return json.loads(stdout.strip().splitlines()[-1])


@pytest.mark.slow  # a fresh Python process with four host devices (XLA_FLAGS)
def test_sharded_over_four_devices_equals_one_device(exact_sweep, tmp_path):
    # The flag must be set before jax is imported, hence a fresh process.
    flags = {"XLA_FLAGS": "--xla_force_host_platform_device_count=4"}
    info = _finish(_worker(_worker_config(out=str(tmp_path)), flags))
    assert info == {"devices": 4, "processes": 1}
    sharded = pj.load_sweep(tmp_path)
    assert sharded.meta["device_count"] == 4
    # Bit for bit: every device runs whole chunks with the one-device program (docs/sweeps.md).
    _same(sharded, exact_sweep)


@pytest.mark.slow  # two fresh Python processes
def test_two_processes_through_jax_distributed(exact_sweep, tmp_path):
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    config = _worker_config(out=str(tmp_path), coordinator=f"127.0.0.1:{port}")
    processes = [_worker(config | {"process_id": i}) for i in range(2)]
    infos = [_finish(process) for process in processes]
    assert infos == [{"devices": 2, "processes": 2}] * 2
    distributed = pj.load_sweep(tmp_path)
    assert distributed.meta["process_count"] == 2
    _same(distributed, exact_sweep)


@pytest.mark.slow  # worker processes
@pytest.mark.skipif(not hasattr(os, "sched_setaffinity"), reason="workers pin CPUs (Linux)")
def test_worker_processes_equal_one_process(exact_system, exact_sweep, tmp_path):
    workers = min(2, len(os.sched_getaffinity(0)))
    result = _run_sweep(exact_system, out=tmp_path, workers=workers)
    assert result.meta["workers"] == workers and exact_sweep.meta["workers"] is None
    _same(result, exact_sweep)
    # A chunk lost and recomputed in this process fits the workers' chunks bit for bit.
    (tmp_path / "chunks" / "chunk_00001.npz").unlink()
    resumed = _run_sweep(exact_system, out=tmp_path)
    assert resumed.meta["resumed_chunks"] == 2
    _same(resumed, exact_sweep)
    with pytest.raises(ValueError, match="devices and workers"):
        _run_sweep(exact_system, workers=1, devices=jax.devices())
    with pytest.raises(ValueError, match="workers = 0 is not allowed"):
        _run_sweep(exact_system, workers=0)


# ------------------------------------------------------------------------ divergence, files


def test_unstable_configuration_is_flagged_not_nan(exact_system):
    # Explicit Euler with dt = 0.05 is unstable for the stiff terms of (7) and (25) at large
    # errors: those states must come back flagged, with no NaN anywhere.
    result = pj.sweep(
        exact_system,
        pj.LogRadiusSampler(radius_min=1e-1, radius_max=1e4),
        n=16,
        seed=0,
        options=pj.RolloutOptions(t1=0.5, dt=0.05),
        chunk_size=16,
        progress=False,
    )
    assert result.diverged.any() and not result.diverged.all()
    for name, column in result.columns().items():
        assert not np.any(np.isnan(np.asarray(column, dtype=float)[~result.diverged])), name
    # one convention for a diverged scenario: not settled (inf), no integrals (NaN)
    for name in ("ise", "peak_u", "chattering", "chattering_sliding"):
        assert np.all(np.isnan(getattr(result, name)[result.diverged])), name
    assert np.all(np.isinf(result.settling_time[result.diverged]))
    assert np.all(np.isfinite(result.divergence_time[result.diverged]))
    names = set(result.result_names[result.diverged])
    assert names <= {"nonfinite", "state_bound_exceeded", "solver_failed"}
    assert result.meta["diverged"] == int(result.diverged.sum())


def test_csv_and_meta_round_trip(paper_sweep):
    out, result = paper_sweep
    header = (out / "results.csv").read_text().splitlines()[0]
    assert header == ",".join(CSV_COLUMNS)
    assert header == (
        "x1_0,x2_0,e0,edot0,settling_time,reaching_time,ise,peak_u,chattering,"
        "chattering_sliding,diverged"
    )
    columns = read_csv(out / "results.csv")
    for name, values in result.columns().items():
        np.testing.assert_array_equal(columns[name], values, err_msg=name)
    loaded = pj.load_sweep(out)
    _same(loaded, result)
    meta = json.loads((out / "meta.json").read_text())
    assert meta == loaded.meta == json.loads(json.dumps(to_json(result.meta)))
    assert meta["predefined_bound"] == 1.0 == result.predefined_bound
    assert meta["seed"] == SEED and meta["n"] == N and meta["device_count"] == 1
    assert meta["config"]["sampler"]["sampler"] == "log-radius"
    assert meta["config"]["system"]["parameters"]["K"] == 30.0
    assert {"jax", "jaxlib", "equinox", "diffrax", "numpy", "ptsmc_jax"} <= set(meta["versions"])
    assert isinstance(meta["wall_time_s"], float) and np.isfinite(meta["wall_time_s"])
    # the CSV alone (no results.npz) still loads, with the flag as a generic code
    (out / "results.npz").rename(out / "results.npz.bak")
    try:
        from_csv = pj.load_sweep(out)
    finally:
        (out / "results.npz.bak").rename(out / "results.npz")
    np.testing.assert_array_equal(from_csv.settling_time, result.settling_time)
    np.testing.assert_array_equal(from_csv.diverged, result.diverged)


def test_largest_settling_time_by_decade(exact_sweep):
    rows = pj.largest_settling_time_by_decade(exact_sweep)
    assert [row["decade"] for row in rows] == [-2, -1, 0]
    assert sum(row["states"] for row in rows) == N
    norm, times = exact_sweep.initial_error_norm, exact_sweep.settling_time
    for row in rows:
        inside = (norm >= 10.0 ** row["decade"]) & (norm < 10.0 ** (row["decade"] + 1))
        finite = inside & np.isfinite(times)
        expected = float(times[finite].max()) if finite.any() else None
        assert row["largest_settling_time"] == expected


# --------------------------------------------------------------------------------- controller


def test_finite_time_controller_sliding_dynamics():
    # With fhat = f and no disturbance, s' = -(p/(q beta)) |e'|^(p/q - 1) (rate s + K sign s).
    system = pj.paper_example("finite_time", "exact", friction=False)
    controller = system.controller
    assert isinstance(controller, pj.TerminalSlidingModeController)
    ratio = float(controller.p / controller.q)
    beta, rate, K = 10.0, 10.0, 30.0

    @jax.jit
    def rates(x, t):
        state = system.initial_state(x)
        sliding = lambda x, t: system.observe(t, state._replace(plant=x)).sliding
        derivative = system.vector_field(t, state).plant
        _, s_dot = jax.jvp(sliding, (x, t), (derivative, jnp.ones_like(t)))
        observation = system.observe(t, state)
        return s_dot, observation.sliding, observation.error_rate

    for x in ([0.9, -0.4], [-0.3, 2.0], [0.1, 1.3]):
        s_dot, s, edot = rates(jnp.asarray(x), jnp.asarray(0.2))
        expected = -(ratio / beta) * jnp.abs(edot) ** (ratio - 1) * (rate * s + K * jnp.sign(s))
        np.testing.assert_allclose(s_dot, expected, rtol=1e-10)
    with pytest.raises(ValueError, match="p/q"):
        pj.finite_time_smc(p=7.0, q=3.0)
    tuned = with_parameters(system, {"beta": 5.0}).controller
    assert isinstance(tuned, pj.TerminalSlidingModeController)
    assert tuned.beta == 5.0


# ------------------------------------------------------------------------------ command line


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--n", "0"], "--n 0 is not allowed"),
        (["--n", "-3"], "--n -3 is not allowed"),
        (
            ["--n", "4", "--sampler", "log-radius", "--radius-min", "2", "--radius-max", "1"],
            "radius-min must be smaller than radius-max",
        ),
        (
            ["--n", "4", "--sampler", "log-radius", "--radius-min", "1", "--radius-max", "1"],
            "radius-min must be smaller than radius-max",
        ),
        (
            ["--n", "4", "--sampler", "log-radius", "--radius-min", "2000"],
            "--radius-min 2000.0 and the default radius-max 1000.0 are not allowed",
        ),
        (["--n", "4", "--controller", "pid"], "invalid choice: 'pid'"),
        (["--n", "4", "--params", "/nonexistent/params.json"], "cannot be read"),
        (["--n", "4", "--params", "{broken_json}"], "cannot be read"),
        (["--n", "5", "--sampler", "grid"], "perfect square"),
        (["--n", "4", "--x1-range", "1", "0"], "it needs A < B"),
    ],
)
def test_cli_bad_arguments_exit_2(argv, message, tmp_path, capsys):
    argv = [a.replace("{broken_json}", str(tmp_path / "broken.json")) for a in argv]
    (tmp_path / "broken.json").write_text("{not json")
    try:
        code = cli_main(["sweep", *argv, "--out", str(tmp_path / "out"), "--no-progress"])
    except SystemExit as exit:  # argparse's own errors
        code = exit.code
    assert code == 2
    assert message in capsys.readouterr().err


def test_cli_writes_results_meta_and_figures(tmp_path, capsys):
    out = tmp_path / "cli"
    argv = ["sweep", "--controller", "finite_time", "--approximator", "exact"]
    argv += ["--n", "8", "--sampler", "log-radius", "--t1", "0.1", "--dt", "1e-3"]
    argv += ["--chunk", "4", "--no-progress", "--out", str(out)]
    assert cli_main(argv) == 0
    summary = json.loads(capsys.readouterr().out.splitlines()[0])
    assert summary["states"] == 8 and summary["predefined_bound"] is None
    for name in ("results.csv", "meta.json", "settling_time.png", "settling_histogram.png"):
        assert (out / name).stat().st_size > 0, name
    meta = json.loads((out / "meta.json").read_text())
    assert meta["config"]["extra"]["controller"] == "finite_time"
    assert meta["config"]["system"]["controller"] == "finite_time"
