"""Runs of a :class:`~mcengine.plan.RunPlan`, by job: the chunk store of a run folder (its
format, verification and lock: :mod:`~mcengine.runs.store`), one chunk as a task
(:mod:`~mcengine.runs.task`), chunks on dask.distributed (:mod:`~mcengine.runs.dask`), and the
run that drives them (:mod:`~mcengine.runs.run`)."""
from .run import run_experiment, try_plugins
from .store import code_fingerprint, folder_state, load_chunks, output_dir, prepare_folder

__all__ = ["run_experiment", "try_plugins", "output_dir", "folder_state", "prepare_folder",
           "load_chunks", "code_fingerprint"]
