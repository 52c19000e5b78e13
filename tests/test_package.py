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
