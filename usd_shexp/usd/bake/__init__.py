"""``usd-shexp bake``'s library side: a stage in, a probe layer and its captures out.

The bake is one sequence (:func:`bake_stage` in ``run``), each step a module:

=================  ===========================================================
``run``            the orchestrator: open, plan, run the chunks, write, report
``report``         :class:`BakeOptions` (what is asked), :class:`ProbeResult`, :class:`BakeReport`
``plan``           which probes are captured how, where their captures go, the chunks
``executors``      where chunks run: this process, a process pool, a Dask cluster
``worker``         one chunk: capture, separate, fit (runs in the workers)
``separate``       ``--separate-lights``: lights handed to the renderer, and their record
``journal``        incremental bakes: input fingerprints and the journal of finished chunks
``guard``          the output's lock and the temporary files removed on failure
``layer``          the output layer, authored at the Sdf level
``probe_specs``    a probe as ``Sdf`` prim specs (thousands in one change block)
=================  ===========================================================
"""

from usd_shexp.usd.bake.run import BakeInputError, BakeIOError, bake_stage, probe_seed
from usd_shexp.usd.bake.report import BakeOptions, BakeReport, ProbeResult

__all__ = ["bake_stage", "probe_seed", "BakeOptions", "BakeReport", "ProbeResult", "BakeInputError", "BakeIOError"]
