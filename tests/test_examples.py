"""The scripts under examples/ run as a user runs them, with a small budget."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


def test_the_mountain_car_example_trains_and_prints_its_return(tmp_path):
    proc = subprocess.run([sys.executable, str(EXAMPLES / "mountain_car.py"), "--experiences",
                           "3000"], cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    m = re.fullmatch(r"MountainCar-v0 after 3,000 steps: greedy return (-?[\d.]+) over 5 "
                     r"episodes, ([\d,]+) tuples\n", proc.stdout)
    assert m, proc.stdout
    assert -200.0 <= float(m.group(1)) < 0 and int(m.group(2).replace(",", "")) > 8
