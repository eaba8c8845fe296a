"""Batch scanning on Dask: ``scanlab batch PLAN.toml --out DIR``.

A plan (TOML) lists objects, rigs and methods; every (object, rig) pair is one capture task and
every method run on a capture is one task that depends on it. ScanLab has no scheduler of its
own: the tasks run on Dask distributed, by default on an embedded ``LocalCluster`` (one worker
process per core, one task at a time each: every worker process imports ``bpy`` itself, so each
one is its own Blender; Cycles and numba get ``cores // workers`` threads per worker through
``SCANLAB_WORKER_THREADS`` and ``NUMBA_NUM_THREADS``, so that the workers do not ask for more
threads than there are cores, and Dask's own profiler and monitors sample rarely), or with
``scheduler="tcp://host:8786"`` on an existing cluster (start its workers with ``--nthreads 1``;
set the two variables in their environment to the same effect).

The plan::

    [[objects]]
    path = "assets/*.obj"              # files or globs, relative to the plan's folder
    [[objects]]
    name = "suzanne"                   # or a built-in asset
    [[rigs]]
    kind = "stereo"                    # any rig kind, its settings as keys
    resolution = [320, 240]
    samples = 16
    [[methods]]
    name = "ssd"                       # runs on every rig of the plan that it fits
    grid = { window = [5, 9, 15] }     # optional: one run per combination
    median = 3                         # other keys: fixed parameters of every run

Optional keys: ``label`` (the folder name of an object, a rig or a method's runs; rigs default
to their kind, file objects to the file name without extension), ``object`` (the object inside a
``.blend`` file), ``rigs = ["label", ...]`` on a method (only those rigs).

Output layout (``DIR`` must be one folder that the client and every worker see at the same
path, e.g. a shared file system on a cluster: captures move between workers as files there,
the tasks pass only paths and small dicts)::

    DIR/<object>/<rig>/capture/           the capture folder (as ``scanlab capture`` writes it)
    DIR/<object>/<rig>/<run>/             the files of ``scanlab reconstruct`` (result.ply,
                                          depth.pfm, metrics.json ...) and preview.png
    DIR/summary.csv, DIR/summary.html     one row per run

``<run>`` is the method's name, or for grid runs ``<method>__<name>=<value>`` for each grid
parameter in the grid's order (``ssd__window=5``, ``ssd__window=5__median=3``).

Every output folder is written to a temporary folder and renamed when complete, with a
``batch.json`` inside holding the content hash of its inputs (the object file's bytes or the
asset name, the rig and its settings; for a run also the method and its parameters). A re-run
skips every output whose ``batch.json`` matches; an output that exists with another hash (the
plan changed) or without one is never replaced unless ``force``. A failed task is reported in
the summary with its error and the rest of the plan goes on; when a worker dies, Dask runs its
tasks again on the other workers, and finished outputs are files that stay where they are.

The package, one concern a file: :mod:`.plan` (the plan file, its checks and the content
hashes), :mod:`.tasks` (the capture and method tasks a worker runs, its bpy set-up and the
``batch.json`` of each output), :mod:`.runner` (running a plan, in this process or on Dask) and
:mod:`.summary` (``summary.csv`` and ``summary.html``).
"""

from .plan import FORMAT, META_FILE, load_plan, run_folder_name
from .runner import run_plan
from .summary import write_summary
from .tasks import THREADS_ENV, capture_task, method_task

__all__ = ["load_plan", "run_plan", "write_summary", "run_folder_name", "capture_task",
           "method_task", "THREADS_ENV", "FORMAT", "META_FILE"]
