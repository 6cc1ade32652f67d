"""The installed import names ``fmus`` and ``orchestrator`` beside the other ``orchestrator``.

PyPI holds one other distribution with either name: ``orchestrator`` 1.0 (2020, "Process
orchestrator"). Its wheel installs ``orchestrator/__main__.py``, ``orchestrator/timeout.py`` and
``orchestrator/xml_reader.py`` and no ``__init__.py`` (a namespace portion). The README's decision
rests on two facts checked here with a stand-in of those three files: installed into the same
site-packages folder, it overwrites none of our files and our modules keep importing; placed
ahead of us on ``sys.path`` (as another folder), it cannot hide our modules. With a regular
install ours wins as a regular package; with setuptools' editable install (``make setup``) the
namespace portion may become the package ``orchestrator`` itself while every submodule is still
ours, so our ``__init__.py`` files are kept free of code (checked here): nothing is lost either way.
"""

from __future__ import annotations

import ast
import os
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: the files of orchestrator 1.0 on PyPI (its wheel's RECORD), all in the package folder
FOREIGN_MODULES = ("__main__.py", "timeout.py", "xml_reader.py")
PROBE = ("import orchestrator.cli, orchestrator.master, fmus.attitude; print(orchestrator.cli.__file__); "
         "print(orchestrator.master.simulate.__module__)")


def _foreign_portion(folder: Path) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    for name in FOREIGN_MODULES:
        (folder / name).write_text("raise SystemExit('the other orchestrator')\n")


def _probe(pythonpath: Path, cwd: Path) -> list[str]:
    env = {**os.environ, "PYTHONPATH": str(pythonpath)}
    out = subprocess.run([sys.executable, "-c", PROBE], cwd=cwd, env=env, capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    return out.stdout.split()


def test_none_of_our_files_has_a_name_the_other_orchestrator_installs():
    ours = {p.name for p in (ROOT / "orchestrator").iterdir()}
    assert not ours & set(FOREIGN_MODULES), "a file of ours would be overwritten by orchestrator 1.0 from PyPI"


def test_both_in_one_site_packages_folder_keep_our_modules(tmp_path):
    site = tmp_path / "site"
    for package in ("fmus", "orchestrator"):
        shutil.copytree(ROOT / package, site / package, ignore=shutil.ignore_patterns("__pycache__"))
    before = {p: p.read_bytes() for p in (site / "orchestrator").rglob("*.py")}
    _foreign_portion(site / "orchestrator")
    assert all(p.read_bytes() == data for p, data in before.items()), "a file of ours was overwritten"
    cli, module = _probe(site, tmp_path)
    assert Path(cli).parent == site / "orchestrator" and module.startswith("orchestrator.")


def test_the_other_orchestrator_ahead_on_the_path_does_not_hide_ours(tmp_path):
    _foreign_portion(tmp_path / "ahead" / "orchestrator")
    cli, module = _probe(tmp_path / "ahead", tmp_path)
    assert Path(cli).resolve() == (ROOT / "orchestrator" / "cli.py").resolve()
    assert module.startswith("orchestrator.")


def test_our_package_inits_hold_no_code():
    """What an ``__init__.py`` defines would be lost where the other orchestrator's portion wins."""
    for package in ("fmus", "orchestrator"):
        body = ast.parse((ROOT / package / "__init__.py").read_text()).body
        assert all(isinstance(node, ast.Expr) and isinstance(node.value, ast.Constant) for node in body), package
