"""What a plain (non-editable) install carries: the data files the code reads at run time."""

import subprocess
import sys
import zipfile
from pathlib import Path

from tsac_lite.algos import care
from tsac_lite.experiments import tables

ROOT = Path(__file__).resolve().parents[1]


def test_the_wheel_ships_the_data_the_code_reads(tmp_path):
    subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation", str(ROOT), "-w",
                    str(tmp_path)], check=True, capture_output=True)
    (wheel,) = tmp_path.glob("tsac_lite-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    for path in (care.EMBEDDINGS, tables.PAPER_RESULTS):
        assert path.exists() and f"tsac_lite/data/{path.name}" in names
