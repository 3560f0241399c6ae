"""Every subcommand answers --help, and the console script is installed."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from cgisnet.cli import COMMANDS, main


@pytest.mark.parametrize("name", sorted(COMMANDS))
def test_subcommand_help(name, capsys):
    with pytest.raises(SystemExit) as exc:
        main([name, "--help"])
    assert exc.value.code == 0
    assert "usage: cgisnet " + name in capsys.readouterr().out


def test_no_command_prints_help(capsys):
    assert main([]) == 2
    assert "COMMAND" in capsys.readouterr().out


def test_console_script():
    exe = Path(sys.executable).parent / "cgisnet"
    if not exe.exists():
        pytest.skip(f"console script {exe} not installed beside this interpreter")
    out = subprocess.run([str(exe), "--help"], capture_output=True, text=True, check=True).stdout
    assert "synth" in out
