"""Progress of the long commands: plain lines with the elapsed time off a terminal, a live bar
with elapsed time and time left on one; og-lut reports its stages."""

import io
import re

from rich.console import Console
from typer.testing import CliRunner

from polypwfs.cli import _register_all, app
from polypwfs.cli.progress import LineProgress, make_progress

_register_all()


def test_line_progress_off_a_terminal():
    out = io.StringIO()
    console = Console(file=out, force_terminal=False, width=200)
    progress = make_progress(console)
    assert isinstance(progress, LineProgress)
    with progress:
        task = progress.add_task("calibration", total=100)
        for done in range(1, 101):
            progress.update(task, completed=done)
    lines = out.getvalue().splitlines()
    # one line at 25, 50 and 75% and one at the end: no bar characters, no carriage returns
    assert len(lines) == 4, lines
    assert [re.match(r"calibration: (\d+)/100", l).group(1) for l in lines[:3]] == ["25", "50", "75"]
    assert re.fullmatch(r"calibration: done, 100/100 in \d+\.\d s", lines[-1])
    assert "elapsed" in lines[0] and "left" in lines[0]
    assert "\r" not in out.getvalue() and "━" not in out.getvalue()


def test_live_bar_on_a_terminal_shows_elapsed_and_remaining_time():
    console = Console(file=io.StringIO(), force_terminal=True, width=200)
    progress = make_progress(console)
    assert not isinstance(progress, LineProgress)
    kinds = [type(c).__name__ for c in progress.columns]
    assert "TimeElapsedColumn" in kinds and "TimeRemainingColumn" in kinds
    assert progress.live.transient is False  # the finished bar stays, with its elapsed time


def test_og_lut_reports_its_stages(tmp_path):
    cfg = tmp_path / "small.yaml"
    cfg.write_text(
        "preset: demo\ntelescope: {diameter: 4 m, resolution: 40}\npyramid: {n_pixels: 10, bands: [J, H]}\n"
        "dm: {n_actuators: 11, n_modes: 20}\n"
    )
    result = CliRunner().invoke(app, ["og-lut", str(cfg), "--r0", "6:20:3cm", "--out", str(tmp_path / "lut.nc")])
    assert result.exit_code == 0, result.output
    assert "takes about" in result.output  # says how long before it starts
    assert re.search(r"og-lut: done, 2/2 in \d+\.\d s", result.output), result.output
