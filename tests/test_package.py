"""The distribution layout: factors/ and problems/ are importable as legfg.factors and
legfg.problems (setuptools package-dir mapping), and the console script is declared."""

import importlib
import pathlib
import tomllib

import legfg

ROOT = pathlib.Path(__file__).resolve().parents[1]


def test_mapped_packages_import_from_their_directories():
    for name, folder in (("legfg.factors", "factors"), ("legfg.problems", "problems")):
        mod = importlib.import_module(name)
        assert pathlib.Path(mod.__file__).resolve().parent.name == folder
    importlib.import_module("legfg.problems.slip_hopper")


def test_console_script_and_public_api():
    meta = tomllib.loads((ROOT / "pyproject.toml").read_text())
    assert meta["project"]["scripts"]["legfg"] == "legfg.cli:main"
    for name in ("run", "Dataset", "Frame", "GaussianEstimate", "RunResult", "InvalidDataError"):
        assert hasattr(legfg, name)


def test_every_package_is_listed_for_installation():
    """A non-editable install ships only the packages pyproject lists: each directory with
    an __init__.py must be there."""
    import tomllib
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    cfg = tomllib.loads((root / "pyproject.toml").read_text())["tool"]["setuptools"]
    dirs = {v: k for k, v in cfg["package-dir"].items()}
    listed = set(cfg["packages"])
    for init in root.glob("*/**/__init__.py"):
        rel = init.parent.relative_to(root)
        top = rel.parts[0]
        if top not in dirs:
            continue
        name = ".".join([dirs[top], *rel.parts[1:]])
        assert name in listed, f"{name} ({rel}) is missing from [tool.setuptools] packages"
