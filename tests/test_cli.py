"""The ``applefit`` command line: every subcommand is listed, and only the chosen one is imported."""

from __future__ import annotations

import argparse
import subprocess
import sys

import pytest

from applefit.cli import COMMANDS, add_subcommands


def _run_python(code: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=False)


def test_top_level_help_lists_commands_without_importing_them() -> None:
    code = ("import sys\nfrom applefit.cli import main\n"
            "try:\n    main(['--help'])\nexcept SystemExit:\n    pass\n"
            "heavy = [m for m in ('matplotlib', 'scipy.optimize', 'onnxruntime', 'rosbags', 'applefit.report')"
            " if m in sys.modules]\nprint('HEAVY', heavy)\n")
    out = _run_python(code)
    assert out.returncode == 0, out.stderr
    for name in COMMANDS:
        assert name in out.stdout
    assert "HEAVY []" in out.stdout


def test_the_bench_line_of_the_top_level_help_names_every_bench() -> None:
    from applefit.bench.cli import BENCHES

    listed = COMMANDS["bench"][1].split(":", 1)[1]
    assert {name.strip() for name in listed.split(",")} == set(BENCHES)


def test_subcommand_arguments_are_added_when_chosen() -> None:
    out = _run_python("from applefit.cli import main\nmain(['bench', 'geometry', '--help'])")
    assert out.returncode == 0, out.stderr
    assert "--apples" in out.stdout


def test_missing_module_fails_only_when_used(capsys: pytest.CaptureFixture[str]) -> None:
    parser = argparse.ArgumentParser(prog="tool")
    add_subcommands(parser, {"ok": ("applefit.estimate.cli", "fine"), "gone": ("applefit._no_such_module", "x")},
                    dest="cmd", metavar="CMD")
    args = parser.parse_args(["ok", "frame.npz"])
    assert args._cmd_module == "applefit.estimate.cli"
    with pytest.raises(SystemExit) as exc:
        parser.parse_args(["gone"])
    assert exc.value.code == 2
    assert "tool gone: unavailable" in capsys.readouterr().err
