"""Dask worker preload for test_batch's killed-worker test (``dask worker --preload``).

Holds every method task but the first to start until the test creates ``release`` in the
folder ``$SCANLAB_TEST_GATE``: when the test kills the worker that wrote the first result,
the other seven tasks are still to run, whatever the machine's load. Tasks arrive by
reference (module and name), so replacing the module's attribute here is what the worker runs.
"""

import os
import time

from scanlab.jobs.batch import tasks

# Dask may import a preload twice (from its path and from the copy in the worker's scratch
# space): wrap the original once
_method_task = getattr(tasks.method_task, "original", tasks.method_task)


def gated_method_task(run, capture_info, out, force=False):
    gate = os.environ["SCANLAB_TEST_GATE"]
    if capture_info.get("status") == "failed":  # writes nothing: not the first result
        return _method_task(run, capture_info, out, force)
    try:
        os.close(os.open(os.path.join(gate, "first"), os.O_CREAT | os.O_EXCL | os.O_WRONLY))
    except FileExistsError:
        while not os.path.exists(os.path.join(gate, "release")):
            time.sleep(0.02)
    return _method_task(run, capture_info, out, force)


gated_method_task.original = _method_task
tasks.method_task = gated_method_task
