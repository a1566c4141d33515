"""Probe placement in rooms: the back-face rule, doubleSided, relocation, and the room samples.

Closed forms: in a room of inward-facing single-sided planes no ray sees a
back face (share 0); with the planes facing out every ray does (share 1);
the same planes ``doubleSided`` are front-facing from both sides (share 0);
in front of one large plane seen from behind, exactly the rays heading for it
(half the Fibonacci set for an axis-aligned plane) see its back.
"""

from __future__ import annotations

import importlib.util
import json
import os

import numpy as np
import pytest

from usd_shexp.capture.placement import INSIDE, RAYS, THRESHOLD, Placement
from usd_shexp.capture.scene import Mesh, Scene

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
ROOMS = os.path.join(REPO, "samples", "rooms")


def _generator():
    spec = importlib.util.spec_from_file_location("make_rooms", os.path.join(REPO, "samples", "make_rooms.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def box_quads(lo, hi, inward: bool, double_sided: bool = False) -> list[Mesh]:
    """The six faces of the box ``[lo, hi]`` as separate two-triangle meshes facing in or out."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    meshes = []
    for axis in range(3):
        for side, value in ((-1, lo[axis]), (1, hi[axis])):
            u, v = (axis + 1) % 3, (axis + 2) % 3
            q = np.zeros((4, 3))
            q[:, axis] = value
            q[:, u] = [lo[u], hi[u], hi[u], lo[u]]
            q[:, v] = [lo[v], lo[v], hi[v], hi[v]]
            faces = np.array([[0, 1, 2], [0, 2, 3]])
            normal = np.cross(q[1] - q[0], q[2] - q[0])
            want = -side if inward else side  # inward on the +side face points to -axis
            if np.sign(normal[axis]) != want:
                faces = faces[:, ::-1]
            meshes.append(Mesh(f"/Face{axis}{side}", q, faces, 0, double_sided=double_sided))
    return meshes


def test_backface_share_closed_forms():
    rng = np.random.default_rng(1)
    pts = rng.uniform(-2.9, 2.9, (40, 3))
    inward = Placement.from_scene(Scene(meshes=box_quads([-3] * 3, [3] * 3, inward=True)))
    outward = Placement.from_scene(Scene(meshes=box_quads([-3] * 3, [3] * 3, inward=False)))
    both = Placement.from_scene(Scene(meshes=box_quads([-3] * 3, [3] * 3, inward=False, double_sided=True)))
    assert np.all(inward.backface_share(pts) == 0.0) and not inward.inside(pts).any()
    assert np.all(outward.backface_share(pts) == 1.0) and outward.inside(pts).all()
    assert np.all(both.backface_share(pts) == 0.0)
    # one large plane z = 0 facing -z, seen from z = 1: the rays with d_z < 0 (exactly half of a
    # Fibonacci set, whose z values are symmetric about 0) see its back
    plane = Mesh("/Plane", [[-1e3, -1e3, 0], [1e3, -1e3, 0], [1e3, 1e3, 0], [-1e3, 1e3, 0]], [[0, 2, 1], [0, 3, 2]], 0)
    assert Placement.from_scene(Scene(meshes=[plane])).backface_share([[0.1, 0.2, 1.0]])[0] == 0.5
    assert RAYS == 96 and THRESHOLD == 0.25


def test_relocation_moves_off_walls_without_crossing_them_and_rejects_solids():
    room = box_quads([-3, 0, -3], [3, 3, 3], inward=True)
    solid = box_quads([1, 0, 1], [2, 1, 2], inward=False)  # a closed box: outward faces
    placement = Placement.from_scene(Scene(meshes=room + solid))
    pts = np.array([
        [0.0, 1.5, 0.0],    # open air: kept as is
        [3.02, 1.5, 0.0],   # 2 cm behind the +x wall: sees its back, moved into the room
        [2.99, 1.5, 0.0],   # 1 cm in front of the wall, clearance 5 cm: moved away, never through it
        [1.5, 0.5, 1.5],    # centre of the solid box, 0.5 from its faces: no free spot within 0.2
        [1.5, 0.5, 1.03],   # 3 cm inside the box's -z face: moved out of it
    ])
    r = placement.relocate(pts, clearance=0.05, max_shift=0.2)
    assert r.reason.tolist() == [None, None, None, INSIDE, None]
    assert r.moved.tolist() == [False, True, True, False, True]
    np.testing.assert_array_equal(r.points[0], pts[0])
    assert r.points[1][0] <= 3.0 - 0.05 + 1e-9 and r.points[2][0] <= 3.0 - 0.05 + 1e-9  # in the room, clear
    assert r.points[4][2] <= 1.0 - 0.05 + 1e-9 or not (1 <= r.points[4][0] <= 2)  # out of the box
    moved = r.points[r.moved]
    assert not placement.inside(moved).any() and np.all(placement.distance(moved) >= 0.05 - 1e-9)
    assert np.all(np.linalg.norm(moved - pts[r.moved], axis=1) <= 0.2 + 1e-9)


def test_committed_room_samples_match_their_generator(tmp_path):
    _generator().make_rooms(str(tmp_path))
    for name in ("room_single.usda", "room_double.usda"):
        with open(os.path.join(ROOMS, name)) as a, open(tmp_path / name) as b:
            assert a.read() == b.read(), name


@pytest.mark.parametrize("name", ["room_single", "room_double"])
def test_room_keeps_open_air_probes_and_the_volume(name):
    from pxr import Usd

    from usd_shexp.usd.bake.plan import plan
    from usd_shexp.usd.probes import find_probes
    from usd_shexp.usd.scene.scene_reader import read_scene
    from usd_shexp.capture.raycast import CaptureRenderer

    rooms = _generator()
    stage = Usd.Stage.Open(os.path.join(ROOMS, f"{name}.usda"))
    scene = read_scene(stage)
    assert all(m.double_sided == (name == "room_double") for m in scene.meshes if "Wall" in m.path)
    renderer = CaptureRenderer(scene)
    stats = {}
    sites, failures = find_probes(stage, geometry=renderer, stats=stats)
    assert failures == []
    # open air, by the closed form: outside the solid box grown by the clearance
    centre, size, spacing, clearance = rooms.VOLUME
    counts = [int(np.floor(s / d + 1e-9)) + 1 for s, d in zip(size, spacing)]
    axes = [c - (n - 1) * d / 2 + np.arange(n) * d for c, n, d in zip(centre, counts, spacing)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    gap = np.linalg.norm(np.maximum(np.abs(grid - rooms.BOX_CENTRE) - rooms.BOX_HALF, 0.0), axis=1)
    open_air = grid[gap >= clearance]
    generated = np.array([s.position for s in sites if s.generated])
    record = stats["/World/ProbeVolume"]
    assert record["grid"] == len(grid) == 125 and record["kept"] == len(generated)
    assert len(generated) >= 0.9 * len(open_air)
    assert record["kept"] + sum(record["dropped"].values()) == 125
    inside_box = np.all(np.abs(generated - rooms.BOX_CENTRE) < rooms.BOX_HALF, axis=1)
    assert not inside_box.any()
    # authored probes: the open-air ones bake where they are, the one in the box does not
    tasks, _, failed = plan(sites, "auto", scene, None, renderer, "/nowhere", 0)
    by_path = {t.path: t for t in tasks}
    for probe in rooms.OPEN_AIR:
        task = by_path[f"/World/Probes/{probe}"]
        assert task.moved_from is None and task.position == rooms.PROBES[probe]
    assert [f.path for f in failed] == ["/World/Probes/InBox"]
    assert failed[0].reason.startswith("probe is inside geometry")
    wall = by_path["/World/Probes/InWall"]
    if name == "room_single":  # behind a one-sided wall: moved into the room
        assert wall.moved_from == rooms.PROBES["InWall"] and wall.position[0] < rooms.HALF
    else:  # behind a double-sided wall it is in the open air outside the room
        assert wall.moved_from is None


@pytest.mark.slow
def test_room_bake_reports_drops_by_reason(tmp_path, capsys):
    from usd_shexp.cli import main

    code = main(["bake", os.path.join(ROOMS, "room_single.usda"), "-o", str(tmp_path / "p.usda"), "--capture-size",
                 "8", "--supersample", "1", "--fit-samples", "256", "--jobs", "0", "--json"])
    out, err = capsys.readouterr()
    report = json.loads(out)
    assert code == 1  # InBox cannot be baked; everything else is written
    assert [f["path"] for f in report["failed"]] == ["/World/Probes/InBox"]
    assert report["volumes"]["/World/ProbeVolume"] == {"grid": 125, "kept": 123, "moved": 0,
                                                       "dropped": {"inside geometry": 2}}
    assert [m["path"] for m in report["moved"]] == ["/World/Probes/InWall"]
    assert report["baked"] == 127
    assert "volume /World/ProbeVolume: kept 123 of 125 grid points" in err
    assert len([line for line in err.splitlines() if line.strip()]) <= 10
