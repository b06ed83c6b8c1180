"""Bad input to `mauv estimate` and the benchmarks ends with one clear error (exit 2), before any work."""

from __future__ import annotations

import pytest
from typer.testing import CliRunner

from mauv.cli import app

runner = CliRunner()


@pytest.mark.parametrize(
    "argv, expected",
    [
        (["bench", "estimation", "--scenario", "upside-down"], "allowed static, slow, bangbang"),
        (["bench", "control", "--controller", "lqr"], "allowed segmented, full, model_based, px4"),
        (["bench", "estimation", "--suite", "no-such-suite"], "no-such-suite"),
        (["bench", "control", "--spread", "1.5"], "spread=1.5"),
        (["estimate", "--monte-carlo", "1"], "at least 2"),
        (["estimate", "--initial-error", "-1.5"], "initial_error must be in"),
        (["estimate", "--parameters", "d_quad_u,warp_drive"], "warp_drive"),
        (["estimate", "--truth-noise", "gaussian"], "truth_noise must be"),
    ],
)
def test_bad_options_fail_fast_with_a_message(argv, expected, tmp_path):
    result = runner.invoke(app, [*argv, *(["--out", str(tmp_path)] if argv[0] == "estimate" else [])])
    assert result.exit_code == 2, result.output
    assert expected in result.output
    assert not any(tmp_path.iterdir())  # nothing written for a rejected command
