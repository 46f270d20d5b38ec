"""cli.py: a fault the package names (MineblError) is one line on stderr and exit 1; anything else
keeps its traceback (not swallowed)."""

from __future__ import annotations

import pytest

from minebl_ros import cli


def test_missing_bag_is_one_line_naming_it(tmp_path, capsys) -> None:
    for command in (["eval", "--offline"], ["play"], ["demo", "--bag"]):
        assert cli.main([*command, str(tmp_path / "nope")]) == cli.EXIT_ERROR
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and f"bag '{tmp_path / 'nope'}' does not exist" in err, (command, err)


def test_missing_parameter_file_is_one_line(tmp_path, capsys) -> None:
    bags = cli.Path(__file__).resolve().parents[1] / "bags"
    code = cli.main(["eval", str(bags / "corridor"), "--offline", "--params", str(tmp_path / "p.yaml")])
    err = capsys.readouterr().err
    assert code == cli.EXIT_ERROR and err.count("\n") == 1 and "p.yaml' does not exist" in err, err


def test_an_unexpected_exception_is_not_swallowed(monkeypatch) -> None:
    def broken(_args) -> int:
        raise ValueError("a bug, not a user's fault")

    monkeypatch.setattr(cli, "cmd_bag_reindex", broken)  # build_parser binds it at each call
    with pytest.raises(ValueError, match="a bug"):
        cli.main(["bag", "reindex", "x"])
