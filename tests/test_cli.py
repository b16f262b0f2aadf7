"""The ``ptsmc`` command line: failures are one-line messages with exit code 2, and the help
does not import the sub-commands (nor JAX through them)."""

import importlib
import json
import os
import stat
import subprocess
import sys
from pathlib import Path

import pytest

import ptsmc_jax as pj
from ptsmc_jax import cli
from ptsmc_jax._cli import ADVERSARIAL_DEFAULTS, TUNE_DEFAULTS

# The reproduce sub-command's module, by the name the command line holds for it.
_cli_reproduce = importlib.import_module(cli.COMMANDS["reproduce"][0])

# The cheapest run of each sub-command that gets as far as writing --out.
REPRODUCE = ["reproduce", "--t1", "0.01", "--dt", "1e-3"]
SWEEP = ["sweep", "--n", "1", "--t1", "0.01", "--dt", "1e-3", "--no-figures", "--no-progress"]


def _error_line(capsys) -> str:
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1, captured.err
    return lines[0]


@pytest.fixture
def regular_file(tmp_path) -> Path:
    path = tmp_path / "a_file"
    path.write_text("not a folder\n")
    return path


@pytest.mark.parametrize("argv", [REPRODUCE, SWEEP], ids=["reproduce", "sweep"])
def test_out_below_a_regular_file_is_a_message(argv, regular_file, capsys):
    # (fails for root too: no permission lets a folder be made inside a file)
    out = regular_file / "results"
    assert cli.main([*argv, "--out", str(out)]) == 2
    line = _error_line(capsys)
    assert line.startswith(f"ptsmc {argv[0]}: error: cannot access '")
    assert str(regular_file) in line
    assert "Not a directory" in line


@pytest.mark.skipif(
    not hasattr(os, "geteuid") or os.geteuid() == 0,
    reason="root may write into a read-only folder",
)
def test_out_in_a_read_only_folder_is_a_message(tmp_path, capsys):
    folder = tmp_path / "read_only"
    folder.mkdir()
    folder.chmod(stat.S_IRUSR | stat.S_IXUSR)
    try:
        out = folder / "results"
        assert cli.main([*REPRODUCE, "--out", str(out)]) == 2
        line = _error_line(capsys)
        assert f"cannot access '{out}': Permission denied" in line
    finally:
        folder.chmod(stat.S_IRWXU)


def test_a_wrong_kind_of_input_is_a_message(monkeypatch, tmp_path, capsys):
    def run(args):
        pj.SingleJointArm(friction=None)  # pyright: ignore[reportArgumentType]

    monkeypatch.setattr(_cli_reproduce, "run", run)
    assert cli.main(["reproduce", "--out", str(tmp_path)]) == 2
    line = _error_line(capsys)
    assert line.startswith("ptsmc reproduce: error: friction = None is not allowed")


def test_a_type_error_that_is_a_bug_keeps_its_traceback(monkeypatch, tmp_path):
    def run(args):
        return len(3)  # pyright: ignore[reportArgumentType]

    monkeypatch.setattr(_cli_reproduce, "run", run)
    with pytest.raises(TypeError, match="has no len"):
        cli.main(["reproduce", "--out", str(tmp_path)])


