"""`rmdata segment db add | check | find` over a database made in the test, through the real CLI."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "rmdata", "segment", "db", *args], capture_output=True, text=True,
                          timeout=120, stdin=subprocess.DEVNULL)


@pytest.mark.proc
def test_add_check_and_find(tmp_path: Path):
    img = np.zeros((24, 32, 3), np.uint8)
    img[6:14, 4:20] = (200, 60, 20)
    mask = np.zeros((24, 32), np.uint8)
    mask[6:14, 4:20] = 255
    cv2.imwrite(str(tmp_path / "i.png"), img)
    cv2.imwrite(str(tmp_path / "m.png"), mask)
    cv2.imwrite(str(tmp_path / "empty.png"), np.zeros_like(mask))
    db = str(tmp_path / "db")
    p = _cli("add", db, "--part", "drawer handle", "--image", str(tmp_path / "i.png"), "--mask",
             str(tmp_path / "m.png"), "--synonym", "handle of the drawer")
    assert p.returncode == 0 and "drawer_handle/0000.png" in p.stdout, p.stderr
    p = _cli("add", db, "--part", "spoon handle", "--image", str(tmp_path / "i.png"), "--mask",
             str(tmp_path / "empty.png"))
    assert p.returncode == 2 and "mask is empty" in p.stderr and "Traceback" not in p.stderr
    p = _cli("check", db)
    assert p.returncode == 0 and "1 parts, 1 support pairs" in p.stdout
    p = _cli("find", db, "the drawer's handles")
    assert p.returncode == 0 and p.stdout.startswith("drawer handle: 1 support pairs")
    p = _cli("find", db, "teapot lid")
    assert p.returncode == 1 and "drawer handle" in p.stderr and "Traceback" not in p.stderr
    (tmp_path / "db" / "drawer_handle" / "0000_mask.png").write_bytes(b"not a png")
    p = _cli("check", db)
    assert p.returncode == 1 and "0000_mask.png" in p.stdout
