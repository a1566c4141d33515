"""An installed (non-editable) wheel finds its own USD plugins.

Builds the wheel from this checkout, installs it into a fresh virtual
environment, and in that environment's interpreter (run from an empty
folder, with no ``PXR_PLUGINPATH_NAME``) writes a probe to a stage on disk
and reads it back.  The environment borrows the test interpreter's
already-installed dependencies (usd-core, numpy, ...) through a ``.pth``
file so that nothing is downloaded; usd_shexp itself must come from the
wheel, which the test checks.
"""

from __future__ import annotations

import json
import os
import site
import subprocess
import sys
import sysconfig
import textwrap
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent

CHECK = """
import json, sys
import numpy as np
import usd_shexp
from usd_shexp.plugins import register_plugins
paths = register_plugins()
from pxr import Usd, UsdGeom
from usd_shexp import ShExpProbe
from usd_shexp.usd.probe_io import read_probe, write_probe
rng = np.random.default_rng(3)
probe = ShExpProbe(p=rng.standard_normal((25, 3)), q=rng.standard_normal((8, 3)), samples=99, seed=4)
stage = Usd.Stage.CreateNew("installed.usdc")
write_probe(probe, UsdGeom.Xform.Define(stage, "/Probe").GetPrim())
stage.Save()
del stage
reopened = Usd.Stage.Open("installed.usdc")
back = read_probe(reopened.GetPrimAtPath("/Probe"))
print(json.dumps({"module": usd_shexp.__file__, "paths": paths, "bit_equal": back.bit_equal(probe)}))
"""


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    pytest.importorskip("hatchling", reason="building the wheel without network needs hatchling (a test extra)")
    out = tmp_path_factory.mktemp("dist")
    run = subprocess.run(
        [sys.executable, "-m", "build", "--wheel", "--no-isolation", "--outdir", str(out), str(REPO)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert run.returncode == 0, run.stdout + run.stderr
    (path,) = out.glob("usd_shexp-*.whl")
    return path


def test_wheel_carries_the_plugins(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    for rel in ("plugInfo.json", "usdShExp/resources/plugInfo.json", "usdShExp/resources/generatedSchema.usda"):
        assert f"usd_shexp/_plugins/{rel}" in names
        assert zipfile.ZipFile(wheel).read(f"usd_shexp/_plugins/{rel}") == (REPO / "plugins" / rel).read_bytes()


def test_wheel_carries_the_reference_shader(wheel):
    """``usd-shexp export`` copies usd_shexp/shaders/shexp.glsl from the installed package."""
    for rel in ("usd_shexp/shaders/shexp.glsl", "usd_shexp/model/dfg_table.npz"):  # the shader; the shipped DFG table
        assert zipfile.ZipFile(wheel).read(rel) == (REPO / rel).read_bytes(), rel


def test_installed_wheel_reads_a_probe_back(wheel, tmp_path):
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True, timeout=120)
    python = venv / ("Scripts/python.exe" if os.name == "nt" else "bin/python")
    venv_site = Path(
        subprocess.run(
            [str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
            capture_output=True, text=True, check=True,
        ).stdout.strip()
    )
    install = subprocess.run(
        [sys.executable, "-m", "pip", "--python", str(python), "install", "--no-deps", "--no-index", "-q", str(wheel)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert install.returncode == 0, install.stdout + install.stderr
    # Then (so pip does not see the test interpreter's usd-shexp as installed) borrow the
    # dependencies: a .pth puts them on sys.path *after* the venv's own site-packages.
    deps = {sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"], *site.getsitepackages()}
    (venv_site / "_borrowed_deps.pth").write_text("\n".join(sorted(deps)) + "\n")

    work = tmp_path / "work"
    work.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PXR_PLUGINPATH_NAME", "PYTHONPATH", "PYTHONHOME")}
    run = subprocess.run(
        [str(python), "-c", textwrap.dedent(CHECK)], capture_output=True, text=True, cwd=work, env=env, timeout=120
    )
    assert run.returncode == 0, run.stderr
    out = json.loads(run.stdout)
    assert Path(out["module"]).is_relative_to(venv_site), out["module"]
    assert out["paths"] == [str(venv_site / "usd_shexp" / "_plugins")]
    assert out["bit_equal"] is True

    cli = venv / ("Scripts/usd-shexp.exe" if os.name == "nt" else "bin/usd-shexp")
    version = subprocess.run([str(cli), "--version"], capture_output=True, text=True, cwd=work, env=env, timeout=120)
    assert version.returncode == 0, version.stderr
    assert version.stdout.startswith("usd-shexp ")
