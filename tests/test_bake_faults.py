"""Faults and bad input in a bake: each case fails the way the issue says it must, and leaves no mess.

Real processes and files: a file-size limit (``RLIMIT_FSIZE``) and, as root,
a full tmpfs, a real second process holds the output's lock, a bake killed
with SIGKILL must not leave its worker running.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from pxr import Gf, Sdf, Usd, UsdGeom

from conftest import small_tmpfs
from test_bake import SMALL, add_probe, add_volume, box_scene, new_stage, run_cli
from usd_shexp.usd.bake import BakeInputError, BakeOptions, bake_stage
from usd_shexp.usd.bake.journal import Baked, Journal
from usd_shexp.usd.probes import GRID_LIMIT, find_probes

PY = sys.executable


def _cli(*args, env=None, preexec=None, timeout=300):
    cmd = [PY, "-c", "import sys; from usd_shexp.cli import main; sys.exit(main(sys.argv[1:]))", *map(str, args)]
    return subprocess.run(cmd, capture_output=True, text=True, env=env, preexec_fn=preexec, timeout=timeout)


def _leftovers(folder) -> list[str]:
    return sorted(os.path.join(r, n) for r, _, files in os.walk(folder) for n in files if ".tmp" in n)


def test_a_huge_grid_is_counted_exactly_and_capped_whatever_max_probes_says(tmp_path):
    stage = new_stage(str(tmp_path / "v.usda"))
    size, spacing = 2.0**20, 2.0**-10  # exact in float32: 2^30 + 1 points per axis, 1.2e27 in all
    add_volume(stage, "/World/Volume", (0, 0, 0), (size,) * 3, (spacing,) * 3, 0.0, max_probes=2**31 - 1)
    sites, failures = find_probes(stage)
    assert sites == []
    (failure,) = failures
    assert failure.path == "/World/Volume"
    # the exact product, not an int64 that wrapped around
    assert f"= {(2**30 + 1) ** 3} probes exceeds the limit of {GRID_LIMIT}" in failure.reason


def test_nan_probe_position_is_a_failure_naming_the_prim(tmp_path):
    stage = new_stage(str(tmp_path / "s.usda"))
    add_probe(stage, "/World/Bad", (float("nan"), 1.0, 0.0))
    add_probe(stage, "/World/Good", (0.0, 1.0, 0.0))
    sites, failures = find_probes(stage)
    assert [s.path for s in sites] == ["/World/Good"]
    assert failures[0].path == "/World/Bad" and "not finite" in failures[0].reason


def test_a_directory_given_as_the_stage_is_named_a_directory(tmp_path, capsys):
    folder = tmp_path / "scene.usda"  # a folder, even with a layer's name
    folder.mkdir()
    code, _, err = run_cli(capsys, folder, "-o", tmp_path / "o" / "p.usda")
    assert code == 2 and err.count("\n") == 1, err
    assert f"{folder}: is a folder, not a stage file" in err and "no such stage file" not in err
    code, _, err = run_cli(capsys, tmp_path / "none.usda", "-o", tmp_path / "o" / "p.usda")
    assert code == 2 and "none.usda: no such stage file" in err


def test_the_summary_says_strict_only_when_strict_stopped_the_bake(tmp_path, capsys):
    stage = new_stage(str(tmp_path / "s.usda"))
    add_probe(stage, "/World/Bad", (float("nan"), 1.0, 0.0))  # fails before any capture: a fast bake
    stage.GetRootLayer().Save()
    out = tmp_path / "o" / "p.usda"
    code, summary, err = run_cli(capsys, tmp_path / "s.usda", "-o", out)
    assert code == 1 and "/World/Bad" in err and not out.exists()
    assert summary.startswith("baked 0/1 probes in ") and summary.strip().endswith(" s -> nothing written"), summary
    code, summary, _ = run_cli(capsys, tmp_path / "s.usda", "-o", out, "--strict")
    assert code == 1 and summary.strip().endswith("-> nothing written (--strict)") and not out.exists()


@pytest.mark.slow
def test_a_prim_name_over_255_bytes_gets_a_short_capture_file(tmp_path):
    src = box_scene(tmp_path)
    stage = Usd.Stage.Open(src)
    name = "Probe_" + "x" * 300
    add_probe(stage, f"/World/{name}", (0, 4, 0))
    stage.GetRootLayer().Save()
    report = bake_stage(src, str(tmp_path / "o" / "p.usda"), BakeOptions(**{**SMALL, "bounces": 0}))
    (result,) = [p for p in report.probes if name in p.path]
    assert result.ok, result.reason
    file_name = os.path.basename(result.capture)
    assert len(file_name.encode()) <= 255 and file_name.startswith("Probe_xxx") and file_name.endswith(".exr")
    assert os.path.isfile(os.path.join(tmp_path, "o", result.capture))


@pytest.mark.slow
def test_a_second_bake_of_the_same_output_is_refused_naming_the_holder(tmp_path):
    src = box_scene(tmp_path)
    out = tmp_path / "o" / "p.usda"
    os.makedirs(out.parent)
    holder = subprocess.Popen([PY, "-c", "import time; time.sleep(60)"])
    try:
        host = os.uname().nodename
        (out.parent / ".p.usda.lock").write_text(json.dumps({"pid": holder.pid, "host": host, "started": "now"}))
        with pytest.raises(BakeInputError) as info:
            bake_stage(src, str(out), BakeOptions(**SMALL))
        assert f"pid {holder.pid} on host {host}" in str(info.value)
    finally:
        holder.kill()
        holder.wait()
    # the holder is gone: its lock is stale and the next bake takes it over, then releases it
    report = bake_stage(src, str(out), BakeOptions(**{**SMALL, "bounces": 0}))
    assert report.output and not (out.parent / ".p.usda.lock").exists()


@pytest.mark.slow
def test_a_journal_of_an_interrupted_bake_suggests_incremental(tmp_path):
    src = box_scene(tmp_path)
    out = str(tmp_path / "o" / "p.usda")
    os.makedirs(os.path.dirname(out))
    Journal(out).write(0, "0" * 64, [])  # what a killed bake leaves
    report = bake_stage(src, out, BakeOptions(**{**SMALL, "bounces": 0}))
    assert any("interrupted bake" in w and "--incremental" in w for w in report.warnings)


def _limit_file_size(limit: int):
    def apply():
        import resource

        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit fails with EFBIG instead
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    return apply


@pytest.mark.slow
@pytest.mark.parametrize("jobs", [0, 1])
def test_an_io_failure_is_one_line_exit_2_and_leaves_no_temporary_files(tmp_path, jobs):
    src = box_scene(tmp_path)
    out = tmp_path / "o" / "p.usda"
    proc = _cli("bake", src, "-o", out, "--capture-size", "16", "--supersample", "1", "--fit-samples", "256",
                "--bounces", "0", "--jobs", jobs, preexec=_limit_file_size(600))
    assert proc.returncode == 2, proc.stderr
    lines = [line for line in proc.stderr.splitlines() if line.strip() and not line.startswith("bake:")]
    assert len(lines) == 1 and "the bake stopped" in lines[0] and "Traceback" not in proc.stderr, proc.stderr
    assert lines[0].count("nothing was written") == 1, lines[0]
    assert not out.exists()
    assert _leftovers(tmp_path / "o") == []
    assert not (out.parent / ".p.usda.lock").exists()


@pytest.fixture
def full_disk(tmp_path):
    """A 160 kB tmpfs (root only): a bake's captures fill it."""
    with small_tmpfs(tmp_path / "disk", "160k") as disk:
        yield disk


