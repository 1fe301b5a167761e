"""Analysis of run outputs: tables, statistics, oscillation metrics, comparisons, claims, figures, the report.

Reads files only (the run folders and what :mod:`study.stages` wrote next to them), never models: nothing here
imports torch, the simulator (mujoco, gymnasium) or ``agents``. The one exception is the fallback of
:func:`study.analysis.load.run_problems`, which validates runs against the design's configs (and so imports
``study.config``) when the manifest stage has not run.
"""
