"""What a plain (non-editable) install carries: the package's modules, no more and no fewer, and the data files the
code reads at run time."""

import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

from tsac_lite.algos import care
from tsac_lite.experiments import tables

ROOT = Path(__file__).resolve().parents[1]


def test_the_wheel_ships_the_data_the_code_reads(tmp_path):
    tree = tmp_path / "tree"  # a copy: setuptools' build/ folder neither comes from nor stays in the checkout
    shutil.copytree(ROOT / "src", tree / "src", ignore=shutil.ignore_patterns("__pycache__", "*.egg-info"))
    for name in ("pyproject.toml", "README.md", "LICENSE"):
        shutil.copy2(ROOT / name, tree / name)
    subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation", str(tree), "-w",
                    str(tmp_path)], check=True, capture_output=True)
    (wheel,) = tmp_path.glob("tsac_lite-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    for path in (care.EMBEDDINGS, tables.PAPER_RESULTS):
        assert path.exists() and f"tsac_lite/data/{path.name}" in names
    source = ROOT / "src"
    modules = {str(p.relative_to(source)) for p in (source / "tsac_lite").rglob("*.py")}
    assert {n for n in names if n.endswith(".py")} == modules  # a stale build/ folder would add deleted modules
