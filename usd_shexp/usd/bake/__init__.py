"""``usd-shexp bake``'s library side: a stage in, a probe layer and its captures out.

The bake is one sequence (:func:`bake_stage` in ``run``), each step a module::

    open/check -> plan -> capture, separate -> (in the workers) capture, fit -> journal -> write -> report

=================  ===========================================================
``run``            the orchestrator: the steps below, called in order
``options``        :class:`BakeOptions` (what is asked) and :func:`check` (what no bake can run with)
``guard``          open/check: the output's checks, its lock and its captures folder's (and manifest), the
                   bake's errors, temporaries removed (on failure, and those an interrupted bake left)
``plan``           which probes are captured how, where their captures go, their fingerprints, the chunks;
                   the records :class:`ProbeTask` and :class:`Chunk`
``capture``        a probe's capture as a half-float EXR cube (in the workers), the dome's (here)
``separate``       ``--separate-lights``: lights handed to the renderer, and their record
``executors``      where chunks run: this process, a process pool, a Dask cluster
``fit``            one chunk in a worker: each probe captured, then all fitted in one batch
``journal``        incremental bakes: input fingerprints and the journal of finished chunks (:class:`Baked`)
``layer``          write: the output layer at the Sdf level, a probe as ``Sdf`` prim specs
``report``         :class:`ProbeResult`, :class:`BakeReport` (``--json``) and the layer's record
=================  ===========================================================
"""

from usd_shexp.usd.bake.guard import BakeInputError, BakeIOError
from usd_shexp.usd.bake.options import BakeOptions
from usd_shexp.usd.bake.plan import Chunk, ProbeTask, probe_seed
from usd_shexp.usd.bake.report import BakeReport, ProbeResult
from usd_shexp.usd.bake.run import bake_stage

__all__ = ["bake_stage", "probe_seed", "BakeOptions", "BakeReport", "ProbeResult", "BakeInputError", "BakeIOError",
           "ProbeTask", "Chunk"]
