"""The one way a job runs, for the command line, the Python API, the operators and batch.

``api`` (capture, reconstruct, scan, save, metrics), ``fused_scan`` (several views fused into one
mesh), ``cli`` (the ``scanlab`` command), ``demo`` and ``report`` (the demo and its HTML page),
``batch`` (plans of many scans on Dask). Importing this package never imports ``bpy``.
"""