@pytest.mark.slow
@pytest.mark.parametrize("jobs", [0, 1])
def test_a_full_disk_is_one_line_exit_2_not_a_hang(tmp_path, full_disk, jobs):
    # OpenImageIO's tiled EXR write waited forever on a full tmpfs; the timeout fails the test instead
    src = box_scene(tmp_path)
    out = full_disk / "p.usda"
    proc = _cli("bake", src, "-o", out, "--capture-size", "64", "--supersample", "1", "--fit-samples", "256",
                "--bounces", "0", "--jobs", jobs, timeout=240)
    assert proc.returncode == 2, proc.stderr
    lines = [line for line in proc.stderr.splitlines() if line.strip() and not line.startswith("bake:")]
    assert len(lines) == 1 and "No space left on device" in lines[0] and "Traceback" not in proc.stderr, proc.stderr
    assert not out.exists() and _leftovers(full_disk) == []
    assert not (full_disk / ".p.usda.lock").exists() and not (full_disk / ".p_captures.lock").exists()


def _children(pid: int) -> list[int]:
    out = []
    for task in os.listdir(f"/proc/{pid}/task"):
        try:
            with open(f"/proc/{pid}/task/{task}/children") as fh:
                out += [int(c) for c in fh.read().split()]
        except OSError:
            pass
    return out


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().split(")")[-1].split()[0] != "Z"
    except OSError:
        return False


@pytest.mark.slow
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_workers_exit_when_the_bake_is_killed(tmp_path):
    src = box_scene(tmp_path)
    stage = Usd.Stage.Open(src)
    for i in range(24):
        add_probe(stage, f"/World/Extra{i:02d}", (3.0 + 0.1 * i, 2.0, 0.0))
    stage.GetRootLayer().Save()
    cmd = [PY, "-c", "import sys; from usd_shexp.cli import main; sys.exit(main(sys.argv[1:]))", "bake", src,
           "-o", str(tmp_path / "o" / "p.usda"), "--capture-size", "64", "--jobs", "1", "--chunk-size", "32"]
    bake = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        workers = []
        deadline = time.time() + 120
        while time.time() < deadline and not workers:
            time.sleep(0.5)
            workers = [c for c in _children(bake.pid) if "bake_worker" in open(f"/proc/{c}/cmdline").read()
                       or "spawn" in open(f"/proc/{c}/cmdline").read()]
        assert workers, "no worker process appeared"
        time.sleep(1.0)
        bake.send_signal(signal.SIGKILL)
        bake.wait()
        deadline = time.time() + 5  # far less than the worker's chunk takes: it must not finish it first
        while time.time() < deadline and any(_alive(w) for w in workers):
            time.sleep(0.2)
        assert not any(_alive(w) for w in workers), "a worker outlived the killed bake"
    finally:
        if bake.poll() is None:
            bake.kill()
