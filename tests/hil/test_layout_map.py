"""Layout maps: every shipped warehouse renders to a PNG; `agv layout render` finds layouts by name or
path and exits 2 with the loader's message on a bad file."""

from __future__ import annotations

from pathlib import Path

import pytest

from hil.layout_map import render_layout
from hil.scenario import LAYOUTS_DIR, resolve_layout
from interfaces.config_loading import ConfigError
from interfaces.layout import load_layout
from tools.cli import main

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("name", ["warehouse_a", "warehouse_b", "warehouse_c", "warehouse_d", "small_warehouse"])
def test_each_layout_renders_a_png(tmp_path: Path, name: str) -> None:
    out = render_layout(load_layout(LAYOUTS_DIR / f"{name}.yaml"), tmp_path / "maps" / f"{name}.png")
    assert out == tmp_path / "maps" / f"{name}.png"
    data = out.read_bytes()
    assert data[:8] == PNG_SIGNATURE and len(data) > 20_000  # a drawn map, not an empty canvas


def test_resolve_layout_takes_a_name_or_a_path(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    assert resolve_layout("warehouse_a") == LAYOUTS_DIR / "warehouse_a.yaml"
    own = tmp_path / "mine.yaml"
    own.write_text((LAYOUTS_DIR / "warehouse_b.yaml").read_text())
    monkeypatch.chdir(tmp_path)
    assert resolve_layout("mine.yaml") == own
    with pytest.raises(ConfigError, match="is not a layout name"):
        resolve_layout("warehouse_z")


def test_cli_renders_by_name_into_the_working_directory(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                         capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.chdir(tmp_path)
    assert main(["layout", "render", "warehouse_c"]) == 0
    assert (tmp_path / "warehouse_c.png").read_bytes()[:8] == PNG_SIGNATURE
    assert "warehouse_c.png" in capsys.readouterr().out


def test_cli_renders_a_path_to_the_given_file(tmp_path: Path) -> None:
    out = tmp_path / "d.png"
    assert main(["layout", "render", str(LAYOUTS_DIR / "warehouse_d.yaml"), "--out", str(out)]) == 0
    assert out.read_bytes()[:8] == PNG_SIGNATURE


def test_cli_exits_2_naming_file_and_field_of_a_bad_layout(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.yaml"
    text = (LAYOUTS_DIR / "warehouse_a.yaml").read_text()
    bad.write_text(text.replace("friction_coefficient: 0.15}", "friction_coefficient: 3}", 1))
    assert main(["layout", "render", str(bad), "--out", str(tmp_path / "bad.png")]) == 2
    err = capsys.readouterr().err
    assert f"{bad}: field 'layout.friction_zones[0].friction_coefficient': expected a number <= 2.0" in err
    assert not (tmp_path / "bad.png").exists()


def test_cli_exits_2_on_an_unknown_layout_name(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["layout", "render", "no_such_layout", "--out", str(tmp_path / "x.png")]) == 2
    assert "no_such_layout: is not a layout name" in capsys.readouterr().err
