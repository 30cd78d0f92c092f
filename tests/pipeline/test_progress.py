"""The progress bar: drawn on a terminal only, one line redrawn in place."""

from __future__ import annotations

import io

from tagvio.pipeline.progress import ProgressBar, ProgressInfo


class Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


def _info(frames: int, t_s: float, end_s: float | None = 10.0) -> ProgressInfo:
    return ProgressInfo(
        frames, int(t_s * 1e9), 0, None if end_s is None else int(end_s * 1e9), frames - 1, "ok: initialized"
    )


def test_quiet_when_not_a_terminal() -> None:
    out = io.StringIO()
    with ProgressBar(out) as bar:
        bar(_info(1, 0.5))
    assert out.getvalue() == ""


def test_bar_on_a_terminal() -> None:
    out = Tty()
    bar = ProgressBar(out, width=10, min_interval_s=0.0)
    bar(_info(10, 2.5))
    bar(_info(21, 10.0))
    bar.close()
    text = out.getvalue()
    first, second = text.split("\r")[1:]
    assert first.startswith("[##........]  25%  2.5/10.0 s  10 frames  9 states")
    assert first.rstrip().endswith("ok")
    assert second.startswith("[##########] 100%  10.0/10.0 s  21 frames  20 states")
    assert text.endswith("\n")


def test_without_a_known_end_and_rate_limited() -> None:
    out = Tty()
    bar = ProgressBar(out, min_interval_s=3600.0)
    bar(_info(1, 1.0, end_s=None))
    bar(_info(2, 2.0, end_s=None))  # within the interval: not drawn
    assert out.getvalue().count("\r") == 1
    assert bar.line(_info(2, 2.0, end_s=None), wall_s=1.0).startswith(
        "2.0 s  2 frames  1 states  2.0x real time"
    )
    assert _info(1, 1.0, end_s=None).fraction is None
