"""Analysis of run outputs: tables, statistics, oscillation metrics, hypotheses, claims, figures, report.

Reads tables, never models: nothing here imports torch or agents.
"""
