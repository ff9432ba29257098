from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import pytest
import yaml

from vil_app.config import load_config, save_config, to_dict
from vil_app.errors import VilError


@dataclass(frozen=True)
class Inner:
    lr: float = 1e-3
    steps: int = 10


@dataclass(frozen=True)
class Outer:
    name: str = "x"
    mode: Literal["a", "b"] = "a"
    sizes: tuple[int, ...] = (1, 2)
    inner: Inner = field(default_factory=Inner)
    maybe: float | None = None


def test_defaults_yaml_and_overrides(tmp_path: Path) -> None:
    p = tmp_path / "c.yaml"
    p.write_text(yaml.safe_dump({"inner": {"steps": 5}, "mode": "b"}))
    cfg = load_config(Outer, p, ["inner.lr=0.5", "sizes=[3, 4, 5]", "maybe=2"])
    assert cfg.inner == Inner(lr=0.5, steps=5)
    assert cfg.mode == "b" and cfg.sizes == (3, 4, 5) and cfg.maybe == 2.0


def test_unknown_key_is_an_error(tmp_path: Path) -> None:
    with pytest.raises(VilError, match="unknown config key.*inner.stepz"):
        load_config(Outer, overrides=["inner.stepz=3"])


@pytest.mark.parametrize("override", ["inner.steps=1.5", "mode=c", "name=3", "inner.lr=fast"])
def test_wrong_types_are_errors(override: str) -> None:
    with pytest.raises(VilError):
        load_config(Outer, overrides=[override])


def test_missing_file_and_bad_yaml(tmp_path: Path) -> None:
    with pytest.raises(VilError, match="does not exist"):
        load_config(Outer, tmp_path / "nope.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("a: [1, 2")
    with pytest.raises(VilError, match="not valid YAML"):
        load_config(Outer, bad)


def test_save_round_trip(tmp_path: Path) -> None:
    cfg = load_config(Outer, overrides=["inner.steps=7"])
    save_config(cfg, tmp_path / "resolved.yaml")
    again = load_config(Outer, tmp_path / "resolved.yaml")
    assert again == cfg
    assert to_dict(again)["inner"]["steps"] == 7
