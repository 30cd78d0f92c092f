"""The command line's top level: what reaches the user when the reader of its output goes away."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np


def _tum(path: Path, offset: float) -> Path:
    t = np.arange(200) * 0.05
    rows = [f"{ti:.6f} {np.cos(ti) + offset:.6f} {np.sin(ti):.6f} 0.0 0 0 0 1" for ti in t]
    path.write_text("\n".join(rows) + "\n")
    return path


def test_a_closed_stdout_pipe_ends_quietly(tmp_path: Path) -> None:
    """`tagvio evaluate ... | head -0`: exit 141 (SIGPIPE's) and no traceback on stderr."""
    est, ref = _tum(tmp_path / "est.tum", 0.01), _tum(tmp_path / "ref.tum", 0.0)
    proc = subprocess.Popen([sys.executable, "-m", "tagvio", "evaluate", str(est), str(ref)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    assert proc.stdout is not None and proc.stderr is not None
    proc.stdout.close()  # the reader is gone before the first line is printed
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=120) == 141, err
    assert "Traceback" not in err and "BrokenPipeError" not in err, err
