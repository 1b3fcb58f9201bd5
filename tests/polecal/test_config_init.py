"""`polecal config init`: a starter --config file that holds only what a user changes.

Truth is the packaged calib/default_config.toml: the starter must differ from it only by
commented-out key lines (every comment and table kept), set no key, load to the defaults, and
take one uncommented, changed key as the only change.
"""

from __future__ import annotations

import tomllib

from calib.config import default_config_path, load_config, to_dict
from polecal.cli import main


def _starter(tmp_path, capsys):
    path = tmp_path / "polecal.toml"
    assert main(["config", "init", str(path)]) == 0
    assert str(path) in capsys.readouterr().out
    return path, path.read_text(encoding="utf-8")


def leaves(data: dict, prefix: str = "") -> dict:
    """Dotted key → value of every non-table value."""
    out = {}
    for key, value in data.items():
        out.update(leaves(value, f"{prefix}{key}.") if isinstance(value, dict) else {prefix + key: value})
    return out


def test_the_starter_is_the_defaults_with_every_key_commented_out(tmp_path, capsys):
    _, text = _starter(tmp_path, capsys)
    defaults = default_config_path().read_text(encoding="utf-8").splitlines()
    body = text.splitlines()[-len(defaults):]
    commented = 0
    for mine, default in zip(body, defaults, strict=True):
        if mine != default:
            indent = default[:len(default) - len(default.lstrip())]
            assert mine == f"{indent}# {default.lstrip()}", (mine, default)
            commented += 1
    default_data = tomllib.loads("\n".join(defaults))
    assert commented == len(leaves(default_data))  # each key line, and only those
    starter_data = tomllib.loads(text)
    assert leaves(starter_data) == {} and set(starter_data) == set(default_data)


def test_the_starter_loads_to_the_defaults_and_keeps_only_what_a_user_changes(tmp_path, capsys):
    path, text = _starter(tmp_path, capsys)
    assert to_dict(load_config(path)) == to_dict(load_config())
    phins = text.index("[phins]\n")
    edited = text[:phins] + text[phins:].replace("# baud = 115200", "baud = 460800", 1)
    path.write_text(edited, encoding="utf-8")
    assert leaves(tomllib.loads(edited)) == {"phins.baud": 460800}
    config = load_config(path)
    expected = to_dict(load_config())
    expected["phins"]["baud"] = 460800
    assert to_dict(config) == expected


def test_an_existing_file_is_kept_unless_forced(tmp_path, capsys):
    path = tmp_path / "polecal.toml"
    path.write_text("[phins]\nbaud = 460800\n")
    assert main(["config", "init", str(path)]) == 1
    err = capsys.readouterr().err
    assert err.startswith("polecal config init: error:") and "--force" in err and len(err.splitlines()) == 1
    assert path.read_text() == "[phins]\nbaud = 460800\n"
    assert main(["config", "init", str(path), "--force"]) == 0
    assert "# baud = 115200" in path.read_text()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["polecal.toml"]  # no temporary file left


def test_the_default_path_is_polecal_toml_in_the_working_folder(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(["config", "init"]) == 0
    assert (tmp_path / "polecal.toml").is_file()


def test_a_bad_path_gets_one_line_naming_it(tmp_path, capsys):
    for target, words in ((tmp_path / "missing" / "p.toml", "does not exist"), (tmp_path, "is a directory")):
        assert main(["config", "init", str(target)]) == 1
        err = capsys.readouterr().err
        assert str(target) in err and words in err and len(err.splitlines()) == 1
