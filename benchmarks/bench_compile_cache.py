"""Wall time of ``ptsmc`` commands cold (an empty compilation cache) and warm (the cache the
cold run filled), each in a fresh process, side by side (docs/benchmarks.md, "Compilation
cache").

Every command runs twice with its own empty cache folder: the first run compiles and fills
it, the second loads every program from it. Printed per command: both wall times, their
difference (what the cache saves), and, for a sweep, the first chunk's time beyond the rest's
(``compile_time_s`` of meta.json: compilation plus one chunk). Run from the repository root:
``python benchmarks/bench_compile_cache.py [--commands reproduce,sweep,...]``; with ``--phases``,
where the time of a library sweep of 1000 states goes, cold and warm.
"""

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

METHODS = ("random", "sobol", "cmaes", "gradient", "hybrid")


def commands(out: Path) -> dict[str, list[str]]:
    """The measured commands (the issue's list: reproduce, a 1000-state sweep, worst-case for
    each method, a 10-step tune)."""
    table = {
        "reproduce": ["reproduce", "--out", str(out / "reproduce")],
        "sweep 1000": ["sweep", "--n", "1000", "--no-figures", "--out", str(out / "sweep")],
        "tune 10 steps": ["tune", "--steps", "10", "--out", str(out / "tune")],
    }
    for method in METHODS:
        table[f"worst-case {method}"] = [
            "worst-case",
            "--method",
            method,
            "--budget",
            "256",
            "--out",
            str(out / f"worst-{method}"),
        ]
    return table


_PHASES = """
import sys, time
start = time.perf_counter()
import jax
jax.config.update("jax_enable_x64", True)
import ptsmc_jax as pt
pt.enable_compilation_cache(sys.argv[1])
imported = time.perf_counter()
system = pt.paper_example("ptntsmc", "enn")
built = time.perf_counter()
result = pt.sweep(system, pt.BoxSampler(), n=1000, options=pt.RolloutOptions(dt=1e-3),
                  progress=False)
done = time.perf_counter()
print(f"{imported - start:.2f} {built - imported:.2f} {done - built:.2f} "
      f"{result.meta['compile_time_s']:.2f}")
"""


def phases(cache: Path) -> list[float]:
    """Import of JAX and the package, building the paper's loop, and a 1000-state sweep (and
    its first chunk), in a fresh process with the cache in ``cache``, in seconds."""
    output = subprocess.run(
        [sys.executable, "-c", _PHASES, str(cache)], check=True, capture_output=True, text=True
    )
    return [float(value) for value in output.stdout.split()]


def run(args: list[str], cache: Path) -> float:
    """Wall time of ``ptsmc ARGS`` in a fresh process with the cache in ``cache``."""
    env = os.environ | {"PTSMC_JAX_CACHE_DIR": str(cache)}
    start = time.perf_counter()
    subprocess.run(
        [sys.executable, "-m", "ptsmc_jax.cli", *args],
        env=env,
        check=True,
        capture_output=True,
    )
    return time.perf_counter() - start


def main(argv: list[str] | None = None) -> int:
    """Print the cold and warm wall time of every command."""
    parser = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0])
    parser.add_argument("--commands", default=None, help="comma-separated subset of the names")
    parser.add_argument(
        "--phases",
        action="store_true",
        help="instead: where a library sweep's time goes, cold and warm (import, build, sweep)",
    )
    args = parser.parse_args(argv)
    work = Path(tempfile.mkdtemp(prefix="ptsmc-cache-bench-"))
    if args.phases:
        print("| run | import [s] | build the loop [s] | sweep of 1000 [s] | its first chunk [s] |")
        print("|---|---:|---:|---:|---:|")
        for name in ("cold", "warm"):
            values = phases(work / "phases")
            print(f"| {name} | " + " | ".join(f"{v:.2f}" for v in values) + " |", flush=True)
        shutil.rmtree(work, ignore_errors=True)
        return 0
    table = commands(work)
    chosen = list(table) if args.commands is None else args.commands.split(",")
    load = os.getloadavg()[0]
    print(f"# {os.cpu_count()} CPUs, load average {load:.1f}; python {sys.version.split()[0]}")
    print(
        "| command | cold [s] | warm [s] | saved [s] "
        "| sweep's first chunk beyond the rest, cold / warm [s] |"
    )
    print("|---|---:|---:|---:|---:|")
    try:
        for name in chosen:
            cache = work / "cache" / name.replace(" ", "_")
            times, first = [], []
            for run_name in ("cold", "warm"):
                command = [*table[name][:-1], f"{table[name][-1]}-{run_name}"]
                times.append(run(command, cache))
                meta = Path(command[-1]) / "meta.json"
                if meta.exists():
                    first.append(json.loads(meta.read_text())["compile_time_s"])
            extra = " / ".join(f"{value:.2f}" for value in first) if first else ""
            print(
                f"| `ptsmc {' '.join(table[name][:-2])}` | {times[0]:.1f} | {times[1]:.1f} | "
                f"{times[0] - times[1]:.1f} | {extra} |",
                flush=True,
            )
    finally:
        shutil.rmtree(work, ignore_errors=True)
    print(f"# load average at the end {os.getloadavg()[0]:.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
