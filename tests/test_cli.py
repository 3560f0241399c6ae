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


def test_import_pins_reproducible_cpu_kernels():
    """`import cgisnet` selects AVX2 kernels for torch and MKL on x86-64 (unless the user set
    them), so results do not depend on which x86-64 CPU of one vendor runs them: MKL honours its
    pin on Intel CPUs only (README: reproducible numbers)."""
    import os
    import platform
    import subprocess
    import sys

    if platform.machine().lower() not in ("x86_64", "amd64"):
        pytest.skip("the pin is for x86-64 CPUs")
    code = "import cgisnet, os, torch; print(torch.backends.cpu.get_cpu_capability(), os.environ['MKL_CBWR'])"
    env = {k: v for k, v in os.environ.items() if k not in ("ATEN_CPU_CAPABILITY", "MKL_CBWR")}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert out.stdout.split() == ["AVX2", "AVX2"], out.stderr
    chosen = subprocess.run(
        [sys.executable, "-c", code], env={**env, "ATEN_CPU_CAPABILITY": "default"},
        capture_output=True, text=True,
    )  # fmt: skip
    assert chosen.stdout.split()[0] == "DEFAULT"  # the user's choice wins


def test_thread_policy_one_torch_thread_unless_asked(tmp_path):
    import torch

    before = torch.get_num_threads()
    try:
        missing = ["evaluate", "--dataset", str(tmp_path / "none"), "--split", "test",
                   "--method", "random", "--out", str(tmp_path / "r.json")]  # fmt: skip
        assert main(missing) == 1  # the command fails on its input, after the policy applied
        assert torch.get_num_threads() == 1
        assert main(["--threads", "2", *missing]) == 1
        assert torch.get_num_threads() == 2
        with pytest.raises(SystemExit):
            main(["--threads", "0", *missing])
    finally:
        torch.set_num_threads(before)
