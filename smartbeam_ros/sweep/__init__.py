"""Parameter sweeps: thousands of in-process runs on the batched engine, serially or on Dask.

Modules, one concern each: ``spec`` (the sweep file schema, one RunConfig per
point and controller, stability, the sweep's hash), ``runner`` (chunks,
executors, the output directory, resume, sweep.json and results.csv),
``report`` (PSMC+AAC against PD: ratios, maps, verdict, report.md), ``verify``
(points rerun through the ROS 2 graph).
"""
from __future__ import annotations

from .runner import DEFAULT_CHUNK_RUNS, DEFAULT_OUT_DIR, REPORT, SWEEP_JSON, SweepFailed, run_sweep
from .spec import Sweep, available_sweeps, find_sweep, load_sweep

__all__ = ['DEFAULT_CHUNK_RUNS', 'DEFAULT_OUT_DIR', 'REPORT', 'SWEEP_JSON', 'Sweep', 'SweepFailed',
           'available_sweeps', 'find_sweep', 'load_sweep', 'run_sweep']