@pytest.mark.slow  # a fresh Python process
def test_help_imports_no_sub_command():
    code = (
        "import sys\n"
        "from ptsmc_jax import cli\n"
        "loaded = [m for m in cli.COMMAND_MODULES if m in sys.modules]\n"
        "assert not loaded, loaded\n"
        "try:\n"
        "    cli.main(['--help'])\n"
        "except SystemExit as exit:\n"
        "    assert exit.code == 0\n"
        "loaded = [m for m in cli.COMMAND_MODULES if m in sys.modules]\n"
        "assert not loaded, loaded\n"
    )
    completed = subprocess.run(
        [sys.executable, "-c", code],
        env=os.environ | {"JAX_PLATFORMS": "cpu"},
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert completed.returncode == 0, completed.stderr
    for command in cli.COMMANDS:
        assert command in completed.stdout


def test_a_sub_command_registers_only_itself():
    parser = cli.build_parser("reproduce")
    args = parser.parse_args(["reproduce", "--out", "x", "--t1", "2"])
    assert args.run is _cli_reproduce.run
    assert args.t1 == 2.0
    # every sub-command is listed, so argparse still knows the others by name
    assert set(cli.COMMANDS) <= set(parser.format_help().replace(",", " ").split())


@pytest.mark.slow  # a fresh Python process
def test_the_command_line_draws_with_agg_and_float32_is_not_warned_about(tmp_path):
    # In a fresh process (the backend and jax_enable_x64 are process-global): the command
    # line selects Agg whatever MPLBACKEND says, and --float32 asks for float32, so the
    # library's warning about implicit float32 is not shown.
    code = (
        "import sys, warnings, matplotlib\n"
        "warnings.simplefilter('always')\n"
        "from ptsmc_jax import cli\n"
        f"code = cli.main([*{REPRODUCE!r}, '--float32', '--out', {str(tmp_path)!r}])\n"
        "print(matplotlib.get_backend())\n"
        "sys.exit(code)\n"
    )
    environment = {k: v for k, v in os.environ.items() if k != "JAX_ENABLE_X64"}
    completed = subprocess.run(
        [sys.executable, "-c", code],
        env=environment | {"MPLBACKEND": "svg", "JAX_PLATFORMS": "cpu"},
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert completed.returncode == 0, completed.stderr
    assert completed.stdout.strip().splitlines()[-1].lower() == "agg"
    assert "jax_enable_x64" not in completed.stderr
    assert (tmp_path / "summary.json").exists()


@pytest.mark.slow  # a fresh Python process each
@pytest.mark.parametrize("argv", [["--help"], ["sweep", "--help"], ["tune", "--help"]])
def test_help_does_not_start_jax(argv):
    """``--help`` answers without importing JAX (the package's names load on first use)."""
    code = (
        "import sys\n"
        "from ptsmc_jax.cli import main\n"
        "try:\n"
        f"    main({argv!r})\n"
        "except SystemExit:\n"
        "    pass\n"
        "print('jax' in sys.modules)\n"
    )
    output = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    ).stdout
    assert output.strip().splitlines()[-1] == "False"
    assert "usage: ptsmc" in output


@pytest.mark.slow  # a fresh Python process
def test_the_core_and_cli_faces_import_without_jax():
    """The faces of the two JAX-free layers load the names of modules that import JAX on
    first use, so importing them (as ``ptsmc --help`` does) imports no JAX."""
    code = (
        "import sys\n"
        "import ptsmc_jax._cli, ptsmc_jax._core\n"
        "print('jax' in sys.modules)\n"
        "ptsmc_jax._core.check_positive\n"
        "print('jax' in sys.modules)\n"
    )
    output = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    ).stdout
    assert output.split() == ["False", "True"]


def test_tune_help_defaults_are_tune_configs():
    config = pj.TuneConfig()
    for field, value in TUNE_DEFAULTS.items():
        assert getattr(config, field) == value, field


def test_adversarial_help_defaults_are_adversarial_configs():
    config = pj.AdversarialConfig()
    for field, value in ADVERSARIAL_DEFAULTS.items():
        assert getattr(config, field) == value, field


def test_sweep_takes_the_discretisation_and_records_it(tmp_path):
    """``--discretisation implicit`` and ``--anti-windup freeze`` reach the loop and the
    record; the sliding chattering is a column of results.csv."""
    out = tmp_path / "sweep"
    argv = [*SWEEP, "--out", str(out), "--no-cache", "--discretisation", "implicit"]
    assert cli.main([*argv, "--anti-windup", "freeze", "--actuator-limit", "50"]) == 0
    meta = json.loads((out / "meta.json").read_text())
    system = meta["config"]["system"]
    assert system["discretisation"] == "implicit" and system["anti_windup"] == "freeze"
    assert "chattering_sliding" in (out / "results.csv").read_text().splitlines()[0].split(",")
    # The defaults are not recorded, so that records from before the options compare.
    default = tmp_path / "default"
    assert cli.main([*SWEEP, "--out", str(default), "--no-cache"]) == 0
    recorded = json.loads((default / "meta.json").read_text())["config"]["system"]
    assert "discretisation" not in recorded and "anti_windup" not in recorded
