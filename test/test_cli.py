"""The command-line tools end quietly when their reader closes the output (``... | head``)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from hydro_common.cli import CLOSED_PIPE_EXIT, console

REPO = Path(__file__).resolve().parents[1]


def test_a_closed_output_pipe_ends_hydro_sim_without_a_traceback(tmp_path: Path) -> None:
    proc = subprocess.Popen([sys.executable, "-m", "hydro_analysis.sim", "--config", str(REPO / "config" /
                             "wrist_3dof.yaml"), "--duration", "0.05", "--quiet", "--out", str(tmp_path / "out")],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    assert proc.stdout is not None and proc.stderr is not None
    proc.stdout.close()  # the reader is gone before the table is printed
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=300) == CLOSED_PIPE_EXIT, err
    assert "Traceback" not in err and "BrokenPipe" not in err, err
    assert (tmp_path / "out" / "metrics.json").exists()  # the run itself finished and wrote its files


def test_console_passes_the_exit_code_and_other_errors_through() -> None:
    assert console(lambda: 3)() == 3

    def fails() -> int:
        raise ValueError("not a pipe")

    with pytest.raises(ValueError, match="not a pipe"):
        console(fails)()
