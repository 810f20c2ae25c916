"""The s2g command: help for each job, clear errors for what is missing."""

import pytest

from s2g_jax.cli import main


@pytest.mark.parametrize("cmd", ["generate", "train", "eval", "demo"])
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


def test_generate_writes_a_data_set_and_refuses_an_empty_request(tmp_path, capsys):
    out = str(tmp_path / "ds")
    args = ["generate", "--out", out, "--train", "2", "--shard-size", "2", "--spacing", "0.08"]
    args += ["--free-steps", "2", "--held-steps", "2", "--move-steps", "0", "--num-substeps", "1"]
    assert main(args) == 0
    assert '"samples": 2' in capsys.readouterr().out
    assert main(args) == 0  # resumes: nothing left to do
    assert main(["generate", "--out", out]) == 2
    assert "nothing to generate" in capsys.readouterr().err
    bad = ["generate", "--out", out, "--train", "2", "--shard-size", "1"]
    assert main(bad) == 2
    assert "different config" in capsys.readouterr().err
