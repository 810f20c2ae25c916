"""The s2g command: help for each job, clear errors for what is missing."""

import pytest

from s2g_jax.cli import main


@pytest.mark.parametrize("cmd", ["train", "eval", "demo"])
def test_help(cmd, capsys):
    with pytest.raises(SystemExit) as e:
        main([cmd, "--help"])
    assert e.value.code == 0
    assert "usage: s2g" in capsys.readouterr().out


def test_eval_without_a_run_says_what_to_do(tmp_path, capsys):
    assert main(["eval", "--out-dir", str(tmp_path)]) == 2
    assert "train first" in capsys.readouterr().err


def test_unknown_command_is_refused():
    with pytest.raises(SystemExit) as e:
        main(["fly"])
    assert e.value.code == 2
