"""The README's Python example runs as it is written and does what it says."""

import pathlib
import re

import pytest

from conftest import REPO, data_root, dataset


def readme_example() -> str:
    text = (REPO / "README.md").read_text()
    section = text.split("## From Python", 1)[1]
    match = re.search(r"```python\n(.*?)```", section, re.S)
    assert match, "README: no python example under 'From Python'"
    return match.group(1)


def test_readme_example_runs(tmp_path, monkeypatch, capsys):
    pytest.importorskip("matplotlib")
    dataset("unity-hall")
    dataset("colmap-reference/unity-hall-colmap-3.8")
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("CAIRN_DATA", str(data_root()))
    scope: dict = {}
    exec(compile(readme_example(), "README.md", "exec"), scope)
    out = capsys.readouterr().out
    assert "Registered images: 5" in out
    assert "5 registered" in out
    assert scope["evaluation"].rotation_error_max_deg < 1.0
    assert (tmp_path / "out" / "sparse" / "0" / "cameras.bin").is_file()
    png = pathlib.Path("unity-hall-top.png")
    assert png.is_file() and png.stat().st_size > 10_000
