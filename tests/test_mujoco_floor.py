"""The MJCF model loads and steps on the oldest MuJoCo the package allows."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
MODEL = ROOT / "src" / "graspilc" / "hands" / "assets" / "ifrh.xml"

# Loads the model, runs one second of closing every finger, and reads each field that
# graspilc.hands.mujoco uses, so a renamed or missing field fails here.
SCRIPT = """
import sys, mujoco, numpy as np
m = mujoco.MjModel.from_xml_path(sys.argv[1])
d = mujoco.MjData(m)
d.qpos[:] = m.qpos_spring
d.ctrl[:] = np.radians(60.0)
mujoco.mj_step(m, d, nstep=500)
force = np.zeros(6)
for i in range(d.ncon):
    mujoco.mj_contactForce(m, d, i, force)
assert np.all(np.isfinite(d.qpos)) and np.all(np.isfinite(d.qfrc_spring))
assert d.contact.geom.shape == (d.ncon, 2) and d.warning.number.size >= 8
for name in ("geom_friction", "geom_size", "geom_rbound", "geom_aabb", "geom_solref",
             "actuator_dynprm", "tendon_stiffness"):  # what hands.parameters writes
    assert getattr(m, name).size
print(mujoco.__version__, m.ntendon, m.nu, d.ncon, len(d.ten_length), d.time)
"""


def pinned_floor() -> str:
    deps = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]
    spec = next(d for d in deps if d.startswith("mujoco"))
    match = re.search(r">=\s*([0-9.]+)", spec)
    assert match, f"expected a lower bound on mujoco in pyproject.toml, found {spec!r}"
    return match.group(1)


@pytest.mark.slow
def test_model_loads_and_steps_on_the_pinned_mujoco_floor(tmp_path):
    floor = pinned_floor()
    version = floor if floor.count(".") == 2 else floor + ".0"
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
    install = subprocess.run(
        [str(venv / "bin" / "pip"), "install", "-q", f"mujoco=={version}"],
        capture_output=True,
        text=True,
        timeout=600,
    )
    if install.returncode and not os.environ.get("CI"):
        pytest.skip(f"cannot install mujoco=={version} here: {install.stderr[-300:]}")
    assert install.returncode == 0, install.stderr
    out = subprocess.run(
        [str(venv / "bin" / "python"), "-c", SCRIPT, str(MODEL)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode == 0, out.stderr
    got_version, ntendon, nu, ncon, _, time_s = out.stdout.split()
    assert got_version == version
    # per finger a cable and two actuators: the analog servo's motor and the ideal servo's
    # position loop (one of them switched off)
    assert int(nu) == 10 and int(ntendon) >= 5
    assert float(time_s) > 0.9
