"""``bake --separate-lights``: lights kept out of the probes and handed to the renderer, and their record.

Modes (:data:`SEPARATE_MODES`):

* ``none`` (default): probes capture everything;
* ``distant``: the stage's DistantLights are not drawn into ray-cast captures
  (``DistantLight.in_captures``); they still light the surfaces the probe sees;
* ``dome-peak``: each dome's strongest peak
  (:func:`usd_shexp.fitting.light_separation.separate_peak` with its defaults) is
  taken out of what probes see: of the dome texture for ray-cast captures
  (``DomeLight.visible``: surfaces are still lit by the full dome), of the
  summed dome for ``dome`` captures, and of every authored image capture
  (``file``; per probe, converted in this process);
* ``all``: both.

Nothing is added to the stage: the beauty render does not change.  What was
separated is recorded, one entry per source, in
``customLayerData["usdShExp"]["separatedLights"]`` (keyed by the dome or
DistantLight prim path, or the capture file for image captures) and in the
bake's ``--json`` (``separatedLights``): ``kind`` (``distant`` or
``dome-peak``), ``source``, ``direction`` (unit, stage frame, toward the
light), ``angle`` (diameter, degrees), ``solidAngle`` (sr), ``radiance``
(RGB of the uniform disc; absent for a delta light), ``power`` (RGB, the
integral of L dw), ``illuminance`` (E_n at normal incidence), ``powerShare``
(share of the source's luminance power; absent for DistantLights), and for
image captures ``probes`` (the probe prims that use the file).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from usd_shexp.envmap.environment import Environment
from usd_shexp.fitting.light_separation import LUMINANCE, SeparatedLight, from_distant_light, separate_peak

#: Values of ``--separate-lights``.
SEPARATE_MODES = ("none", "distant", "dome-peak", "all")


def separates(mode: str, kind: str) -> bool:
    """Whether ``mode`` separates lights of ``kind`` (``"distant"`` or ``"dome-peak"``)."""
    return mode == "all" or mode == kind


def separate_scene(scene, mode: str) -> list[SeparatedLight]:
    """Mark ``scene``'s separated lights (module doc) in place; the lights, in the stage frame.

    A dome's peak is found on its texture; its direction is mapped to the
    stage frame (``normalize(world_to_texture^-1 d)``) and its power scaled
    by the dome's emission.
    """
    out = []
    if separates(mode, "distant"):
        for lt in scene.distant_lights:
            lt.in_captures = False
            out.append(from_distant_light(lt))
    if separates(mode, "dome-peak"):
        for dome in scene.domes:
            residual, light = separate_peak(dome.environment, source=dome.path)
            if light is None:
                continue
            dome.visible = residual
            world = light.transformed(np.linalg.inv(dome.world_to_texture)).scaled(dome.scale)
            out.append(_with_share(world, dome.environment, dome.scale))
    return out


def _with_share(light: SeparatedLight, env: Environment, scale) -> SeparatedLight:
    """``light`` with ``share`` = its luminance power over that of ``env`` x ``scale``."""
    total = float((env.solid_angles() @ env.radiance().astype(np.float64)) * np.asarray(scale, np.float64) @ LUMINANCE)
    share = float(light.power @ LUMINANCE / total) if total > 0 else None
    return SeparatedLight(light.direction, light.power, light.angle, share, light.kind, light.source)


def separate_environment(env: Environment, mode: str, source: str) -> tuple[Environment, SeparatedLight | None]:
    """A dome or image capture with its peak separated when ``mode`` asks for it (else unchanged, None)."""
    if not separates(mode, "dome-peak"):
        return env, None
    return separate_peak(env, source=source)


def separate_file_captures(chunks: list, pending: list, mode: str, face_size: int,
                           write_capture) -> tuple[dict[str, dict], list]:
    """Separate the peak of every ``file`` task's authored capture, here, before the fit.

    ``chunks``: every :class:`usd_shexp.usd.bake.plan.Chunk` of the bake;
    ``pending``: those still to run (a re-used chunk is in ``chunks`` only).
    Each ``file`` capture is read and its peak separated; for the tasks of
    ``pending`` still to be captured, the residual is written
    (``write_capture(env, path)``) to ``capture_out`` as the ``face_size``
    cube the worker would have written, and the task becomes ``written``
    (the worker fits that file as it is).  A capture that cannot be read is
    left to the worker, which reports it.  Returns the records by source
    file, each with ``probes``, and ``pending`` with those tasks converted.
    """
    records: dict[str, dict] = {}
    if not separates(mode, "dome-peak"):
        return records, pending
    run = {c.index: c for c in pending}
    converted = {}
    for chunk in chunks:
        current = run.get(chunk.index)  # None: re-used as is
        tasks = []
        for task in (current or chunk).tasks:
            tasks.append(task)
            if task.planned_mode != "file":
                continue
            try:
                env = Environment.load(task.source, color_space=task.color_space)
            except (OSError, ValueError):
                continue
            residual, light = separate_peak(env, source=task.source)
            if task.mode == "file" and current is not None:
                write_capture(residual.to_cube(face_size), task.capture_out)
                tasks[-1] = replace(task, mode="written")
            if light is not None:
                rec = records.setdefault(task.source, light.to_record())
                rec.setdefault("probes", []).append(task.path)
        if current is not None:
            converted[chunk.index] = replace(current, tasks=tuple(tasks))
    return records, [converted[c.index] for c in pending]


def separate_dome(env: Environment, mode: str) -> tuple[Environment, dict[str, dict]]:
    """The dome capture's environment as probes see it, and the record of its separated peak ({} when none)."""
    env, light = separate_environment(env, mode, env.source)
    return env, (records_of([light]) if light is not None else {})


def records_of(lights: list[SeparatedLight]) -> dict[str, dict]:
    """``{source: record}`` of lights (:meth:`SeparatedLight.to_record`)."""
    return {lt.source or f"light{i}": lt.to_record() for i, lt in enumerate(lights)}


def layer_value(records: dict[str, dict]) -> dict:
    """The records as a USD dictionary (3-vectors as ``Gf.Vec3d``, lists of paths as string arrays)."""
    from pxr import Gf, Vt

    def value(key, v):
        if isinstance(v, list) and len(v) == 3 and all(isinstance(x, float) for x in v):
            return Gf.Vec3d(*v)
        if isinstance(v, list):
            return Vt.StringArray([str(x) for x in v])
        return v

    return {src: {k: value(k, v) for k, v in rec.items()} for src, rec in records.items()}


def read_separated(stage) -> dict[str, dict]:
    """The ``separatedLights`` record of the first layer of ``stage``'s layer stack that has one, as plain
    Python (3-vectors and string arrays as lists); {} when the stage's probes were baked without separation."""
    for layer in stage.GetLayerStack(includeSessionLayers=False):
        record = dict(layer.customLayerData).get("usdShExp") or {}
        lights = record.get("separatedLights")
        if lights:
            return {str(src): {str(k): (list(v) if not isinstance(v, (str, int, float)) else v)
                               for k, v in dict(rec).items()} for src, rec in dict(lights).items()}
    return {}


__all__ = ["read_separated", "SEPARATE_MODES", "separates", "separate_scene", "separate_environment", "separate_dome",
           "separate_file_captures",
           "records_of", "layer_value"]
