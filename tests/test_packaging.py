"""What a non-editable install ships: every subpackage of the source tree is listed."""

import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_every_subpackage_is_installed():
    listed = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
                 ["packages"])
    found = {".".join(p.parent.relative_to(ROOT).parts)
             for p in (ROOT / "hydrocascade").rglob("__init__.py")
             if "__pycache__" not in p.parts}
    assert found - listed == set(), f"subpackages missing from pyproject.toml: {found - listed}"
    assert "hydrocascade.models" in listed  # the MJCF and rig files (top-level models/)
